//! `harness train`: a diffusion policy on robot (teleop) demonstrations, on top of a pre-trained
//! encoder (frozen or fine-tuned) or with the DP baseline's CNN per view trained end to end.

use crate::choices::{EncoderChoice, ModelSize};
use crate::frames::Frames;
use anyhow::{Context, Result, bail};
use clap::Args;
use datasets::Dataset;
use policies::models::encoder::EncoderConfig;
use policies::models::observation::EncoderSetup;
use policies::training::checkpoint;
use policies::training::validation::ValidationConfig;
use policies::training::{Demos, Schedule, TrainConfig, TrainRow, TrainSummary, train_policy};
use scenarios::{ActionSpec, ActionTargets, Task};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// `none` for the DP baseline (a CNN per view trained end to end), the output folder of
    /// `harness pretrain` (its encoder.safetensors) for DP + JIF / DP + TCL, or `state` for the
    /// oracle that sees no images but the object's pose (`observation.environment_state`).
    #[arg(long)]
    encoder: EncoderChoice,
    /// A teleop dataset made by `harness demos --style teleop`.
    #[arg(long)]
    data: PathBuf,
    /// Robot demonstrations used: the dataset's first N episodes.
    #[arg(long)]
    demos: usize,
    /// Train the pre-trained encoder with the policy instead of freezing it.
    #[arg(long)]
    fine_tune: bool,
    /// With --fine-tune: the encoder's learning rate as a share of the policy's (--lr), in (0, 1];
    /// below 1 the pre-trained weights move less than the head on them.
    #[arg(long, default_value_t = 1.0, value_name = "SHARE")]
    encoder_lr_scale: f64,
    /// Shift each training image by up to this many pixels, at random, padding with its edge
    /// pixels (DrQ's random shift); 0 trains on the images as they are. For the DP baseline and
    /// --fine-tune, whose encoders see the images while the policy trains.
    #[arg(long, default_value_t = 0, value_name = "PIXELS")]
    random_shift: usize,
    /// With `--encoder none`: initial weights for each view's CNN (safetensors, names as the CNN's
    /// own: `stem.weight`, `stage0.block0.conv1.weight`, ...). Weights left out keep their
    /// random initialisation.
    #[arg(long, value_name = "FILE")]
    init_weights: Option<PathBuf>,
    /// Policy (and baseline encoder) sizes.
    #[arg(long, value_enum, default_value = "small")]
    preset: ModelSize,
    /// With `--encoder none`: leave the taxel readings out of the baseline's features.
    #[arg(long)]
    no_tactile: bool,
    /// What the policy predicts: `absolute` end-effector targets (position control) or the
    /// recorded `delta`s.
    #[arg(long, default_value = "absolute")]
    actions: ActionTargets,
    /// Passes over the training frames: the step budget is EPOCHS x frames / batch, at most
    /// --max-steps. Training stops earlier when the validation error plateaus (--patience).
    #[arg(long, default_value_t = DEFAULT_EPOCHS)]
    epochs: u64,
    #[arg(long, default_value_t = DEFAULT_MAX_STEPS)]
    max_steps: u64,
    /// A fixed number of optimiser steps instead of the epoch budget.
    #[arg(long, conflicts_with = "epochs")]
    steps: Option<u64>,
    /// Episodes held out for validation: the dataset's last V, never trained on. 0 trains
    /// without validation (and without the plateau rule).
    #[arg(long, default_value_t = DEFAULT_VALIDATION_EPISODES)]
    val_episodes: usize,
    /// Validations in a row without a 2% better action error that end training; 0 never stops
    /// early.
    #[arg(long, default_value_t = ValidationConfig::default().patience)]
    patience: u64,
    /// Imitate every training window, also those that hold a grasp the demo let go of and tried
    /// again; by default they are left out, so that the policy learns the recovery from a miss
    /// but not the miss (docs/training.md).
    #[arg(long)]
    keep_failed_grasps: bool,
    #[arg(long, default_value_t = 64)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Training seed (initial weights, batches, noise).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Checkpoints written over the run (a killed run resumes from the last).
    #[arg(long, default_value_t = 10)]
    checkpoints: u64,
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

/// Passes over the training frames a policy trains for by default (chosen on validation seeds;
/// see docs/training.md).
pub const DEFAULT_EPOCHS: u64 = 300;
/// The most optimiser steps of an epoch budget.
pub const DEFAULT_MAX_STEPS: u64 = 20_000;
/// Episodes of a teleop dataset held out for validation by default.
pub const DEFAULT_VALIDATION_EPISODES: usize = 5;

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

/// The encoder file of `harness pretrain`'s folder `dir` (or `dir` itself when it is a file).
pub fn encoder_file(dir: &Path) -> PathBuf {
    if dir.is_dir() { dir.join("encoder.safetensors") } else { dir.to_owned() }
}

/// The weights and config of an encoder saved by `harness pretrain` in `dir`, names relative to
/// the encoder.
pub fn pretrained_encoder(dir: &Path) -> Result<(EncoderConfig, BTreeMap<String, candle_core::Tensor>)> {
    let ckpt = checkpoint::load(&encoder_file(dir), &candle_core::Device::Cpu)?;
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

/// What `harness train` makes: validated once, run by [`make`]. The sweep builds one per policy.
#[derive(Debug, Clone)]
pub struct TrainPlan {
    /// A teleop dataset: training takes its first `demos` episodes, validation its last.
    pub data: PathBuf,
    pub demos: usize,
    pub encoder: EncoderChoice,
    pub fine_tune: bool,
    /// A fine-tuned encoder's learning rate as a share of the policy's.
    pub encoder_lr_scale: f64,
    /// Pixels of random shift of the training images; 0 for none.
    pub random_shift: usize,
    pub init_weights: Option<PathBuf>,
    pub model: ModelSize,
    pub tactile: bool,
    pub action_targets: ActionTargets,
    pub budget: Budget,
    /// The dataset's last episodes held out for validation.
    pub validation_episodes: usize,
    pub patience: u64,
    /// Leave out the training windows that hold a grasp the demo let go of and tried again.
    pub skip_failed_grasps: bool,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
    /// Checkpoints per run (at least one every this many steps: steps / checkpoints).
    pub checkpoints: u64,
    pub out: PathBuf,
}

/// How many optimiser steps a run may take.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Budget {
    /// Exactly this many.
    Steps(u64),
    /// `epochs` passes over the training frames, at most `max_steps`.
    Epochs { epochs: u64, max_steps: u64 },
}

impl Budget {
    /// The steps for `frames` training frames at batch `batch`.
    pub fn steps(self, frames: usize, batch: usize) -> Result<u64> {
        match self {
            Budget::Steps(0) | Budget::Epochs { epochs: 0, .. } | Budget::Epochs { max_steps: 0, .. } => {
                bail!("the training budget must be positive (--steps, --epochs and --max-steps at least 1)")
            }
            Budget::Steps(steps) => Ok(steps),
            Budget::Epochs { epochs, max_steps } => {
                let samples = epochs.checked_mul(frames as u64).context("--epochs x frames overflows")?;
                Ok(samples.div_ceil(batch.max(1) as u64).clamp(1, max_steps))
            }
        }
    }
}

impl TrainPlan {
    /// Refuses numbers out of range and flags that do not go together before any data is read,
    /// naming the flag and the range.
    pub fn validate(&self) -> Result<()> {
        use policies::training::{MAX_BATCH, MAX_STEPS};
        match (&self.encoder, self.fine_tune, &self.init_weights) {
            (EncoderChoice::None | EncoderChoice::State, true, _) => {
                bail!("--fine-tune needs a pre-trained encoder (--encoder DIR)")
            }
            (EncoderChoice::State, _, Some(_)) => {
                bail!("--init-weights is for the DP baseline's CNNs; `--encoder state` has none")
            }
            (EncoderChoice::Pretrained(_), _, Some(_)) => {
                bail!("--init-weights is for the DP baseline (--encoder none); a pre-trained encoder brings its own")
            }
            _ => {}
        }
        let (steps, max_steps, epochs) = match self.budget {
            Budget::Steps(steps) => (steps, MAX_STEPS, 1),
            Budget::Epochs { epochs, max_steps } => (1, max_steps, epochs),
        };
        for (flag, value, max) in [
            ("--steps", steps, MAX_STEPS),
            ("--max-steps", max_steps, MAX_STEPS),
            ("--epochs", epochs, 1_000_000),
            ("--batch", self.batch as u64, MAX_BATCH as u64),
            ("--checkpoints", self.checkpoints, 10_000),
        ] {
            if !(1..=max).contains(&value) {
                bail!("{flag} {value} must be in 1..={max}");
            }
        }
        if self.validation_episodes > 10_000 {
            bail!("--val-episodes {} must be at most 10000", self.validation_episodes);
        }
        if !(self.lr > 0.0 && self.lr < 1.0) {
            bail!("--lr {} must be in (0, 1)", self.lr);
        }
        if !(self.encoder_lr_scale > 0.0 && self.encoder_lr_scale <= 1.0) {
            bail!("--encoder-lr-scale {} must be in (0, 1]", self.encoder_lr_scale);
        }
        if self.encoder_lr_scale != 1.0 && !self.fine_tune {
            bail!(
                "--encoder-lr-scale {} needs --fine-tune: only a fine-tuned encoder has a rate of its own",
                self.encoder_lr_scale
            );
        }
        if self.random_shift > 0 && !self.encoder.trains_end_to_end(self.fine_tune) {
            bail!(
                "--random-shift {} needs the DP baseline (--encoder none) or --fine-tune: a frozen encoder's latents are cached and the oracle sees no images",
                self.random_shift
            );
        }
        Ok(())
    }
}

/// Trains the plan's policy into its folder (resuming a run found there), showing progress
/// under `label`.
pub fn make(plan: &TrainPlan, label: &str) -> Result<TrainSummary> {
    plan.validate()?;
    let dataset = Dataset::open(&plan.data)?;
    let _lock = scenarios::FolderLock::acquire(&plan.out)?;
    train(plan, &dataset, label)
}

/// Trains a policy on the first `plan.demos` episodes of `dataset`, validating it on the
/// dataset's last `plan.validation_episodes`.
fn train(plan: &TrainPlan, dataset: &Dataset, label: &str) -> Result<TrainSummary> {
    let (demos, out) = (plan.demos, plan.out.as_path());
    let spec = dataset.spec();
    if !spec.has_actions() {
        bail!("the dataset holds {:?} demonstrations without actions; a policy trains on teleop demos", spec.style);
    }
    let available = dataset.episodes().len();
    let held_out = plan.validation_episodes;
    if held_out >= available {
        bail!(
            "a validation split of {held_out} episodes (--val-episodes) leaves none of the dataset's {available} for training"
        );
    }
    if demos == 0 || demos > available - held_out {
        bail!(
            "--demos {demos} must be in 1..={} (the dataset's {available} episodes less the {held_out} held out for validation)",
            available - held_out
        );
    }
    let (setup, weights) = match &plan.encoder {
        EncoderChoice::State => (EncoderSetup::StateOnly, None),
        EncoderChoice::Pretrained(dir) => {
            let (config, weights) = pretrained_encoder(dir)
                .with_context(|| format!("loading the pre-trained encoder from {}", dir.display()))?;
            if config.views != spec.cameras.len() {
                bail!("the encoder reads {} views, the dataset has {}", config.views, spec.cameras.len());
            }
            let setup = if plan.fine_tune { EncoderSetup::FineTuned(config) } else { EncoderSetup::Frozen(config) };
            (setup, Some(weights))
        }
        EncoderChoice::None => {
            let taxels = if plan.tactile { spec.tactile_len() } else { 0 };
            let config = plan.model.baseline(spec.cameras.len(), taxels);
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
    // Training takes the first episodes, validation the last: the two never share an episode.
    let indices: Vec<usize> = (0..demos).chain(available - held_out..available).collect();
    let mut frames = Frames::load_episodes(dataset, &indices)?;
    // The policy owns the per-frame state and actions; the frames keep what the encoder reads.
    let recorded = frames.actions.take().context("the dataset has no actions")?;
    let mut proprio = std::mem::take(&mut frames.state);
    if plan.encoder == EncoderChoice::State {
        for (row, environment) in proprio.iter_mut().zip(&frames.environment) {
            row.extend(oracle_features(environment));
        }
    }
    let actions = action_targets(plan.action_targets, &frames.episodes, &proprio, &recorded)?;
    let obs_dim = setup.feature_dim() + proprio.first().map_or(0, Vec::len);
    let data = Demos {
        episodes: frames.episodes[..demos].to_vec(),
        proprio,
        actions,
        tasks: vec![task_label(spec.task); demos],
        validation: frames.episodes[demos..].to_vec(),
        validation_tasks: vec![task_label(spec.task); held_out],
        frames: &frames,
    };
    let training_frames: usize = data.episodes.iter().map(|e| e.1).sum();
    let steps = plan.budget.steps(training_frames, plan.batch)?;
    let action_dim = ActionSpec::DIM;
    let policy = plan.model.policy(obs_dim, action_dim);
    let config = TrainConfig {
        policy,
        encoder: setup,
        stats: data.stats(frames.tactile_norm.clone())?,
        action_targets: plan.action_targets,
        image_size: (frames.height, frames.width),
        encoder_weights: weights.as_ref().map(weights_fingerprint).transpose()?,
        schedule: Schedule {
            steps,
            batch_size: plan.batch,
            warmup_steps: (steps / 20).min(500),
            // Training seeds live in their own domain, apart from demonstration and evaluation seeds.
            seed: scenarios::run_seed(scenarios::SeedDomain::Train, plan.seed),
            checkpoint_every: steps.div_ceil(plan.checkpoints.max(1)).max(1),
        },
        optimizer: policies::training::optim::AdamWConfig { lr: plan.lr, ..Default::default() },
        validation: ValidationConfig { patience: plan.patience, ..ValidationConfig::default() },
        skip_failed_grasps: plan.skip_failed_grasps,
        encoder_lr_scale: plan.encoder_lr_scale,
        random_shift: plan.random_shift,
    };
    config.validate()?;
    let bar = crate::progress::bar(config.schedule.steps, label, "per_sec");
    let mut validated = String::new();
    let summary = train_policy(&config, &data, weights.as_ref(), out, |row| {
        bar.set_position(row.step);
        if let Some(v) = row.validation() {
            validated = format!(", val {:.1} mm, gripper {:.3}", v.position_mm, v.gripper);
        }
        bar.set_message(format!("loss {:.4}{validated}", row.loss));
    })?;
    bar.finish_and_clear();
    write_training_plot(out)?;
    Ok(summary)
}

/// `losses.png`: the training loss (smoothed) and the validation loss, and the validation action
/// errors, over the steps of `out/losses.csv`.
pub fn write_training_plot(out: &Path) -> Result<()> {
    let rows: Vec<TrainRow> = scenarios::read_csv(&out.join("losses.csv"))?.into_iter().map(|(_, row)| row).collect();
    let series = |value: fn(&TrainRow) -> Option<f64>| -> Vec<(f64, f64)> {
        rows.iter().filter_map(|r| value(r).map(|v| (r.step as f64, v))).collect()
    };
    // The per-step loss is noisy (one diffusion timestep per sample): a running mean of 50 steps.
    let smoothed: Vec<(f64, f64)> = rows
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let window = &rows[i.saturating_sub(49)..=i];
            (r.step as f64, window.iter().map(|w| w.loss).sum::<f64>() / window.len() as f64)
        })
        .collect();
    use crate::sweep::plots::{LinePanel, write_lines};
    let panels = [
        LinePanel {
            title: "diffusion loss".into(),
            y_label: "MSE of the noise".into(),
            lines: vec![
                ("training (mean of 50 steps)".into(), smoothed),
                ("validation".into(), series(|r| r.val_loss)),
            ],
        },
        LinePanel {
            title: "validation, open loop".into(),
            y_label: "error of the executed actions".into(),
            lines: vec![
                ("position (cm)".into(), series(|r| r.val_position_mm.map(|mm| mm / 10.0))),
                ("yaw (rad)".into(), series(|r| r.val_yaw_rad)),
                ("gripper".into(), series(|r| r.val_gripper)),
            ],
        },
    ];
    write_lines(&out.join("losses.png"), &panels)
}

pub fn run(args: TrainArgs) -> Result<()> {
    let plan = TrainPlan {
        data: args.data,
        demos: args.demos,
        encoder: args.encoder,
        fine_tune: args.fine_tune,
        encoder_lr_scale: args.encoder_lr_scale,
        random_shift: args.random_shift,
        init_weights: args.init_weights,
        model: args.preset,
        tactile: !args.no_tactile,
        action_targets: args.actions,
        budget: match args.steps {
            Some(steps) => Budget::Steps(steps),
            None => Budget::Epochs { epochs: args.epochs, max_steps: args.max_steps },
        },
        validation_episodes: args.val_episodes,
        patience: args.patience,
        skip_failed_grasps: !args.keep_failed_grasps,
        batch: args.batch,
        lr: args.lr,
        seed: args.seed,
        checkpoints: args.checkpoints,
        out: args.out,
    };
    let summary = make(&plan, "train")?;
    let ending = if summary.stopped_early { "stopped at the validation plateau" } else { "the whole budget" };
    println!("trained {} steps ({ending})", summary.steps);
    if let Some(v) = summary.last_validation {
        println!(
            "validation, open loop: position {:.1} mm, yaw {:.3} rad, gripper {:.3}, action MSE {:.4} (best {:.4})",
            v.position_mm,
            v.yaw_rad,
            v.gripper,
            v.action_mse,
            summary.best_action_mse.unwrap_or(v.action_mse)
        );
    }
    println!(
        "wrote {}: policy.safetensors, checkpoint.safetensors, losses.csv, losses.png, config.json",
        plan.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_epoch_budget_scales_with_the_data_and_is_capped() {
        let budget = Budget::Epochs { epochs: 300, max_steps: 20_000 };
        // 50 demos of about 35 frames: 300 passes at batch 64.
        assert_eq!(budget.steps(1742, 64).expect("steps"), 8166);
        assert_eq!(budget.steps(174, 64).expect("steps"), 816, "a tenth of the data, a tenth of the steps");
        assert_eq!(budget.steps(10_000, 64).expect("steps"), 20_000, "capped");
        assert_eq!(Budget::Steps(7).steps(10_000, 64).expect("steps"), 7);
        for zero in
            [Budget::Steps(0), Budget::Epochs { epochs: 0, max_steps: 5 }, Budget::Epochs { epochs: 5, max_steps: 0 }]
        {
            assert!(zero.steps(100, 64).expect_err("zero").to_string().contains("must be positive"));
        }
        let err = Budget::Epochs { epochs: u64::MAX, max_steps: 5 }.steps(100, 64).expect_err("overflow");
        assert!(err.to_string().contains("overflows"), "{err}");
    }

    #[test]
    fn an_encoder_rate_and_a_random_shift_need_an_encoder_that_learns() {
        let plan = TrainPlan {
            data: PathBuf::from("data"),
            demos: 10,
            encoder: EncoderChoice::Pretrained(PathBuf::from("encoder")),
            fine_tune: true,
            encoder_lr_scale: 0.1,
            random_shift: 0,
            init_weights: None,
            model: ModelSize::Small,
            tactile: false,
            action_targets: ActionTargets::Absolute,
            budget: Budget::Steps(10),
            validation_episodes: 5,
            patience: 0,
            skip_failed_grasps: true,
            batch: 64,
            lr: 1e-3,
            seed: 0,
            checkpoints: 1,
            out: PathBuf::from("out"),
        };
        plan.validate().expect("a tenth of the rate, fine-tuned");
        let err = |plan: TrainPlan| plan.validate().expect_err("refused").to_string();
        assert!(err(TrainPlan { fine_tune: false, ..plan.clone() }).contains("needs --fine-tune"));
        for bad in [0.0, 1.5, f64::NAN] {
            let message = err(TrainPlan { encoder_lr_scale: bad, ..plan.clone() });
            assert!(message.contains("--encoder-lr-scale") && message.contains("(0, 1]"), "{message}");
        }
        // A random shift needs an encoder that sees the images while the policy trains.
        let shifted = TrainPlan { random_shift: 2, encoder_lr_scale: 1.0, ..plan.clone() };
        shifted.validate().expect("fine-tuned");
        TrainPlan { encoder: EncoderChoice::None, fine_tune: false, ..shifted.clone() }
            .validate()
            .expect("the baseline");
        for (encoder, fine_tune) in [(EncoderChoice::State, false), (plan.encoder.clone(), false)] {
            let message = err(TrainPlan { encoder, fine_tune, ..shifted.clone() });
            assert!(message.contains("--random-shift 2 needs the DP baseline"), "{message}");
        }
    }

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
