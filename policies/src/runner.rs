//! A trained policy in closed loop: observation features in, actions out.

use crate::models::encoder::{EncoderInput, ViTacT};
use crate::models::observation::{EncoderSetup, LatentStandardiser, ObsEncoder};
use crate::models::policy::DiffusionPolicy;
use crate::params::Params;
use crate::rng::Rng;
use crate::training::TrainConfig;
use crate::training::checkpoint::{self};
use crate::{PolicyError, Result};
use candle_core::{Device, Tensor};
use std::collections::VecDeque;
use std::path::Path;

/// A trained policy acting in closed loop: it keeps the last H observation features and a queue
/// of actions, and samples a new chunk with DDIM when the queue runs dry (receding horizon).
#[derive(Debug)]
pub struct PolicyRunner {
    config: TrainConfig,
    policy: DiffusionPolicy,
    encoder: ObsEncoder,
    /// A frozen encoder's latent standardisation, as trained with.
    standardiser: Option<LatentStandardiser>,
    history: VecDeque<Tensor>,
    queue: VecDeque<Vec<f32>>,
    rng: Rng,
    task: usize,
    /// Action chunks sampled since the last reset.
    chunks: u64,
}

impl PolicyRunner {
    /// Loads `policy.safetensors` written by [`train_policy`].
    pub fn load(path: &Path) -> Result<Self> {
        let device = Device::Cpu;
        let ckpt = checkpoint::load(path, &device)?;
        let config: TrainConfig = ckpt.config()?;
        config.validate()?;
        let policy = DiffusionPolicy::new(config.policy.clone(), 0, &device)?;
        let encoder = match &config.encoder {
            EncoderSetup::Frozen(encoder_config) => {
                let params = Params::new(0, &device);
                let encoder = ViTacT::new(encoder_config, params.var_builder())?;
                params.load_tensors(ckpt.group("frozen_encoder")?)?;
                ObsEncoder::ViTacT(Box::new(encoder))
            }
            setup => ObsEncoder::new(setup, policy.ema_params.var_builder().pp("obs_encoder"))?,
        };
        let standardiser = match &config.encoder {
            EncoderSetup::Frozen(_) => {
                Some(ckpt.group("latent_standardiser").ok().and_then(LatentStandardiser::from_group).ok_or_else(
                    || PolicyError::Checkpoint {
                        path: path.to_owned(),
                        problem: "a frozen-encoder policy without its latent standardiser".into(),
                    },
                )?)
            }
            _ => None,
        };
        policy.ema_params.load_tensors(ckpt.group("policy")?)?;
        Ok(Self {
            config,
            policy,
            encoder,
            standardiser,
            history: VecDeque::new(),
            queue: VecDeque::new(),
            rng: Rng::new(0),
            task: 0,
            chunks: 0,
        })
    }

    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// Executes `count` actions of each chunk instead of the trained config's `actions_executed`
    /// (receding horizon is a choice at run time; the network is the same).
    pub fn set_actions_executed(&mut self, count: usize) -> Result<()> {
        let k = self.config.policy.action_horizon;
        if count == 0 || count > k {
            return Err(PolicyError::Config(format!("actions executed per chunk {count} must be in 1..={k}")));
        }
        self.config.policy.actions_executed = count;
        Ok(())
    }

    /// The per-frame features its observation encoder gives `input` (None for a state-only
    /// policy): what the policy sees of images and touch, for probing.
    pub fn features(&self, input: &EncoderInput) -> Result<Option<Tensor>> {
        self.encoder.forward(Some(input))
    }

    /// Action chunks sampled since the last reset: one per `actions_executed` actions.
    pub fn chunks_sampled(&self) -> u64 {
        self.chunks
    }

    /// Starts an episode with task label `task`; `seed` drives the sampling noise.
    pub fn reset(&mut self, task: usize, seed: u64) -> Result<()> {
        if task >= self.config.policy.tasks {
            return Err(PolicyError::Config(format!("task label {task} is not below {}", self.config.policy.tasks)));
        }
        self.history.clear();
        self.queue.clear();
        self.rng = Rng::new(seed);
        self.task = task;
        self.chunks = 0;
        Ok(())
    }

    /// The next action, in raw units, after observing one frame (`input` with batch 1, tactile
    /// normalised with the policy's statistics; None for a state-only policy) and the raw
    /// per-frame state the policy was trained with.
    pub fn act(&mut self, input: Option<&EncoderInput>, proprio: &[f32]) -> Result<Vec<f32>> {
        let c = &self.config.policy;
        let stats = &self.config.stats;
        if proprio.len() != stats.proprio.min.len() || proprio.iter().any(|v| !v.is_finite()) {
            return Err(PolicyError::Shape {
                name: "proprioception",
                got: vec![proprio.len()],
                expected: format!("{} finite values", stats.proprio.min.len()),
            });
        }
        let proprio =
            stats.proprio.normalize(&Tensor::from_vec(proprio.to_vec(), (1, proprio.len()), &Device::Cpu)?)?;
        let step = match self.encoder.forward(input)? {
            Some(features) => {
                let features = match &self.standardiser {
                    Some(standardiser) => standardiser.apply(&features.detach())?,
                    None => features.detach(),
                };
                Tensor::cat(&[features, proprio], 1)?
            }
            None => proprio,
        };
        if self.history.is_empty() {
            // Before the episode's start, the first observation stands in (as in training).
            self.history.extend(std::iter::repeat_n(step.clone(), c.obs_horizon - 1));
        }
        self.history.push_back(step);
        while self.history.len() > c.obs_horizon {
            self.history.pop_front();
        }
        if self.queue.is_empty() {
            let obs = Tensor::stack(&self.history.iter().collect::<Vec<_>>(), 1)?;
            let cond = self.policy.condition(&obs, &[self.task])?;
            let chunk = stats.action.denormalize(&self.policy.sample(&cond, None, &mut self.rng)?)?;
            let rows = chunk.squeeze(0)?.to_vec2::<f32>()?;
            if rows.len() != c.action_horizon {
                return Err(PolicyError::Config(format!(
                    "a chunk of {} actions, not K = {}",
                    rows.len(),
                    c.action_horizon
                )));
            }
            self.queue.extend(rows.into_iter().take(c.actions_executed));
            self.chunks += 1;
        }
        self.queue.pop_front().ok_or_else(|| PolicyError::Config("the policy produced no actions".into()))
    }
}
