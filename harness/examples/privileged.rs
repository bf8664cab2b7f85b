//! Diagnostic: a state-only diffusion policy that sees the object's pose (privileged state),
//! trained on teleop grasp demos and run in closed loop. It separates the pipeline (demos, action
//! representation, diffusion policy, evaluation) from perception: if this policy fails, the
//! image-based methods cannot succeed either. Prints the fit on training demos (mean absolute
//! error per action component) and the closed-loop successes.
//!
//! cargo run --release -p harness --example privileged -- --demos 50 --steps 2000

use anyhow::{Context, Result};
use clap::Parser;
use policies::encoder::EncoderInput;
use policies::optim::AdamWConfig;
use policies::policy::PolicyConfig;
use policies::train::{Demos, EncoderSetup, FrameSource, PolicyRunner, TactileNorm, TrainConfig, train_policy};
use scenarios::{
    Action, ActionSpec, ActionTargets, DemoStyle, Embodiment, Object, Outcome, SeedDomain, Task, episode_seed,
};
use sim::{Env, SimConfig};
use std::path::PathBuf;

#[derive(Debug, Parser)]
struct Args {
    #[arg(long, default_value_t = 50)]
    demos: u64,
    #[arg(long, default_value_t = 2000)]
    steps: u64,
    #[arg(long, default_value_t = 64)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Predict the recorded deltas instead of absolute end-effector targets.
    #[arg(long)]
    delta: bool,
    /// U-Net widths 64-128-256 instead of the small preset's 32-64-128.
    #[arg(long)]
    wide: bool,
    #[arg(long, default_value = "eggplant")]
    object: Object,
    #[arg(long, default_value_t = 15)]
    trials: u64,
    /// Output folder of the trained policy (resumed when there with the same config).
    #[arg(long, default_value = "reports/privileged")]
    out: PathBuf,
}

/// The policy reads no frames; training never asks.
struct NoFrames;

impl FrameSource for NoFrames {
    fn inputs(&self, _: &[usize]) -> policies::Result<EncoderInput> {
        Err(policies::PolicyError::Config("a state-only policy reads no frames".into()))
    }
}

/// Proprioception, then the object's position and its yaw as (cos 2yaw, sin 2yaw): a parallel
/// gripper's grasp repeats every half turn.
fn privileged_state(env: &Env, proprio: [f64; 5]) -> Result<Vec<f32>> {
    let ([x, y, z], yaw) = env.object_frame()?;
    Ok(proprio.into_iter().chain([x, y, z, (2.0 * yaw).cos(), (2.0 * yaw).sin()]).map(|v| v as f32).collect())
}

fn main() -> Result<()> {
    let args = Args::parse();
    let targets = if args.delta { ActionTargets::Delta } else { ActionTargets::Absolute };
    let mut env = Env::new(SimConfig { render: false, ..SimConfig::default() })?;

    let (mut episodes, mut states, mut actions) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..args.demos {
        let seed = episode_seed(SeedDomain::Demo, 0, args.object, i);
        let demo = sim::demo::record_demo(&mut env, Task::Grasp, args.object, DemoStyle::Teleop, seed)?;
        // Replayed to read the object's pose at every recorded frame (the replay is exact).
        let mut observation = env.reset(Task::Grasp, args.object, Embodiment::Robot, seed)?;
        let start = env.ee_target()?;
        let mut recorded = Vec::new();
        episodes.push((states.len(), demo.frames.len()));
        for frame in &demo.frames {
            let action = frame.action.context("a teleop frame without its action")?;
            states.push(privileged_state(&env, observation.proprio.to_array())?);
            recorded.push(action.to_array());
            observation = env.step(&action)?.0;
        }
        actions.extend(targets.encode(start, &recorded).into_iter().map(|a| a.map(|v| v as f32).to_vec()));
    }
    let data = Demos { episodes, proprio: states, actions, tasks: vec![0; args.demos as usize], frames: &NoFrames };
    let stats = data.stats(TactileNorm { mean: vec![], std: vec![] })?;
    let small = PolicyConfig::small(stats.proprio.min.len(), ActionSpec::DIM);
    let policy = if args.wide {
        PolicyConfig { unet_down_dims: vec![64, 128, 256], step_embed_dim: 64, ..small }
    } else {
        small
    };
    let config = TrainConfig {
        policy,
        encoder: EncoderSetup::StateOnly,
        stats,
        action_targets: targets,
        image_size: (1, 1),
        encoder_weights: None,
        steps: args.steps,
        batch_size: args.batch,
        optimizer: AdamWConfig { lr: args.lr, ..Default::default() },
        warmup_steps: (args.steps / 20).min(500),
        seed: scenarios::run_seed(SeedDomain::Train, 0),
        checkpoint_every: args.steps.div_ceil(4),
    };
    let bar = indicatif::ProgressBar::new(args.steps);
    train_policy(&config, &data, None, &args.out, |row| {
        bar.set_position(row.step);
        bar.set_message(format!("loss {:.4}", row.loss));
    })?;
    bar.finish_and_clear();

    let mut runner = PolicyRunner::load(&args.out.join("policy.safetensors"))?;
    let mut error = [0f32; ActionSpec::DIM];
    for &(start, len) in &data.episodes {
        runner.reset(0, 0)?;
        for frame in start..start + len {
            let predicted = runner.act(None, &data.proprio[frame])?;
            for (e, (p, t)) in error.iter_mut().zip(predicted.iter().zip(&data.actions[frame])) {
                *e += (p - t).abs() / data.proprio.len() as f32;
            }
        }
    }
    println!(
        "fit on the training demos, mean |error| per component (dx|x, dy|y, dz|z, dyaw|yaw, gripper): {error:.4?}"
    );

    let mut successes = 0;
    for trial in 0..args.trials {
        let seed = episode_seed(SeedDomain::Eval, 0, args.object, trial);
        let mut observation = env.reset(Task::Grasp, args.object, Embodiment::Robot, seed)?;
        runner.reset(0, seed)?;
        let outcome = loop {
            let output = runner.act(None, &privileged_state(&env, observation.proprio.to_array())?)?;
            let output = <[f32; ActionSpec::DIM]>::try_from(output.as_slice())?.map(f64::from);
            let action = Action::from_slice(&targets.decode(output, env.ee_target()?))?;
            let (next, info) = env.step(&action)?;
            observation = next;
            if info.outcome.is_done() {
                break info.outcome;
            }
        };
        println!("trial {trial} (seed {seed}): {outcome:?}");
        successes += u32::from(outcome == Outcome::Success);
    }
    println!("{successes}/{} successes", args.trials);
    Ok(())
}
