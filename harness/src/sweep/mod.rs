//! `harness sweep`: the paper's experiments end to end. Demos, pre-trained encoders and policies
//! are cached by a hash of the config that made them; every finished evaluation cell is written
//! atomically, so a killed sweep started again redoes no finished cell. `--shard I/N` runs a
//! deterministic slice of the cells; `harness aggregate` merges the slices.

pub(crate) mod claims;
pub mod config;
pub(crate) mod grid;
pub(crate) mod latents;
pub(crate) mod plots;
pub mod report;

use crate::choices::EncoderChoice;
use crate::demos::{DEFAULT_EPISODES_PER_FILE, DemosPlan};
use crate::eval::{EvalPlan, Trial, evaluate};
use crate::pretrain::{DEFAULT_CHECKPOINT_EVERY, PretrainPlan};
use crate::train::TrainPlan;
use anyhow::{Context, Result, bail};
use clap::Args;
use config::{Preset, SweepConfig};
use grid::{Artifact, Cell, Plan};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct SweepArgs {
    #[arg(long, value_enum, default_value = "quick")]
    preset: Preset,
    /// A TOML file overriding any field of the preset (it may name its own `preset`).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Results folder (default: a fresh folder under runs/). Run the same command with the
    /// same --out to resume.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Where demos, encoders and policies are cached, by a hash of their config.
    #[arg(long, default_value = "cache")]
    cache: PathBuf,
    /// Run only slice I of N (0-based) of the evaluation cells; merge with `harness aggregate`.
    #[arg(long, value_name = "I/N")]
    shard: Option<Shard>,
}

/// A deterministic slice of the grid: cells whose index is `index` modulo `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (i, n) = s.split_once('/').ok_or_else(|| format!("shard `{s}` is not I/N"))?;
        let index = i.trim().parse().map_err(|_| format!("shard index `{i}` is not a number"))?;
        let count = n.trim().parse().map_err(|_| format!("shard count `{n}` is not a number"))?;
        if count == 0 || index >= count {
            return Err(format!("shard {index}/{count}: the index must be below the count"));
        }
        Ok(Self { index, count })
    }
}

/// One evaluated cell, as written to `cells/<id>.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    pub cell: Cell,
    pub trials: Vec<Trial>,
}

impl CellResult {
    /// Successes out of trials.
    pub fn tally(&self) -> reports::Tally {
        reports::Tally::new(self.trials.iter().filter(|t| t.success).count() as u32, self.trials.len() as u32)
    }
}

/// Wall time of each stage, in seconds, summed over the invocations that ran it.
pub type Timings = BTreeMap<String, f64>;

fn bar(len: u64, stage: &str) -> ProgressBar {
    crate::progress::bar(len, stage, "elapsed")
}

/// Makes one cached artifact unless it is already complete.
fn make(artifact: &Artifact, config: &SweepConfig, cache: &Path, plan: &Plan) -> Result<()> {
    let dir = artifact.dir(cache);
    if artifact.is_complete(cache) {
        return Ok(());
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    scenarios::write_atomically(&dir.join("key.json"), &serde_json::to_vec_pretty(&artifact.key_json())?)?;
    match artifact {
        Artifact::Demos(set) => crate::demos::make(&DemosPlan {
            set: set.clone(),
            episodes_per_file: DEFAULT_EPISODES_PER_FILE,
            threads: Some(config.threads),
            out: dir,
        }),
        Artifact::Encoder(e) => {
            let objective = e.objective.objective();
            crate::pretrain::make(&PretrainPlan {
                method: e.method,
                data: plan.artifact(&e.data)?.dir(cache),
                model: e.model,
                tactile: e.tactile,
                steps: e.steps,
                batch: e.batch,
                lr: e.lr,
                seed: e.seed,
                checkpoint_every: DEFAULT_CHECKPOINT_EVERY,
                objective,
                beta: None,
                latent_action_dim: None,
                frame_offset: None,
                lambda: None,
                queries: None,
                token_skip: e.token_skip,
                out: dir,
            })
        }
        Artifact::Policy(p) => {
            let encoder = match &p.encoder {
                EncoderChoice::Pretrained(id) => EncoderChoice::Pretrained(plan.artifact(id)?.dir(cache)),
                EncoderChoice::None => EncoderChoice::None,
                EncoderChoice::State => EncoderChoice::State,
            };
            let train_plan = TrainPlan {
                data: plan.artifact(&p.data)?.dir(cache),
                demos: p.demos,
                encoder,
                fine_tune: p.fine_tune,
                encoder_lr_scale: p.encoder_lr_scale,
                random_shift: p.random_shift,
                init_weights: None,
                model: p.model,
                tactile: p.tactile,
                action_targets: p.action_targets,
                budget: p.budget,
                validation_episodes: p.validation_episodes,
                patience: p.patience,
                skip_failed_grasps: p.skip_failed_grasps,
                batch: p.batch,
                lr: p.lr,
                seed: p.seed,
                checkpoints: 4,
                out: dir,
            };
            crate::train::make(&train_plan, &format!("train {}", p.label)).map(|_| ())
        }
    }
}

/// Makes `items` on `workers` threads, each running one artifact at a time on a rayon pool of its
/// own, the cores shared out among the workers (one each when there are as many items as cores).
/// The CPU presets' networks are small, so artifacts side by side keep the cores busier than one
/// artifact on all of them. Each artifact's result does not depend on the threads it ran on. After a failure no further
/// artifact is started, and the first error is returned. `finished` hears of each artifact made:
/// its label, how many are made so far and how long it took.
fn make_side_by_side<T: Sync>(
    items: &[T],
    workers: usize,
    bar: &ProgressBar,
    label: impl Fn(&T) -> String + Sync,
    make: impl Fn(&T) -> Result<()> + Sync,
    finished: impl Fn(&str, usize, Duration) + Sync,
) -> Result<()> {
    let next = AtomicUsize::new(0);
    let made = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let workers = workers.clamp(1, items.len().max(1));
    crate::workers::on_own_pools(workers, |_| -> Result<()> {
        while !failed.load(Ordering::SeqCst) {
            let Some(artifact) = items.get(next.fetch_add(1, Ordering::SeqCst)) else { break };
            let name = label(artifact);
            bar.set_message(name.clone());
            let started = Instant::now();
            if let Err(error) = make(artifact) {
                failed.store(true, Ordering::SeqCst);
                return Err(error);
            }
            finished(&name, made.fetch_add(1, Ordering::SeqCst) + 1, started.elapsed());
            bar.inc(1);
        }
        Ok(())
    })?;
    Ok(())
}

/// What the progress lines call `artifact`: its label, and for an encoder the demos it learns from.
fn describe(artifact: &Artifact, plan: &Plan) -> String {
    match artifact {
        Artifact::Encoder(e) => match plan.artifact(&e.data) {
            Ok(data) => format!("{} on {}", artifact.label(), data.label()),
            Err(_) => artifact.label(),
        },
        _ => artifact.label(),
    }
}

/// Prints `line` above the progress bars, or alone where they are hidden (off a terminal, as in a
/// CI log), so that a long stage says what it has finished either way.
fn say(bar: &ProgressBar, line: &str) {
    bar.suspend(|| println!("{line}"));
}

/// How much longer an optimiser step is when the CNNs or the encoder train with the policy than
/// on cached features or state, roughly (docs/sweep.md).
const END_TO_END_STEP_COST: u64 = 5;

/// Orders one stage's items by their expected work, longest first (ties in plan order), so that
/// the last item a worker starts is a short one and the other workers do not wait idle for a long
/// one at the end. The order changes no artifact: each one's result does not depend on when or
/// beside what it was made.
fn longest_first<T>(items: &mut Vec<T>, work: impl Fn(&T) -> Result<u64>) -> Result<()> {
    let mut with_work =
        items.drain(..).map(|item| Ok((std::cmp::Reverse(work(&item)?), item))).collect::<Result<Vec<_>>>()?;
    with_work.sort_by_key(|(work, _)| *work);
    items.extend(with_work.into_iter().map(|(_, item)| item));
    Ok(())
}

/// The work of making `artifact`, nothing when it is complete: for a policy, in optimiser steps on
/// cached features; for an encoder, in samples; for demos, in episodes (only artifacts of one stage
/// are compared).
fn expected_work(artifact: &Artifact, plan: &Plan, cache: &Path) -> Result<u64> {
    if artifact.is_complete(cache) {
        return Ok(0);
    }
    Ok(match artifact {
        Artifact::Demos(set) => (set.per_object * set.objects.len()) as u64,
        Artifact::Encoder(e) => e.steps * e.batch as u64,
        Artifact::Policy(p) => {
            // The policy trains on the dataset's first `demos` episodes (crate::train).
            let data = plan.artifact(&p.data)?.dir(cache);
            let dataset = datasets::Dataset::open(&data).with_context(|| format!("opening {}", data.display()))?;
            policy_work(p, dataset.episodes().iter().take(p.demos).map(|e| e.length).sum())?
        }
    })
}

/// A policy's optimiser steps on `frames` training frames, weighted by what one step costs.
fn policy_work(policy: &grid::PolicyKey, frames: usize) -> Result<u64> {
    Ok(policy.budget.steps(frames, policy.batch)? * if policy.trains_end_to_end() { END_TO_END_STEP_COST } else { 1 })
}

fn read_cell(path: &Path) -> Option<CellResult> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

/// Runs the plan's stages for the cells of `shard` into `out`.
fn run_sweep(config: &SweepConfig, cache: &Path, out: &Path, shard: Option<Shard>) -> Result<()> {
    let plan = Plan::new(config);
    let cells: Vec<&Cell> = plan
        .cells
        .iter()
        .enumerate()
        .filter(|(i, _)| shard.is_none_or(|s| i % s.count == s.index))
        .map(|(_, c)| c)
        .collect();
    let cells_dir = out.join("cells");
    std::fs::create_dir_all(&cells_dir).with_context(|| format!("creating {}", cells_dir.display()))?;
    let pending: Vec<&Cell> =
        cells.iter().copied().filter(|c| read_cell(&cells_dir.join(c.file_name())).is_none()).collect();
    println!(
        "sweep {:?}: {} cells ({} in this shard, {} to evaluate); results in {}",
        config.preset,
        plan.cells.len(),
        cells.len(),
        pending.len(),
        out.display()
    );
    let mut timings: Timings =
        std::fs::read(out.join("timings.json")).ok().and_then(|b| serde_json::from_slice(&b).ok()).unwrap_or_default();
    let save_timings = |timings: &Timings| -> Result<()> {
        Ok(scenarios::write_atomically(&out.join("timings.json"), &serde_json::to_vec_pretty(timings)?)?)
    };

    // The latent figure and the probe are made once, by the first shard.
    let first_shard = shard.is_none_or(|s| s.index == 0);
    let latent_encoder = plan.latent_encoder().filter(|_| !out.join("latents.png").exists() && first_shard);
    let probe_dir = out.join("probe");
    let probes = plan.probes().filter(|_| !probe_dir.join("probe.json").exists() && first_shard);
    // The artifacts the pending cells, the latent figure and the probe need, in stage order.
    let mut wanted: Vec<String> = pending.iter().map(|c| plan.policy_of(c)).collect();
    wanted.extend(latent_encoder.clone());
    if let Some(probes) = probes {
        wanted.push(probes.data.clone());
        wanted.extend(probes.encoders.iter().chain(&probes.policies).map(|(_, id)| id.clone()));
    }
    let mut needed: Vec<&Artifact> = Vec::new();
    for id in &wanted {
        for artifact in plan.lineage(id)? {
            if !needed.contains(&artifact) {
                needed.push(artifact);
            }
        }
    }
    for (stage, kind) in [("demos", 0), ("pretrain", 1), ("train", 2)] {
        let mut items: Vec<&Artifact> =
            needed.iter().copied().filter(|a| a.stage() == kind && !a.is_complete(cache)).collect();
        if items.is_empty() {
            continue;
        }
        longest_first(&mut items, |a| expected_work(a, &plan, cache))?;
        let started = Instant::now();
        let stage_bar = bar(items.len() as u64, stage);
        // Demo generation spreads over the threads itself; encoders and policies are made side
        // by side instead, one per thread.
        let workers = if kind == 0 { 1 } else { config.threads };
        let total = items.len();
        make_side_by_side(
            &items,
            workers,
            &stage_bar,
            |a| describe(a, &plan),
            |a| make(a, config, cache, &plan),
            |name, made, took| {
                say(&stage_bar, &format!("{stage} {made}/{total}: {name} in {:.0} s", took.as_secs_f64()))
            },
        )?;
        stage_bar.finish_and_clear();
        *timings.entry(stage.to_owned()).or_default() += started.elapsed().as_secs_f64();
        save_timings(&timings)?;
    }

    if let Some(encoder) = &latent_encoder {
        let started = Instant::now();
        let human = plan.artifact(&plan.human_grasp_data())?.dir(cache);
        latents::figure(&plan.artifact(encoder)?.dir(cache), &human, &config.objects, out)?;
        *timings.entry("latents".to_owned()).or_default() += started.elapsed().as_secs_f64();
        save_timings(&timings)?;
    }

    if let Some(probes) = probes {
        use crate::probe::FeatureSource;
        let started = Instant::now();
        let dir = |id: &String| plan.artifact(id).map(|a| a.dir(cache));
        let mut learned = Vec::new();
        for (name, id) in &probes.encoders {
            learned.push(FeatureSource::Encoder { name: name.clone(), path: dir(id)? });
        }
        for (name, id) in &probes.policies {
            learned.push(FeatureSource::Policy { name: name.clone(), path: dir(id)? });
        }
        let mut sources = vec![FeatureSource::Pixels { components: crate::probe::PIXEL_COMPONENTS }];
        sources.extend(crate::probe::random_like_first_encoder(&learned)?);
        sources.extend(learned);
        crate::probe::probe_into(&dir(&probes.data)?, sources, config.probe_test_episodes(), &probe_dir)?;
        *timings.entry("probe".to_owned()).or_default() += started.elapsed().as_secs_f64();
        save_timings(&timings)?;
    }

    if !pending.is_empty() {
        let started = Instant::now();
        let total_trials = pending.len() as u64 * config.trials;
        let eval_bar = bar(total_trials, "eval");
        for (done, cell) in pending.iter().enumerate() {
            eval_bar.set_message(cell.id());
            let cell_started = Instant::now();
            let policy = plan.artifact(&plan.policy_of(cell))?.dir(cache);
            let eval = EvalPlan {
                policy,
                task: cell.task,
                object: cell.object,
                trials: config.trials,
                seed: config.seed,
                domain: config.evaluation_domain(),
                actions_executed: None,
                gifs: config.gifs_per_cell,
                gif_dir: (config.gifs_per_cell > 0).then(|| out.join("gifs").join(cell.id())),
                traces: 0,
                trace_dir: None,
                threads: config.threads,
            };
            let result = CellResult { cell: (*cell).clone(), trials: evaluate(&eval, &eval_bar)? };
            scenarios::write_atomically(&cells_dir.join(cell.file_name()), &serde_json::to_vec_pretty(&result)?)?;
            let tally = result.tally();
            let (low, high) = tally.wilson95();
            say(
                &eval_bar,
                &format!(
                    "eval {}/{}: {} {}/{} (95% interval {:.1}-{:.1}%) in {:.0} s",
                    done + 1,
                    pending.len(),
                    cell.id(),
                    tally.successes,
                    tally.trials,
                    100.0 * low,
                    100.0 * high,
                    cell_started.elapsed().as_secs_f64()
                ),
            );
        }
        eval_bar.finish_and_clear();
        *timings.entry("eval".to_owned()).or_default() += started.elapsed().as_secs_f64();
        save_timings(&timings)?;
    }
    Ok(())
}

pub fn run(args: SweepArgs) -> Result<()> {
    let config = match &args.config {
        Some(file) => {
            let text = std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
            SweepConfig::from_toml(&text, args.preset).with_context(|| format!("in {}", file.display()))?
        }
        None => SweepConfig::preset(args.preset)?,
    };
    config.validate()?;
    let out = match args.out {
        Some(out) => out,
        None => {
            let stamp = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
            PathBuf::from(format!("runs/{:?}-{stamp}", config.preset).to_lowercase())
        }
    };
    let _lock = scenarios::FolderLock::acquire(&out)?;
    let resolved = toml::to_string(&config)?;
    let config_path = out.join("config.toml");
    if let Ok(previous) = std::fs::read_to_string(&config_path)
        && previous != resolved
    {
        bail!("{} holds results of another config ({}); use a fresh --out", out.display(), config_path.display());
    }
    // A folder's cells, probe and figures come from one build: resuming with changed code would
    // mix two builds' results under one report.
    let code_path = out.join(report::CODE_FILE);
    match std::fs::read_to_string(&code_path) {
        Ok(previous) if previous != report::code() => bail!(
            "{} holds results of other code ({}: {}; this build: {}); use a fresh --out, or the build that made them",
            out.display(),
            report::CODE_FILE,
            previous.trim(),
            report::code().trim()
        ),
        Err(_) if config_path.exists() => bail!(
            "{} holds results of a build that did not record itself (no {}); use a fresh --out",
            out.display(),
            report::CODE_FILE
        ),
        _ => {}
    }
    scenarios::write_atomically(&code_path, report::code().as_bytes())?;
    scenarios::write_atomically(&config_path, resolved.as_bytes())?;
    let started = Instant::now();
    run_sweep(&config, &args.cache, &out, args.shard)?;
    if args.shard.is_none() {
        report::write(std::slice::from_ref(&out), &out)?;
        println!("sweep done in {:.0} s: {}/report.md", started.elapsed().as_secs_f64(), out.display());
    } else {
        println!("shard done in {:.0} s; merge the shards with `harness aggregate`", started.elapsed().as_secs_f64());
    }
    Ok(())
}

/// `harness aggregate DIR... --out DIR`.
#[derive(Debug, Args)]
pub struct AggregateArgs {
    /// Result folders of the shards (each made by `harness sweep --shard I/N` with one config).
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    #[arg(long)]
    out: PathBuf,
}

pub fn aggregate(args: AggregateArgs) -> Result<()> {
    report::write(&args.dirs, &args.out)?;
    println!("wrote {}/report.md", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[test]
    fn side_by_side_makes_every_item_once_and_stops_starting_items_after_a_failure() {
        let items: Vec<u32> = (0..9).collect();
        let made = Mutex::new(Vec::new());
        let told = Mutex::new(Vec::new());
        let bar = ProgressBar::hidden();
        make_side_by_side(
            &items,
            2,
            &bar,
            |i| i.to_string(),
            |&i| {
                // Each item runs on a rayon pool of one thread.
                assert_eq!(rayon::current_num_threads(), 1);
                made.lock().map_err(|_| anyhow::anyhow!("poisoned"))?.push(i);
                Ok(())
            },
            |name, count, _| told.lock().expect("lock").push((name.to_owned(), count)),
        )
        .expect("all made");
        let mut made = made.into_inner().expect("lock");
        made.sort();
        assert_eq!(made, items);
        assert_eq!(bar.position(), 9);
        // Each item is told of once, and the counts run 1 to 9 whichever worker finished first.
        let mut told = told.into_inner().expect("lock");
        told.sort_by_key(|&(_, count)| count);
        assert_eq!(told.iter().map(|&(_, count)| count).collect::<Vec<_>>(), (1..=9).collect::<Vec<_>>());
        let mut told_items: Vec<String> = told.into_iter().map(|(name, _)| name).collect();
        told_items.sort();
        assert_eq!(told_items, items.iter().map(u32::to_string).collect::<Vec<_>>());

        let started = Mutex::new(Vec::new());
        let finished = Mutex::new(Vec::new());
        let error = make_side_by_side(
            &items,
            1,
            &ProgressBar::hidden(),
            |i| i.to_string(),
            |&i| {
                started.lock().map_err(|_| anyhow::anyhow!("poisoned"))?.push(i);
                if i == 3 { bail!("item {i} failed") } else { Ok(()) }
            },
            |name, _, _| finished.lock().expect("lock").push(name.to_owned()),
        )
        .expect_err("a failure");
        assert_eq!(error.to_string(), "item 3 failed");
        assert_eq!(started.into_inner().expect("lock"), vec![0, 1, 2, 3]);
        assert_eq!(finished.into_inner().expect("lock"), ["0", "1", "2"], "a failed item is not told of as made");
    }

    #[test]
    fn a_stage_starts_its_longest_work_first_and_keeps_the_plan_order_between_equals() {
        let mut items = vec![("a", 3), ("b", 7), ("c", 3), ("d", 0), ("e", 9)];
        longest_first(&mut items, |&(_, work)| Ok(work)).expect("ordered");
        assert_eq!(items.iter().map(|(name, _)| *name).collect::<String>(), "ebacd");
        let failed =
            longest_first(&mut items, |&(name, _)| if name == "c" { bail!("no work for {name}") } else { Ok(1) });
        assert_eq!(failed.expect_err("the error comes back").to_string(), "no work for c");
    }

    #[test]
    fn an_end_to_end_step_weighs_more_than_a_step_on_cached_features() {
        let quick = SweepConfig::preset(Preset::Quick).expect("quick");
        let work = |config: &SweepConfig, cell: &str, frames: usize| -> u64 {
            let plan = Plan::new(config);
            let cell = plan.cells.iter().find(|c| c.id() == cell).expect("the cell is planned");
            match plan.artifact(&plan.policy_of(cell)) {
                Ok(Artifact::Policy(p)) => policy_work(p, frames).expect("work"),
                other => panic!("not a policy: {other:?}"),
            }
        };
        // 300 epochs of 1742 frames at batch 64 are 8166 steps: the oracle trains them all, the
        // end-to-end DP baseline and fine-tuned JIF stop at their cap of 6000, each step dearer.
        assert_eq!(work(&quick, "dp_state-notouch-grasp-eggplant-50", 1742), 8166);
        assert_eq!(work(&quick, "dp-notouch-grasp-eggplant-50", 1742), 6000 * END_TO_END_STEP_COST);
        assert_eq!(work(&quick, "dp_jif-notouch-grasp-eggplant-50", 1742), 6000 * END_TO_END_STEP_COST);
        assert_eq!(work(&quick, "dp-notouch-grasp-eggplant-10", 348), 1632 * END_TO_END_STEP_COST);
        let frozen = SweepConfig { encoder_training: crate::choices::EncoderTraining::Frozen, ..quick };
        assert_eq!(work(&frozen, "dp_jif-notouch-grasp-eggplant-50", 1742), 8166);
    }
}
