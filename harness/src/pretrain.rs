//! `harness pretrain`: pre-train the ViTacT encoder on a demonstration dataset (JIF or TCL).

use crate::frames::Frames;
use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use datasets::Dataset;
use policies::encoder::{EncoderConfig, EncoderInput};
use policies::jif::{Objective, Regularised};
use policies::pretrain::{Method, PretrainConfig, PretrainData, pretrain};
use policies::rng::Rng;
use policies::tcl::TclBatch;
use policies::train::FrameSource;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, ValueEnum)]
enum MethodArg {
    Jif,
    Tcl,
}

/// Which reading of JIF's loss (see `policies::jif::Objective`).
#[derive(Debug, Clone, Copy, ValueEnum)]
enum ObjectiveArg {
    /// The paper's equation as written: covariance of the predictions, raw cosine (collapses).
    Literal,
    /// Covariance of the encoder's latents (DynaMo's code), centred cosine, variance floor.
    AntiCollapse,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum RegularisedArg {
    Predictions,
    Latents,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Preset {
    /// Sized for a 2-core CPU.
    Small,
    /// The paper's encoder (ResNet-18 per view, wider transformer).
    Paper,
}

#[derive(Debug, Args)]
pub struct PretrainArgs {
    #[arg(long, value_enum, default_value = "jif")]
    method: MethodArg,
    /// A dataset made by `harness demos` (human demonstrations for the paper's setting).
    #[arg(long)]
    data: PathBuf,
    #[arg(long, value_enum, default_value = "small")]
    preset: Preset,
    /// Leave the tactile tokens out (the no-touch condition).
    #[arg(long)]
    no_tactile: bool,
    #[arg(long, default_value_t = 2000)]
    steps: u64,
    #[arg(long, default_value_t = 32)]
    batch: usize,
    #[arg(long, default_value_t = 3e-4)]
    lr: f64,
    /// Training seed (initial weights, batches, noise).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 200)]
    checkpoint_every: u64,
    /// JIF only: the reading of its loss.
    #[arg(long, value_enum, default_value = "anti-collapse")]
    objective: ObjectiveArg,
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
    /// Output folder; a run found there with the same config is resumed.
    #[arg(long)]
    out: PathBuf,
}

impl PretrainData for Frames {
    fn pair_batch(&self, batch: usize, offset: usize, rng: &mut Rng) -> policies::Result<(EncoderInput, EncoderInput)> {
        let (mut now, mut later) = (Vec::with_capacity(batch), Vec::with_capacity(batch));
        for _ in 0..batch {
            let (start, len) = self.random_episode(rng, offset + 1);
            let t = start + rng.below(len - offset);
            now.push(t);
            later.push(t + offset);
        }
        Ok((self.inputs(&now)?, self.inputs(&later)?))
    }

    fn triplet_batch(&self, batch: usize, rng: &mut Rng) -> policies::Result<TclBatch> {
        let mut groups = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
        for _ in 0..batch {
            let (start, len) = self.random_episode(rng, 3);
            let i = rng.below(len - 2);
            let j = i + 1 + rng.below((len - i - 2).min(3));
            let k = j + 1 + rng.below(len - j - 1);
            let (other_start, other_len) = self.random_episode(rng, 1);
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

pub fn run(args: PretrainArgs) -> Result<()> {
    let dataset = Dataset::open(&args.data)?;
    let spec = dataset.spec();
    if dataset.episodes().len() < 2 {
        bail!("{} holds {} episode(s); pre-training needs at least 2", args.data.display(), dataset.episodes().len());
    }
    let base = match args.preset {
        Preset::Small => EncoderConfig::small(),
        Preset::Paper => EncoderConfig::paper(),
    };
    let encoder = EncoderConfig {
        views: spec.cameras.len(),
        taxels: spec.tactile_rows * spec.tactile_cols,
        tactile: !args.no_tactile,
        ..base
    };
    let method = match args.method {
        MethodArg::Jif => Method::Jif,
        MethodArg::Tcl => Method::Tcl,
    };
    if !(args.lr > 0.0 && args.lr < 1.0) {
        bail!("--lr {} must be in (0, 1)", args.lr);
    }
    let mut config = PretrainConfig::new(method, encoder);
    config.steps = args.steps;
    config.batch_size = args.batch;
    config.optimizer.lr = args.lr;
    // Training seeds live in their own domain, apart from demonstration and evaluation seeds.
    config.seed = scenarios::run_seed(scenarios::SeedDomain::Train, args.seed);
    config.checkpoint_every = args.checkpoint_every;
    let mut objective = match args.objective {
        ObjectiveArg::Literal => Objective::literal(),
        ObjectiveArg::AntiCollapse => Objective::anti_collapse(),
    };
    if let Some(regularise) = args.regularise {
        objective.regularised = match regularise {
            RegularisedArg::Predictions => Regularised::Predictions,
            RegularisedArg::Latents => Regularised::Latents,
        };
    }
    objective.centred_cosine = args.centred_cosine.unwrap_or(objective.centred_cosine);
    objective.variance_weight = args.variance_weight.unwrap_or(objective.variance_weight);
    config.jif.objective = objective;
    config.jif.beta = args.beta.unwrap_or(config.jif.beta);
    config.jif.lambda = args.lambda.unwrap_or(config.jif.lambda);
    config.validate()?;
    let _lock = scenarios::FolderLock::acquire(&args.out)?;
    let frames = Frames::load(&dataset, dataset.episodes().len())?;
    let (label, name) = match args.method {
        MethodArg::Jif => ("pretrain jif", "JIF"),
        MethodArg::Tcl => ("pretrain tcl", "TCL"),
    };
    let bar = crate::progress::bar(config.steps, label, "per_sec");
    pretrain(&config, &frames, &args.out, |row| {
        bar.set_position(row.step);
        bar.set_message(format!("loss {:.4}", row.loss));
    })?;
    bar.finish();
    println!("wrote {}: encoder.safetensors, checkpoint.safetensors, losses.csv, config.json", args.out.display());
    // What the encoder keeps of its own data, beside raw pixels and a random encoder.
    if let Some(results) = crate::probe::probe_pretrained(&args.data, &dataset, &args.out, name)? {
        print!("{}", crate::probe::markdown(&results));
        println!("wrote {}: probe.json, probe.md, probe.png", args.out.display());
    }
    Ok(())
}
