//! Checkpoints round-trip exactly, resuming equals an uninterrupted run bit for bit, and bad files
//! are refused with errors that name them.

use candle_core::{Device, Tensor};
use policies::PolicyError;
use policies::models::diffusion::ScheduleConfig;
use policies::models::policy::{DiffusionPolicy, PolicyConfig};
use policies::rng::Rng;
use policies::training::checkpoint::{self, TrainingState};
use policies::training::optim::{AdamW, AdamWConfig};
use std::collections::BTreeMap;

fn config() -> PolicyConfig {
    PolicyConfig {
        obs_horizon: 2,
        action_horizon: 4,
        actions_executed: 2,
        obs_dim: 3,
        action_dim: 2,
        tasks: 2,
        unet_down_dims: vec![8, 16],
        kernel_size: 3,
        step_embed_dim: 8,
        schedule: ScheduleConfig::default(),
        ema_power: 0.75,
        ema_max: 0.999,
    }
}

struct Run {
    policy: DiffusionPolicy,
    opt: AdamW,
    rng: Rng,
}

impl Run {
    fn new(seed: u64) -> Self {
        let policy = DiffusionPolicy::new(config(), seed, &Device::Cpu).expect("policy");
        let opt = AdamW::new(policy.params.clone(), AdamWConfig { lr: 1e-3, ..AdamWConfig::default() });
        Self { policy, opt, rng: Rng::new(seed + 100) }
    }

    /// Steps whose data, timesteps and noise all come from the run's RNG.
    fn train(&mut self, steps: u64) {
        for _ in 0..steps {
            let obs = self.rng.normal_tensor((4, 2, 3), 0.0, 1.0, &Device::Cpu).expect("obs");
            let cond = self.policy.condition(&obs, &[0, 1, 0, 1]).expect("cond");
            let actions = self.rng.uniform_tensor((4, 4, 2), -1.0, 1.0, &Device::Cpu).expect("actions");
            let loss = self.policy.loss(&cond, &actions, &mut self.rng).expect("loss");
            self.opt.step(&loss.backward().expect("backward")).expect("step");
            self.policy.update_ema(self.opt.step_count()).expect("ema");
        }
    }

    fn save(&self, path: &std::path::Path) {
        let state = TrainingState { step: self.opt.step_count(), rng: self.rng.state() };
        let model = self.policy.params.tensors().expect("model");
        let ema = self.policy.ema_params.tensors().expect("ema");
        let optim = self.opt.state_tensors().expect("optimizer state");
        checkpoint::save(path, &config(), &state, &[("model", &model), ("ema", &ema), ("optim", &optim)])
            .expect("save");
    }

    /// A run with different initial weights that takes everything from the checkpoint.
    fn resume(path: &std::path::Path) -> Self {
        let mut run = Run::new(999);
        let ckpt = checkpoint::load(path, &Device::Cpu).expect("load");
        ckpt.check_config(&config()).expect("same config");
        run.policy.params.load_tensors(ckpt.group("model").expect("model")).expect("model");
        run.policy.ema_params.load_tensors(ckpt.group("ema").expect("ema")).expect("ema");
        run.opt.load_state(ckpt.state.step, &ckpt.optional_group("optim")).expect("optim");
        run.rng = Rng::from_state(ckpt.state.rng);
        run
    }

    fn weights(&self) -> Vec<(String, Vec<u32>)> {
        let bits = |t: &Tensor| {
            t.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("v").iter().map(|x| x.to_bits()).collect()
        };
        let mut all: Vec<_> =
            self.policy.params.tensors().expect("t").iter().map(|(k, t)| (k.clone(), bits(t))).collect();
        all.extend(self.policy.ema_params.tensors().expect("t").iter().map(|(k, t)| (format!("ema.{k}"), bits(t))));
        all
    }
}

#[test]
fn resuming_from_a_checkpoint_equals_an_uninterrupted_run_bit_for_bit() {
    let dir = tempfile::tempdir().expect("dir");
    let path = dir.path().join("policy.safetensors");
    let mut straight = Run::new(0);
    straight.train(12);

    let mut first_half = Run::new(0);
    first_half.train(5);
    first_half.save(&path);
    let mut resumed = Run::resume(&path);
    assert_ne!(Run::new(999).weights(), resumed.weights(), "the checkpoint replaced the fresh weights");
    resumed.train(7);
    assert_eq!(resumed.opt.step_count(), 12);
    assert_eq!(straight.weights(), resumed.weights());
}

#[test]
fn a_loaded_policy_samples_exactly_what_the_saved_one_did() {
    let dir = tempfile::tempdir().expect("dir");
    let path = dir.path().join("nested/policy.safetensors");
    let mut run = Run::new(3);
    run.train(3);
    run.save(&path);
    let obs = Rng::new(1).normal_tensor((2, 2, 3), 0.0, 1.0, &Device::Cpu).expect("obs");
    let noise = Rng::new(2).normal_tensor((2, 4, 2), 0.0, 1.0, &Device::Cpu).expect("noise");
    let sample = |run: &mut Run| {
        let cond = run.policy.condition(&obs, &[0, 1]).expect("cond");
        run.policy.sample(&cond, Some(noise.clone()), &mut run.rng).expect("sample").to_vec3::<f32>().expect("v")
    };
    let before = sample(&mut run);
    assert_eq!(before, sample(&mut Run::resume(&path)));
    let names: Vec<String> = std::fs::read_dir(dir.path().join("nested"))
        .expect("list")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.ends_with(".partial")), "no temporary file is left behind: {names:?}");
}

#[test]
fn bad_checkpoints_are_refused_with_the_file_named() {
    let dir = tempfile::tempdir().expect("dir");
    let good = dir.path().join("good.safetensors");
    Run::new(0).save(&good);
    let bytes = std::fs::read(&good).expect("read");

    let truncated = dir.path().join("truncated.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).expect("write");
    let garbage = dir.path().join("garbage.safetensors");
    std::fs::write(&garbage, b"definitely not a checkpoint").expect("write");
    let foreign = dir.path().join("foreign.safetensors");
    let plain = BTreeMap::from([("w".to_owned(), Tensor::ones(3, candle_core::DType::F32, &Device::Cpu).expect("t"))]);
    candle_core::safetensors::save(&plain.into_iter().collect(), &foreign).expect("save plain");

    // One flipped byte inside the tensor data (the header parses, every tensor loads).
    let flipped = dir.path().join("flipped.safetensors");
    let mut corrupt = bytes.clone();
    let at = corrupt.len() - 7;
    corrupt[at] ^= 0x40;
    std::fs::write(&flipped, &corrupt).expect("write");
    let err = checkpoint::load(&flipped, &Device::Cpu).expect_err("a flipped byte");
    assert!(err.to_string().contains("flipped.safetensors: corrupt tensor bytes (checksum"), "{err}");

    // A checkpoint of an older format: refused with what to do.
    let older = dir.path().join("older.safetensors");
    let metadata = std::collections::HashMap::from([("format".to_owned(), "jif-bench-checkpoint/1".to_owned())]);
    let tensor = Tensor::ones(3, candle_core::DType::F32, &Device::Cpu).expect("t");
    let bytes_of_older = safetensors::serialize([("model/w", &tensor)], Some(metadata)).expect("encode");
    std::fs::write(&older, bytes_of_older).expect("write");
    let err = checkpoint::load(&older, &Device::Cpu).expect_err("older format");
    assert!(err.to_string().contains("written by another version of JIF bench (jif-bench-checkpoint/1"), "{err}");

    for path in [&truncated, &garbage, &foreign, &dir.path().join("missing.safetensors")] {
        let err = checkpoint::load(path, &Device::Cpu).expect_err("bad checkpoint");
        assert!(matches!(&err, PolicyError::Checkpoint { path: p, .. } if p == path), "{err}");
        assert!(err.to_string().contains(path.file_name().and_then(|n| n.to_str()).expect("name")), "{err}");
    }

    let ckpt = checkpoint::load(&good, &Device::Cpu).expect("good");
    let other = PolicyConfig { obs_dim: 4, ..config() };
    let err = ckpt.check_config(&other).expect_err("another config");
    assert!(matches!(err, PolicyError::Checkpoint { .. }));
    // The differing field, one line, not the whole config.
    let expected = format!("differs in\n  `obs_dim`: {} -> 4", config().obs_dim);
    assert!(err.to_string().contains(&expected) && err.to_string().lines().count() == 2, "{err}");
    // Weights of another architecture do not load.
    let wider =
        DiffusionPolicy::new(PolicyConfig { unet_down_dims: vec![16, 32], ..config() }, 0, &Device::Cpu).expect("p");
    assert!(wider.params.load_tensors(ckpt.group("model").expect("model")).is_err());
}
