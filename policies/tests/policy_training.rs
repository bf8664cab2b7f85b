//! Diffusion-policy training: the three encoder set-ups train, resume bit for bit, refuse bad
//! weights and diverging runs, and the saved policy acts in closed loop.
mod common;

use candle_core::{DType, Device, Tensor};
use common::tiny_encoder;
use policies::PolicyError;
use policies::checkpoint;
use policies::encoder::{CnnConfig, EncoderInput, Pooling, ViTacT};
use policies::params::Params;
use policies::policy::PolicyConfig;
use policies::train::{
    BaselineConfig, Demos, EncoderSetup, FrameSource, PolicyRunner, TactileNorm, TrainConfig, sample_window,
    train_policy,
};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::path::Path;

const FRAMES_PER_DEMO: usize = 10;

/// Frame `i` is a grey image of brightness `i / 20` in every view with flat tactile readings;
/// it fails at the `fail_at`-th call when set, like data that goes away mid-run.
struct Grey {
    calls: Cell<usize>,
    fail_at: Option<usize>,
}

impl Grey {
    fn new() -> Self {
        Self { calls: Cell::new(0), fail_at: None }
    }
}

impl FrameSource for Grey {
    fn inputs(&self, frames: &[usize]) -> policies::Result<EncoderInput> {
        self.calls.set(self.calls.get() + 1);
        if Some(self.calls.get()) == self.fail_at {
            return Err(PolicyError::Config("the data went away".into()));
        }
        let size = 3 * 3 * 16 * 16;
        let images: Vec<f32> = frames.iter().flat_map(|&i| std::iter::repeat_n(i as f32 / 20.0, size)).collect();
        let tactile: Vec<f32> = frames.iter().flat_map(|&i| std::iter::repeat_n((i % 3) as f32, 32)).collect();
        Ok(EncoderInput {
            images: Tensor::from_vec(images, (frames.len(), 3, 3, 16, 16), &Device::Cpu)?,
            tactile: Some(Tensor::from_vec(tactile, (frames.len(), 2, 16), &Device::Cpu)?),
        })
    }
}

/// Two demos: the first moves +x with the gripper open, the second -y closing it.
fn demos(frames: &dyn FrameSource) -> Demos<'_> {
    let mut proprio = Vec::new();
    let mut actions = Vec::new();
    for demo in 0..2 {
        for t in 0..FRAMES_PER_DEMO {
            let s = t as f32 / FRAMES_PER_DEMO as f32;
            proprio.push(vec![s, -s, 0.1, 0.0, 0.04]);
            actions.push(if demo == 0 { vec![0.02, 0.0, 0.0, 0.0, 0.0] } else { vec![0.0, -0.02, 0.0, 0.1, 1.0] });
        }
    }
    Demos {
        episodes: vec![(0, FRAMES_PER_DEMO), (FRAMES_PER_DEMO, FRAMES_PER_DEMO)],
        proprio,
        actions,
        tasks: vec![0, 1],
        frames,
    }
}

fn config(encoder: EncoderSetup, frames: &dyn FrameSource) -> TrainConfig {
    let stats = demos(frames).stats(TactileNorm { mean: vec![0.0; 32], std: vec![1.0; 32] }).expect("stats");
    let mut policy = PolicyConfig::small(encoder.feature_dim() + 5, 5);
    policy.action_horizon = 4;
    policy.actions_executed = 2;
    policy.unet_down_dims = vec![16, 32];
    policy.step_embed_dim = 16;
    TrainConfig {
        policy,
        encoder,
        stats,
        action_targets: scenarios::ActionTargets::Delta,
        image_size: (16, 16),
        encoder_weights: None,
        steps: 6,
        batch_size: 4,
        optimizer: policies::optim::AdamWConfig { lr: 1e-3, ..Default::default() },
        warmup_steps: 2,
        seed: 11,
        checkpoint_every: 2,
    }
}

fn baseline() -> EncoderSetup {
    EncoderSetup::Baseline(BaselineConfig {
        views: 3,
        cnn: CnnConfig {
            channels: vec![8, 16],
            stage_strides: vec![2],
            blocks_per_stage: 1,
            pooling: Pooling::SpatialSoftmax { keypoints: 4 },
        },
        feature_dim: 8,
        taxels: 32,
    })
}

fn weights(path: &Path) -> BTreeMap<String, Vec<f32>> {
    let ckpt = checkpoint::load(path, &Device::Cpu).expect("load");
    ckpt.group("policy")
        .expect("policy group")
        .iter()
        .map(|(k, t)| (k.clone(), t.flatten_all().and_then(|t| t.to_vec1()).expect("values")))
        .collect()
}

#[test]
fn windows_pad_with_the_first_frame_and_the_last_action() {
    let mut rng = policies::rng::Rng::new(3);
    let episodes = [(0, 5), (5, 3)];
    for _ in 0..200 {
        let (episode, obs, actions) = sample_window(&episodes, 3, 4, &mut rng);
        let (start, len) = episodes[episode];
        assert_eq!((obs.len(), actions.len()), (3, 4));
        assert!(obs.iter().chain(&actions).all(|&i| i >= start && i < start + len));
        // The newest observation is the first action's frame; both run forward in time.
        assert_eq!(obs[2], actions[0]);
        assert!(obs.windows(2).all(|w| w[1] == w[0] || w[1] == w[0] + 1));
        assert!(actions.windows(2).all(|w| w[1] == w[0] + 1 || w[1] == start + len - 1));
    }
}

#[test]
fn baseline_training_resumes_bit_for_bit_and_the_policy_acts() {
    let tmp = tempfile::tempdir().expect("dir");
    let frames = Grey::new();
    let cfg = config(baseline(), &frames);
    let whole = tmp.path().join("whole");
    let mut rows = Vec::new();
    train_policy(&cfg, &demos(&frames), None, &whole, |r| rows.push(r.loss)).expect("train");
    assert_eq!(rows.len(), 6);
    assert!(rows.iter().all(|l| l.is_finite() && *l > 0.0));
    let log = std::fs::read_to_string(whole.join("losses.csv")).expect("log");
    assert_eq!(log.lines().count(), 7);

    let crashed = tmp.path().join("crashed");
    let failing = Grey { calls: Cell::new(0), fail_at: Some(4) };
    let err = train_policy(&cfg, &demos(&failing), None, &crashed, |_| {}).expect_err("crash");
    assert!(err.to_string().contains("went away"), "{err}");
    assert!(!crashed.join("policy.safetensors").exists());
    train_policy(&cfg, &demos(&frames), None, &crashed, |_| {}).expect("resume");
    assert_eq!(weights(&whole.join("policy.safetensors")), weights(&crashed.join("policy.safetensors")));
    assert_eq!(std::fs::read_to_string(crashed.join("losses.csv")).expect("log"), log);

    let other = TrainConfig { seed: 12, ..cfg.clone() };
    let err = train_policy(&other, &demos(&frames), None, &crashed, |_| {}).expect_err("other config");
    assert!(err.to_string().contains("another config"), "{err}");

    let mut runner = PolicyRunner::load(&whole.join("policy.safetensors")).expect("runner");
    runner.reset(1, 5).expect("reset");
    let input = frames.inputs(&[3]).expect("input");
    let first: Vec<Vec<f32>> =
        (0..3).map(|_| runner.act(Some(&input), &[0.3, -0.3, 0.1, 0.0, 0.04]).expect("act")).collect();
    assert!(first.iter().all(|a| a.len() == 5 && a.iter().all(|v| v.is_finite())));
    runner.reset(1, 5).expect("reset");
    let again: Vec<Vec<f32>> =
        (0..3).map(|_| runner.act(Some(&input), &[0.3, -0.3, 0.1, 0.0, 0.04]).expect("act")).collect();
    assert_eq!(first, again, "one seed, one rollout");
    assert!(runner.act(Some(&input), &[f32::NAN; 5]).is_err());
    assert!(runner.reset(2, 0).is_err(), "only two task labels");
}

#[test]
fn a_frozen_encoder_caches_its_latents_and_needs_all_its_weights() {
    let tmp = tempfile::tempdir().expect("dir");
    let frames = Grey::new();
    let encoder_config = tiny_encoder(true, true);
    let params = Params::new(4, &Device::Cpu);
    ViTacT::new(&encoder_config, params.var_builder()).expect("encoder");
    let encoder_weights = params.tensors().expect("weights");
    let cfg = TrainConfig { steps: 3, ..config(EncoderSetup::Frozen(encoder_config.clone()), &frames) };
    let out = tmp.path().join("frozen");
    train_policy(&cfg, &demos(&frames), Some(&encoder_weights), &out, |_| {}).expect("train");
    let cache = checkpoint::load(&out.join("latents.safetensors"), &Device::Cpu).expect("latents");
    assert_eq!(cache.group("latents").expect("group")["x"].dims(), [2 * FRAMES_PER_DEMO, encoder_config.latent_dim]);
    let mut runner = PolicyRunner::load(&out.join("policy.safetensors")).expect("runner");
    runner.reset(0, 1).expect("reset");
    let action = runner.act(Some(&frames.inputs(&[0]).expect("input")), &[0.0, 0.0, 0.1, 0.0, 0.04]).expect("act");
    assert!(action.iter().all(|v| v.is_finite()));

    let mut partial = encoder_weights.clone();
    let dropped = partial.keys().next().cloned().expect("a weight");
    partial.remove(&dropped);
    let err =
        train_policy(&cfg, &demos(&frames), Some(&partial), &tmp.path().join("partial"), |_| {}).expect_err("partial");
    assert!(err.to_string().contains(&dropped), "{err}");
    let err = train_policy(&cfg, &demos(&frames), None, &tmp.path().join("none"), |_| {}).expect_err("none");
    assert!(err.to_string().contains("pre-trained weights"), "{err}");
}

#[test]
fn init_weights_load_into_every_view_cnn_and_unknown_names_are_refused() {
    let tmp = tempfile::tempdir().expect("dir");
    let frames = Grey::new();
    // A small weights file as a user would bring: the stem of the CNN, in safetensors.
    let file = tmp.path().join("init.safetensors");
    let stem = Tensor::full(0.25f32, (8, 3, 3, 3), &Device::Cpu).expect("stem");
    safetensors::serialize_to_file([("stem.weight", &stem)], None, &file).expect("write");
    let loaded = candle_core::safetensors::load(&file, &Device::Cpu).expect("read").into_iter().collect();
    // A vanishing learning rate, so that the loaded values are still there after one step.
    let cfg = TrainConfig {
        steps: 1,
        optimizer: policies::optim::AdamWConfig { lr: 1e-20, ..Default::default() },
        ..config(baseline(), &frames)
    };
    let out = tmp.path().join("init");
    train_policy(&cfg, &demos(&frames), Some(&loaded), &out, |_| {}).expect("train");
    let trained = weights(&out.join("policy.safetensors"));
    for view in 0..3 {
        let stem = &trained[&format!("obs_encoder.cnn{view}.stem.weight")];
        assert!(stem.iter().all(|v| (v - 0.25).abs() < 1e-6), "view {view}");
    }
    let unknown = BTreeMap::from([(
        "conv1.weight".to_owned(),
        Tensor::zeros((8, 3, 3, 3), DType::F32, &Device::Cpu).expect("t"),
    )]);
    let err = train_policy(&cfg, &demos(&frames), Some(&unknown), &tmp.path().join("bad"), |_| {}).expect_err("bad");
    assert!(err.to_string().contains("conv1.weight"), "{err}");
}

#[test]
fn a_diverging_run_stops_with_an_error_and_keeps_the_last_good_checkpoint() {
    let tmp = tempfile::tempdir().expect("dir");
    let frames = Grey::new();
    let cfg = TrainConfig {
        steps: 50,
        checkpoint_every: 1,
        optimizer: policies::optim::AdamWConfig { lr: 1e30, max_grad_norm: None, ..Default::default() },
        ..config(baseline(), &frames)
    };
    let out = tmp.path().join("diverged");
    let err = train_policy(&cfg, &demos(&frames), None, &out, |_| {}).expect_err("diverges");
    let PolicyError::NonFinite { step, .. } = err else { panic!("expected a non-finite error, got {err}") };
    let ckpt = checkpoint::load(&out.join("checkpoint.safetensors"), &Device::Cpu).expect("last good checkpoint");
    assert_eq!(ckpt.state.step, step, "the checkpoint is the state before the failed step");
    assert!(!out.join("policy.safetensors").exists());
}
