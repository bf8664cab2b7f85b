//! `harness pretrain`: pre-train the ViTacT encoder on a demonstration dataset (JIF or TCL).

use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use clap::{Args, ValueEnum};
use datasets::Dataset;
use indicatif::{ProgressBar, ProgressStyle};
use policies::encoder::{EncoderConfig, EncoderInput};
use policies::pretrain::{Method, PretrainConfig, PretrainData, pretrain};
use policies::rng::Rng;
use policies::tcl::TclBatch;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, ValueEnum)]
enum MethodArg {
    Jif,
    Tcl,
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
    /// Output folder; a run found there with the same config is resumed.
    #[arg(long)]
    out: PathBuf,
}

/// Every frame of a dataset in memory: images as bytes, tactile readings normalised.
struct Frames {
    /// Per frame, the views' RGB bytes one after another (HWC each).
    images: Vec<Vec<u8>>,
    tactile: Vec<Vec<f32>>,
    /// `(first frame, length)` per episode.
    episodes: Vec<(usize, usize)>,
    views: usize,
    width: usize,
    height: usize,
    taxels: usize,
}

impl Frames {
    fn load(dataset: &Dataset) -> Result<Self> {
        let spec = dataset.spec();
        let stats = dataset.stats().get("observation.tactile").context("the dataset has no tactile statistics")?;
        let mut frames = Frames {
            images: Vec::with_capacity(dataset.total_frames()),
            tactile: Vec::with_capacity(dataset.total_frames()),
            episodes: Vec::new(),
            views: spec.cameras.len(),
            width: spec.image_width,
            height: spec.image_height,
            taxels: spec.tactile_rows * spec.tactile_cols,
        };
        let bar = ProgressBar::new(dataset.episodes().len() as u64).with_message("loading episodes");
        for episode in 0..dataset.episodes().len() {
            let start = frames.images.len();
            for frame in dataset.read_episode(episode)? {
                frames.images.push(frame.images.iter().flat_map(|i| i.pixels.iter().copied()).collect());
                let normalised = frame
                    .tactile
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| ((f64::from(v) - stats.mean[i]) / (stats.std[i] + 1e-3)) as f32)
                    .collect();
                frames.tactile.push(normalised);
            }
            frames.episodes.push((start, frames.images.len() - start));
            bar.inc(1);
        }
        bar.finish_and_clear();
        Ok(frames)
    }

    /// The encoder input of the given global frame indices.
    fn input(&self, indices: &[usize]) -> policies::Result<EncoderInput> {
        let (v, h, w) = (self.views, self.height, self.width);
        let mut images = Vec::with_capacity(indices.len() * v * 3 * h * w);
        for &i in indices {
            let bytes = &self.images[i];
            for view in 0..v {
                let pixels = &bytes[view * h * w * 3..(view + 1) * h * w * 3];
                for c in 0..3 {
                    images.extend(pixels.chunks_exact(3).map(|p| f32::from(p[c]) / 255.0));
                }
            }
        }
        let b = indices.len();
        let tactile: Vec<f32> = indices.iter().flat_map(|&i| self.tactile[i].iter().copied()).collect();
        Ok(EncoderInput {
            images: Tensor::from_vec(images, (b, v, 3, h, w), &Device::Cpu)?,
            tactile: Some(Tensor::from_vec(tactile, (b, 2, self.taxels), &Device::Cpu)?),
        })
    }

    fn random_episode(&self, rng: &mut Rng, min_len: usize) -> (usize, usize) {
        loop {
            let (start, len) = self.episodes[rng.below(self.episodes.len())];
            if len >= min_len {
                return (start, len);
            }
        }
    }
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
        Ok((self.input(&now)?, self.input(&later)?))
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
            anchor: self.input(&groups[0])?,
            closer: self.input(&groups[1])?,
            farther: self.input(&groups[2])?,
            other_demo: self.input(&groups[3])?,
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
    let mut config = PretrainConfig::new(method, encoder);
    config.steps = args.steps;
    config.batch_size = args.batch;
    config.optimizer.lr = args.lr;
    // Training seeds live in their own domain, apart from demonstration and evaluation seeds.
    config.seed = scenarios::run_seed(scenarios::SeedDomain::Train, args.seed);
    config.checkpoint_every = args.checkpoint_every;
    config.validate()?;
    let frames = Frames::load(&dataset)?;
    let bar = ProgressBar::new(config.steps);
    bar.set_style(
        ProgressStyle::with_template("{spinner} pretrain [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pretrain(&config, &frames, &args.out, |row| {
        bar.set_position(row.step);
        bar.set_message(format!("loss {:.4}", row.loss));
    })?;
    bar.finish();
    println!("wrote {}: encoder.safetensors, checkpoint.safetensors, losses.csv, config.json", args.out.display());
    Ok(())
}
