//! `harness demos`: synthesise demonstration datasets, check them, and look at them.

use anyhow::{Context, Result, bail};
use clap::Args;
use datasets::{Dataset, DatasetSpec, DatasetWriter, Frame, Image, Recording};
use indicatif::ProgressBar;
use scenarios::{CameraName, DemoStyle, Object, Outcome, SeedDomain, Task, episode_seed};
use sim::demo::{DemoEpisode, DemoOptions, record_demo_with};
use sim::{Env, RgbImage, SimConfig};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, mpsc};

#[derive(Debug, Args)]
pub struct DemosArgs {
    /// Validate the dataset in DIR and print a summary instead of generating: its structure, then
    /// every image decoded and the statistics recomputed against meta/stats.json.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["style", "out"])]
    check: Option<PathBuf>,
    /// With --check: the structural check only (metadata, schemas, row counts), for huge datasets.
    #[arg(long, requires = "check")]
    fast: bool,
    /// With --check: also write a contact sheet PNG of one episode's three views here.
    #[arg(long, value_name = "FILE", requires = "check")]
    sheet: Option<PathBuf>,
    /// With --sheet: the episode to show.
    #[arg(long, default_value_t = 0)]
    episode: usize,
    /// human (hand, observations only) or teleop (robot, observations and actions).
    #[arg(long, required_unless_present = "check")]
    style: Option<DemoStyle>,
    #[arg(long, default_value = "grasp")]
    task: Task,
    /// `all` (the task's objects) or a comma-separated list.
    #[arg(long, default_value = "all")]
    objects: String,
    /// Successful demonstrations kept per object.
    #[arg(long, default_value_t = 10)]
    per_object: usize,
    /// Base seed; every episode's seed derives from it (demo domain, disjoint from evaluation).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Draw the scenes from the validation domain instead: a held-out set for probes and for
    /// choosing hyperparameters, sharing no scene with any demo dataset or evaluation.
    #[arg(long)]
    validation: bool,
    /// Side of the camera images, in pixels.
    #[arg(long, default_value_t = 64)]
    image_size: usize,
    /// Share of episodes whose first grasp misses (closing a little high or off centre), then
    /// re-opens, re-aligns and grasps again, as real teleoperation does; in [0, 1].
    #[arg(long, default_value_t = DEFAULT_RETRY_SHARE)]
    retry_share: f64,
    /// Episodes per data file (also the granularity of resuming).
    #[arg(long, default_value_t = DEFAULT_EPISODES_PER_FILE)]
    episodes_per_file: usize,
    /// Worker threads (default: all cores). The output does not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Output folder.
    #[arg(long, required_unless_present = "check")]
    out: Option<PathBuf>,
}

/// Episodes per data file by default.
pub const DEFAULT_EPISODES_PER_FILE: usize = 20;

/// The most episodes per object a dataset may hold (the paper uses 1000).
pub const MAX_PER_OBJECT: usize = 1_000_000;

/// The share of demonstrations with a missed first grasp that `harness demos` and the sweep make.
pub const DEFAULT_RETRY_SHARE: f64 = 0.25;

/// Which demonstrations: everything that decides their content (the sweep's cache key).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DemoSet {
    pub style: DemoStyle,
    pub task: Task,
    pub objects: Vec<Object>,
    /// Successful demonstrations kept per object.
    pub per_object: usize,
    /// Base seed of the episodes.
    pub seed: u64,
    /// `Demo`, or `Validation` for a held-out set.
    pub seed_domain: SeedDomain,
    pub image_size: usize,
    /// Share of episodes whose first grasp misses and is retried.
    pub retry_share: f64,
}

/// What `harness demos` makes: validated once, run by [`make`]. The sweep builds one per dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct DemosPlan {
    pub set: DemoSet,
    pub episodes_per_file: usize,
    /// Worker threads; `None` for all cores. The output does not depend on it.
    pub threads: Option<usize>,
    pub out: PathBuf,
}

impl DemosArgs {
    fn plan(&self) -> Result<DemosPlan> {
        let (Some(style), Some(out)) = (self.style, self.out.clone()) else { bail!("--style and --out are required") };
        let objects: Vec<Object> = if self.objects == "all" {
            self.task.objects().to_vec()
        } else {
            self.objects.split(',').map(|o| o.trim().parse::<Object>()).collect::<Result<_, _>>()?
        };
        let set = DemoSet {
            style,
            task: self.task,
            objects,
            per_object: self.per_object,
            seed: self.seed,
            seed_domain: if self.validation { SeedDomain::Validation } else { SeedDomain::Demo },
            image_size: self.image_size,
            retry_share: self.retry_share,
        };
        Ok(DemosPlan { set, episodes_per_file: self.episodes_per_file, threads: self.threads, out })
    }
}

impl DemosPlan {
    /// Refuses any setting out of range, naming its flag, before anything is written.
    pub fn validate(&self) -> Result<()> {
        for (i, &object) in self.set.objects.iter().enumerate() {
            self.set.task.check_object(object)?;
            if self.set.objects[..i].contains(&object) {
                bail!("--objects names {object} twice");
            }
        }
        if self.set.objects.is_empty() {
            bail!("--objects names no object");
        }
        if self.set.per_object == 0 || self.episodes_per_file == 0 {
            bail!("--per-object and --episodes-per-file must be at least 1");
        }
        for (flag, value) in [("--per-object", self.set.per_object), ("--episodes-per-file", self.episodes_per_file)] {
            if value > MAX_PER_OBJECT {
                bail!("{flag} {value} must be at most {MAX_PER_OBJECT}");
            }
        }
        if let Some(threads) = self.threads.filter(|&t| t == 0 || t > crate::MAX_THREADS) {
            bail!("--threads {threads} must be in 1..={}", crate::MAX_THREADS);
        }
        self.sim_config().validate()?;
        DemoOptions { retry_share: self.set.retry_share }.validate().context("--retry-share")?;
        Ok(())
    }

    fn sim_config(&self) -> SimConfig {
        SimConfig { image_width: self.set.image_size, image_height: self.set.image_size, ..SimConfig::default() }
    }
}

pub fn run(args: DemosArgs) -> Result<()> {
    if let Some(dir) = &args.check {
        return check(
            dir,
            args.sheet.as_ref(),
            args.episode,
            if args.fast { Depth::Structure } else { Depth::Content },
        );
    }
    make(&args.plan()?)
}

/// Makes the plan's dataset (resuming one left unfinished), then checks its structure.
pub fn make(plan: &DemosPlan) -> Result<()> {
    plan.validate()?;
    let sim_config = plan.sim_config();
    let options = DemoOptions { retry_share: plan.set.retry_share };
    let spec = DatasetSpec {
        style: plan.set.style,
        task: plan.set.task,
        objects: plan.set.objects.clone(),
        episodes_per_object: plan.set.per_object,
        seed: plan.set.seed,
        seed_domain: plan.set.seed_domain,
        fps: scenarios::CONTROL_HZ as u32,
        image_width: plan.set.image_size,
        image_height: plan.set.image_size,
        cameras: CameraName::ALL.iter().map(|c| c.name().to_owned()).collect(),
        tactile_rows: sim_config.tactile.rows,
        tactile_cols: sim_config.tactile.cols,
        episodes_per_file: plan.episodes_per_file,
        retry_share: plan.set.retry_share,
    };
    let out = &plan.out;
    let _lock = scenarios::FolderLock::acquire(out)?;
    let mut writer = DatasetWriter::open(out, spec.clone())?;
    if writer.is_complete() {
        println!("{} is already complete", out.display());
        return check(out, None, 0, Depth::Structure);
    }
    let threads = plan.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    let total = (plan.set.objects.len() * plan.set.per_object) as u64;
    let bar = crate::progress::bar(total, "demos", "per_sec").with_position(writer.episodes_done() as u64);
    let mut attempts: BTreeMap<Object, u64> = BTreeMap::new();
    for (k, &object) in plan.set.objects.iter().enumerate() {
        let kept_before = writer.episodes_done().saturating_sub(k * plan.set.per_object).min(plan.set.per_object);
        let first_attempt = writer.last_attempt(object).map_or(0, |a| a + 1);
        let needed = plan.set.per_object - kept_before;
        let job = Job {
            config: &sim_config,
            task: plan.set.task,
            object,
            style: plan.set.style,
            options,
            base_seed: plan.set.seed,
            seed_domain: plan.set.seed_domain,
            first: first_attempt,
            needed,
            threads,
        };
        let tried = generate(
            &job,
            |episode, attempt| {
                writer.push(to_recording(&episode), attempt)?;
                bar.inc(1);
                Ok(())
            },
            &bar,
        )?;
        attempts.insert(object, tried);
        bar.set_message(format!("{object}: kept {} of {} attempts", plan.set.per_object, tried));
    }
    writer.finish(&attempts)?;
    bar.finish();
    check(out, None, 0, Depth::Structure)
}

/// The demos of one object still to make.
struct Job<'a> {
    config: &'a SimConfig,
    task: Task,
    object: Object,
    style: DemoStyle,
    options: DemoOptions,
    base_seed: u64,
    seed_domain: SeedDomain,
    /// The first attempt index to run (after a resume, the one after the last recorded).
    first: u64,
    /// Successful episodes still needed.
    needed: usize,
    threads: usize,
}

/// A worker's result: the attempt index and its episode.
type Attempt = (u64, Result<DemoEpisode, sim::SimError>);

/// Runs attempts `first..` of the job's object on its worker threads until `needed` successes
/// were handed to `keep`, in attempt order, whatever the thread count. Returns the number of the
/// attempt after the last one kept (the attempts made, counting those before a resume).
fn generate(job: &Job, mut keep: impl FnMut(DemoEpisode, u64) -> Result<()>, bar: &ProgressBar) -> Result<u64> {
    let Job { config, task, object, style, options, base_seed, seed_domain, first, needed, threads } = *job;
    if needed == 0 {
        return Ok(first);
    }
    let next = Arc::new(AtomicU64::new(first));
    let stop = Arc::new(AtomicU64::new(u64::MAX));
    let (send, receive) = mpsc::sync_channel::<Attempt>(threads * 4);
    std::thread::scope(|scope| -> Result<u64> {
        for _ in 0..threads {
            let (next, stop, send) = (next.clone(), stop.clone(), send.clone());
            scope.spawn(move || {
                let mut env = match Env::new(config.clone()) {
                    Ok(env) => env,
                    Err(e) => return drop(send.send((u64::MAX, Err(e)))),
                };
                loop {
                    let attempt = next.fetch_add(1, Ordering::SeqCst);
                    if attempt >= stop.load(Ordering::SeqCst) {
                        return;
                    }
                    let seed = episode_seed(seed_domain, base_seed, object, attempt);
                    if send.send((attempt, record_demo_with(&mut env, task, object, style, seed, options))).is_err() {
                        return;
                    }
                }
            });
        }
        drop(send);
        let outcome = collect(job, &receive, &stop, &mut keep, bar);
        // Unblock workers waiting to send results nobody will read, so that the scope can end.
        drop(receive);
        outcome
    })
}

/// Takes the workers' results in attempt order, keeping successes until `needed` were kept, then
/// tells the workers to stop.
fn collect(
    job: &Job,
    receive: &mpsc::Receiver<Attempt>,
    stop: &AtomicU64,
    keep: &mut impl FnMut(DemoEpisode, u64) -> Result<()>,
    bar: &ProgressBar,
) -> Result<u64> {
    let Job { object, style, first, needed, .. } = *job;
    // Results arrive out of order; keep them in attempt order.
    let mut waiting: BTreeMap<u64, DemoEpisode> = BTreeMap::new();
    let mut cursor = first;
    let mut kept = 0;
    let mut failed = 0u64;
    for (attempt, result) in receive.iter() {
        let episode = result.with_context(|| format!("{style} demo of the {object}, attempt {attempt}"))?;
        waiting.insert(attempt, episode);
        while let Some(episode) = waiting.remove(&cursor) {
            cursor += 1;
            if episode.outcome == Outcome::Success {
                keep(episode, cursor - 1)?;
                kept += 1;
                if kept == needed {
                    stop.store(0, Ordering::SeqCst);
                    return Ok(cursor);
                }
            } else {
                failed += 1;
                bar.set_message(format!("{object}: {failed} failed attempts"));
            }
        }
    }
    bail!("the workers stopped before {needed} {object} demos were made")
}

fn to_image(image: &RgbImage) -> Image {
    Image { width: image.width, height: image.height, pixels: image.pixels.clone() }
}

fn to_recording(episode: &DemoEpisode) -> Recording {
    let frames = episode
        .frames
        .iter()
        .map(|f| {
            let o = &f.observation;
            let sums = o.tactile.sums();
            Frame {
                images: o.images.iter().map(to_image).collect(),
                tactile: o.tactile.left.iter().chain(&o.tactile.right).map(|&v| v as f32).collect(),
                tactile_sums: [sums[0] as f32, sums[1] as f32],
                state: o.proprio.to_array().map(|v| v as f32),
                environment_state: f.environment_state.map(|v| v as f32),
                action: f.action.map(|a| a.to_array().map(|v| v as f32)),
                phase: f.phase,
            }
        })
        .collect();
    Recording { object: episode.object, seed: episode.seed, frames, retries: episode.retries }
}

/// How deep `--check` looks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Depth {
    /// What opening a dataset checks: metadata, schemas, row counts, finite statistics.
    Structure,
    /// Also every image decoded and the statistics recomputed from the frames.
    Content,
}

fn check(dir: &Path, sheet: Option<&PathBuf>, episode: usize, depth: Depth) -> Result<()> {
    let dataset = Dataset::open(dir)?;
    if depth == Depth::Content {
        let bar = crate::progress::bar(dataset.episodes().len() as u64, "check", "per_sec").with_message("episodes");
        dataset.verify_content(|_| bar.inc(1))?;
        bar.finish_and_clear();
    }
    let spec = dataset.spec();
    println!(
        "{}: {} {} demos, {} episodes, {} frames, {:.1} MB ({:.2} MB per episode), {}x{} images, actions: {}",
        dir.display(),
        spec.style,
        spec.task,
        dataset.episodes().len(),
        dataset.total_frames(),
        dataset.size_bytes() as f64 / 1e6,
        dataset.size_bytes() as f64 / 1e6 / dataset.episodes().len().max(1) as f64,
        spec.image_width,
        spec.image_height,
        if spec.has_actions() { "yes" } else { "no" },
    );
    for object in &spec.objects {
        let frames: usize = dataset.episodes().iter().filter(|e| e.object == *object).map(|e| e.length).sum();
        let y = &dataset.yields()[object.name()];
        println!(
            "  {object:<12} {} episodes, {frames} frames, yield {}/{} = {:.0}%, {} with a retried grasp",
            y["kept"],
            y["kept"],
            y["attempts"],
            100.0 * y["yield"].as_f64().unwrap_or(0.0),
            y["retried"].as_u64().unwrap_or(0)
        );
    }
    println!(
        "  checked: {}",
        match depth {
            Depth::Structure => "structure (metadata, schemas, row counts)",
            Depth::Content => "structure, every image decoded, statistics recomputed",
        }
    );
    if let Some(path) = sheet {
        write_sheet(&dataset, episode, path)?;
        println!("wrote {} (episode {episode}: rows are the views, columns frames)", path.display());
    }
    Ok(())
}

/// Enlargement of the contact sheet's frames, for people.
const SHEET_SCALE: usize = 3;

/// A contact sheet: one row per camera, eight frames spread over the episode, enlarged.
fn write_sheet(dataset: &Dataset, episode: usize, path: &Path) -> Result<()> {
    let frames = dataset.read_episode(episode)?;
    let columns = 8.min(frames.len());
    let picks: Vec<usize> = (0..columns).map(|i| i * (frames.len() - 1) / (columns - 1).max(1)).collect();
    let rows: Vec<RgbImage> = (0..dataset.spec().cameras.len())
        .map(|camera| {
            let views: Vec<RgbImage> = picks
                .iter()
                .map(|&f| {
                    let image = &frames[f].images[camera];
                    RgbImage { width: image.width, height: image.height, pixels: image.pixels.clone() }
                })
                .collect();
            RgbImage::hstack(&views)
        })
        .collect();
    RgbImage::vstack(&rows).upscale(SHEET_SCALE).save_png(path)?;
    Ok(())
}
