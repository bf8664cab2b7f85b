//! Learning-stack timings, compared with the same networks in JAX by `scripts/bench_learning.sh`
//! (threads pinned equal on both sides). Prints one `name ms` line per measure:
//!
//! - `cnn_step`: the reference, a 4-layer stride-2 CNN (32-64-128-128 channels) on
//!   64 x 64 x 3 images, batch 64, one AdamW step;
//! - `policy_step`: one training step of the small diffusion policy (U-Net 32-64-128, K = 8,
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

use candle_core::{D, Device, Module, Tensor};
use policies::conv::Conv2d;
use policies::encoder::{EncoderConfig, EncoderInput};
use policies::jif::{Jif, JifConfig};
use policies::optim::{AdamW, AdamWConfig};
use policies::params::Params;
use policies::policy::{DiffusionPolicy, PolicyConfig};
use policies::rng::Rng;
use std::time::Instant;

/// The harness binary's allocator, so that the timings are the ones training sees.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Median milliseconds of `runs` calls after `warmup` calls.
fn time(warmup: usize, runs: usize, mut f: impl FnMut() -> policies::Result<()>) -> policies::Result<f64> {
    for _ in 0..warmup {
        f()?;
    }
    let mut samples = Vec::with_capacity(runs);
    for _ in 0..runs {
        let start = Instant::now();
        f()?;
        samples.push(start.elapsed().as_secs_f64() * 1000.0);
    }
    samples.sort_by(f64::total_cmp);
    Ok(samples[runs / 2])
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

fn cnn_step(dev: &Device) -> policies::Result<()> {
    let mut rng = Rng::new(0);
    let params = Params::new(0, dev);
    let cnn = Cnn::new(params.var_builder())?;
    let mut optimizer = AdamW::new(params.clone(), AdamWConfig { lr: 1e-3, ..Default::default() });
    let images = rng.uniform_tensor((64, 3, 64, 64), 0.0, 1.0, dev)?;
    let targets = rng.normal_tensor((64, 10), 0.0, 1.0, dev)?;
    let ms = time(2, 7, || {
        let loss = (cnn.forward(&images)? - &targets)?.sqr()?.mean_all()?;
        optimizer.step(&loss.backward()?)?;
        Ok(())
    })?;
    println!("cnn_step {ms:.2}");
    Ok(())
}

/// The policy's training step and its DDIM latency (one network for both).
fn policy_step_and_ddim(dev: &Device, ddim: bool) -> policies::Result<()> {
    let mut rng = Rng::new(1);
    let policy = DiffusionPolicy::new(PolicyConfig::small(69, 5), 0, dev)?;
    let mut optimizer = AdamW::new(policy.params.clone(), AdamWConfig::default());
    let obs = rng.normal_tensor((64, 2, 69), 0.0, 1.0, dev)?;
    let actions = rng.uniform_tensor((64, 8, 5), -1.0, 1.0, dev)?;
    let tasks = vec![0; 64];
    let ms = time(2, 9, || {
        let loss = policy.loss(&policy.condition(&obs, &tasks)?, &actions, &mut rng)?;
        optimizer.step(&loss.backward()?)?;
        Ok(())
    })?;
    println!("policy_step {ms:.2}");
    if ddim {
        let cond = policy.condition(&obs.narrow(0, 0, 1)?, &[0])?;
        let ms = time(3, 21, || policy.sample(&cond, None, &mut rng).map(|_| ()))?;
        println!("ddim10_chunk {ms:.2}");
    }
    Ok(())
}

fn jif_step(dev: &Device) -> policies::Result<()> {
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
    let mut step_rng = Rng::new(3);
    let ms = time(1, 5, || {
        let loss = jif.student.loss(&config, &jif.teacher, &now, &later, &mut step_rng)?.total;
        optimizer.step(&loss.backward()?)?;
        jif.update_teacher(optimizer.step_count(), 1000)?;
        Ok(())
    })?;
    println!("jif_step {ms:.2}");
    // The JAX twin prints the same count: the networks match in size.
    let count: usize = jif.student_params.tensors()?.values().map(|t| t.elem_count()).sum();
    println!("# jif parameters {count}");
    Ok(())
}

fn main() -> policies::Result<()> {
    // cargo passes `--bench`; every other argument selects measures.
    let names: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    // The harness's settings, so that the timings are the ones training sees.
    policies::tune_matrix_products();
    let wanted = |measure: &str| names.is_empty() || names.iter().any(|n| measure.contains(n.as_str()));
    // On one of rayon's threads, as the harness runs its commands (see its `main`).
    rayon::scope(|_| run(&wanted))
}

fn run(wanted: &(impl Fn(&str) -> bool + Sync)) -> policies::Result<()> {
    let dev = Device::Cpu;
    if wanted("cnn_step") {
        cnn_step(&dev)?;
    }
    if wanted("policy_step") || wanted("ddim10_chunk") {
        policy_step_and_ddim(&dev, wanted("ddim10_chunk"))?;
    }
    if wanted("jif_step") {
        jif_step(&dev)?;
    }
    Ok(())
}
