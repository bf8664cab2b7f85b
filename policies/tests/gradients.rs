//! Every trainable variable of every model gets a finite, non-zero gradient from its loss: this
//! catches candle ops that silently drop gradients.
mod common;

use candle_core::Device;
use common::{assert_every_variable_learns, random_input, tiny_encoder};
use policies::encoder::ViTacT;
use policies::jif::{Jif, JifConfig};
use policies::params::Params;
use policies::rng::Rng;
use policies::tcl::{TclBatch, TclConfig, TclModel};
use policies::unet::{ConditionalUnet1d, UnetConfig};

#[test]
fn vitact_encoder_every_variable_learns_with_and_without_tactile() {
    for (shared, tactile) in [(true, true), (false, true), (true, false)] {
        let params = Params::new(0, &Device::Cpu);
        let encoder =
            ViTacT::new(&tiny_encoder(shared, tactile), params.var_builder()).expect("encoder");
        let mut rng = Rng::new(1);
        let x = encoder
            .forward(&random_input(&mut rng, 4, 16, tactile))
            .expect("forward");
        assert_eq!(x.dims(), [4, 8]);
        // A loss that depends on every latent dimension, with varied weights.
        let w = rng
            .normal_tensor((4, 8), 0.0, 1.0, &Device::Cpu)
            .expect("w");
        assert_every_variable_learns(&params, &(x * w).expect("mul").sum_all().expect("sum"));
    }
}

#[test]
fn jif_every_student_variable_learns_and_the_teacher_gets_none() {
    let config = JifConfig {
        encoder: tiny_encoder(true, true),
        hidden_dim: 32,
        ..JifConfig::default()
    };
    let jif = Jif::new(config.clone(), 3, &Device::Cpu).expect("jif");
    let mut rng = Rng::new(2);
    let now = random_input(&mut rng, 6, 16, true);
    let later = random_input(&mut rng, 6, 16, true);
    let loss = jif
        .student
        .loss(&config, &jif.teacher, &now, &later, &mut rng)
        .expect("loss");
    let grads = loss.total.backward().expect("backward");
    for (name, var) in jif.teacher_params.vars().expect("vars") {
        assert!(
            grads.get(&var).is_none(),
            "teacher variable `{name}` must be stop-gradient"
        );
    }
    assert_every_variable_learns(&jif.student_params, &loss.total);
}

#[test]
fn tcl_every_variable_learns() {
    let params = Params::new(0, &Device::Cpu);
    let model = TclModel::new(
        &TclConfig {
            encoder: tiny_encoder(true, true),
        },
        params.var_builder(),
    )
    .expect("tcl");
    let mut rng = Rng::new(4);
    let mut frames = || random_input(&mut rng, 4, 16, true);
    let batch = TclBatch {
        anchor: frames(),
        closer: frames(),
        farther: frames(),
        other_demo: frames(),
    };
    assert_every_variable_learns(&params, &model.loss(&batch).expect("loss"));
}

#[test]
fn unet_every_variable_learns() {
    let params = Params::new(0, &Device::Cpu);
    let config = UnetConfig {
        action_dim: 5,
        cond_dim: 12,
        down_dims: vec![16, 32],
        kernel_size: 5,
        step_embed_dim: 16,
    };
    let unet = ConditionalUnet1d::new(&config, params.var_builder()).expect("unet");
    let mut rng = Rng::new(5);
    let sample = rng
        .normal_tensor((3, 8, 5), 0.0, 1.0, &Device::Cpu)
        .expect("sample");
    let cond = rng
        .normal_tensor((3, 12), 0.0, 1.0, &Device::Cpu)
        .expect("cond");
    let out = unet.forward(&sample, &[3, 50, 99], &cond).expect("forward");
    assert_eq!(out.dims(), [3, 8, 5]);
    let target = rng
        .normal_tensor((3, 8, 5), 0.0, 1.0, &Device::Cpu)
        .expect("target");
    let loss = (out - target)
        .expect("sub")
        .sqr()
        .expect("sqr")
        .mean_all()
        .expect("mean");
    assert_every_variable_learns(&params, &loss);
    assert!(
        unet.forward(&sample.narrow(1, 0, 7).expect("narrow"), &[1, 2, 3], &cond)
            .is_err(),
        "odd horizon"
    );
}
