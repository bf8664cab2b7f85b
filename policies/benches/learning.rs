//! Learning-stack timings, compared with the same networks in JAX by `scripts/bench_learning.sh`
//! (threads pinned equal on both sides). Prints one `name ms` line per measure:
//!
//! - `cnn_step`: the reference, a 4-layer stride-2 CNN (32-64-128-128 channels) on
//!   64 x 64 x 3 images, batch 64, one AdamW step;
//! - `policy_step`: one training step of the small diffusion policy (U-Net 32-64-128, K = 16,
//!   H = 2, 69 observation features), batch 64;
//! - `ddim10_chunk`: DDIM with 10 steps for one action chunk, batch 1;
//! - `jif_step`: one JIF pre-training step of the small ViTacT on 32 x 32 images, batch 16 (its
//!   parameter count is printed as a comment line; the JAX twin prints its own).
//!
//! The measures run on one of rayon's threads, as the harness runs its commands; run them with
//! `CANDLE_NUM_THREADS=1`, as every harness command restarts itself (scripts/bench_learning.sh does).
//!
//! `cargo bench -p policies --bench learning [NAME...]` runs the measures whose names contain a
//! NAME (all of them without one), e.g. `cnn` for a profile of the CNN step alone.
//!
//! With `LEARNING_BENCH_SERVE=1` it sets every measure up once, runs its warm-up calls, prints
//! `ready`, then answers each line `NAME RUNS` on standard input with `NAME MS`, the median of
//! RUNS calls. scripts/bench_learning.sh keeps it and the JAX twin running side by side this way
//! and asks them in turn, so that the two sides of every ratio are timed seconds apart.

use candle_core::{D, Device, Module, Tensor};
use policies::models::encoder::{EncoderConfig, EncoderInput};
use policies::models::jif::{Jif, JifConfig};
use policies::models::policy::{DiffusionPolicy, PolicyConfig};
use policies::nn::Conv2d;
use policies::params::Params;
use policies::rng::Rng;
use policies::training::optim::{AdamW, AdamWConfig};
use std::time::Instant;

/// The harness binary's allocator, so that the timings are the ones training sees.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// One measure: its name, its warm-up and timed calls when run once, and the call itself.
struct Measure {
    name: &'static str,
    warmup: usize,
    runs: usize,
    call: Box<dyn FnMut() -> policies::Result<()>>,
}

impl Measure {
    fn new(
        name: &'static str,
        (warmup, runs): (usize, usize),
        call: impl FnMut() -> policies::Result<()> + 'static,
    ) -> Self {
        Self { name, warmup, runs, call: Box::new(call) }
    }

    fn warm_up(&mut self) -> policies::Result<()> {
        (0..self.warmup).try_for_each(|_| (self.call)())
    }

    /// Median milliseconds of `runs` calls.
    fn median_ms(&mut self, runs: usize) -> policies::Result<f64> {
        let runs = runs.max(1);
        let mut samples = Vec::with_capacity(runs);
        for _ in 0..runs {
            let start = Instant::now();
            (self.call)()?;
            samples.push(start.elapsed().as_secs_f64() * 1000.0);
        }
        samples.sort_by(f64::total_cmp);
        Ok(samples[runs / 2])
    }
}

struct Cnn {
    convs: Vec<Conv2d>,
    head: candle_nn::Linear,
}

impl Cnn {
    fn new(vb: candle_nn::VarBuilder) -> policies::Result<Self> {
        let channels = [3, 32, 64, 128, 128];
        let convs = channels
            .windows(2)
            .enumerate()
            .map(|(i, w)| Ok(Conv2d::new(w[0], w[1], 3, 2, 1, vb.pp(format!("conv{i}")))?.with_relu()))
            .collect::<candle_core::Result<_>>()?;
        Ok(Self { convs, head: candle_nn::linear(128, 10, vb.pp("head"))? })
    }

    fn forward(&self, x: &Tensor) -> policies::Result<Tensor> {
        let mut x = x.clone();
        for conv in &self.convs {
            x = conv.forward(&x)?;
        }
        Ok(self.head.forward(&x.mean(D::Minus1)?.mean(D::Minus1)?)?)
    }
}

fn cnn_step(dev: &Device) -> policies::Result<Measure> {
    let mut rng = Rng::new(0);
    let params = Params::new(0, dev);
    let cnn = Cnn::new(params.var_builder())?;
    let mut optimizer = AdamW::new(params.clone(), AdamWConfig { lr: 1e-3, ..Default::default() });
    let images = rng.uniform_tensor((64, 3, 64, 64), 0.0, 1.0, dev)?;
    let targets = rng.normal_tensor((64, 10), 0.0, 1.0, dev)?;
    Ok(Measure::new("cnn_step", (2, 7), move || {
        let loss = (cnn.forward(&images)? - &targets)?.sqr()?.mean_all()?;
        optimizer.step(&loss.backward()?)?;
        Ok(())
    }))
}

/// The small diffusion policy, its optimizer and a batch of 64 observations and action chunks.
fn policy(dev: &Device) -> policies::Result<(DiffusionPolicy, AdamW, Tensor, Tensor, Rng)> {
    let mut rng = Rng::new(1);
    let policy = DiffusionPolicy::new(PolicyConfig::small(69, 5), 0, dev)?;
    let optimizer = AdamW::new(policy.params.clone(), AdamWConfig::default());
    let obs = rng.normal_tensor((64, 2, 69), 0.0, 1.0, dev)?;
    let actions = rng.uniform_tensor((64, 16, 5), -1.0, 1.0, dev)?;
    Ok((policy, optimizer, obs, actions, rng))
}

fn policy_step(dev: &Device) -> policies::Result<Measure> {
    let (policy, mut optimizer, obs, actions, mut rng) = policy(dev)?;
    let tasks = vec![0; 64];
    Ok(Measure::new("policy_step", (2, 9), move || {
        let loss = policy.loss(&policy.condition(&obs, &tasks)?, &actions, &mut rng)?;
        optimizer.step(&loss.backward()?)?;
        Ok(())
    }))
}

fn ddim10_chunk(dev: &Device) -> policies::Result<Measure> {
    let (policy, _, obs, _, mut rng) = policy(dev)?;
    let cond = policy.condition(&obs.narrow(0, 0, 1)?, &[0])?;
    Ok(Measure::new("ddim10_chunk", (3, 21), move || policy.sample(&cond, None, &mut rng).map(|_| ())))
}

fn jif_step(dev: &Device) -> policies::Result<Measure> {
    let mut rng = Rng::new(2);
    let config = JifConfig { encoder: EncoderConfig::small(), ..JifConfig::default() };
    let jif = Jif::new(config.clone(), 0, dev)?;
    let mut optimizer = AdamW::new(jif.student_params.clone(), AdamWConfig { lr: 3e-4, ..Default::default() });
    let mut input = || -> policies::Result<EncoderInput> {
        Ok(EncoderInput {
            images: rng.uniform_tensor((16, 3, 3, 32, 32), 0.0, 1.0, dev)?,
            tactile: Some(rng.normal_tensor((16, 2, 16), 0.0, 1.0, dev)?),
        })
    };
    let (now, later) = (input()?, input()?);
    // The JAX twin prints the same count: the networks match in size.
    let count: usize = jif.student_params.tensors()?.values().map(|t| t.elem_count()).sum();
    println!("# jif parameters {count}");
    let mut step_rng = Rng::new(3);
    Ok(Measure::new("jif_step", (1, 5), move || {
        let loss = jif.student.loss(&config, &jif.teacher, &now, &later, &mut step_rng)?.total;
        optimizer.step(&loss.backward()?)?;
        jif.update_teacher(optimizer.step_count(), 1000)?;
        Ok(())
    }))
}

/// Sets a measure up: its models, optimizer and inputs, moved into its call.
type Build = fn(&Device) -> policies::Result<Measure>;

/// A bench's failure: a measure's, or a bad request in serve mode.
type BenchResult = Result<(), Box<dyn std::error::Error + Send + Sync>>;

fn main() -> BenchResult {
    // cargo passes `--bench`; every other argument selects measures.
    let names: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    // The harness's settings, so that the timings are the ones training sees.
    policies::tune_matrix_products();
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // The harness restarts itself to set it (see its `main`); scripts/bench_learning.sh sets it.
        eprintln!(
            "# RAYON_NUM_THREADS is unset: candle counts the cores before every matrix product, as it never does in the harness"
        );
    }
    let wanted = |measure: &str| names.is_empty() || names.iter().any(|n| measure.contains(n.as_str()));
    let serve = std::env::var_os("LEARNING_BENCH_SERVE").is_some_and(|v| v == "1");
    // On one of rayon's threads, as the harness runs its commands (see its `main`).
    rayon::scope(|_| run(&wanted, serve))
}

fn run(wanted: &(impl Fn(&str) -> bool + Sync), serve: bool) -> BenchResult {
    let dev = Device::Cpu;
    let builders: [(&str, Build); 4] =
        [("cnn_step", cnn_step), ("policy_step", policy_step), ("ddim10_chunk", ddim10_chunk), ("jif_step", jif_step)];
    let mut measures = Vec::new();
    for (name, build) in builders.into_iter().filter(|(name, _)| wanted(name)) {
        let mut measure = build(&dev)?;
        measure.warm_up()?;
        if serve {
            measures.push(measure);
        } else {
            // Timed now and dropped, so that each measure runs alone.
            let runs = measure.runs;
            println!("{name} {:.2}", measure.median_ms(runs)?);
        }
    }
    if serve { serve_requests(&mut measures) } else { Ok(()) }
}

/// Answers `NAME RUNS` lines until standard input ends (see the module's documentation).
fn serve_requests(measures: &mut [Measure]) -> BenchResult {
    use std::io::{BufRead, Write};
    let mut out = std::io::stdout().lock();
    writeln!(out, "ready")?;
    out.flush()?;
    for line in std::io::stdin().lock().lines() {
        let line = line?;
        let mut words = line.split_whitespace();
        let (Some(name), Some(runs)) = (words.next(), words.next().and_then(|r| r.parse().ok())) else {
            return Err(format!("bench request {line:?} is not `NAME RUNS`").into());
        };
        let Some(measure) = measures.iter_mut().find(|m| m.name == name) else {
            return Err(format!("no measure {name} was set up").into());
        };
        writeln!(out, "{name} {:.2}", measure.median_ms(runs)?)?;
        out.flush()?;
    }
    Ok(())
}
