//! `harness eval`: a trained policy in closed loop in the simulator, at held-out initial states
//! (evaluation-domain seeds, disjoint from every demonstration and training seed).

use crate::frames::encoder_input;
use crate::train::{oracle_features, task_label};
use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::ProgressBar;
use policies::models::observation::{EncoderSetup, TactileNorm};
use policies::runner::PolicyRunner;
use scenarios::{Action, ActionSpec, Embodiment, FailureReason, Object, Outcome, SeedDomain, Task, episode_seed};
use sim::{Env, Observation, RgbImage, SimConfig};
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The output folder of `harness train` (its policy.safetensors), or the file itself.
    #[arg(long)]
    policy: PathBuf,
    #[arg(long, default_value = "grasp")]
    task: Task,
    #[arg(long, default_value = "eggplant")]
    object: Object,
    #[arg(long, default_value_t = 15)]
    trials: u64,
    /// Base of the evaluation seeds; trial i starts from episode_seed(eval, seed, object, i).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Start from validation-domain initial states (for choosing hyperparameters) instead of the
    /// evaluation domain's, which only report results.
    #[arg(long)]
    validation: bool,
    /// Actions executed of each predicted chunk before sampling the next (default: the policy's
    /// own, 8 of 16).
    #[arg(long)]
    actions_executed: Option<usize>,
    /// Rollout GIFs written for the first N trials.
    #[arg(long, default_value_t = 2)]
    gifs: u64,
    /// Step-by-step traces (`traces/trial_<i>.csv`: the TCP, the object, the hole, the action and
    /// the load on the pads at every control step) written for the first N trials.
    #[arg(long, default_value_t = 0)]
    traces: u64,
    /// Trials run side by side (default: all cores). The results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long)]
    out: PathBuf,
}

/// The most trials one evaluation runs.
pub const MAX_TRIALS: u64 = 1_000_000;

/// One closed-loop trial: a row of `trials.csv` (success as 1 or 0, the failure's name or empty).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Trial {
    pub trial: u64,
    pub seed: u64,
    #[serde(with = "scenarios::zero_one")]
    pub success: bool,
    /// Control steps taken.
    pub steps: usize,
    pub failure: Option<FailureReason>,
}

/// What to evaluate: a policy on one task and object.
#[derive(Debug, Clone)]
pub struct EvalPlan {
    pub policy: PathBuf,
    pub task: Task,
    pub object: Object,
    pub trials: u64,
    pub seed: u64,
    /// `Eval` to report, `Validation` to choose hyperparameters.
    pub domain: SeedDomain,
    /// Overrides the policy's actions executed per chunk.
    pub actions_executed: Option<usize>,
    /// Trials whose rollout is written as `trial_<i>.gif` into `gif_dir`.
    pub gifs: u64,
    pub gif_dir: Option<PathBuf>,
    /// Trials whose steps are written as `trial_<i>.csv` into `trace_dir`.
    pub traces: u64,
    pub trace_dir: Option<PathBuf>,
    pub threads: usize,
}

/// One control step of a traced trial: what the robot and the scene were when the policy acted,
/// and the action executed. Metres, radians, and the gripper's closure in [0, 1].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TraceStep {
    pub step: usize,
    pub tcp_x: f64,
    pub tcp_y: f64,
    pub tcp_z: f64,
    pub tcp_yaw: f64,
    /// Opening between the pads, metres.
    pub opening: f64,
    pub object_x: f64,
    pub object_y: f64,
    pub object_z: f64,
    pub object_yaw: f64,
    /// The peg hole's centre (zero without a fixture).
    pub hole_x: f64,
    pub hole_y: f64,
    /// The end-effector delta and gripper closure executed: the policy's, within the action limits.
    pub action_dx: f64,
    pub action_dy: f64,
    pub action_dz: f64,
    pub action_dyaw: f64,
    pub action_gripper: f64,
    /// Sum of both pads' taxel readings.
    pub tactile_load: f64,
}

impl TraceStep {
    fn new(step: usize, observation: &Observation, environment: [f64; 6], action: &Action) -> Self {
        let [tcp_x, tcp_y, tcp_z, tcp_yaw, opening] = observation.proprio.to_array();
        let [object_x, object_y, object_z, object_yaw, hole_x, hole_y] = environment;
        Self {
            step,
            tcp_x,
            tcp_y,
            tcp_z,
            tcp_yaw,
            opening,
            object_x,
            object_y,
            object_z,
            object_yaw,
            hole_x,
            hole_y,
            action_dx: action.dx,
            action_dy: action.dy,
            action_dz: action.dz,
            action_dyaw: action.dyaw,
            action_gripper: action.gripper,
            tactile_load: observation.tactile.sums().iter().sum(),
        }
    }
}

pub fn policy_file(path: &Path) -> PathBuf {
    if path.is_dir() { path.join("policy.safetensors") } else { path.to_owned() }
}

/// The views' bytes and the standardised taxels of an observation, as the dataset stores them.
fn frame_of(observation: &Observation, norm: &TactileNorm) -> (Vec<u8>, Vec<f32>) {
    let bytes = observation.images.iter().flat_map(|i| i.pixels.iter().copied()).collect();
    let raw: Vec<f32> = observation.tactile.left.iter().chain(&observation.tactile.right).map(|&v| v as f32).collect();
    (bytes, norm.apply(&raw))
}

/// Runs `trials` (their indices) with one simulator and one policy copy.
fn run_trials(plan: &EvalPlan, trials: &[u64], bar: &ProgressBar) -> Result<Vec<Trial>> {
    let mut runner = PolicyRunner::load(&policy_file(&plan.policy))?;
    if let Some(count) = plan.actions_executed {
        runner.set_actions_executed(count).context("--actions-executed")?;
    }
    let (height, width) = runner.config().image_size;
    let norm = runner.config().stats.tactile.clone();
    let targets = runner.config().action_targets;
    let privileged = matches!(runner.config().encoder, EncoderSetup::StateOnly);
    let mut env = Env::new(SimConfig { image_width: width, image_height: height, ..SimConfig::default() })?;
    let mut rows = Vec::new();
    for &trial in trials {
        let seed = episode_seed(plan.domain, plan.seed, plan.object, trial);
        let mut observation = env.reset(plan.task, plan.object, Embodiment::Robot, seed)?;
        runner.reset(task_label(plan.task), seed)?;
        let keep_gif = trial < plan.gifs && plan.gif_dir.is_some();
        let mut gif_frames = Vec::new();
        let keep_trace = trial < plan.traces && plan.trace_dir.is_some();
        let mut trace = Vec::new();
        let row = loop {
            if keep_gif {
                gif_frames.push(RgbImage::hstack(&observation.images).upscale(2));
            }
            let mut state = observation.proprio.to_array().map(|v| v as f32).to_vec();
            let output = if privileged {
                state.extend(oracle_features(&env.environment_state()?.map(|v| v as f32)));
                runner.act(None, &state)?
            } else {
                let (bytes, taxels) = frame_of(&observation, &norm);
                let input = encoder_input(&[(&bytes, &taxels)], observation.images.len(), height, width)?;
                runner.act(Some(&input), &state)?
            };
            let output = <[f32; ActionSpec::DIM]>::try_from(output.as_slice())
                .with_context(|| format!("the policy emitted {} action components", output.len()))?;
            let action = targets.decode(output.map(f64::from), env.ee_target()?);
            let action =
                Action::from_slice(&action).with_context(|| format!("the policy's action in trial {trial}"))?;
            if keep_trace {
                let executed = env.config().action.clamp(action);
                trace.push(TraceStep::new(trace.len(), &observation, env.environment_state()?, &executed));
            }
            let (next, info) = env.step(&action)?;
            observation = next;
            if info.outcome.is_done() {
                if keep_gif {
                    gif_frames.push(RgbImage::hstack(&observation.images).upscale(2));
                }
                let failure = match info.outcome {
                    Outcome::Failure(reason) => Some(reason),
                    _ => None,
                };
                break Trial { trial, seed, success: info.outcome == Outcome::Success, steps: info.step, failure };
            }
        };
        if let (true, Some(dir)) = (keep_gif, &plan.gif_dir) {
            write_gif(&dir.join(format!("trial_{trial}.gif")), &gif_frames)?;
        }
        if let (true, Some(dir)) = (keep_trace, &plan.trace_dir) {
            scenarios::write_csv(&dir.join(format!("trial_{trial}.csv")), &trace)?;
        }
        rows.push(row);
        bar.inc(1);
    }
    Ok(rows)
}

/// Evaluates the plan's trials on `plan.threads` threads; rows come back in trial order.
pub fn evaluate(plan: &EvalPlan, bar: &ProgressBar) -> Result<Vec<Trial>> {
    if plan.trials == 0 || plan.trials > MAX_TRIALS {
        bail!("--trials {} must be in 1..={MAX_TRIALS}", plan.trials);
    }
    plan.task.check_object(plan.object)?;
    for dir in [&plan.gif_dir, &plan.trace_dir].into_iter().flatten() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let threads = plan.threads.clamp(1, plan.trials as usize);
    let shares: Vec<Vec<u64>> =
        (0..threads).map(|t| (0..plan.trials).filter(|i| *i as usize % threads == t).collect()).collect();
    let mut rows: Vec<Trial> =
        crate::workers::on_own_pools(threads, |t| run_trials(plan, &shares[t], bar))?.into_iter().flatten().collect();
    rows.sort_by_key(|r| r.trial);
    Ok(rows)
}

/// Writes frames as an animated GIF at the control rate (0.1 s a frame).
pub fn write_gif(path: &Path, frames: &[RgbImage]) -> Result<()> {
    let Some(first) = frames.first() else { bail!("no frames for {}", path.display()) };
    let (w, h) = (u16::try_from(first.width)?, u16::try_from(first.height)?);
    let mut bytes = Vec::new();
    {
        let mut encoder = gif::Encoder::new(&mut bytes, w, h, &[])?;
        encoder.set_repeat(gif::Repeat::Infinite)?;
        for image in frames {
            let mut frame = gif::Frame::from_rgb_speed(w, h, &image.pixels, 10);
            frame.delay = 10;
            encoder.write_frame(&frame)?;
        }
    }
    scenarios::write_atomically(path, &bytes).with_context(|| format!("writing {}", path.display()))
}

pub fn run(args: EvalArgs) -> Result<()> {
    let threads = args.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads == 0 || threads > crate::MAX_THREADS {
        bail!("--threads {threads} must be in 1..={}", crate::MAX_THREADS);
    }
    let plan = EvalPlan {
        policy: args.policy.clone(),
        task: args.task,
        object: args.object,
        trials: args.trials,
        seed: args.seed,
        domain: if args.validation { SeedDomain::Validation } else { SeedDomain::Eval },
        actions_executed: args.actions_executed,
        gifs: args.gifs,
        gif_dir: Some(args.out.clone()),
        traces: args.traces,
        trace_dir: (args.traces > 0).then(|| args.out.join("traces")),
        threads,
    };
    let bar =
        crate::progress::bar(args.trials, "eval", "per_sec").with_message(format!("{} {}", args.task, args.object));
    let rows = evaluate(&plan, &bar)?;
    bar.finish_and_clear();
    let path = args.out.join("trials.csv");
    scenarios::write_csv(&path, &rows)?;
    let successes = rows.iter().filter(|r| r.success).count();
    let tally = reports::Tally::new(successes as u32, rows.len() as u32);
    let (lo, hi) = tally.wilson95();
    println!(
        "{} {}: {successes}/{} successes ({:.1}%, 95% interval {:.1}-{:.1}%); wrote {}",
        args.task,
        args.object,
        rows.len(),
        100.0 * tally.rate(),
        100.0 * lo,
        100.0 * hi,
        args.out.display()
    );
    Ok(())
}
