//! Diffusion-policy training on robot demonstrations: the config, the demonstrations' windows, the
//! loop with its validation, and `losses.csv`'s rows.

use crate::models::augment::{self, Offset};
use crate::models::encoder::{EncoderInput, ViTacT};
use crate::models::observation::{EncoderSetup, LatentStandardiser, ObsEncoder, PolicyStats, TactileNorm};
use crate::models::policy::{DiffusionPolicy, Normalizer, PolicyConfig};
use crate::params::Params;
use crate::rng::Rng;
use crate::training::checkpoint::{self, TrainingState};
use crate::training::optim::{AdamW, AdamWConfig, cosine_lr};
use crate::training::validation::{Plateau, ValidationConfig, ValidationScores, ValidationSet};
use crate::training::{self, LossLog, Schedule};
use crate::{PolicyError, Result};
use candle_core::{Device, Tensor};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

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
    #[serde(flatten)]
    pub schedule: Schedule,
    pub optimizer: AdamWConfig,
    /// Scoring on the validation episodes and the plateau rule that may end training early.
    pub validation: ValidationConfig,
    /// Leave out the training windows whose action chunk holds a failed grasp (see
    /// [`window_starts`]), so that the policy learns the recovery from a miss but not the miss.
    /// Absent from the configs of version 0.7 and before, which imitated every window.
    #[serde(default)]
    pub skip_failed_grasps: bool,
    /// The fine-tuned encoder's learning rate as a share of the policy's: below 1 the pre-trained
    /// weights move less than the head on them. Only with [`EncoderSetup::FineTuned`]; left out
    /// of the saved config at 1, as before it existed.
    #[serde(default = "full_rate", skip_serializing_if = "is_full_rate")]
    pub encoder_lr_scale: f64,
    /// Pixels of random shift of each training image ([`augment`]); 0 trains on the images as
    /// they are. Only for encoders that see the images while the policy trains (the baseline's
    /// CNNs, a fine-tuned encoder); left out of the saved config at 0, as before it existed.
    #[serde(default, skip_serializing_if = "is_unshifted")]
    pub random_shift: usize,
}

/// The default encoder learning-rate share, for serde: the policy's own rate.
pub fn full_rate() -> f64 {
    1.0
}

/// Whether images train unshifted, for serde's `skip_serializing_if`.
pub fn is_unshifted(pixels: &usize) -> bool {
    *pixels == 0
}

/// Whether a share is the default, for serde's `skip_serializing_if`: configs and keys written
/// before the share existed stay byte for byte.
pub fn is_full_rate(scale: &f64) -> bool {
    *scale == 1.0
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
        if !(self.encoder_lr_scale > 0.0 && self.encoder_lr_scale <= 1.0) {
            return Err(PolicyError::Config(format!(
                "the encoder's learning-rate scale {} must be in (0, 1] (a frozen encoder is its own set-up)",
                self.encoder_lr_scale
            )));
        }
        if self.encoder_lr_scale != 1.0 && !matches!(self.encoder, EncoderSetup::FineTuned(_)) {
            return Err(PolicyError::Config(format!(
                "an encoder learning-rate scale ({}) needs a fine-tuned pre-trained encoder",
                self.encoder_lr_scale
            )));
        }
        if self.random_shift > 0 {
            if !matches!(self.encoder, EncoderSetup::FineTuned(_) | EncoderSetup::Baseline(_)) {
                return Err(PolicyError::Config(format!(
                    "a random shift of {} pixels needs an encoder that trains on the images (the baseline's CNNs or a fine-tuned encoder)",
                    self.random_shift
                )));
            }
            let side = self.image_size.0.min(self.image_size.1);
            if 4 * self.random_shift > side {
                return Err(PolicyError::Config(format!(
                    "a random shift of {} pixels is more than a quarter of the {side}-pixel images",
                    self.random_shift
                )));
            }
        }
        self.validation.validate()?;
        self.schedule.check(1, self.optimizer.lr)
    }
}

/// Encoder inputs of dataset frames by global index (tactile already normalised).
pub trait FrameSource: Sync {
    fn inputs(&self, frames: &[usize]) -> Result<EncoderInput>;
}

/// Robot demonstrations, frame by frame: the training episodes and the validation episodes, which
/// are scored but never trained on, with their frames in the same per-frame tables.
pub struct Demos<'a> {
    /// `(first frame, length)` of each training demonstration.
    pub episodes: Vec<(usize, usize)>,
    /// Per frame, raw proprioception.
    pub proprio: Vec<Vec<f32>>,
    /// Per frame, the raw action target (as the config's `action_targets` say).
    pub actions: Vec<Vec<f32>>,
    /// Per training demonstration, its task label.
    pub tasks: Vec<usize>,
    /// `(first frame, length)` of each validation demonstration; may be empty.
    pub validation: Vec<(usize, usize)>,
    /// Per validation demonstration, its task label.
    pub validation_tasks: Vec<usize>,
    pub frames: &'a dyn FrameSource,
}

impl std::fmt::Debug for Demos<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Demos")
            .field("episodes", &self.episodes.len())
            .field("validation", &self.validation.len())
            .field("frames", &self.proprio.len())
            .finish()
    }
}

impl Demos<'_> {
    fn check(&self) -> Result<()> {
        if self.episodes.is_empty() || self.episodes.iter().any(|e| e.1 == 0) {
            return Err(PolicyError::Config("training needs at least one non-empty demonstration".into()));
        }
        if self.validation.iter().any(|e| e.1 == 0) || self.validation_tasks.len() != self.validation.len() {
            return Err(PolicyError::Config(format!(
                "{} validation episodes (each non-empty) need as many task labels, not {}",
                self.validation.len(),
                self.validation_tasks.len()
            )));
        }
        let mut spans: Vec<(usize, usize)> = self.episodes.iter().chain(&self.validation).copied().collect();
        spans.sort_unstable();
        if spans.windows(2).any(|w| w[0].0 + w[0].1 > w[1].0) {
            return Err(PolicyError::Config("a validation episode shares frames with a training episode".into()));
        }
        let frames = spans.last().map_or(0, |&(start, len)| start + len);
        if self.proprio.len() < frames || self.actions.len() < frames || self.tasks.len() != self.episodes.len() {
            return Err(PolicyError::Config(format!(
                "{} episodes reaching frame {frames}, but {} proprioception rows, {} action rows and {} task labels",
                self.episodes.len(),
                self.proprio.len(),
                self.actions.len(),
                self.tasks.len()
            )));
        }
        Ok(())
    }

    /// Frame indices of the training episodes.
    fn training_frames(&self) -> impl Iterator<Item = usize> + '_ {
        self.episodes.iter().flat_map(|&(start, len)| start..start + len)
    }

    /// Action and proprioception statistics of the training episodes, with the given tactile
    /// statistics.
    pub fn stats(&self, tactile: TactileNorm) -> Result<PolicyStats> {
        self.check()?;
        Ok(PolicyStats {
            action: Normalizer::fit(self.training_frames().map(|i| self.actions[i].as_slice()))?,
            proprio: Normalizer::fit(self.training_frames().map(|i| self.proprio[i].as_slice()))?,
            tactile,
        })
    }
}

/// Gripper closure at or above which an action counts as closing (closure runs from 0, open, to 1).
const CLOSED: f32 = 0.5;

/// The frames of an episode's actions that belong to a failed grasp: from a closing of the gripper
/// until it opens again, for every closing that is followed by another later in the episode (the
/// operator let go and tried again). The last grasp, and a final release, are never failed.
/// `actions` are one episode's rows, the gripper closure last.
pub fn failed_grasp_frames(actions: &[Vec<f32>]) -> Vec<bool> {
    let closed: Vec<bool> = actions.iter().map(|a| a.last().is_some_and(|&g| g >= CLOSED)).collect();
    let onsets: Vec<usize> = (0..closed.len()).filter(|&t| closed[t] && (t == 0 || !closed[t - 1])).collect();
    let mut failed = vec![false; actions.len()];
    for &onset in onsets.iter().rev().skip(1) {
        for t in (onset..closed.len()).take_while(|&t| closed[t]) {
            failed[t] = true;
        }
    }
    failed
}

/// Per episode, the frames a training window may start at: all of them, or with
/// `skip_failed_grasps` those whose K action steps (clamped to the episode, as
/// [`WindowSampler::sample`] takes them) hold no frame of a failed grasp.
pub fn window_starts(
    episodes: &[(usize, usize)],
    actions: &[Vec<f32>],
    k: usize,
    skip_failed_grasps: bool,
) -> Vec<Vec<usize>> {
    episodes
        .iter()
        .map(|&(start, len)| {
            if !skip_failed_grasps {
                return (0..len).collect();
            }
            let failed = failed_grasp_frames(&actions[start..start + len]);
            (0..len).filter(|&t| (t..t + k).all(|j| !failed[j.min(len - 1)])).collect()
        })
        .collect()
}

/// The frames of the window at step `t` of the episode whose frames are `start..start + len`: the
/// observation steps t-H+1..t (repeating the first frame before the demo starts) and the action
/// steps t..t+K-1 (repeating the last action after it ends), as in Diffusion Policy's sequence
/// sampler.
pub fn window_frames(start: usize, len: usize, t: usize, h: usize, k: usize) -> (Vec<usize>, Vec<usize>) {
    let obs = (0..h).map(|i| start + (t + i + 1).saturating_sub(h)).collect();
    let actions = (0..k).map(|j| start + (t + j).min(len - 1)).collect();
    (obs, actions)
}

/// Draws training windows from a set of demos: built once from each episode's allowed starts (see
/// [`window_starts`]), it keeps the episodes that have one.
#[derive(Debug, Clone)]
pub struct WindowSampler<'a> {
    episodes: &'a [(usize, usize)],
    starts: Vec<Vec<usize>>,
    usable: Vec<usize>,
    obs_horizon: usize,
    action_horizon: usize,
}

impl<'a> WindowSampler<'a> {
    /// A sampler of `obs_horizon` observation and `action_horizon` action steps; an error when no
    /// episode has an allowed start.
    pub fn new(
        episodes: &'a [(usize, usize)],
        starts: Vec<Vec<usize>>,
        obs_horizon: usize,
        action_horizon: usize,
    ) -> Result<Self> {
        let usable: Vec<usize> =
            (0..episodes.len()).filter(|&e| starts.get(e).is_some_and(|s| !s.is_empty())).collect();
        if usable.is_empty() {
            return Err(PolicyError::Config("every training window holds a failed grasp".into()));
        }
        Ok(Self { episodes, starts, usable, obs_horizon, action_horizon })
    }

    /// One training sample: its episode and [`window_frames`]. The episode is drawn uniformly
    /// among those with an allowed start, then t uniformly among its starts.
    pub fn sample(&self, rng: &mut Rng) -> (usize, Vec<usize>, Vec<usize>) {
        let episode = self.usable[rng.below(self.usable.len())];
        let (start, len) = self.episodes[episode];
        let starts = &self.starts[episode];
        let t = starts[rng.below(starts.len())];
        let (obs, actions) = window_frames(start, len, t, self.obs_horizon, self.action_horizon);
        (episode, obs, actions)
    }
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

/// One row of a policy's `losses.csv`; the validation columns are empty between validations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrainRow {
    pub step: u64,
    pub loss: f64,
    pub lr: f64,
    pub grad_norm: f64,
    pub val_loss: Option<f64>,
    pub val_action_mse: Option<f64>,
    pub val_position_mm: Option<f64>,
    pub val_yaw_rad: Option<f64>,
    pub val_gripper: Option<f64>,
}

impl TrainRow {
    /// A step's row without validation scores.
    pub fn new(step: u64, loss: f64, lr: f64, grad_norm: f64) -> Self {
        Self {
            step,
            loss,
            lr,
            grad_norm,
            val_loss: None,
            val_action_mse: None,
            val_position_mm: None,
            val_yaw_rad: None,
            val_gripper: None,
        }
    }

    pub fn with_validation(self, v: ValidationScores) -> Self {
        Self {
            val_loss: Some(v.loss),
            val_action_mse: Some(v.action_mse),
            val_position_mm: Some(v.position_mm),
            val_yaw_rad: Some(v.yaw_rad),
            val_gripper: Some(v.gripper),
            ..self
        }
    }

    /// The scores, on the steps the policy was validated at.
    pub fn validation(&self) -> Option<ValidationScores> {
        Some(ValidationScores {
            loss: self.val_loss?,
            action_mse: self.val_action_mse?,
            position_mm: self.val_position_mm?,
            yaw_rad: self.val_yaw_rad?,
            gripper: self.val_gripper?,
        })
    }
}

impl training::LoggedStep for TrainRow {
    fn step(&self) -> u64 {
        self.step
    }
}

/// How a training run ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainSummary {
    /// Optimiser steps taken in all (a resumed run counts those before it too).
    pub steps: u64,
    /// Whether the validation plateau ended training before its step budget.
    pub stopped_early: bool,
    /// The best validation action error (normalised MSE), when there was validation.
    pub best_action_mse: Option<f64>,
    /// The last validation's scores.
    pub last_validation: Option<ValidationScores>,
}

/// The policy's per-step features of observation frames: cached latents of a frozen encoder, an
/// encoder run on the frames, or none (state only).
enum Features<'a> {
    Cached(&'a Tensor),
    Encoded(&'a ObsEncoder),
}

impl Features<'_> {
    /// Whether the features of a frame stay the same while the policy trains (cached latents, or
    /// no features at all), so that validation can compute them once.
    fn fixed(&self) -> bool {
        matches!(self, Self::Cached(_) | Self::Encoded(ObsEncoder::StateOnly))
    }

    /// The features of `frames`, their images shifted by `shift` (pad, an offset per frame and
    /// view) when given.
    fn of(&self, demos: &Demos, frames: &[usize], shift: Option<(usize, &[Offset])>) -> Result<Option<Tensor>> {
        match self {
            Self::Cached(latents) => {
                let index = Tensor::from_vec(frames.iter().map(|&i| i as u32).collect(), frames.len(), &Device::Cpu)?;
                Ok(Some(latents.index_select(&index, 0)?))
            }
            Self::Encoded(ObsEncoder::StateOnly) => Ok(None),
            Self::Encoded(encoder) => {
                let mut inputs = demos.frames.inputs(frames)?;
                if let Some((pad, offsets)) = shift {
                    inputs.images = augment::shift_images(&inputs.images, pad, offsets)?;
                }
                encoder.forward(Some(&inputs))
            }
        }
    }

    /// The conditioning of windows whose observation frames are `obs_frames` (H per window),
    /// their images shifted by `shift` when given.
    fn condition(
        &self,
        policy: &DiffusionPolicy,
        demos: &Demos,
        stats: &PolicyStats,
        obs_frames: &[usize],
        tasks: &[usize],
        shift: Option<(usize, &[Offset])>,
    ) -> Result<Tensor> {
        let h = policy.config.obs_horizon;
        let proprio = gather(&demos.proprio, obs_frames, h, &stats.proprio)?;
        let obs = match self.of(demos, obs_frames, shift)? {
            Some(features) => Tensor::cat(&[features.reshape((tasks.len(), h, ()))?, proprio], 2)?,
            None => proprio,
        };
        policy.condition(&obs, tasks)
    }
}

/// Trains a diffusion policy into `out`: `config.json`, `losses.csv` (per step the loss, and at
/// every validation the held-out scores), `checkpoint.safetensors` (resumed from when there with
/// the same config), `latents.safetensors` for a frozen encoder, and at the end
/// `policy.safetensors` (the EMA weights, the frozen encoder's weights, the config). Training runs
/// `config.steps` steps, or stops earlier when the validation action error plateaus.
/// `encoder_weights` are the pre-trained ViTacT's (required for the frozen and fine-tuned set-ups,
/// names relative to the encoder) or, for the baseline, optional initial weights of each view's
/// CNN (names relative to the CNN; parameters the file leaves out keep their initialisation).
pub fn train_policy(
    config: &TrainConfig,
    demos: &Demos,
    encoder_weights: Option<&BTreeMap<String, Tensor>>,
    out: &Path,
    mut on_step: impl FnMut(&TrainRow),
) -> Result<TrainSummary> {
    config.validate()?;
    demos.check()?;
    training::create_out_dir(out)?;
    let device = Device::Cpu;
    let policy = DiffusionPolicy::new(config.policy.clone(), config.schedule.seed, &device)?;
    let c = &config.policy;

    // Frozen: the encoder lives outside the trained parameters and its latents are cached.
    let mut frozen = None;
    let mut encoders = None;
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
            let standardiser = LatentStandardiser::fit(&latents, demos.training_frames())?;
            frozen = Some((params, standardiser.apply(&latents)?, standardiser));
        }
        setup => {
            let encoder = ObsEncoder::new(setup, policy.params.var_builder().pp("obs_encoder"))?;
            let ema_encoder = ObsEncoder::new(setup, policy.ema_params.var_builder().pp("obs_encoder"))?;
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
            encoders = Some((encoder, ema_encoder));
        }
    }
    // Training reads the trained encoder; validation, like the saved policy, the EMA one.
    let (features, ema_features) = match (&frozen, &encoders) {
        (Some((_, latents, _)), _) => (Features::Cached(latents), Features::Cached(latents)),
        (None, Some((encoder, ema))) => (Features::Encoded(encoder), Features::Encoded(ema)),
        (None, None) => return Err(PolicyError::Config("no encoder was built".into())),
    };

    // Validation windows and noise come from a stream of their own, drawn before training.
    let validation_set = ValidationSet::new(
        &demos.validation,
        &demos.validation_tasks,
        &policy,
        config.validation.windows,
        &mut Rng::new(config.schedule.seed).fork(7),
    )?;
    let validation = match validation_set {
        Some(set) => {
            let targets = gather(&demos.actions, &set.action_frames, c.action_horizon, &config.stats.action)?;
            let cond = ema_features
                .fixed()
                .then(|| ema_features.condition(&policy, demos, &config.stats, &set.obs_frames, &set.tasks, None))
                .transpose()?;
            Some((set, cond, targets))
        }
        None => None,
    };
    let mut plateau = Plateau::new(config.validation.patience, config.validation.min_improvement);
    let mut history: Vec<f64> = Vec::new();

    let mut optimizer = AdamW::new(policy.params.clone(), config.optimizer);
    if config.encoder_lr_scale != 1.0 {
        optimizer = optimizer.with_scaled_lr("obs_encoder.", config.encoder_lr_scale);
    }
    let mut rng = Rng::new(config.schedule.seed).fork(2);
    let ckpt_path = out.join("checkpoint.safetensors");
    let mut resumed_at = None;
    if ckpt_path.exists() {
        let ckpt = checkpoint::load(&ckpt_path, &device)?;
        ckpt.check_config(config)?;
        policy.params.load_tensors(ckpt.group("model")?)?;
        policy.ema_params.load_tensors(ckpt.group("ema")?)?;
        optimizer.load_state(ckpt.state.step, &ckpt.optional_group("optim"))?;
        if let Some(stored) = ckpt.optional_group("validation").get("history") {
            history = stored.to_vec1::<f64>()?;
        }
        for &value in &history {
            plateau.observe(value);
        }
        rng = Rng::from_state(ckpt.state.rng);
        resumed_at = Some(ckpt.state.step);
    }
    let config_json = serde_json::to_vec_pretty(config).map_err(|e| PolicyError::Config(e.to_string()))?;
    checkpoint::write_atomically(&out.join("config.json"), &config_json)?;
    let mut log = LossLog::open(out, resumed_at);
    let save = |optimizer: &AdamW, rng: &Rng, log: &LossLog<TrainRow>, history: &[f64]| -> Result<()> {
        let state = TrainingState { step: optimizer.step_count(), rng: rng.state() };
        let (model, ema, optim) = (policy.params.tensors()?, policy.ema_params.tensors()?, optimizer.state_tensors()?);
        let mut validation = BTreeMap::new();
        if !history.is_empty() {
            validation.insert("history".to_owned(), Tensor::new(history, &device)?);
        }
        checkpoint::save(
            &ckpt_path,
            config,
            &state,
            &[("model", &model), ("ema", &ema), ("optim", &optim), ("validation", &validation)],
        )?;
        log.save()
    };

    let (h, k) = (c.obs_horizon, c.action_horizon);
    let starts = window_starts(&demos.episodes, &demos.actions, k, config.skip_failed_grasps);
    let windows = WindowSampler::new(&demos.episodes, starts, h, k)?;
    // Validation scores the EMA weights without recording a graph (the trained policy is the same).
    let validation_unet = policy.ema_unet_without_graph()?;
    let mut last_validation = None;
    while optimizer.step_count() < config.schedule.steps && !plateau.reached() {
        let step = optimizer.step_count();
        let lr = cosine_lr(config.optimizer.lr, step, config.schedule.steps, config.schedule.warmup_steps);
        optimizer.set_lr(lr);
        let (mut obs_frames, mut action_frames, mut tasks) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..config.schedule.batch_size {
            let (episode, obs, actions) = windows.sample(&mut rng);
            obs_frames.extend(obs);
            action_frames.extend(actions);
            tasks.push(demos.tasks[episode]);
        }
        let b = config.schedule.batch_size;
        let (timesteps, noise) = policy.draw_noise(&[b, k, c.action_dim], &mut rng)?;
        // Drawn after the noise and only when shifting, so that unshifted runs keep their stream.
        let (pad, views) = (config.random_shift, config.encoder.views());
        let offsets = (pad > 0).then(|| augment::draw_offsets(obs_frames.len() * views, pad, &mut rng));
        // The loss and gradients of the windows in `rows`, weighted by their share of the batch.
        let part = |rows: std::ops::Range<usize>| -> Result<(f64, candle_core::backprop::GradStore)> {
            let (first, n) = (rows.start, rows.len());
            let shift = offsets.as_ref().map(|offsets| (pad, &offsets[first * h * views..rows.end * h * views]));
            let cond = features.condition(
                &policy,
                demos,
                &config.stats,
                &obs_frames[first * h..rows.end * h],
                &tasks[rows.clone()],
                shift,
            )?;
            let actions = gather(&demos.actions, &action_frames[first * k..rows.end * k], k, &config.stats.action)?;
            let loss = policy.loss_at(&cond, &actions, &timesteps[rows], &noise.narrow(0, first, n)?)?;
            let weight = n as f64 / b as f64;
            Ok((training::finite_loss(&loss, step)? * weight, (loss * weight)?.backward()?))
        };
        // Two halves of the batch, each with its own forward and backward, side by side when
        // there are two threads: the same arithmetic on one thread or two, in less time on two.
        let ((mut value, mut grads), second) = if b >= 2 {
            let (first, second) = rayon::join(|| part(0..b / 2), || part(b / 2..b));
            (first?, Some(second?))
        } else {
            (part(0..b)?, None)
        };
        if let Some((second_value, second_grads)) = second {
            value += second_value;
            let sums = policy
                .params
                .vars()?
                .into_par_iter()
                .map(|(_, var)| {
                    let sum = match (grads.get(&var), second_grads.get(&var)) {
                        (Some(a), Some(b)) => Some((a + b)?),
                        (None, Some(b)) => Some(b.clone()),
                        _ => None,
                    };
                    Ok(sum.map(|sum| (var, sum)))
                })
                .collect::<Result<Vec<_>>>()?;
            for (var, sum) in sums.into_iter().flatten() {
                grads.insert(&var, sum);
            }
        }
        let stats = optimizer.step(&grads)?;
        policy.update_ema(optimizer.step_count())?;
        let mut row = TrainRow::new(optimizer.step_count(), value, lr, stats.grad_norm);
        let last = row.step == config.schedule.steps;
        if let Some((set, cond, targets)) = &validation
            && (row.step.is_multiple_of(config.validation.every) || last)
        {
            let cond = match cond {
                Some(cond) => cond.clone(),
                None => ema_features.condition(&policy, demos, &config.stats, &set.obs_frames, &set.tasks, None)?,
            };
            let scores =
                set.score(&policy, &validation_unet, &cond.detach(), targets, &demos.actions, &config.stats.action)?;
            if !scores.action_mse.is_finite() {
                return Err(PolicyError::NonFinite { step: row.step, what: "the validation action error".into() });
            }
            history.push(scores.action_mse);
            plateau.observe(scores.action_mse);
            row = row.with_validation(scores);
            last_validation = Some(scores);
        }
        log.push(row);
        on_step(&row);
        if row.step.is_multiple_of(config.schedule.checkpoint_every) || last || plateau.reached() {
            save(&optimizer, &rng, &log, &history)?;
        }
    }
    let ema = policy.ema_params.tensors()?;
    let mut groups = vec![("policy", &ema)];
    let frozen_weights = frozen.as_ref().map(|(params, _, _)| params.tensors()).transpose()?;
    if let Some(weights) = &frozen_weights {
        groups.push(("frozen_encoder", weights));
    }
    let standardiser = frozen.as_ref().map(|(_, _, standardiser)| standardiser.tensors());
    if let Some(tensors) = &standardiser {
        groups.push(("latent_standardiser", tensors));
    }
    let state = TrainingState { step: optimizer.step_count(), rng: rng.state() };
    checkpoint::save(&out.join("policy.safetensors"), config, &state, &groups)?;
    Ok(TrainSummary {
        steps: optimizer.step_count(),
        stopped_early: optimizer.step_count() < config.schedule.steps,
        best_action_mse: (!history.is_empty()).then(|| plateau.best()),
        last_validation,
    })
}
