//! `harness probe`: what each representation keeps of the scene. Linear probes of the object's
//! pose, the gripper's pose and opening, and the phase, fitted on a dataset's first episodes and
//! scored on its last; beside them the features' spread and effective rank, with raw-pixel PCA
//! and a randomly initialised encoder as references.

use crate::frames::Frames;
use crate::train::encoder_file;
use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use clap::Args;
use datasets::Dataset;
use policies::models::encoder::{EncoderConfig, EncoderInput, ViTacT};
use policies::params::Params;
use policies::probe::{EpisodeSplit, Pca, ProbeData, ProbeResult, probe};
use policies::runner::PolicyRunner;
use policies::training::FrameSource;
use policies::training::checkpoint;
use policies::training::pretrain::load_encoder;
use scenarios::Phase;
use std::path::{Path, PathBuf};

/// The targets every probe reads out, in the order of the table.
pub const TARGETS: [&str; 8] = ["object_x", "object_y", "cos_2yaw", "sin_2yaw", "tcp_x", "tcp_y", "tcp_z", "opening"];

/// Principal components of the raw-pixel reference.
pub const PIXEL_COMPONENTS: usize = 64;

/// The most frames the pixel PCA is fitted on.
const PCA_FIT_FRAMES: usize = 4000;

/// Frames encoded at once.
const BATCH: usize = 64;

/// Where one probed feature set comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum FeatureSource {
    /// The camera pixels, PCA to `components` fitted on the training episodes.
    Pixels { components: usize },
    /// A ViTacT with its initial weights (seeded), shaped like `config`.
    RandomEncoder { config: Box<EncoderConfig> },
    /// An encoder saved by `harness pretrain` (its folder or file).
    Encoder { name: String, path: PathBuf },
    /// The same encoder's view tokens before its transformer fuses them (views x token_dim
    /// features): what its CNNs see, beside what its latent keeps.
    ViewTokens { name: String, path: PathBuf },
    /// The observation encoder of a trained policy (for the DP baseline, its learned CNNs).
    Policy { name: String, path: PathBuf },
}

impl FeatureSource {
    pub fn name(&self) -> String {
        match self {
            Self::Pixels { components } => format!("pixels (PCA {components})"),
            Self::RandomEncoder { .. } => "random encoder".into(),
            Self::Encoder { name, .. } | Self::ViewTokens { name, .. } | Self::Policy { name, .. } => name.clone(),
        }
    }
}

/// Which episodes are held out for scoring.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum HeldOut {
    /// Spread evenly over the dataset (every object of a dataset that lists them in turn).
    Spread,
    /// The dataset's last episodes: a robot dataset's validation split, which no policy trained
    /// on (use it when probing a policy).
    Last,
}

/// A validated probe run.
#[derive(Debug, Clone)]
pub struct ProbePlan {
    pub data: PathBuf,
    pub sources: Vec<FeatureSource>,
    /// Episodes held out for scoring, and which.
    pub test_episodes: usize,
    pub held_out: HeldOut,
    /// Probe at most this many episodes, spread over the dataset (all when None).
    pub max_episodes: Option<usize>,
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct ProbeArgs {
    /// The dataset whose frames are probed (robot demos: what the policies see).
    #[arg(long)]
    data: PathBuf,
    /// A pre-trained encoder as NAME=DIR (the folder of `harness pretrain`); repeatable.
    #[arg(long, value_name = "NAME=DIR")]
    encoder: Vec<String>,
    /// A pre-trained encoder's view tokens, before its transformer fuses them, as NAME=DIR; repeatable.
    #[arg(long, value_name = "NAME=DIR")]
    view_tokens: Vec<String>,
    /// A trained policy as NAME=DIR (its observation encoder is probed); repeatable.
    #[arg(long, value_name = "NAME=DIR")]
    policy: Vec<String>,
    /// Episodes held out, spread evenly over the dataset; the probes are fitted on the others.
    #[arg(long, default_value_t = 10)]
    test_episodes: usize,
    /// Which episodes are held out.
    #[arg(long, value_enum, default_value = "spread")]
    held_out: HeldOut,
    /// Principal components of the raw-pixel reference; 0 leaves it out.
    #[arg(long, default_value_t = PIXEL_COMPONENTS)]
    pixel_components: usize,
    /// Leave out the randomly initialised encoder's reference.
    #[arg(long)]
    no_random: bool,
    /// Output folder: probe.json, probe.md, probe.png.
    #[arg(long)]
    out: PathBuf,
}

fn named(spec: &str, flag: &str) -> Result<(String, PathBuf)> {
    match spec.split_once('=') {
        Some((name, path)) if !name.is_empty() && !path.is_empty() => Ok((name.to_owned(), PathBuf::from(path))),
        _ => bail!("--{flag} `{spec}` is not NAME=DIR"),
    }
}

impl ProbeArgs {
    fn plan(self) -> Result<ProbePlan> {
        let mut sources = Vec::new();
        if self.pixel_components > 0 {
            if self.pixel_components > 1024 {
                bail!("--pixel-components {} must be in 0..=1024", self.pixel_components);
            }
            sources.push(FeatureSource::Pixels { components: self.pixel_components });
        }
        let mut learned = Vec::new();
        for spec in &self.encoder {
            let (name, path) = named(spec, "encoder")?;
            learned.push(FeatureSource::Encoder { name, path });
        }
        for spec in &self.view_tokens {
            let (name, path) = named(spec, "view-tokens")?;
            learned.push(FeatureSource::ViewTokens { name, path });
        }
        for spec in &self.policy {
            let (name, path) = named(spec, "policy")?;
            learned.push(FeatureSource::Policy { name, path });
        }
        let names: Vec<String> = learned.iter().map(FeatureSource::name).collect();
        if let Some(name) = names.iter().enumerate().find_map(|(i, n)| names[..i].contains(n).then_some(n)) {
            bail!("the feature set `{name}` is named twice");
        }
        if !self.no_random {
            let random = match random_like_first_encoder(&learned)? {
                Some(random) => random,
                // No pre-trained encoder to copy: the small one, shaped for the dataset.
                None => {
                    let spec = Dataset::open(&self.data)?.spec().clone();
                    let config = EncoderConfig {
                        views: spec.cameras.len(),
                        taxels: spec.tactile_rows * spec.tactile_cols,
                        ..EncoderConfig::small()
                    };
                    FeatureSource::RandomEncoder { config: Box::new(config) }
                }
            };
            sources.push(random);
        }
        sources.extend(learned);
        if sources.is_empty() {
            bail!("nothing to probe: name an --encoder, --view-tokens or a --policy, or keep a reference");
        }
        Ok(ProbePlan {
            data: self.data,
            sources,
            test_episodes: self.test_episodes,
            held_out: self.held_out,
            max_episodes: None,
            out: self.out,
        })
    }
}

/// The random-encoder reference for `learned`: the architecture of its first pre-trained encoder at
/// its initial weights, or None when it holds none.
pub fn random_like_first_encoder(learned: &[FeatureSource]) -> Result<Option<FeatureSource>> {
    let Some(path) = learned.iter().find_map(|s| match s {
        FeatureSource::Encoder { path, .. } | FeatureSource::ViewTokens { path, .. } => Some(path),
        _ => None,
    }) else {
        return Ok(None);
    };
    let config: EncoderConfig = checkpoint::load(&encoder_file(path), &Device::Cpu)?.config()?;
    Ok(Some(FeatureSource::RandomEncoder { config: Box::new(config) }))
}

/// The probe targets of a dataset's frames and the phase of each.
fn probe_data(frames: &Frames) -> ProbeData {
    let targets = frames
        .environment
        .iter()
        .zip(&frames.state)
        .map(|(env, state)| {
            let yaw = f64::from(env[3]);
            let [x, y, z, opening] = [state[0], state[1], state[2], state[4]].map(f64::from);
            vec![f64::from(env[0]), f64::from(env[1]), (2.0 * yaw).cos(), (2.0 * yaw).sin(), x, y, z, opening]
        })
        .collect();
    let episodes = frames.episodes.iter().enumerate().flat_map(|(e, &(_, len))| std::iter::repeat_n(e, len)).collect();
    ProbeData {
        target_names: TARGETS.iter().map(|t| (*t).to_owned()).collect(),
        targets,
        classes: frames.phases.iter().map(|&p| Phase::ALL.iter().position(|&q| q == p).unwrap_or(0)).collect(),
        class_names: Phase::ALL.iter().map(|p| p.name().to_owned()).collect(),
        episodes,
    }
}

/// Every frame's features through `encode`, `BATCH` frames at a time.
fn encode_all(frames: &Frames, encode: impl Fn(&EncoderInput) -> Result<Tensor>) -> Result<Vec<Vec<f64>>> {
    let mut rows = Vec::with_capacity(frames.images.len());
    let indices: Vec<usize> = (0..frames.images.len()).collect();
    for chunk in indices.chunks(BATCH) {
        let features = encode(&frames.inputs(chunk)?)?;
        for row in features.to_vec2::<f32>()? {
            rows.push(row.into_iter().map(f64::from).collect());
        }
    }
    Ok(rows)
}

/// The features of `source` for every frame; PCA is fitted on the frames of `train_rows`.
fn features_of(source: &FeatureSource, frames: &Frames, train_rows: &[usize]) -> Result<Vec<Vec<f64>>> {
    match source {
        FeatureSource::Pixels { components } => {
            let pixels = |i: usize| -> Vec<f32> { frames.images[i].iter().map(|&b| f32::from(b) / 255.0).collect() };
            // Fitted on at most PCA_FIT_FRAMES training frames, evenly strided: the pixel rows of
            // a large dataset would not fit in memory at once.
            let stride = train_rows.len().div_ceil(PCA_FIT_FRAMES).max(1);
            let fit: Vec<Vec<f32>> = train_rows.iter().step_by(stride).map(|&i| pixels(i)).collect();
            let pca = Pca::fit(&fit, *components, 6)?;
            Ok((0..frames.images.len()).map(|i| pca.project(&pixels(i))).collect())
        }
        FeatureSource::RandomEncoder { config } => {
            let params = Params::new(scenarios::run_seed(scenarios::SeedDomain::Train, 0), &Device::Cpu);
            let encoder = ViTacT::new(config, params.var_builder())?;
            encode_all(frames, |input| Ok(encoder.forward(input)?))
        }
        FeatureSource::Encoder { path, .. } | FeatureSource::ViewTokens { path, .. } => {
            let (_, encoder, _params) = load_encoder(&encoder_file(path), &Device::Cpu)?;
            if matches!(source, FeatureSource::ViewTokens { .. }) {
                encode_all(frames, |input| Ok(encoder.view_tokens(&input.images)?.flatten_from(1)?))
            } else {
                encode_all(frames, |input| Ok(encoder.forward(input)?))
            }
        }
        FeatureSource::Policy { path, .. } => {
            let file = crate::eval::policy_file(path);
            let runner = PolicyRunner::load(&file).with_context(|| format!("loading the policy {}", file.display()))?;
            encode_all(frames, |input| {
                runner.features(input)?.context("a state-only policy has no observation features to probe")
            })
        }
    }
}

/// Runs the probes of `plan` and writes `probe.json`, `probe.md` and `probe.png` into its `out`.
pub fn run_plan(plan: &ProbePlan) -> Result<Vec<ProbeResult>> {
    run_on(plan, &Dataset::open(&plan.data)?)
}

/// [`run_plan`] on `dataset`, already opened from `plan.data`.
fn run_on(plan: &ProbePlan, dataset: &Dataset) -> Result<Vec<ProbeResult>> {
    let episodes = dataset.episodes().len();
    // At most `max_episodes`, spread evenly over the dataset.
    let chosen: Vec<usize> = match plan.max_episodes {
        Some(max) if max < episodes => (0..max).map(|k| k * episodes / max).collect(),
        _ => (0..episodes).collect(),
    };
    let frames = Frames::load_episodes(dataset, &chosen)?;
    let data = probe_data(&frames);
    let split = match plan.held_out {
        HeldOut::Spread => EpisodeSplit::spread(&data.episodes, plan.test_episodes),
        HeldOut::Last => EpisodeSplit::last(&data.episodes, plan.test_episodes),
    }
    .with_context(|| format!("--test-episodes {} of {}", plan.test_episodes, plan.data.display()))?;
    let train_rows: Vec<usize> =
        (0..data.episodes.len()).filter(|&i| split.train.contains(&data.episodes[i])).collect();
    std::fs::create_dir_all(&plan.out).with_context(|| format!("creating {}", plan.out.display()))?;
    let bar = crate::progress::bar(plan.sources.len() as u64, "probe", "elapsed");
    let mut results = Vec::new();
    let mut pictures = Vec::new();
    for source in &plan.sources {
        bar.set_message(source.name());
        let features =
            features_of(source, &frames, &train_rows).with_context(|| format!("probing {}", source.name()))?;
        results.push(probe(&source.name(), &features, &data, &split)?);
        pictures.push(picture_panels(&source.name(), &features, &data));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let report = serde_json::json!({
        "data": plan.data,
        "episodes": { "train": split.train.len(), "test": split.test.len() },
        "frames": data.episodes.len(),
        "results": results,
    });
    scenarios::write_atomically(&plan.out.join("probe.json"), &serde_json::to_vec_pretty(&report)?)?;
    scenarios::write_atomically(&plan.out.join("probe.md"), markdown(&results).as_bytes())?;
    crate::sweep::plots::write_scatter_grid(&plan.out.join("probe.png"), &pictures)?;
    Ok(results)
}

/// The probe table as Markdown: one row per feature set.
pub fn markdown(results: &[ProbeResult]) -> String {
    let mut text = String::from("| features | dims | mean std | \\|mean\\|/std | eff. rank |");
    for target in TARGETS {
        text.push_str(&format!(" {target} R^2 |"));
    }
    text.push_str(" phase acc. |\n|---|---|---|---|---|");
    text.push_str(&"---|".repeat(TARGETS.len() + 1));
    text.push('\n');
    for r in results {
        let s = &r.spread;
        text.push_str(&format!(
            "| {} | {} | {:.3} | {:.1} | {:.1} |",
            r.name, s.dims, s.mean_std, s.mean_to_std, s.effective_rank
        ));
        for target in TARGETS {
            text.push_str(&format!(" {:.2} |", r.r2_of(target).unwrap_or(f64::NAN)));
        }
        text.push_str(&format!(" {:.2} (majority {:.2}) |\n", r.class_accuracy, r.majority_accuracy));
    }
    text
}

/// Two scatter panels of a feature set's first two principal components: coloured by the
/// object's x (five bins of equal count) and by phase.
fn picture_panels(name: &str, features: &[Vec<f64>], data: &ProbeData) -> Vec<crate::sweep::plots::ScatterPanel> {
    let rows: Vec<Vec<f32>> = features.iter().map(|r| r.iter().map(|&v| v as f32).collect()).collect();
    let points = crate::sweep::latents::pca2(&rows);
    let mut xs: Vec<f64> = data.targets.iter().map(|t| t[0]).collect();
    xs.sort_by(f64::total_cmp);
    let edges: Vec<f64> = (1..5).map(|k| xs[k * xs.len() / 5]).collect();
    let mut by_x: Vec<(String, Vec<(f64, f64)>)> = (0..5)
        .map(|k| {
            let low = if k == 0 { xs[0] } else { edges[k - 1] };
            let high = if k == 4 { xs[xs.len() - 1] } else { edges[k] };
            (format!("x {:.0} to {:.0} mm", low * 1e3, high * 1e3), Vec::new())
        })
        .collect();
    let mut by_phase: Vec<(String, Vec<(f64, f64)>)> =
        data.class_names.iter().map(|n| (n.clone(), Vec::new())).collect();
    for (i, &point) in points.iter().enumerate() {
        let bin = edges.iter().filter(|&&e| data.targets[i][0] >= e).count();
        by_x[bin].1.push(point);
        by_phase[data.classes[i]].1.push(point);
    }
    by_phase.retain(|(_, points)| !points.is_empty());
    vec![(format!("{name}: by object x"), by_x), (format!("{name}: by phase"), by_phase)]
}

pub fn run(args: ProbeArgs) -> Result<()> {
    let plan = args.plan()?;
    let results = run_plan(&plan)?;
    print!("{}", markdown(&results));
    println!("wrote {}: probe.json, probe.md, probe.png", plan.out.display());
    Ok(())
}

/// The probe `harness pretrain` runs on its own data: its encoder beside the references, on at
/// most 100 episodes, a fifth of them held out. Returns None for a dataset of fewer than 4.
pub fn probe_pretrained(
    data: &Path,
    dataset: &Dataset,
    encoder: &Path,
    name: &str,
) -> Result<Option<Vec<ProbeResult>>> {
    let episodes = dataset.episodes().len().min(100);
    // Three to fit on (one of them to choose the penalties on) and one to score.
    if episodes < 4 {
        return Ok(None);
    }
    let learned = vec![FeatureSource::Encoder { name: name.to_owned(), path: encoder.to_owned() }];
    let mut sources = vec![FeatureSource::Pixels { components: PIXEL_COMPONENTS }];
    sources.extend(random_like_first_encoder(&learned)?);
    sources.extend(learned);
    let plan = ProbePlan {
        data: data.to_owned(),
        sources,
        test_episodes: (episodes / 5).max(1),
        held_out: HeldOut::Spread,
        max_episodes: Some(100),
        out: encoder.to_owned(),
    };
    run_on(&plan, dataset).map(Some)
}

/// The probes of a sweep's representations on its probe dataset, scored on `test_episodes` spread
/// over it, written into `out`.
pub fn probe_into(
    data: &Path,
    sources: Vec<FeatureSource>,
    test_episodes: usize,
    out: &Path,
) -> Result<Vec<ProbeResult>> {
    let plan = ProbePlan {
        data: data.to_owned(),
        sources,
        test_episodes,
        held_out: HeldOut::Spread,
        max_episodes: None,
        out: out.to_owned(),
    };
    run_plan(&plan)
}
