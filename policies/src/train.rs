//! Diffusion-policy training on robot demonstrations, and the trained policy in closed loop.
//!
//! The policy sees, per observation step, the encoder's features of the frame and the normalised
//! proprioception. Three encoder set-ups: a pre-trained ViTacT kept frozen (its latents computed
//! once per frame and cached: the fast default for DP + JIF and DP + TCL), the same encoder
//! fine-tuned with the policy, and the DP baseline, a ResNet-style CNN per view trained end to end.

use crate::checkpoint::{self, TrainingState};
use crate::encoder::{Cnn, CnnConfig, EncoderConfig, EncoderInput, ViTacT};
use crate::optim::{AdamW, AdamWConfig, cosine_lr};
use crate::params::Params;
use crate::policy::{DiffusionPolicy, Normalizer, PolicyConfig};
use crate::rng::Rng;
use crate::training::{self, LossLog};
use crate::{PolicyError, Result};
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};
use std::path::Path;

/// The DP baseline's image encoder: one CNN per view, its pooled features side by side, and the
/// normalised taxel readings appended when touch is used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineConfig {
    pub views: usize,
    pub cnn: CnnConfig,
    /// Features per view.
    pub feature_dim: usize,
    /// Taxels of both pads appended to the features; 0 without touch.
    pub taxels: usize,
}

impl BaselineConfig {
    /// Sized for a 2-core CPU: the small CNN, 64 features a view.
    pub fn small(views: usize, taxels: usize) -> Self {
        Self { views, cnn: CnnConfig::small(), feature_dim: 64, taxels }
    }

    /// Diffusion Policy's baseline: a ResNet-18 per view, 512 features each.
    pub fn paper(views: usize, taxels: usize) -> Self {
        Self { views, cnn: CnnConfig::resnet18(), feature_dim: 512, taxels }
    }
}

/// How observations become the policy's per-step features.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EncoderSetup {
    /// A pre-trained ViTacT with frozen weights.
    Frozen(EncoderConfig),
    /// A pre-trained ViTacT trained further together with the policy.
    FineTuned(EncoderConfig),
    /// The DP baseline, trained end to end with the policy.
    Baseline(BaselineConfig),
    /// No images or touch: the policy sees only its per-frame state vector (robomimic's
    /// low-dimensional policies; with the object's pose in the state, a privileged upper bound).
    StateOnly,
}

impl EncoderSetup {
    /// Width of the features of one frame.
    pub fn feature_dim(&self) -> usize {
        match self {
            Self::Frozen(c) | Self::FineTuned(c) => c.latent_dim,
            Self::Baseline(c) => c.views * c.feature_dim + c.taxels,
            Self::StateOnly => 0,
        }
    }

    /// Whether the encoder reads the taxels.
    pub fn uses_tactile(&self) -> bool {
        match self {
            Self::Frozen(c) | Self::FineTuned(c) => c.tactile,
            Self::Baseline(c) => c.taxels > 0,
            Self::StateOnly => false,
        }
    }

    fn views(&self) -> usize {
        match self {
            Self::Frozen(c) | Self::FineTuned(c) => c.views,
            Self::Baseline(c) => c.views,
            Self::StateOnly => 0,
        }
    }
}

/// An encoder built from an [`EncoderSetup`].
#[derive(Debug, Clone)]
enum ObsEncoder {
    ViTacT(Box<ViTacT>),
    Baseline { cnns: Vec<Cnn>, taxels: usize },
    StateOnly,
}

impl ObsEncoder {
    fn new(setup: &EncoderSetup, vb: candle_nn::VarBuilder) -> Result<Self> {
        match setup {
            EncoderSetup::Frozen(c) | EncoderSetup::FineTuned(c) => Ok(Self::ViTacT(Box::new(ViTacT::new(c, vb)?))),
            EncoderSetup::Baseline(c) => Ok(Self::Baseline {
                cnns: (0..c.views)
                    .map(|v| Cnn::new(&c.cnn, c.feature_dim, vb.pp(format!("cnn{v}"))))
                    .collect::<Result<_>>()?,
                taxels: c.taxels,
            }),
            EncoderSetup::StateOnly => Ok(Self::StateOnly),
        }
    }

    /// Features [B, feature_dim] of a batch of frames; None for a state-only policy.
    fn forward(&self, input: Option<&EncoderInput>) -> Result<Option<Tensor>> {
        match (self, input) {
            (Self::StateOnly, _) => Ok(None),
            (_, None) => Err(PolicyError::Shape {
                name: "encoder input",
                got: vec![],
                expected: "camera images (the policy's encoder reads them)".into(),
            }),
            (Self::ViTacT(encoder), Some(input)) => encoder.forward(input).map(Some),
            (Self::Baseline { cnns, taxels }, Some(input)) => {
                let mut parts = (0..cnns.len())
                    .map(|v| cnns[v].forward(&input.images.narrow(1, v, 1)?.squeeze(1)?))
                    .collect::<Result<Vec<_>>>()?;
                if *taxels > 0 {
                    let tactile = input.tactile.as_ref().ok_or_else(|| PolicyError::Shape {
                        name: "tactile",
                        got: vec![],
                        expected: "a tactile tensor (the baseline uses touch)".into(),
                    })?;
                    parts.push(tactile.flatten_from(1)?);
                }
                Ok(Some(Tensor::cat(&parts, 1)?))
            }
        }
    }
}

/// Per-taxel standardisation from dataset statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TactileNorm {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl TactileNorm {
    /// `(raw - mean) / (std + 1e-3)`: the floor keeps taxels that never touch at zero.
    pub fn apply(&self, raw: &[f32]) -> Vec<f32> {
        raw.iter().zip(self.mean.iter().zip(&self.std)).map(|(v, (m, s))| (v - m) / (s + 1e-3)).collect()
    }
}

/// The dataset statistics a policy is trained and run with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyStats {
    pub action: Normalizer,
    pub proprio: Normalizer,
    pub tactile: TactileNorm,
}

/// Everything that decides a policy-training run; saved beside its outputs, checked on resume and
/// stored in the trained policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub policy: PolicyConfig,
    pub encoder: EncoderSetup,
    pub stats: PolicyStats,
    /// What the action vectors the policy learns and emits mean.
    pub action_targets: scenarios::ActionTargets,
    /// `(height, width)` of the camera images, in pixels.
    pub image_size: (usize, usize),
    /// Fingerprint of the encoder weights the run starts from (pre-trained or `--init-weights`),
    /// so that a resume with other weights is refused.
    pub encoder_weights: Option<String>,
    pub steps: u64,
    pub batch_size: usize,
    pub optimizer: AdamWConfig,
    pub warmup_steps: u64,
    pub seed: u64,
    pub checkpoint_every: u64,
}

impl TrainConfig {
    pub fn validate(&self) -> Result<()> {
        self.policy.validate()?;
        let features = self.encoder.feature_dim() + self.stats.proprio.min.len();
        if self.policy.obs_dim != features {
            return Err(PolicyError::Config(format!(
                "obs_dim {} must equal the encoder's {} features plus {} proprioception values",
                self.policy.obs_dim,
                self.encoder.feature_dim(),
                self.stats.proprio.min.len()
            )));
        }
        if self.stats.action.min.len() != self.policy.action_dim {
            return Err(PolicyError::Config(format!(
                "the action statistics have {} dimensions, the policy {}",
                self.stats.action.min.len(),
                self.policy.action_dim
            )));
        }
        if self.image_size.0 == 0 || self.image_size.1 == 0 {
            return Err(PolicyError::Config(format!("image size {:?} must be positive", self.image_size)));
        }
        if self.batch_size == 0 {
            return Err(PolicyError::Config("batch_size must be positive".into()));
        }
        training::check_schedule(self.steps, self.checkpoint_every, self.optimizer.lr)
    }
}

/// Encoder inputs of dataset frames by global index (tactile already normalised).
pub trait FrameSource {
    fn inputs(&self, frames: &[usize]) -> Result<EncoderInput>;
}

/// Robot demonstrations, frame by frame.
pub struct Demos<'a> {
    /// `(first frame, length)` of each demonstration.
    pub episodes: Vec<(usize, usize)>,
    /// Per frame, raw proprioception.
    pub proprio: Vec<Vec<f32>>,
    /// Per frame, the raw action target (as the config's `action_targets` say).
    pub actions: Vec<Vec<f32>>,
    /// Per demonstration, its task label.
    pub tasks: Vec<usize>,
    pub frames: &'a dyn FrameSource,
}

impl std::fmt::Debug for Demos<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Demos").field("episodes", &self.episodes.len()).field("frames", &self.proprio.len()).finish()
    }
}

impl Demos<'_> {
    fn check(&self) -> Result<()> {
        let frames: usize = self.episodes.iter().map(|e| e.1).sum();
        if self.episodes.is_empty() || self.episodes.iter().any(|e| e.1 == 0) {
            return Err(PolicyError::Config("training needs at least one non-empty demonstration".into()));
        }
        if self.proprio.len() != frames || self.actions.len() != frames || self.tasks.len() != self.episodes.len() {
            return Err(PolicyError::Config(format!(
                "{} episodes of {frames} frames, but {} proprioception rows, {} action rows and {} task labels",
                self.episodes.len(),
                self.proprio.len(),
                self.actions.len(),
                self.tasks.len()
            )));
        }
        Ok(())
    }

    /// Action and proprioception statistics of these demos, with the given tactile statistics.
    pub fn stats(&self, tactile: TactileNorm) -> Result<PolicyStats> {
        self.check()?;
        Ok(PolicyStats {
            action: Normalizer::fit(self.actions.iter().map(Vec::as_slice))?,
            proprio: Normalizer::fit(self.proprio.iter().map(Vec::as_slice))?,
            tactile,
        })
    }
}

/// One training sample's frames: the observation steps t-H+1..t (repeating the first frame before
/// the demo starts) and the action steps t..t+K-1 (repeating the last action after it ends), as in
/// Diffusion Policy's sequence sampler.
pub fn sample_window(
    episodes: &[(usize, usize)],
    h: usize,
    k: usize,
    rng: &mut Rng,
) -> (usize, Vec<usize>, Vec<usize>) {
    let episode = rng.below(episodes.len());
    let (start, len) = episodes[episode];
    let t = rng.below(len);
    let obs = (0..h).map(|i| start + (t + i + 1).saturating_sub(h)).collect();
    let actions = (0..k).map(|j| start + (t + j).min(len - 1)).collect();
    (episode, obs, actions)
}

/// Rows of `rows` at `indices`, normalised, as a [B, steps, dim] tensor.
fn gather(rows: &[Vec<f32>], indices: &[usize], steps: usize, norm: &Normalizer) -> Result<Tensor> {
    let dim = norm.min.len();
    let flat: Vec<f32> = indices.iter().flat_map(|&i| rows[i].iter().copied()).collect();
    norm.normalize(&Tensor::from_vec(flat, (indices.len() / steps, steps, dim), &Device::Cpu)?)
}

/// The frozen encoder's latent of every frame, computed in chunks of `chunk` frames.
fn compute_latents(encoder: &ViTacT, frames: &dyn FrameSource, count: usize, chunk: usize) -> Result<Tensor> {
    let mut parts = Vec::new();
    for first in (0..count).step_by(chunk) {
        let indices: Vec<usize> = (first..(first + chunk).min(count)).collect();
        parts.push(encoder.forward(&frames.inputs(&indices)?)?.detach());
    }
    Ok(Tensor::cat(&parts, 0)?)
}

/// One row of a policy's `losses.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainRow {
    pub step: u64,
    pub loss: f64,
    pub lr: f64,
    pub grad_norm: f64,
}

/// Trains a diffusion policy into `out`: `config.json`, `losses.csv`, `checkpoint.safetensors`
/// (resumed from when there with the same config), `latents.safetensors` for a frozen encoder, and
/// at the end `policy.safetensors` (the EMA weights, the frozen encoder's weights, the config).
/// `encoder_weights` are the pre-trained ViTacT's (required for the frozen and fine-tuned set-ups,
/// names relative to the encoder) or, for the baseline, optional initial weights of each view's
/// CNN (names relative to the CNN; parameters the file leaves out keep their initialisation).
pub fn train_policy(
    config: &TrainConfig,
    demos: &Demos,
    encoder_weights: Option<&BTreeMap<String, Tensor>>,
    out: &Path,
    mut on_step: impl FnMut(&TrainRow),
) -> Result<()> {
    config.validate()?;
    demos.check()?;
    training::create_out_dir(out)?;
    let device = Device::Cpu;
    let policy = DiffusionPolicy::new(config.policy.clone(), config.seed, &device)?;
    let c = &config.policy;

    // Frozen: the encoder lives outside the trained parameters and its latents are cached.
    let mut frozen = None;
    let mut trained_encoder = None;
    match &config.encoder {
        EncoderSetup::Frozen(encoder_config) => {
            let weights = encoder_weights
                .ok_or_else(|| PolicyError::Config("a frozen encoder needs its pre-trained weights".into()))?;
            let params = Params::new(0, &device);
            let encoder = ViTacT::new(encoder_config, params.var_builder())?;
            params.load_prefixed("", weights, true)?;
            let cache = out.join("latents.safetensors");
            let count = demos.proprio.len();
            let cached = checkpoint::load(&cache, &device)
                .ok()
                .and_then(|ckpt| ckpt.check_config(encoder_config).ok().map(|()| ckpt))
                .and_then(|ckpt| ckpt.group("latents").ok().and_then(|g| g.get("x").cloned()))
                .filter(|x| x.dims() == [count, encoder_config.latent_dim]);
            let latents = match cached {
                Some(latents) => latents,
                None => {
                    let latents = compute_latents(&encoder, demos.frames, count, 32)?;
                    let group = BTreeMap::from([("x".to_owned(), latents.clone())]);
                    let state = TrainingState { step: 0, rng: Rng::new(0).state() };
                    checkpoint::save(&cache, encoder_config, &state, &[("latents", &group)])?;
                    latents
                }
            };
            frozen = Some((params, latents));
        }
        setup => {
            let encoder = ObsEncoder::new(setup, policy.params.var_builder().pp("obs_encoder"))?;
            ObsEncoder::new(setup, policy.ema_params.var_builder().pp("obs_encoder"))?;
            if let Some(weights) = encoder_weights {
                match setup {
                    EncoderSetup::FineTuned(_) => {
                        policy.params.load_prefixed("obs_encoder.", weights, true)?;
                    }
                    EncoderSetup::StateOnly => {
                        return Err(PolicyError::Config(
                            "a state-only policy has no encoder to load weights into".into(),
                        ));
                    }
                    _ => {
                        for v in 0..setup.views() {
                            policy.params.load_prefixed(&format!("obs_encoder.cnn{v}."), weights, false)?;
                        }
                    }
                }
            } else if matches!(setup, EncoderSetup::FineTuned(_)) {
                return Err(PolicyError::Config("a fine-tuned encoder needs its pre-trained weights".into()));
            }
            policy.ema_params.copy_from(&policy.params)?;
            trained_encoder = Some(encoder);
        }
    }

    let mut optimizer = AdamW::new(policy.params.clone(), config.optimizer);
    let mut rng = Rng::new(config.seed).fork(2);
    let ckpt_path = out.join("checkpoint.safetensors");
    let mut resumed_at = None;
    if ckpt_path.exists() {
        let ckpt = checkpoint::load(&ckpt_path, &device)?;
        ckpt.check_config(config)?;
        policy.params.load_tensors(ckpt.group("model")?)?;
        policy.ema_params.load_tensors(ckpt.group("ema")?)?;
        optimizer.load_state(ckpt.state.step, &ckpt.optional_group("optim"))?;
        rng = Rng::from_state(ckpt.state.rng);
        resumed_at = Some(ckpt.state.step);
    }
    let config_json = serde_json::to_vec_pretty(config).map_err(|e| PolicyError::Config(e.to_string()))?;
    checkpoint::write_atomically(&out.join("config.json"), &config_json)?;
    let mut log = LossLog::open(out, "step,loss,lr,grad_norm", resumed_at);
    let save = |optimizer: &AdamW, rng: &Rng, log: &LossLog| -> Result<()> {
        let state = TrainingState { step: optimizer.step_count(), rng: rng.state() };
        let (model, ema, optim) = (policy.params.tensors()?, policy.ema_params.tensors()?, optimizer.state_tensors()?);
        checkpoint::save(&ckpt_path, config, &state, &[("model", &model), ("ema", &ema), ("optim", &optim)])?;
        log.save()
    };

    let (h, k) = (c.obs_horizon, c.action_horizon);
    while optimizer.step_count() < config.steps {
        let step = optimizer.step_count();
        let lr = cosine_lr(config.optimizer.lr, step, config.steps, config.warmup_steps);
        optimizer.set_lr(lr);
        let (mut obs_frames, mut action_frames, mut tasks) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..config.batch_size {
            let (episode, obs, actions) = sample_window(&demos.episodes, h, k, &mut rng);
            obs_frames.extend(obs);
            action_frames.extend(actions);
            tasks.push(demos.tasks[episode]);
        }
        let b = config.batch_size;
        let features = match (&frozen, &trained_encoder) {
            (Some((_, latents)), _) => {
                let index =
                    Tensor::from_vec(obs_frames.iter().map(|&i| i as u32).collect(), obs_frames.len(), &device)?;
                Some(latents.index_select(&index, 0)?)
            }
            (None, Some(ObsEncoder::StateOnly)) => None,
            (None, Some(encoder)) => encoder.forward(Some(&demos.frames.inputs(&obs_frames)?))?,
            (None, None) => return Err(PolicyError::Config("no encoder was built".into())),
        };
        let proprio = gather(&demos.proprio, &obs_frames, h, &config.stats.proprio)?;
        let obs = match features {
            Some(features) => Tensor::cat(&[features.reshape((b, h, ()))?, proprio], 2)?,
            None => proprio,
        };
        let actions = gather(&demos.actions, &action_frames, k, &config.stats.action)?;
        let loss = policy.loss(&policy.condition(&obs, &tasks)?, &actions, &mut rng)?;
        let value = training::finite_loss(&loss, step)?;
        let stats = optimizer.step(&loss.backward()?)?;
        policy.update_ema(optimizer.step_count())?;
        let row = TrainRow { step: optimizer.step_count(), loss: value, lr, grad_norm: stats.grad_norm };
        log.push(format!("{},{},{},{}", row.step, row.loss, row.lr, row.grad_norm));
        on_step(&row);
        if row.step.is_multiple_of(config.checkpoint_every) || row.step == config.steps {
            save(&optimizer, &rng, &log)?;
        }
    }
    let ema = policy.ema_params.tensors()?;
    let mut groups = vec![("policy", &ema)];
    let frozen_weights = frozen.as_ref().map(|(params, _)| params.tensors()).transpose()?;
    if let Some(weights) = &frozen_weights {
        groups.push(("frozen_encoder", weights));
    }
    let state = TrainingState { step: optimizer.step_count(), rng: rng.state() };
    checkpoint::save(&out.join("policy.safetensors"), config, &state, &groups)
}

/// A trained policy acting in closed loop: it keeps the last H observation features and a queue
/// of actions, and samples a new chunk with DDIM when the queue runs dry (receding horizon).
#[derive(Debug)]
pub struct PolicyRunner {
    config: TrainConfig,
    policy: DiffusionPolicy,
    encoder: ObsEncoder,
    history: VecDeque<Tensor>,
    queue: VecDeque<Vec<f32>>,
    rng: Rng,
    task: usize,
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
        policy.ema_params.load_tensors(ckpt.group("policy")?)?;
        Ok(Self {
            config,
            policy,
            encoder,
            history: VecDeque::new(),
            queue: VecDeque::new(),
            rng: Rng::new(0),
            task: 0,
        })
    }

    pub fn config(&self) -> &TrainConfig {
        &self.config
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
            Some(features) => Tensor::cat(&[features.detach(), proprio], 1)?,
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
            self.queue.extend(rows.into_iter().take(c.actions_executed));
        }
        self.queue.pop_front().ok_or_else(|| PolicyError::Config("the policy produced no actions".into()))
    }
}
