//! The pre-training loop: outputs, a loss log per step, resume equal to an uninterrupted run,
//! and the saved encoder loads back.
mod common;

use candle_core::Device;
use common::{random_input, tiny_encoder};
use policies::Result;
use policies::models::encoder::EncoderInput;
use policies::models::tcl::TclBatch;
use policies::rng::Rng;
use policies::training::pretrain::{Method, PretrainConfig, PretrainData, load_encoder, pretrain};

/// Random frames: enough to exercise the loop, deterministic from the RNG it is handed.
struct Noise;

impl PretrainData for Noise {
    fn pair_batch(&self, batch: usize, _offset: usize, rng: &mut Rng) -> Result<(EncoderInput, EncoderInput)> {
        Ok((random_input(rng, batch, 16, true), random_input(rng, batch, 16, true)))
    }

    fn triplet_batch(&self, batch: usize, rng: &mut Rng) -> Result<TclBatch> {
        let mut frames = || random_input(rng, batch, 16, true);
        Ok(TclBatch { anchor: frames(), closer: frames(), farther: frames(), other_demo: frames() })
    }
}

/// The same frames, but the run crashes at the `fail_at`-th batch.
struct Crashing {
    calls: std::cell::Cell<usize>,
    fail_at: usize,
}

impl Crashing {
    fn tick(&self) -> Result<()> {
        self.calls.set(self.calls.get() + 1);
        if self.calls.get() == self.fail_at {
            return Err(policies::PolicyError::Config("the data went away".into()));
        }
        Ok(())
    }
}

impl PretrainData for Crashing {
    fn pair_batch(&self, batch: usize, offset: usize, rng: &mut Rng) -> Result<(EncoderInput, EncoderInput)> {
        self.tick()?;
        Noise.pair_batch(batch, offset, rng)
    }

    fn triplet_batch(&self, batch: usize, rng: &mut Rng) -> Result<TclBatch> {
        self.tick()?;
        Noise.triplet_batch(batch, rng)
    }
}

fn config(method: Method) -> PretrainConfig {
    let mut config = PretrainConfig::new(method, tiny_encoder(true, true));
    config.jif.hidden_dim = 32;
    config.schedule.steps = 6;
    config.schedule.batch_size = 4;
    config.schedule.warmup_steps = 2;
    config.schedule.checkpoint_every = 3;
    config
}

#[test]
fn pretraining_writes_its_outputs_and_resumes_bit_for_bit() {
    for method in [Method::Jif, Method::Tcl] {
        let tmp = tempfile::tempdir().expect("dir");
        let straight = tmp.path().join("straight");
        let mut rows = Vec::new();
        pretrain(&config(method), &Noise, &straight, |row| rows.push(*row)).expect("pretrain");
        assert_eq!(rows.iter().map(|r| r.step).collect::<Vec<_>>(), (1..=6).collect::<Vec<_>>());
        assert!(rows.iter().all(|r| r.loss.is_finite() && r.grad_norm > 0.0));
        let log = std::fs::read_to_string(straight.join("losses.csv")).expect("log");
        assert_eq!(log.lines().count(), 7, "a header and one row per step");
        for file in ["config.json", "checkpoint.safetensors", "encoder.safetensors"] {
            assert!(straight.join(file).exists(), "{method:?}: {file}");
        }
        let (encoder_config, encoder, _) =
            load_encoder(&straight.join("encoder.safetensors"), &Device::Cpu).expect("load");
        assert_eq!(encoder_config, tiny_encoder(true, true));
        let x = encoder.forward(&random_input(&mut Rng::new(3), 2, 16, true)).expect("forward");
        assert_eq!(x.dims(), [2, 8]);

        // A run that crashes in step 5 keeps its step-3 checkpoint; started again it resumes there.
        let again = tmp.path().join("again");
        let crashing = Crashing { calls: std::cell::Cell::new(0), fail_at: 5 };
        assert!(pretrain(&config(method), &crashing, &again, |_| {}).is_err());
        let log = std::fs::read_to_string(again.join("losses.csv")).expect("log");
        assert_eq!(log.lines().count(), 4, "the log holds the checkpointed steps");
        let mut resumed_steps = Vec::new();
        pretrain(&config(method), &Noise, &again, |row| resumed_steps.push(row.step)).expect("resume");
        assert_eq!(resumed_steps, vec![4, 5, 6]);
        assert_eq!(std::fs::read_to_string(again.join("losses.csv")).expect("log").lines().count(), 7);
        let tensors = |dir: &std::path::Path| {
            let ckpt =
                policies::training::checkpoint::load(&dir.join("encoder.safetensors"), &Device::Cpu).expect("load");
            ckpt.group("encoder")
                .expect("group")
                .iter()
                .map(|(k, t)| (k.clone(), t.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("v")))
                .collect::<Vec<_>>()
        };
        let (a, b) = (tensors(&straight), tensors(&again));
        let differing: Vec<&String> = a.iter().zip(&b).filter(|(x, y)| x.1 != y.1).map(|(x, _)| &x.0).collect();
        assert!(differing.is_empty(), "{method:?}: the resumed run differs in {differing:?}");
        let base = config(method);
        let other = PretrainConfig { schedule: policies::training::Schedule { steps: 7, ..base.schedule }, ..base };
        let err = pretrain(&other, &Noise, &again, |_| {}).expect_err("another config");
        assert!(err.to_string().contains("another config"), "{err}");
    }
}
