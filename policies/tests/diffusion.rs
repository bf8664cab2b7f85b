//! The diffusion policy learns: a known 2D distribution is sampled back, and one demo is
//! reproduced.
mod common;

use candle_core::{Device, Tensor};
use policies::models::diffusion::ScheduleConfig;
use policies::models::policy::{DiffusionPolicy, PolicyConfig};
use policies::rng::Rng;
use policies::training::optim::{AdamW, AdamWConfig, cosine_lr};

fn tiny_policy(obs_dim: usize, action_dim: usize, horizon: usize, tasks: usize) -> PolicyConfig {
    PolicyConfig {
        obs_horizon: 1,
        action_horizon: horizon,
        actions_executed: horizon,
        obs_dim,
        action_dim,
        tasks,
        unet_down_dims: vec![32, 64],
        kernel_size: 3,
        step_embed_dim: 32,
        schedule: ScheduleConfig::default(),
        ema_power: 0.75,
        ema_max: 0.999,
    }
}

fn train(
    policy: &DiffusionPolicy,
    steps: u64,
    lr: f64,
    mut batch: impl FnMut(&mut Rng) -> (Tensor, Tensor),
    rng: &mut Rng,
) {
    let mut opt = AdamW::new(policy.params.clone(), AdamWConfig { lr, weight_decay: 0.0, ..AdamWConfig::default() });
    for step in 0..steps {
        opt.set_lr(cosine_lr(lr, step, steps, 20));
        let (cond, actions) = batch(rng);
        let loss = policy.loss(&cond, &actions, rng).expect("loss");
        opt.step(&loss.backward().expect("backward")).expect("step");
        policy.update_ema(step + 1).expect("ema");
    }
}

fn mean_std(values: &[f32]) -> (f32, f32) {
    let n = values.len() as f32;
    let mean = values.iter().sum::<f32>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / n;
    (mean, var.sqrt())
}

#[test]
fn a_trained_model_samples_a_known_conditional_2d_distribution() {
    // Task 0: N((0.5, 0.4), 0.1^2); task 1: N((-0.4, -0.3), 0.2^2). Each chunk holds one point
    // repeated over the horizon.
    let means = [[0.5f32, 0.4], [-0.4, -0.3]];
    let stds = [0.1f32, 0.2];
    let policy = DiffusionPolicy::new(tiny_policy(1, 2, 4, 2), 0, &Device::Cpu).expect("policy");
    let mut rng = Rng::new(7);
    let batch = |rng: &mut Rng| {
        let b = 64;
        let tasks: Vec<usize> = (0..b).map(|i| i % 2).collect();
        let mut actions = Vec::with_capacity(b * 4 * 2);
        for &task in &tasks {
            let point =
                [means[task][0] + stds[task] * rng.normal() as f32, means[task][1] + stds[task] * rng.normal() as f32];
            for _ in 0..4 {
                actions.extend_from_slice(&point);
            }
        }
        let obs = Tensor::zeros((b, 1, 1), candle_core::DType::F32, &Device::Cpu).expect("obs");
        let cond = policy.condition(&obs, &tasks).expect("cond");
        (cond, Tensor::from_vec(actions, (b, 4, 2), &Device::Cpu).expect("actions"))
    };
    train(&policy, 600, 3e-3, batch, &mut rng);

    for task in 0..2 {
        let n = 256;
        let obs = Tensor::zeros((n, 1, 1), candle_core::DType::F32, &Device::Cpu).expect("obs");
        let cond = policy.condition(&obs, &vec![task; n]).expect("cond");
        let samples = policy.sample(&cond, None, &mut rng).expect("sample").to_vec3::<f32>().expect("vec");
        for dim in 0..2 {
            let values: Vec<f32> = samples.iter().map(|chunk| chunk[0][dim]).collect();
            let (mean, std) = mean_std(&values);
            eprintln!("task {task} dim {dim}: mean {mean:.3} std {std:.3}");
            assert!((mean - means[task][dim]).abs() < 0.06, "task {task} dim {dim}: mean {mean}");
            assert!((std - stds[task]).abs() < 0.05, "task {task} dim {dim}: std {std}");
        }
    }
}

#[test]
fn a_policy_overfits_one_demo_and_reproduces_its_actions() {
    // A 24-step demo: the observation is the phase of the demo, the actions a smooth curve.
    let steps = 24;
    let horizon = 4;
    let actions: Vec<[f32; 2]> = (0..steps)
        .map(|t| {
            let s = t as f32 / steps as f32;
            [(6.0 * s).sin() * 0.8, (2.0 * s - 1.0) * 0.9]
        })
        .collect();
    let chunk = |t: usize| -> Vec<f32> { (0..horizon).flat_map(|k| actions[(t + k).min(steps - 1)]).collect() };
    // Observation features of the demo's phase, as an encoder's latents would carry it.
    let phase = |t: usize| -> Vec<f32> {
        let s = t as f32 / steps as f32 * std::f32::consts::PI;
        (1..=4).flat_map(|k| [(k as f32 * s).sin(), (k as f32 * s).cos()]).collect()
    };
    // A short EMA, so that the averaged weights keep up with a short, fast run.
    let config = PolicyConfig { ema_max: 0.9, ..tiny_policy(8, 2, horizon, 1) };
    let policy = DiffusionPolicy::new(config, 1, &Device::Cpu).expect("policy");
    let starts: Vec<usize> = (0..steps).collect();
    let make = |ts: &[usize]| {
        let obs: Vec<f32> = ts.iter().flat_map(|&t| phase(t)).collect();
        let obs = Tensor::from_vec(obs, (ts.len(), 1, 8), &Device::Cpu).expect("obs");
        let cond = policy.condition(&obs, &vec![0; ts.len()]).expect("cond");
        let acts: Vec<f32> = ts.iter().flat_map(|&t| chunk(t)).collect();
        (cond, Tensor::from_vec(acts, (ts.len(), horizon, 2), &Device::Cpu).expect("actions"))
    };
    let mut rng = Rng::new(3);
    train(&policy, 800, 3e-3, |_| make(&starts), &mut rng);

    let (cond, expected) = make(&starts);
    let noise = rng.normal_tensor((steps, horizon, 2), 0.0, 1.0, &Device::Cpu).expect("noise");
    let sampled = policy.sample(&cond, Some(noise.clone()), &mut rng).expect("sample");
    let mse = (&sampled - &expected)
        .expect("sub")
        .sqr()
        .expect("sqr")
        .mean_all()
        .expect("mean")
        .to_scalar::<f32>()
        .expect("scalar");
    eprintln!("overfit MSE {mse}");
    assert!(mse < 0.01, "reproduction MSE {mse}");
    let again = policy.sample(&cond, Some(noise), &mut rng).expect("sample");
    assert_eq!(
        sampled.to_vec3::<f32>().expect("a"),
        again.to_vec3::<f32>().expect("b"),
        "given noise, sampling is deterministic"
    );
}
