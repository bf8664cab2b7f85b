//! Encoder pre-training on action-free demonstrations (JIF or TCL): the training loop, with
//! checkpoints that resume bit for bit, a per-step loss log, and the trained encoder saved.

use crate::models::encoder::{EncoderConfig, EncoderInput, ViTacT};
use crate::models::jif::{Jif, JifConfig};
use crate::models::tcl::{TclBatch, TclConfig, TclModel};
use crate::params::Params;
use crate::rng::Rng;
use crate::training::checkpoint::{self, TrainingState};
use crate::training::optim::{AdamW, AdamWConfig, cosine_lr};
use crate::training::{self, LossLog, Schedule};
use crate::{PolicyError, Result};
use candle_core::Device;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Which pre-training objective.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Joint inverse and forward dynamics (the paper's method).
    Jif,
    /// Time-contrastive learning (the R3M-style baseline).
    Tcl,
}

impl Method {
    pub const ALL: [Method; 2] = [Method::Jif, Method::Tcl];

    /// The name the command line and the progress messages use: `jif` or `tcl`.
    pub fn name(self) -> &'static str {
        match self {
            Method::Jif => "jif",
            Method::Tcl => "tcl",
        }
    }
}

/// Everything that decides a pre-training run; saved beside its outputs and checked on resume.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PretrainConfig {
    pub method: Method,
    /// The JIF settings; TCL uses its encoder only.
    pub jif: JifConfig,
    #[serde(flatten)]
    pub schedule: Schedule,
    pub optimizer: AdamWConfig,
}

impl PretrainConfig {
    // The budget, chosen by the probe on demonstration seeds (docs/representations.md), for both
    // methods; `harness pretrain`'s defaults.
    pub const DEFAULT_STEPS: u64 = 3000;
    pub const DEFAULT_BATCH: usize = 16;
    pub const DEFAULT_LR: f64 = 3e-3;

    pub fn new(method: Method, encoder: EncoderConfig) -> Self {
        Self {
            method,
            jif: JifConfig { encoder, ..JifConfig::default() },
            schedule: Schedule {
                steps: Self::DEFAULT_STEPS,
                batch_size: Self::DEFAULT_BATCH,
                warmup_steps: 100,
                seed: 0,
                checkpoint_every: 200,
            },
            optimizer: AdamWConfig { lr: Self::DEFAULT_LR, ..AdamWConfig::default() },
        }
    }

    pub fn validate(&self) -> Result<()> {
        self.jif.validate()?;
        // Pairs at least: the covariance and contrastive terms compare samples of a batch.
        self.schedule.check(2, self.optimizer.lr)
    }
}

/// Where training batches come from.
pub trait PretrainData {
    /// Observations o_t and o_{t+offset} of `batch` random frames.
    fn pair_batch(&self, batch: usize, offset: usize, rng: &mut Rng) -> Result<(EncoderInput, EncoderInput)>;
    /// Frames i < j < k of one demonstration and a frame of another, `batch` times.
    fn triplet_batch(&self, batch: usize, rng: &mut Rng) -> Result<TclBatch>;
}

/// One row of `losses.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossRow {
    pub step: u64,
    pub loss: f64,
    pub lr: f64,
    pub grad_norm: f64,
}

impl training::LoggedStep for LossRow {
    fn step(&self) -> u64 {
        self.step
    }
}

enum Learner {
    Jif(Box<Jif>),
    Tcl { params: Params, model: Box<TclModel> },
}

impl Learner {
    fn params(&self) -> &Params {
        match self {
            Learner::Jif(jif) => &jif.student_params,
            Learner::Tcl { params, .. } => params,
        }
    }
}

/// Pre-trains an encoder into `out`: `config.json`, `losses.csv`, `checkpoint.safetensors`
/// (resumed from when it is there and the config matches) and, at the end, `encoder.safetensors`
/// (the teacher's encoder for JIF, the encoder for TCL). `on_step` sees every logged row.
pub fn pretrain(
    config: &PretrainConfig,
    data: &dyn PretrainData,
    out: &Path,
    mut on_step: impl FnMut(&LossRow),
) -> Result<()> {
    config.validate()?;
    let device = Device::Cpu;
    training::create_out_dir(out)?;
    let learner = match config.method {
        Method::Jif => Learner::Jif(Box::new(Jif::new(config.jif.clone(), config.schedule.seed, &device)?)),
        Method::Tcl => {
            let params = Params::new(config.schedule.seed, &device);
            let model = TclModel::new(&TclConfig { encoder: config.jif.encoder.clone() }, params.var_builder())?;
            Learner::Tcl { params, model: Box::new(model) }
        }
    };
    let mut optimizer = AdamW::new(learner.params().clone(), config.optimizer);
    let mut rng = Rng::new(config.schedule.seed).fork(1);
    let ckpt_path = out.join("checkpoint.safetensors");
    let mut resumed_at = None;
    if ckpt_path.exists() {
        let ckpt = checkpoint::load(&ckpt_path, &device)?;
        ckpt.check_config(config)?;
        learner.params().load_tensors(ckpt.group("model")?)?;
        if let Learner::Jif(jif) = &learner {
            jif.teacher_params.load_tensors(ckpt.group("teacher")?)?;
        }
        optimizer.load_state(ckpt.state.step, &ckpt.optional_group("optim"))?;
        rng = Rng::from_state(ckpt.state.rng);
        resumed_at = Some(ckpt.state.step);
    }
    let mut log = LossLog::open(out, resumed_at);
    let config_json = serde_json::to_vec_pretty(config).map_err(|e| PolicyError::Config(e.to_string()))?;
    checkpoint::write_atomically(&out.join("config.json"), &config_json)?;
    let save = |optimizer: &AdamW, rng: &Rng, log: &LossLog<LossRow>| -> Result<()> {
        let state = TrainingState { step: optimizer.step_count(), rng: rng.state() };
        let model = learner.params().tensors()?;
        let optim = optimizer.state_tensors()?;
        let mut groups = vec![("model", &model), ("optim", &optim)];
        let teacher = match &learner {
            Learner::Jif(jif) => Some(jif.teacher_params.tensors()?),
            Learner::Tcl { .. } => None,
        };
        if let Some(teacher) = &teacher {
            groups.push(("teacher", teacher));
        }
        checkpoint::save(&ckpt_path, config, &state, &groups)?;
        log.save()
    };
    while optimizer.step_count() < config.schedule.steps {
        let step = optimizer.step_count();
        let lr = cosine_lr(config.optimizer.lr, step, config.schedule.steps, config.schedule.warmup_steps);
        optimizer.set_lr(lr);
        let loss = match &learner {
            Learner::Jif(jif) => {
                let (now, later) = data.pair_batch(config.schedule.batch_size, config.jif.frame_offset, &mut rng)?;
                jif.student.loss(&config.jif, &jif.teacher, &now, &later, &mut rng)?.total
            }
            Learner::Tcl { model, .. } => model.loss(&data.triplet_batch(config.schedule.batch_size, &mut rng)?)?,
        };
        let value = training::finite_loss(&loss, step)?;
        let stats = optimizer.step(&loss.backward()?)?;
        if let Learner::Jif(jif) = &learner {
            jif.update_teacher(optimizer.step_count(), config.schedule.steps)?;
        }
        let row = LossRow { step: optimizer.step_count(), loss: value, lr, grad_norm: stats.grad_norm };
        log.push(row);
        on_step(&row);
        if row.step.is_multiple_of(config.schedule.checkpoint_every) || row.step == config.schedule.steps {
            save(&optimizer, &rng, &log)?;
        }
    }
    let encoder = match &learner {
        Learner::Jif(jif) => jif.teacher_params.tensors()?,
        Learner::Tcl { params, .. } => params.tensors_with_prefix("encoder.")?,
    };
    let state = TrainingState { step: optimizer.step_count(), rng: rng.state() };
    checkpoint::save(&out.join("encoder.safetensors"), &config.jif.encoder, &state, &[("encoder", &encoder)])
}

/// Loads an encoder saved by [`pretrain`].
pub fn load_encoder(path: &Path, device: &Device) -> Result<(EncoderConfig, ViTacT, Params)> {
    let ckpt = checkpoint::load(path, device)?;
    let config: EncoderConfig = ckpt.config()?;
    let params = Params::new(0, device);
    let encoder = ViTacT::new(&config, params.var_builder().pp("encoder"))?;
    params.load_tensors(ckpt.group("encoder")?)?;
    Ok((config, encoder, params))
}
