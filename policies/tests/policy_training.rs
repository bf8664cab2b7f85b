//! Diffusion-policy training: the three encoder set-ups train, resume bit for bit, refuse bad
//! weights and diverging runs, and the saved policy acts in closed loop.
mod common;

use candle_core::{DType, Device, Tensor};
use common::tiny_encoder;
use policies::PolicyError;
use policies::models::encoder::{CnnConfig, EncoderConfig, EncoderInput, Pooling, ViTacT};
use policies::models::observation::{BaselineConfig, EncoderSetup, TactileNorm};
use policies::models::policy::PolicyConfig;
use policies::params::Params;
use policies::runner::PolicyRunner;
use policies::training::checkpoint;
use policies::training::policy::{WindowSampler, failed_grasp_frames, window_starts};
use policies::training::validation::ValidationConfig;
use policies::training::{Demos, FrameSource, Schedule, TrainConfig, train_policy};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

const FRAMES_PER_DEMO: usize = 10;

/// Frame `i` is a grey image of brightness `i / 20` in every view with flat tactile readings;
/// it fails at the `fail_at`-th call when set, like data that goes away mid-run.
struct Grey {
    calls: AtomicUsize,
    fail_at: Option<usize>,
}

impl Grey {
    fn new() -> Self {
        Self { calls: AtomicUsize::new(0), fail_at: None }
    }
}

impl FrameSource for Grey {
    fn inputs(&self, frames: &[usize]) -> policies::Result<EncoderInput> {
        let call = self.calls.fetch_add(1, Ordering::SeqCst) + 1;
        if Some(call) == self.fail_at {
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
        validation: vec![],
        validation_tasks: vec![],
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
        schedule: Schedule { steps: 6, batch_size: 4, warmup_steps: 2, seed: 11, checkpoint_every: 2 },
        optimizer: policies::training::optim::AdamWConfig { lr: 1e-3, ..Default::default() },
        validation: ValidationConfig { every: 2, windows: 8, ..ValidationConfig::default() },
        skip_failed_grasps: true,
        encoder_lr_scale: 1.0,
        random_shift: 0,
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
    let windows = WindowSampler::new(&episodes, vec![(0..5).collect(), (0..3).collect()], 3, 4).expect("windows");
    for _ in 0..200 {
        let (episode, obs, actions) = windows.sample(&mut rng);
        let (start, len) = episodes[episode];
        assert_eq!((obs.len(), actions.len()), (3, 4));
        assert!(obs.iter().chain(&actions).all(|&i| i >= start && i < start + len));
        // The newest observation is the first action's frame; both run forward in time.
        assert_eq!(obs[2], actions[0]);
        assert!(obs.windows(2).all(|w| w[1] == w[0] || w[1] == w[0] + 1));
        assert!(actions.windows(2).all(|w| w[1] == w[0] + 1 || w[1] == start + len - 1));
    }
}

/// Action rows with the given gripper closures (the other components zero).
fn grips(closures: &[f32]) -> Vec<Vec<f32>> {
    closures.iter().map(|&g| vec![0.0, 0.0, 0.0, 0.0, g]).collect()
}

#[test]
fn a_grasp_let_go_and_tried_again_is_failed_and_the_last_grasp_or_a_release_is_not() {
    // Closes at 2-3, opens, closes again at 6 until the end: the first grasp failed.
    let retried = grips(&[0.0, 0.0, 1.0, 0.8, 0.0, 0.0, 1.0, 1.0]);
    assert_eq!(failed_grasp_frames(&retried), [false, false, true, true, false, false, false, false]);
    // A grasp and then a release (as when a peg is let go in its hole): nothing failed.
    let released = grips(&[0.0, 1.0, 1.0, 1.0, 0.0, 0.0]);
    assert!(failed_grasp_frames(&released).iter().all(|&f| !f));
    // Two misses before the grasp.
    let twice = grips(&[1.0, 0.0, 1.0, 0.0, 1.0]);
    assert_eq!(failed_grasp_frames(&twice), [true, false, true, false, false]);
}

#[test]
fn windows_holding_a_failed_grasp_are_never_sampled_when_skipped() {
    let mut actions = grips(&[0.0; 6]);
    actions.extend(grips(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0]));
    let episodes = [(0, 6), (6, 10)];
    let k = 3;
    let all = window_starts(&episodes, &actions, k, false);
    assert_eq!(all, [(0..6).collect::<Vec<_>>(), (0..10).collect()]);
    let skipped = window_starts(&episodes, &actions, k, true);
    // Frame 3 of the second episode is the failed grasp: windows starting at 1, 2 and 3 hold it.
    assert_eq!(skipped, [(0..6).collect::<Vec<_>>(), vec![0, 4, 5, 6, 7, 8, 9]]);
    let mut rng = policies::rng::Rng::new(5);
    let windows = WindowSampler::new(&episodes, skipped, 2, k).expect("windows");
    let mut seen = std::collections::BTreeSet::new();
    for _ in 0..500 {
        let (_, _, window) = windows.sample(&mut rng);
        assert!(!window.contains(&9), "a window holds the failed grasp: {window:?}");
        seen.insert(window[0]);
    }
    assert_eq!(seen.len(), 6 + 7, "every allowed start is drawn: {seen:?}");
    // Episodes without an allowed start are never drawn; none at all is an error.
    let windows = WindowSampler::new(&episodes, vec![vec![], vec![4]], 2, k).expect("windows");
    assert!((0..50).all(|_| windows.sample(&mut rng).0 == 1));
    let none = WindowSampler::new(&episodes, vec![vec![], vec![]], 2, k);
    assert!(matches!(none, Err(policies::PolicyError::Config(_))), "{none:?}");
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
    let failing = Grey { calls: AtomicUsize::new(0), fail_at: Some(4) };
    let err = train_policy(&cfg, &demos(&failing), None, &crashed, |_| {}).expect_err("crash");
    assert!(err.to_string().contains("went away"), "{err}");
    assert!(!crashed.join("policy.safetensors").exists());
    train_policy(&cfg, &demos(&frames), None, &crashed, |_| {}).expect("resume");
    assert_eq!(weights(&whole.join("policy.safetensors")), weights(&crashed.join("policy.safetensors")));
    assert_eq!(std::fs::read_to_string(crashed.join("losses.csv")).expect("log"), log);

    let other = TrainConfig { schedule: Schedule { seed: 12, ..cfg.schedule }, ..cfg.clone() };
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
    // K = 4 predicted, 2 executed: actions 1 and 3 each start a new chunk, the 5th a third.
    assert_eq!(runner.chunks_sampled(), 2);
    runner.act(Some(&input), &[0.3, -0.3, 0.1, 0.0, 0.04]).expect("act");
    assert_eq!(runner.chunks_sampled(), 2, "the 4th action is the second chunk's second");
    runner.act(Some(&input), &[0.3, -0.3, 0.1, 0.0, 0.04]).expect("act");
    assert_eq!(runner.chunks_sampled(), 3);
    assert!(runner.act(Some(&input), &[f32::NAN; 5]).is_err());
    assert!(runner.reset(2, 0).is_err(), "only two task labels");
}

#[test]
fn a_random_shift_resumes_bit_for_bit_and_is_refused_where_no_encoder_sees_the_images() {
    let tmp = tempfile::tempdir().expect("dir");
    let frames = Grey::new();
    let plain = config(baseline(), &frames);
    let shifted = TrainConfig { random_shift: 2, ..plain.clone() };
    let (whole, unshifted) = (tmp.path().join("whole"), tmp.path().join("unshifted"));
    train_policy(&shifted, &demos(&frames), None, &whole, |_| {}).expect("train");
    train_policy(&plain, &demos(&frames), None, &unshifted, |_| {}).expect("train");
    assert_ne!(weights(&whole.join("policy.safetensors")), weights(&unshifted.join("policy.safetensors")));
    let saved = |dir: &Path| std::fs::read_to_string(dir.join("config.json")).expect("config");
    assert!(saved(&whole).contains("\"random_shift\": 2"), "{}", saved(&whole));
    assert!(!saved(&unshifted).contains("random_shift"), "unshifted configs stay as before the field");

    // The offsets come from the checkpointed stream: a run cut off and resumed draws the same.
    let crashed = tmp.path().join("crashed");
    let failing = Grey { calls: AtomicUsize::new(0), fail_at: Some(4) };
    train_policy(&shifted, &demos(&failing), None, &crashed, |_| {}).expect_err("crash");
    train_policy(&shifted, &demos(&frames), None, &crashed, |_| {}).expect("resume");
    assert_eq!(weights(&whole.join("policy.safetensors")), weights(&crashed.join("policy.safetensors")));

    let (encoder_config, encoder_weights) = pretrained_encoder();
    for setup in [EncoderSetup::Frozen(encoder_config), EncoderSetup::StateOnly] {
        let cfg = TrainConfig { random_shift: 2, ..config(setup, &frames) };
        let err = train_policy(&cfg, &demos(&frames), Some(&encoder_weights), &tmp.path().join("bad"), |_| {})
            .expect_err("no encoder trains on the images");
        assert!(err.to_string().contains("needs an encoder that trains on the images"), "{err}");
    }
    let wide = TrainConfig { random_shift: 5, ..plain };
    let err = train_policy(&wide, &demos(&frames), None, &tmp.path().join("wide"), |_| {}).expect_err("too wide");
    assert!(err.to_string().contains("more than a quarter of the 16-pixel images"), "{err}");
}

/// A tiny ViTacT and its initial weights, standing in for a pre-trained encoder.
fn pretrained_encoder() -> (EncoderConfig, BTreeMap<String, Tensor>) {
    let encoder_config = tiny_encoder(true, true);
    let params = Params::new(4, &Device::Cpu);
    ViTacT::new(&encoder_config, params.var_builder()).expect("encoder");
    (encoder_config, params.tensors().expect("weights"))
}

#[test]
fn a_fine_tuned_encoder_at_a_scaled_rate_moves_less_from_its_pre_trained_weights() {
    let tmp = tempfile::tempdir().expect("dir");
    let frames = Grey::new();
    let (encoder_config, pretrained) = pretrained_encoder();
    let base = config(EncoderSetup::FineTuned(encoder_config.clone()), &frames);
    // How far the trained policy's encoder ended from its pre-trained weights.
    let moved = |scale: f64| -> f64 {
        let cfg = TrainConfig { encoder_lr_scale: scale, ..base.clone() };
        let out = tmp.path().join(format!("scale{scale}"));
        train_policy(&cfg, &demos(&frames), Some(&pretrained), &out, |_| {}).expect("train");
        let trained = weights(&out.join("policy.safetensors"));
        let squares: f64 = pretrained
            .iter()
            .map(|(name, w)| {
                let w: Vec<f32> = w.flatten_all().and_then(|t| t.to_vec1()).expect("values");
                let t = &trained[&format!("obs_encoder.{name}")];
                w.iter().zip(t).map(|(a, b)| f64::from(a - b).powi(2)).sum::<f64>()
            })
            .sum();
        squares.sqrt()
    };
    let (full, scaled) = (moved(1.0), moved(0.1));
    assert!(scaled > 0.0, "the encoder trains at a tenth of the rate too");
    assert!(scaled < 0.3 * full, "a tenth of the rate moves the encoder less: {scaled} against {full}");

    for bad in [0.0, -0.5, 1.5, f64::NAN] {
        let cfg = TrainConfig { encoder_lr_scale: bad, ..base.clone() };
        let err = train_policy(&cfg, &demos(&frames), Some(&pretrained), &tmp.path().join("bad"), |_| {})
            .expect_err("out of range");
        assert!(err.to_string().contains("learning-rate scale"), "{err}");
    }
    let baseline = TrainConfig { encoder_lr_scale: 0.5, ..config(baseline(), &frames) };
    let err = train_policy(&baseline, &demos(&frames), None, &tmp.path().join("dp"), |_| {}).expect_err("no encoder");
    assert!(err.to_string().contains("needs a fine-tuned pre-trained encoder"), "{err}");
}

#[test]
fn a_frozen_encoder_caches_its_latents_and_needs_all_its_weights() {
    let tmp = tempfile::tempdir().expect("dir");
    let frames = Grey::new();
    let (encoder_config, encoder_weights) = pretrained_encoder();
    let base = config(EncoderSetup::Frozen(encoder_config.clone()), &frames);
    let cfg = TrainConfig { schedule: Schedule { steps: 3, ..base.schedule }, ..base };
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
    let base = config(baseline(), &frames);
    let cfg = TrainConfig {
        schedule: Schedule { steps: 1, ..base.schedule },
        optimizer: policies::training::optim::AdamWConfig { lr: 1e-20, ..Default::default() },
        ..base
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
    let base = config(baseline(), &frames);
    let cfg = TrainConfig {
        schedule: Schedule { steps: 50, checkpoint_every: 1, ..base.schedule },
        optimizer: policies::training::optim::AdamWConfig { lr: 1e30, max_grad_norm: None, ..Default::default() },
        ..base
    };
    let out = tmp.path().join("diverged");
    let err = train_policy(&cfg, &demos(&frames), None, &out, |_| {}).expect_err("diverges");
    let PolicyError::NonFinite { step, .. } = err else { panic!("expected a non-finite error, got {err}") };
    let ckpt = checkpoint::load(&out.join("checkpoint.safetensors"), &Device::Cpu).expect("last good checkpoint");
    assert_eq!(ckpt.state.step, step, "the checkpoint is the state before the failed step");
    assert!(!out.join("policy.safetensors").exists());
}

/// The two demos of `demos`, the first trained on and the second held out for validation.
fn split(frames: &dyn FrameSource) -> Demos<'_> {
    let all = demos(frames);
    Demos {
        episodes: vec![all.episodes[0]],
        tasks: vec![0],
        validation: vec![all.episodes[1]],
        validation_tasks: vec![1],
        ..all
    }
}

#[test]
fn validation_scores_held_out_episodes_and_a_plateau_ends_training() {
    let tmp = tempfile::tempdir().expect("dir");
    let frames = Grey::new();
    let mut cfg = config(EncoderSetup::StateOnly, &frames);
    cfg.policy.obs_dim = 5;
    cfg.stats = split(&frames).stats(cfg.stats.tactile.clone()).expect("stats");
    // Statistics come from the training episode alone: the held-out one never moves in y.
    assert_eq!((cfg.stats.action.min[1], cfg.stats.action.max[1]), (0.0, 0.0));

    let mut validated = Vec::new();
    let summary = train_policy(&cfg, &split(&frames), None, &tmp.path().join("full"), |r| {
        validated.extend(r.validation().map(|v| (r.step, v)));
    })
    .expect("train");
    assert_eq!((summary.steps, summary.stopped_early), (6, false), "patience 4 outlasts 3 validations");
    assert_eq!(validated.iter().map(|v| v.0).collect::<Vec<_>>(), vec![2, 4, 6]);
    for (_, v) in &validated {
        assert!(v.loss > 0.0 && v.action_mse > 0.0 && v.position_mm > 0.0 && v.gripper >= 0.0, "{v:?}");
    }
    let log = std::fs::read_to_string(tmp.path().join("full/losses.csv")).expect("log");
    let filled: Vec<usize> = log.lines().skip(1).map(|l| l.split(',').filter(|f| !f.is_empty()).count()).collect();
    assert_eq!(filled, vec![4, 9, 4, 9, 4, 9], "{log}");

    // Nothing counts as better than the first score: training stops at the second validation.
    let strict = TrainConfig {
        validation: ValidationConfig { patience: 1, min_improvement: 0.99, ..cfg.validation },
        ..cfg.clone()
    };
    let out = tmp.path().join("plateau");
    let summary = train_policy(&strict, &split(&frames), None, &out, |_| {}).expect("train");
    assert_eq!((summary.steps, summary.stopped_early), (4, true));
    let stopped = weights(&out.join("policy.safetensors"));
    // Run again, it resumes from the checkpoint, sees the plateau and trains no further.
    let again =
        train_policy(&strict, &split(&frames), None, &out, |_| panic!("no step after the plateau")).expect("resume");
    assert_eq!(again.steps, 4);
    assert_eq!(weights(&out.join("policy.safetensors")), stopped);

    // A validation episode that overlaps a training one is refused.
    let overlapping = Demos { validation: vec![(5, 10)], ..split(&frames) };
    let err = train_policy(&cfg, &overlapping, None, &tmp.path().join("bad"), |_| {}).expect_err("overlap");
    assert!(err.to_string().contains("shares frames with a training episode"), "{err}");
}

#[test]
fn the_two_halves_of_a_batch_give_the_same_policy_on_one_thread_or_two() {
    let tmp = tempfile::tempdir().expect("dir");
    let frames = Grey::new();
    let cfg = config(baseline(), &frames);
    let trained = |threads: usize| {
        let out = tmp.path().join(format!("threads{threads}"));
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
        pool.install(|| train_policy(&cfg, &split(&frames), None, &out, |_| {})).expect("train");
        (weights(&out.join("policy.safetensors")), std::fs::read_to_string(out.join("losses.csv")).expect("log"))
    };
    assert_eq!(trained(1), trained(2));
}
