//! Tiny models and inputs shared by the learning-stack tests.
#![allow(dead_code)]

use candle_core::{Device, Tensor, Var};
use policies::models::encoder::{CnnConfig, EncoderConfig, EncoderInput, Pooling};
use policies::params::Params;
use policies::rng::Rng;

pub fn tiny_encoder(shared_cnn: bool, tactile: bool) -> EncoderConfig {
    EncoderConfig {
        views: 3,
        shared_cnn,
        cnn: CnnConfig {
            channels: vec![8, 16],
            stage_strides: vec![2],
            blocks_per_stage: 1,
            pooling: Pooling::SpatialSoftmax { keypoints: 4 },
        },
        tactile,
        fingers: 2,
        taxels: 16,
        tactile_channels: [4, 8],
        token_dim: 16,
        heads: 2,
        layers: 1,
        queries: 2,
        latent_dim: 8,
        token_skip: false,
    }
}

pub fn random_input(rng: &mut Rng, batch: usize, size: usize, tactile: bool) -> EncoderInput {
    EncoderInput {
        images: rng.uniform_tensor((batch, 3, 3, size, size), 0.0, 1.0, &Device::Cpu).expect("images"),
        tactile: tactile.then(|| rng.uniform_tensor((batch, 2, 16), 0.0, 1.0, &Device::Cpu).expect("tactile")),
    }
}

/// Every trainable variable receives a finite, non-zero gradient from `loss`.
pub fn assert_every_variable_learns(params: &Params, loss: &Tensor) {
    let grads = loss.backward().expect("backward");
    let vars: Vec<(String, Var)> = params.vars().expect("vars");
    assert!(!vars.is_empty());
    for (name, var) in vars {
        let grad = grads.get(&var).unwrap_or_else(|| panic!("`{name}` receives no gradient"));
        let values = grad.flatten_all().and_then(|g| g.to_vec1::<f32>()).expect("values");
        assert!(values.iter().all(|v| v.is_finite()), "`{name}` has a non-finite gradient");
        assert!(values.iter().any(|v| *v != 0.0), "`{name}` has an all-zero gradient");
    }
}

/// The largest gap between central finite differences of `loss` and its analytic gradient with
/// respect to the first `max_entries` entries of `var`.
pub fn max_gradient_error(var: &Var, max_entries: usize, loss: impl Fn() -> Tensor) -> f64 {
    let grads = loss().backward().expect("backward");
    let analytic = grads.get(var).expect("gradient").flatten_all().and_then(|g| g.to_vec1::<f32>()).expect("grad");
    let original = var.as_tensor().flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("values");
    let mut worst = 0f64;
    for i in 0..original.len().min(max_entries) {
        let at = |delta: f32| {
            let mut v = original.clone();
            v[i] += delta;
            var.set(&Tensor::from_vec(v, var.shape(), &Device::Cpu).expect("t")).expect("set");
            f64::from(loss().to_scalar::<f32>().expect("scalar"))
        };
        let numeric = (at(1e-2) - at(-1e-2)) / 2e-2;
        worst = worst.max((numeric - f64::from(analytic[i])).abs() / (1.0 + numeric.abs()));
    }
    var.set(&Tensor::from_vec(original, var.shape(), &Device::Cpu).expect("t")).expect("restore");
    worst
}
