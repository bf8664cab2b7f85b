//! `harness pretrain`: pre-train the ViTacT encoder on a demonstration dataset (JIF or TCL).

use crate::choices::{JifObjective, ModelSize};
use crate::frames::Frames;
use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use datasets::Dataset;
use policies::models::encoder::{EncoderConfig, EncoderInput};
use policies::models::jif::{Objective, Regularised};
use policies::models::tcl::TclBatch;
use policies::rng::Rng;
use policies::training::FrameSource;
use policies::training::pretrain::{Method, PretrainConfig, PretrainData, pretrain};
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, ValueEnum)]
enum RegularisedArg {
    Predictions,
    Latents,
}

#[derive(Debug, Args)]
pub struct PretrainArgs {
    #[arg(long, default_value = "jif", value_parser = crate::choices::method_parser())]
    method: Method,
    /// A dataset made by `harness demos` (human demonstrations for the paper's setting).
    #[arg(long)]
    data: PathBuf,
    #[arg(long, value_enum, default_value = "small")]
    preset: ModelSize,
    /// Leave the tactile tokens out (the no-touch condition).
    #[arg(long)]
    no_tactile: bool,
    #[arg(long, default_value_t = PretrainConfig::DEFAULT_STEPS)]
    steps: u64,
    #[arg(long, default_value_t = PretrainConfig::DEFAULT_BATCH)]
    batch: usize,
    #[arg(long, default_value_t = PretrainConfig::DEFAULT_LR)]
    lr: f64,
    /// Training seed (initial weights, batches, noise).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = DEFAULT_CHECKPOINT_EVERY)]
    checkpoint_every: u64,
    /// JIF only: the reading of its loss.
    #[arg(long, value_enum, default_value = "anti-collapse")]
    objective: JifObjective,
    /// JIF only: which latents the covariance regulariser decorrelates (overrides --objective).
    #[arg(long, value_enum)]
    regularise: Option<RegularisedArg>,
    /// JIF only: cosine on batch-centred vectors, true or false (overrides --objective).
    #[arg(long)]
    centred_cosine: Option<bool>,
    /// JIF only: weight of the latent action's KL term, the information bottleneck.
    #[arg(long)]
    beta: Option<f64>,
    /// JIF only: weight of the covariance regulariser.
    #[arg(long)]
    lambda: Option<f64>,
    /// JIF only: weight of the variance floor on the latents (overrides --objective).
    #[arg(long)]
    variance_weight: Option<f64>,
    /// JIF only: width of the latent action z_t, the inverse model's bottleneck.
    #[arg(long)]
    latent_action_dim: Option<usize>,
    /// JIF only: frames F between o_t and the predicted o_{t+F}.
    #[arg(long)]
    frame_offset: Option<usize>,
    /// Learned query tokens of the encoder's transformer decoder, which fuse the view (and
    /// tactile) tokens into the latent; the preset's when left out.
    #[arg(long)]
    queries: Option<usize>,
    /// Add a linear path from the view tokens to the latent, beside the decoder's queries.
    #[arg(long)]
    token_skip: bool,
    /// Output folder; a run found there with the same config is resumed.
    #[arg(long)]
    out: PathBuf,
}

impl PretrainData for Frames {
    fn pair_batch(&self, batch: usize, offset: usize, rng: &mut Rng) -> policies::Result<(EncoderInput, EncoderInput)> {
        let (mut now, mut later) = (Vec::with_capacity(batch), Vec::with_capacity(batch));
        for _ in 0..batch {
            let (start, len) = self.random_episode(rng, offset + 1)?;
            let t = start + rng.below(len - offset);
            now.push(t);
            later.push(t + offset);
        }
        Ok((self.inputs(&now)?, self.inputs(&later)?))
    }

    fn triplet_batch(&self, batch: usize, rng: &mut Rng) -> policies::Result<TclBatch> {
        let mut groups = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
        for _ in 0..batch {
            let (start, len) = self.random_episode(rng, 3)?;
            let i = rng.below(len - 2);
            let j = i + 1 + rng.below((len - i - 2).min(3));
            let k = j + 1 + rng.below(len - j - 1);
            let (other_start, other_len) = self.random_episode(rng, 1)?;
            groups[0].push(start + i);
            groups[1].push(start + j);
            groups[2].push(start + k);
            groups[3].push(other_start + rng.below(other_len));
        }
        Ok(TclBatch {
            anchor: self.inputs(&groups[0])?,
            closer: self.inputs(&groups[1])?,
            farther: self.inputs(&groups[2])?,
            other_demo: self.inputs(&groups[3])?,
        })
    }
}

/// Optimiser steps between checkpoints by default.
pub const DEFAULT_CHECKPOINT_EVERY: u64 = 200;

/// What `harness pretrain` makes: validated once, run by [`make`]. The sweep builds one per encoder.
#[derive(Debug, Clone, PartialEq)]
pub struct PretrainPlan {
    pub method: Method,
    pub data: PathBuf,
    pub model: ModelSize,
    pub tactile: bool,
    pub steps: u64,
    pub batch: usize,
    pub lr: f64,
    /// Training seed, mapped into the training seed domain.
    pub seed: u64,
    pub checkpoint_every: u64,
    /// JIF's loss (TCL ignores it), its weights included.
    pub objective: Objective,
    pub beta: Option<f64>,
    pub lambda: Option<f64>,
    pub latent_action_dim: Option<usize>,
    pub frame_offset: Option<usize>,
    /// The encoder's query tokens; the model preset's when None.
    pub queries: Option<usize>,
    /// A linear path from the view tokens to the latent (the presets have none).
    pub token_skip: bool,
    pub out: PathBuf,
}

impl PretrainArgs {
    fn plan(&self) -> PretrainPlan {
        let mut objective = self.objective.objective();
        if let Some(regularise) = self.regularise {
            objective.regularised = match regularise {
                RegularisedArg::Predictions => Regularised::Predictions,
                RegularisedArg::Latents => Regularised::Latents,
            };
        }
        objective.centred_cosine = self.centred_cosine.unwrap_or(objective.centred_cosine);
        objective.variance_weight = self.variance_weight.unwrap_or(objective.variance_weight);
        PretrainPlan {
            method: self.method,
            data: self.data.clone(),
            model: self.preset,
            tactile: !self.no_tactile,
            steps: self.steps,
            batch: self.batch,
            lr: self.lr,
            seed: self.seed,
            checkpoint_every: self.checkpoint_every,
            objective,
            beta: self.beta,
            lambda: self.lambda,
            latent_action_dim: self.latent_action_dim,
            frame_offset: self.frame_offset,
            queries: self.queries,
            token_skip: self.token_skip,
            out: self.out.clone(),
        }
    }
}

impl PretrainPlan {
    /// The pre-training config for `dataset`, every setting checked.
    fn config(&self, dataset: &Dataset) -> Result<PretrainConfig> {
        if !(self.lr > 0.0 && self.lr < 1.0) {
            bail!("--lr {} must be in (0, 1)", self.lr);
        }
        let spec = dataset.spec();
        let preset = self.model.encoder();
        let encoder = EncoderConfig {
            views: spec.cameras.len(),
            taxels: spec.tactile_rows * spec.tactile_cols,
            tactile: self.tactile,
            queries: self.queries.unwrap_or(preset.queries),
            token_skip: self.token_skip || preset.token_skip,
            ..preset
        };
        let mut config = PretrainConfig::new(self.method, encoder);
        config.schedule.steps = self.steps;
        config.schedule.batch_size = self.batch;
        config.optimizer.lr = self.lr;
        // Training seeds live in their own domain, apart from demonstration and evaluation seeds.
        config.schedule.seed = scenarios::run_seed(scenarios::SeedDomain::Train, self.seed);
        config.schedule.checkpoint_every = self.checkpoint_every;
        config.jif.objective = self.objective;
        config.jif.beta = self.beta.unwrap_or(config.jif.beta);
        config.jif.lambda = self.lambda.unwrap_or(config.jif.lambda);
        config.jif.latent_action_dim = self.latent_action_dim.unwrap_or(config.jif.latent_action_dim);
        config.jif.frame_offset = self.frame_offset.unwrap_or(config.jif.frame_offset);
        config.validate()?;
        Ok(config)
    }
}

pub fn run(args: PretrainArgs) -> Result<()> {
    make(&args.plan())
}

/// Pre-trains the plan's encoder into its folder (resuming a run found there), then probes it.
pub fn make(plan: &PretrainPlan) -> Result<()> {
    let dataset = Dataset::open(&plan.data)?;
    if dataset.episodes().len() < 2 {
        bail!("{} holds {} episode(s); pre-training needs at least 2", plan.data.display(), dataset.episodes().len());
    }
    let config = plan.config(&dataset)?;
    let longest = dataset.episodes().iter().map(|e| e.length).max().unwrap_or(0);
    if plan.method == Method::Jif && config.jif.frame_offset >= longest {
        bail!(
            "--frame-offset {} needs an episode longer than that; the longest in {} has {longest} frames",
            config.jif.frame_offset,
            plan.data.display()
        );
    }
    if plan.method == Method::Tcl && longest < 3 {
        bail!("TCL samples three frames of one episode; the longest in {} has {longest}", plan.data.display());
    }
    let _lock = scenarios::FolderLock::acquire(&plan.out)?;
    let frames = Frames::load(&dataset, dataset.episodes().len())?;
    let bar = crate::progress::bar(config.schedule.steps, &format!("pretrain {}", plan.method.name()), "per_sec");
    pretrain(&config, &frames, &plan.out, |row| {
        bar.set_position(row.step);
        bar.set_message(format!("loss {:.4}", row.loss));
    })?;
    bar.finish();
    println!("wrote {}: encoder.safetensors, checkpoint.safetensors, losses.csv, config.json", plan.out.display());
    // What the encoder keeps of its own data, beside raw pixels and a random encoder.
    if let Some(results) =
        crate::probe::probe_pretrained(&plan.data, &dataset, &plan.out, &plan.method.name().to_uppercase())?
    {
        print!("{}", crate::probe::markdown(&results));
        println!("wrote {}: probe.json, probe.md, probe.png", plan.out.display());
    }
    Ok(())
}
