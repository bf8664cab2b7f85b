//! The JIF bench command line as a library, so that end-to-end tests drive exactly what users run.

mod choices;
mod compare;
mod demos;
mod eval;
mod frames;
mod pretrain;
mod probe;
mod progress;
mod scene;
mod sweep;
mod train;
mod workers;

use clap::{Parser, Subcommand};
use std::ffi::OsString;

/// The most worker threads any command starts: far past the cores of any machine here.
pub const MAX_THREADS: usize = 4096;

#[derive(Debug, Parser)]
#[command(
    name = "harness",
    version,
    about = "JIF bench: simulation-in-the-loop benchmarks for visuo-tactile imitation learning"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Render a scene's three camera views and write its tactile reading.
    Scene(scene::SceneArgs),
    /// Synthesise a demonstration dataset (LeRobot v3), or check one.
    Demos(demos::DemosArgs),
    /// Pre-train the visuo-tactile encoder on demonstrations (JIF or TCL).
    Pretrain(pretrain::PretrainArgs),
    /// Probe what representations keep: linear read-outs of object and gripper pose, phase, rank.
    Probe(probe::ProbeArgs),
    /// Train a diffusion policy on robot demos (frozen or fine-tuned encoder, or the DP baseline).
    Train(train::TrainArgs),
    /// Run a trained policy in closed loop at held-out initial states.
    Eval(eval::EvalArgs),
    /// Run the paper's experiments end to end and write the report (the main command).
    Sweep(sweep::SweepArgs),
    /// Merge the result folders of sharded sweeps into one report.
    Aggregate(sweep::AggregateArgs),
    /// Compare two sweeps cell by cell; fails when a success rate drops significantly (or, with
    /// `--paired`, pair their trials state by state).
    Compare(compare::CompareArgs),
}

/// Parses `args` (the program name first) and runs the command.
pub fn run<I, T>(args: I) -> anyhow::Result<()>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = Cli::try_parse_from(args)?;
    match cli.command {
        Command::Scene(args) => scene::run(args),
        Command::Demos(args) => demos::run(args),
        Command::Pretrain(args) => pretrain::run(args),
        Command::Probe(args) => probe::run(args),
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Aggregate(args) => sweep::aggregate(args),
        Command::Compare(args) => compare::run(args),
    }
}
