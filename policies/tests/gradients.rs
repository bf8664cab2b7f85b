//! Every trainable variable of every model gets a finite, non-zero gradient from its loss: this
//! catches candle ops that silently drop gradients.
mod common;

use candle_core::Device;
use candle_core::Module;

use common::{assert_every_variable_learns, max_gradient_error, random_input, tiny_encoder};
use policies::models::encoder::ViTacT;
use policies::models::jif::{Jif, JifConfig};
use policies::models::tcl::{TclBatch, TclConfig, TclModel};
use policies::models::unet::{ConditionalUnet1d, UnetConfig};
use policies::nn::Conv1d;
use policies::params::Params;
use policies::rng::Rng;

#[test]
fn vitact_encoder_every_variable_learns_with_and_without_tactile() {
    for (shared, tactile) in [(true, true), (false, true), (true, false)] {
        let params = Params::new(0, &Device::Cpu);
        let encoder = ViTacT::new(&tiny_encoder(shared, tactile), params.var_builder()).expect("encoder");
        let mut rng = Rng::new(1);
        let x = encoder.forward(&random_input(&mut rng, 4, 16, tactile)).expect("forward");
        assert_eq!(x.dims(), [4, 8]);
        // A loss that depends on every latent dimension, with varied weights.
        let w = rng.normal_tensor((4, 8), 0.0, 1.0, &Device::Cpu).expect("w");
        assert_every_variable_learns(&params, &(x * w).expect("mul").sum_all().expect("sum"));
    }
}

#[test]
fn jif_every_student_variable_learns_and_the_teacher_gets_none() {
    let config = JifConfig { encoder: tiny_encoder(true, true), hidden_dim: 32, ..JifConfig::default() };
    let jif = Jif::new(config.clone(), 3, &Device::Cpu).expect("jif");
    let mut rng = Rng::new(2);
    let now = random_input(&mut rng, 6, 16, true);
    let later = random_input(&mut rng, 6, 16, true);
    let loss = jif.student.loss(&config, &jif.teacher, &now, &later, &mut rng).expect("loss");
    let grads = loss.total.backward().expect("backward");
    for (name, var) in jif.teacher_params.vars().expect("vars") {
        assert!(grads.get(&var).is_none(), "teacher variable `{name}` must be stop-gradient");
    }
    assert_every_variable_learns(&jif.student_params, &loss.total);
}

#[test]
fn tcl_every_variable_learns() {
    let params = Params::new(0, &Device::Cpu);
    let model = TclModel::new(&TclConfig { encoder: tiny_encoder(true, true) }, params.var_builder()).expect("tcl");
    let mut rng = Rng::new(4);
    let mut frames = || random_input(&mut rng, 4, 16, true);
    let batch = TclBatch { anchor: frames(), closer: frames(), farther: frames(), other_demo: frames() };
    assert_every_variable_learns(&params, &model.loss(&batch).expect("loss"));
}

#[test]
fn unet_every_variable_learns() {
    let params = Params::new(0, &Device::Cpu);
    let config =
        UnetConfig { action_dim: 5, cond_dim: 12, down_dims: vec![16, 32], kernel_size: 5, step_embed_dim: 16 };
    let unet = ConditionalUnet1d::new(&config, params.var_builder()).expect("unet");
    let mut rng = Rng::new(5);
    let sample = rng.normal_tensor((3, 8, 5), 0.0, 1.0, &Device::Cpu).expect("sample");
    let cond = rng.normal_tensor((3, 12), 0.0, 1.0, &Device::Cpu).expect("cond");
    let out = unet.forward(&sample, &[3, 50, 99], &cond).expect("forward");
    assert_eq!(out.dims(), [3, 8, 5]);
    let target = rng.normal_tensor((3, 8, 5), 0.0, 1.0, &Device::Cpu).expect("target");
    let loss = (out - target).expect("sub").sqr().expect("sqr").mean_all().expect("mean");
    assert_every_variable_learns(&params, &loss);
    assert!(unet.forward(&sample.narrow(1, 0, 7).expect("narrow"), &[1, 2, 3], &cond).is_err(), "odd horizon");
}

#[test]
fn conv1d_gradients_match_finite_differences_on_a_batch() {
    // candle 0.11's own conv1d gets the kernel gradient wrong for batches above one; ours must not.
    for (stride, length) in [(1, 8), (2, 8), (2, 7), (1, 2)] {
        let params = Params::new(0, &Device::Cpu);
        let conv = Conv1d::new(3, 4, 3, 1, stride, params.var_builder()).expect("conv");
        let mut rng = Rng::new(1);
        let x = rng.normal_tensor((3, 3, length), 0.0, 1.0, &Device::Cpu).expect("x");
        let r = rng.normal_tensor((3, 4, (length - 1) / stride + 1), 0.0, 1.0, &Device::Cpu).expect("r");
        let loss = || (conv.forward(&x).expect("forward") * &r).and_then(|t| t.sum_all()).expect("loss");
        for (name, var) in params.vars().expect("vars") {
            let err = max_gradient_error(&var, usize::MAX, loss);
            assert!(err < 0.01, "stride {stride}, length {length}: `{name}` gradient off by {err}");
        }
    }
}

#[test]
fn unet_gradients_match_finite_differences() {
    let params = Params::new(0, &Device::Cpu);
    let config = UnetConfig { action_dim: 2, cond_dim: 3, down_dims: vec![8, 16], kernel_size: 3, step_embed_dim: 8 };
    let unet = ConditionalUnet1d::new(&config, params.var_builder()).expect("unet");
    let mut rng = Rng::new(5);
    let sample = rng.normal_tensor((2, 4, 2), 0.0, 1.0, &Device::Cpu).expect("sample");
    let cond = rng.normal_tensor((2, 3), 0.0, 1.0, &Device::Cpu).expect("cond");
    let target = rng.normal_tensor((2, 4, 2), 0.0, 1.0, &Device::Cpu).expect("target");
    let loss = || {
        let out = unet.forward(&sample, &[3, 50], &cond).expect("forward");
        (out - &target).and_then(|d| d.sqr()).and_then(|d| d.sum_all()).expect("loss")
    };
    for (name, var) in params.vars().expect("vars") {
        let err = max_gradient_error(&var, 2, loss);
        assert!(err < 0.02, "`{name}` gradient off by {err}");
    }
}
