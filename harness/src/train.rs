//! `harness train`: a diffusion policy on robot (teleop) demonstrations, on top of a pre-trained
//! encoder (frozen or fine-tuned) or with the DP baseline's CNN per view trained end to end.

use crate::frames::Frames;
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use datasets::Dataset;
use policies::checkpoint;
use policies::encoder::EncoderConfig;
use policies::policy::PolicyConfig;
use policies::train::{BaselineConfig, Demos, EncoderSetup, TrainConfig, train_policy};
use scenarios::{ActionSpec, ActionTargets, Task};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Preset {
    /// Sized for a 2-core CPU.
    Small,
    /// The paper's sizes.
    Paper,
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// `none` for the DP baseline (a CNN per view trained end to end), the output folder of
    /// `harness pretrain` (its encoder.safetensors) for DP + JIF / DP + TCL, or `state` for the
    /// oracle that sees no images but the object's pose (`observation.environment_state`).
    #[arg(long)]
    encoder: String,
    /// A teleop dataset made by `harness demos --style teleop`.
    #[arg(long)]
    data: PathBuf,
    /// Robot demonstrations used: the dataset's first N episodes.
    #[arg(long)]
    demos: usize,
    /// Train the pre-trained encoder with the policy instead of freezing it.
    #[arg(long)]
    fine_tune: bool,
    /// With `--encoder none`: initial weights for each view's CNN (safetensors, names as the CNN's
    /// own: `stem.weight`, `stage0.block0.conv1.weight`, ...). Weights left out keep their
    /// random initialisation.
    #[arg(long, value_name = "FILE")]
    init_weights: Option<PathBuf>,
    /// Policy (and baseline encoder) sizes.
    #[arg(long, value_enum, default_value = "small")]
    preset: Preset,
    /// With `--encoder none`: leave the taxel readings out of the baseline's features.
    #[arg(long)]
    no_tactile: bool,
    /// What the policy predicts: `absolute` end-effector targets (position control) or the
    /// recorded `delta`s.
    #[arg(long, default_value = "absolute")]
    actions: ActionTargets,
    #[arg(long, default_value_t = 2000)]
    steps: u64,
    #[arg(long, default_value_t = 64)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3)]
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

/// Per frame, the policy's action target: each episode's recorded deltas encoded from the pose the
/// hand starts at (the controller's target after a reset, which the state's first row holds).
fn action_targets(
    targets: ActionTargets,
    episodes: &[(usize, usize)],
    state: &[Vec<f32>],
    actions: &[Vec<f32>],
) -> Result<Vec<Vec<f32>>> {
    let mut encoded = Vec::with_capacity(actions.len());
    for &(start, len) in episodes {
        let first = &state[start];
        let pose = [0, 1, 2, 3].map(|i| first.get(i).map_or(0.0, |&v| f64::from(v)));
        let rows = actions[start..start + len]
            .iter()
            .map(|a| {
                <[f32; ActionSpec::DIM]>::try_from(a.as_slice())
                    .map(|a| a.map(f64::from))
                    .with_context(|| format!("an action has {} components, not {}", a.len(), ActionSpec::DIM))
            })
            .collect::<Result<Vec<_>>>()?;
        encoded.extend(targets.encode(pose, &rows).into_iter().map(|row| row.map(|v| v as f32).to_vec()));
    }
    Ok(encoded)
}

/// What the privileged-state oracle reads of `observation.environment_state`
/// `[object x, y, z, yaw, hole x, hole y]`: the positions, and the yaw as (cos 2yaw, sin 2yaw),
/// since a parallel grasp repeats every half turn and a raw angle jumps at +-pi.
pub fn oracle_features(environment: &[f32]) -> Vec<f32> {
    match environment {
        [x, y, z, yaw, rest @ ..] => {
            let mut features = vec![*x, *y, *z, (2.0 * yaw).cos(), (2.0 * yaw).sin()];
            features.extend_from_slice(rest);
            features
        }
        short => short.to_vec(),
    }
}

/// The policy's task label u: which task, grasping or peg-in-hole.
pub fn task_label(task: Task) -> usize {
    match task {
        Task::Grasp => 0,
        Task::Peg => 1,
    }
}

/// The weights and config of an encoder saved by `harness pretrain` in `dir`, names relative to
/// the encoder.
pub fn pretrained_encoder(dir: &Path) -> Result<(EncoderConfig, BTreeMap<String, candle_core::Tensor>)> {
    let path = if dir.is_dir() { dir.join("encoder.safetensors") } else { dir.to_owned() };
    let ckpt = checkpoint::load(&path, &candle_core::Device::Cpu)?;
    let config: EncoderConfig = ckpt.config()?;
    let weights = ckpt
        .group("encoder")?
        .iter()
        .map(|(name, t)| (name.strip_prefix("encoder.").unwrap_or(name).to_owned(), t.clone()))
        .collect();
    Ok((config, weights))
}

/// A fingerprint of named weights (names and values), independent of the file they came from.
fn weights_fingerprint(weights: &BTreeMap<String, candle_core::Tensor>) -> Result<String> {
    let mut bytes = Vec::new();
    for (name, tensor) in weights {
        bytes.extend_from_slice(name.as_bytes());
        for value in tensor.flatten_all()?.to_dtype(candle_core::DType::F32)?.to_vec1::<f32>()? {
            bytes.extend_from_slice(&value.to_le_bytes());
        }
    }
    Ok(format!("{:016x}", scenarios::fingerprint(&bytes)))
}

/// What a training run needs besides its data: the encoder set-up and weights and the sizes.
#[derive(Debug, Clone)]
pub struct TrainPlan {
    pub encoder: Option<PathBuf>,
    /// The privileged-state oracle: no encoder, the environment state appended to the state.
    pub privileged_state: bool,
    pub fine_tune: bool,
    pub init_weights: Option<PathBuf>,
    pub preset: Preset,
    pub tactile: bool,
    pub action_targets: ActionTargets,
    pub steps: u64,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
    pub checkpoint_every: u64,
}

/// Trains a policy on the first `demos` episodes of `dataset` into `out`, showing progress.
pub fn train(plan: &TrainPlan, dataset: &Dataset, demos: usize, out: &Path, label: &str) -> Result<()> {
    let spec = dataset.spec();
    if !spec.has_actions() {
        bail!("the dataset holds {:?} demonstrations without actions; a policy trains on teleop demos", spec.style);
    }
    let available = dataset.episodes().len();
    if demos == 0 || demos > available {
        bail!("--demos {demos} must be in 1..={available} (the dataset's episodes)");
    }
    let (setup, weights) = match &plan.encoder {
        _ if plan.privileged_state => (EncoderSetup::StateOnly, None),
        Some(dir) => {
            let (config, weights) = pretrained_encoder(dir)
                .with_context(|| format!("loading the pre-trained encoder from {}", dir.display()))?;
            if config.views != spec.cameras.len() {
                bail!("the encoder reads {} views, the dataset has {}", config.views, spec.cameras.len());
            }
            let setup = if plan.fine_tune { EncoderSetup::FineTuned(config) } else { EncoderSetup::Frozen(config) };
            (setup, Some(weights))
        }
        None => {
            let taxels = if plan.tactile { spec.tactile_len() } else { 0 };
            let views = spec.cameras.len();
            let config = match plan.preset {
                Preset::Small => BaselineConfig::small(views, taxels),
                Preset::Paper => BaselineConfig::paper(views, taxels),
            };
            let weights = plan
                .init_weights
                .as_ref()
                .map(|file| {
                    candle_core::safetensors::load(file, &candle_core::Device::Cpu)
                        .map(|w| w.into_iter().collect::<BTreeMap<_, _>>())
                        .with_context(|| format!("reading initial weights {}", file.display()))
                })
                .transpose()?;
            (EncoderSetup::Baseline(config), weights)
        }
    };
    let mut frames = Frames::load(dataset, demos)?;
    // The policy owns the per-frame state and actions; the frames keep what the encoder reads.
    let recorded = frames.actions.take().context("the dataset has no actions")?;
    let mut proprio = std::mem::take(&mut frames.state);
    if plan.privileged_state {
        for (row, environment) in proprio.iter_mut().zip(&frames.environment) {
            row.extend(oracle_features(environment));
        }
    }
    let actions = action_targets(plan.action_targets, &frames.episodes, &proprio, &recorded)?;
    let obs_dim = setup.feature_dim() + proprio.first().map_or(0, Vec::len);
    let data = Demos {
        episodes: frames.episodes.clone(),
        proprio,
        actions,
        tasks: vec![task_label(spec.task); demos],
        frames: &frames,
    };
    let action_dim = ActionSpec::DIM;
    let policy = match plan.preset {
        Preset::Small => PolicyConfig::small(obs_dim, action_dim),
        Preset::Paper => PolicyConfig::paper(obs_dim, action_dim),
    };
    let config = TrainConfig {
        policy,
        encoder: setup,
        stats: data.stats(frames.tactile_norm.clone())?,
        action_targets: plan.action_targets,
        image_size: (frames.height, frames.width),
        encoder_weights: weights.as_ref().map(weights_fingerprint).transpose()?,
        steps: plan.steps,
        batch_size: plan.batch,
        optimizer: policies::optim::AdamWConfig { lr: plan.lr, ..Default::default() },
        warmup_steps: (plan.steps / 20).min(500),
        // Training seeds live in their own domain, apart from demonstration and evaluation seeds.
        seed: scenarios::run_seed(scenarios::SeedDomain::Train, plan.seed),
        checkpoint_every: plan.checkpoint_every,
    };
    config.validate()?;
    let bar = crate::progress::bar(config.steps, label, "per_sec");
    train_policy(&config, &data, weights.as_ref(), out, |row| {
        bar.set_position(row.step);
        bar.set_message(format!("loss {:.4}", row.loss));
    })?;
    bar.finish_and_clear();
    Ok(())
}

pub fn run(args: TrainArgs) -> Result<()> {
    let privileged_state = args.encoder == "state";
    let encoder = (args.encoder != "none" && !privileged_state).then(|| PathBuf::from(&args.encoder));
    if encoder.is_none() && args.fine_tune {
        bail!("--fine-tune needs a pre-trained encoder (--encoder DIR)");
    }
    if privileged_state && args.init_weights.is_some() {
        bail!("--init-weights is for the DP baseline's CNNs; `--encoder state` has none");
    }
    if encoder.is_some() && args.init_weights.is_some() {
        bail!("--init-weights is for the DP baseline (--encoder none); a pre-trained encoder brings its own");
    }
    let plan = TrainPlan {
        encoder,
        privileged_state,
        fine_tune: args.fine_tune,
        init_weights: args.init_weights,
        preset: args.preset,
        tactile: !args.no_tactile,
        action_targets: args.actions,
        steps: args.steps,
        batch: args.batch,
        lr: args.lr,
        seed: args.seed,
        checkpoint_every: args.checkpoint_every,
    };
    let dataset = Dataset::open(&args.data)?;
    train(&plan, &dataset, args.demos, &args.out, "train")?;
    println!("wrote {}: policy.safetensors, checkpoint.safetensors, losses.csv, config.json", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn oracle_features_encode_the_yaw_by_its_double_angle() {
        let f = oracle_features(&[0.1, -0.2, 0.03, std::f32::consts::FRAC_PI_4, 0.5, 0.6]);
        let expected = [0.1, -0.2, 0.03, 0.0, 1.0, 0.5, 0.6];
        assert!(f.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-6), "{f:?}");
        let half_turn = oracle_features(&[0.0, 0.0, 0.0, 0.3 + std::f32::consts::PI]);
        let same = oracle_features(&[0.0, 0.0, 0.0, 0.3]);
        assert!(half_turn.iter().zip(&same).all(|(a, b)| (a - b).abs() < 1e-5), "a half turn is the same grasp");
    }

    #[test]
    fn absolute_action_targets_start_from_each_episode_first_pose() {
        let state = vec![vec![0.1, 0.0, 0.2, 0.0, 0.09], vec![0.0; 5], vec![-0.1, 0.1, 0.3, 1.0, 0.09]];
        let actions =
            vec![vec![0.01, 0.0, -0.01, 0.0, 0.0], vec![0.01, 0.0, -0.01, 0.0, 1.0], vec![0.0, 0.02, 0.0, 0.1, 0.0]];
        let targets = action_targets(ActionTargets::Absolute, &[(0, 2), (2, 1)], &state, &actions).expect("targets");
        let expected = [[0.11, 0.0, 0.19, 0.0, 0.0], [0.12, 0.0, 0.18, 0.0, 1.0], [-0.1, 0.12, 0.3, 1.1, 0.0]];
        for (got, want) in targets.iter().zip(expected) {
            assert!(got.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6), "{got:?} vs {want:?}");
        }
        assert!(action_targets(ActionTargets::Delta, &[(0, 1)], &state, &[vec![0.0; 4]]).is_err(), "4 components");
    }
}
