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
//! `cargo bench -p policies --bench learning`

use candle_core::{D, Device, Module, Tensor};
use policies::conv::Conv2d;
use policies::encoder::{EncoderConfig, EncoderInput};
use policies::jif::{Jif, JifConfig};
use policies::optim::{AdamW, AdamWConfig};
use policies::params::Params;
use policies::policy::{DiffusionPolicy, PolicyConfig};
use policies::rng::Rng;
use std::time::Instant;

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
            .map(|(i, w)| Conv2d::new(w[0], w[1], 3, 2, 1, vb.pp(format!("conv{i}"))))
            .collect::<candle_core::Result<_>>()?;
        Ok(Self { convs, head: candle_nn::linear(128, 10, vb.pp("head"))? })
    }

    fn forward(&self, x: &Tensor) -> policies::Result<Tensor> {
        let mut x = x.clone();
        for conv in &self.convs {
            x = conv.forward(&x)?.relu()?;
        }
        Ok(self.head.forward(&x.mean(D::Minus1)?.mean(D::Minus1)?)?)
    }
}

fn main() -> policies::Result<()> {
    let dev = Device::Cpu;
    let mut rng = Rng::new(0);

    let params = Params::new(0, &dev);
    let cnn = Cnn::new(params.var_builder())?;
    let mut optimizer = AdamW::new(params.clone(), AdamWConfig { lr: 1e-3, ..Default::default() });
    let images = rng.uniform_tensor((64, 3, 64, 64), 0.0, 1.0, &dev)?;
    let targets = rng.normal_tensor((64, 10), 0.0, 1.0, &dev)?;
    let cnn_step = time(2, 7, || {
        let loss = (cnn.forward(&images)? - &targets)?.sqr()?.mean_all()?;
        optimizer.step(&loss.backward()?)?;
        Ok(())
    })?;
    println!("cnn_step {cnn_step:.2}");

    let policy = DiffusionPolicy::new(PolicyConfig::small(69, 5), 0, &dev)?;
    let mut optimizer = AdamW::new(policy.params.clone(), AdamWConfig::default());
    let obs = rng.normal_tensor((64, 2, 69), 0.0, 1.0, &dev)?;
    let actions = rng.uniform_tensor((64, 8, 5), -1.0, 1.0, &dev)?;
    let tasks = vec![0; 64];
    let mut step_rng = Rng::new(1);
    let policy_step = time(2, 9, || {
        let loss = policy.loss(&policy.condition(&obs, &tasks)?, &actions, &mut step_rng)?;
        optimizer.step(&loss.backward()?)?;
        Ok(())
    })?;
    println!("policy_step {policy_step:.2}");
    let cond = policy.condition(&obs.narrow(0, 0, 1)?, &[0])?;
    let ddim = time(3, 21, || policy.sample(&cond, None, &mut step_rng).map(|_| ()))?;
    println!("ddim10_chunk {ddim:.2}");

    let config = JifConfig { encoder: EncoderConfig::small(), ..JifConfig::default() };
    let jif = Jif::new(config.clone(), 0, &dev)?;
    let mut optimizer = AdamW::new(jif.student_params.clone(), AdamWConfig { lr: 3e-4, ..Default::default() });
    let input = |rng: &mut Rng| -> policies::Result<EncoderInput> {
        Ok(EncoderInput {
            images: rng.uniform_tensor((16, 3, 3, 32, 32), 0.0, 1.0, &dev)?,
            tactile: Some(rng.normal_tensor((16, 2, 16), 0.0, 1.0, &dev)?),
        })
    };
    let (now, later) = (input(&mut rng)?, input(&mut rng)?);
    let jif_step = time(1, 5, || {
        let loss = jif.student.loss(&config, &jif.teacher, &now, &later, &mut step_rng)?.total;
        optimizer.step(&loss.backward()?)?;
        jif.update_teacher(optimizer.step_count(), 1000)?;
        Ok(())
    })?;
    println!("jif_step {jif_step:.2}");
    // The JAX twin prints the same count: the networks match in size.
    let count: usize = jif.student_params.tensors()?.values().map(|t| t.elem_count()).sum();
    println!("# jif parameters {count}");
    Ok(())
}
