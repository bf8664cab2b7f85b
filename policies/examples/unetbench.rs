//! Times a small diffusion-policy training step and one DDIM-10 action chunk.
//! `cargo run --release -p policies --example unetbench`
use candle_core::Device;
use policies::optim::{AdamW, AdamWConfig};
use policies::policy::{DiffusionPolicy, PolicyConfig};
use policies::rng::Rng;
use std::time::Instant;

fn main() -> policies::Result<()> {
    let policy = DiffusionPolicy::new(PolicyConfig::small(69, 5), 0, &Device::Cpu)?;
    let mut opt = AdamW::new(policy.params.clone(), AdamWConfig::default());
    let mut rng = Rng::new(0);
    let b = 64;
    let obs = rng.normal_tensor((b, 2, 69), 0.0, 1.0, &Device::Cpu)?;
    let actions = rng.uniform_tensor((b, 8, 5), -1.0, 1.0, &Device::Cpu)?;
    let tasks = vec![0; b];
    for i in 0..6 {
        let t = Instant::now();
        let cond = policy.condition(&obs, &tasks)?;
        let loss = policy.loss(&cond, &actions, &mut rng)?;
        let t1 = t.elapsed();
        let grads = loss.backward()?;
        let t2 = t.elapsed();
        opt.step(&grads)?;
        policy.update_ema(opt.step_count())?;
        println!("step {i}: fwd {:?} bwd {:?} total {:?}", t1, t2 - t1, t.elapsed());
    }
    let cond = policy.condition(&obs.narrow(0, 0, 1)?, &[0])?;
    let t = Instant::now();
    for _ in 0..5 {
        policy.sample(&cond, None, &mut rng)?;
    }
    println!("ddim-10 chunk: {:?}", t.elapsed() / 5);
    Ok(())
}
