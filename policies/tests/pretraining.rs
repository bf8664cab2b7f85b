//! JIF and TCL pre-training learn on a small synthetic sequence dataset: the loss falls and the
//! latents keep their spread (no collapse).
mod common;

use candle_core::{Device, Tensor};
use common::tiny_encoder;
use policies::models::encoder::EncoderInput;
use policies::models::jif::{Jif, JifConfig, Objective};
use policies::models::tcl::{TclBatch, TclConfig, TclModel};
use policies::params::Params;
use policies::rng::Rng;
use policies::training::optim::{AdamW, AdamWConfig};

const SIZE: usize = 16;
const LENGTH: usize = 24;

/// One demo: a bright square slides across three views; the tactile pads read a bump that
/// follows it. Returns frame t of a demo with start `start` and velocity `velocity`.
fn frame(start: [f32; 2], velocity: [f32; 2], t: usize) -> (Vec<f32>, Vec<f32>) {
    let x = start[0] + velocity[0] * t as f32;
    let y = start[1] + velocity[1] * t as f32;
    let mut images = vec![0.1f32; 3 * 3 * SIZE * SIZE];
    for view in 0..3 {
        let (cx, cy) = if view == 2 { (y, x) } else { (x, y + view as f32) };
        for row in 0..SIZE {
            for col in 0..SIZE {
                if (row as f32 - cy).abs() < 2.5 && (col as f32 - cx).abs() < 2.5 {
                    for c in 0..3 {
                        images[((view * 3 + c) * SIZE + row) * SIZE + col] = 0.3 + 0.3 * c as f32;
                    }
                }
            }
        }
    }
    let tactile = (0..2 * 16).map(|i| (-((i % 16) as f32 - x).powi(2) / 8.0).exp()).collect();
    (images, tactile)
}

struct Demo {
    start: [f32; 2],
    velocity: [f32; 2],
}

fn demos(rng: &mut Rng, n: usize) -> Vec<Demo> {
    (0..n)
        .map(|_| Demo {
            start: [rng.uniform(2.0, 6.0) as f32, rng.uniform(2.0, 6.0) as f32],
            velocity: [rng.uniform(0.1, 0.35) as f32, rng.uniform(-0.1, 0.3) as f32],
        })
        .collect()
}

fn batch_of(frames: &[(usize, usize)], demos: &[Demo]) -> EncoderInput {
    let mut images = Vec::new();
    let mut tactile = Vec::new();
    for &(d, t) in frames {
        let (i, tac) = frame(demos[d].start, demos[d].velocity, t);
        images.extend(i);
        tactile.extend(tac);
    }
    let b = frames.len();
    EncoderInput {
        images: Tensor::from_vec(images, (b, 3, 3, SIZE, SIZE), &Device::Cpu).expect("images"),
        tactile: Some(Tensor::from_vec(tactile, (b, 2, 16), &Device::Cpu).expect("tactile")),
    }
}

fn min_std_per_dim(latents: &Tensor) -> f32 {
    let std = latents
        .broadcast_sub(&latents.mean_keepdim(0).expect("mean"))
        .and_then(|c| c.sqr())
        .and_then(|s| s.mean(0))
        .and_then(|v| v.sqrt());
    std.and_then(|s| s.to_vec1::<f32>()).expect("std").into_iter().fold(f32::INFINITY, f32::min)
}

/// Least squares with a bias column (normal equations, Gauss-Jordan), returning the weights.
fn fit_linear(features: &[Vec<f64>], targets: &[f64]) -> Vec<f64> {
    let d = features[0].len() + 1;
    let mut a = vec![vec![0.0; d + 1]; d];
    for (x, &y) in features.iter().zip(targets) {
        let row: Vec<f64> = x.iter().copied().chain(std::iter::once(1.0)).collect();
        for i in 0..d {
            for j in 0..d {
                a[i][j] += row[i] * row[j];
            }
            a[i][d] += row[i] * y;
        }
    }
    for (i, row) in a.iter_mut().enumerate() {
        row[i] += 1e-6; // ridge, for a well-posed solve
    }
    for col in 0..d {
        let pivot = (col..d).max_by(|&r, &s| a[r][col].abs().total_cmp(&a[s][col].abs())).expect("pivot");
        a.swap(col, pivot);
        let p = a[col][col];
        a[col].iter_mut().for_each(|v| *v /= p);
        for r in 0..d {
            if r != col {
                let f = a[r][col];
                let pivot_row = a[col].clone();
                a[r].iter_mut().zip(&pivot_row).for_each(|(v, pv)| *v -= f * pv);
            }
        }
    }
    a.iter().map(|row| row[d]).collect()
}

/// R^2 on held-out frames of a linear probe from the encoder's latents to the square's position:
/// how much of the state the representation keeps.
fn probe_r2(encode: impl Fn(&EncoderInput) -> Tensor, data: &[Demo], rng: &mut Rng) -> f64 {
    let frames: Vec<(usize, usize)> = (0..240).map(|_| (rng.below(data.len()), rng.below(LENGTH))).collect();
    let latents = encode(&batch_of(&frames, data)).to_vec2::<f32>().expect("latents");
    let features: Vec<Vec<f64>> = latents.iter().map(|r| r.iter().map(|&v| f64::from(v)).collect()).collect();
    let mut r2 = 0.0;
    for axis in 0..2 {
        let targets: Vec<f64> =
            frames.iter().map(|&(d, t)| f64::from(data[d].start[axis] + data[d].velocity[axis] * t as f32)).collect();
        let w = fit_linear(&features[..160], &targets[..160]);
        let predict = |x: &[f64]| x.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>() + w[w.len() - 1];
        let held: Vec<(f64, f64)> = (160..240).map(|i| (predict(&features[i]), targets[i])).collect();
        let mean = held.iter().map(|h| h.1).sum::<f64>() / held.len() as f64;
        let residual: f64 = held.iter().map(|(p, y)| (p - y).powi(2)).sum();
        let total: f64 = held.iter().map(|(_, y)| (y - mean).powi(2)).sum();
        r2 += (1.0 - residual / total) / 2.0;
    }
    r2
}

fn mean(xs: &[f32]) -> f32 {
    xs.iter().sum::<f32>() / xs.len() as f32
}

/// Trains a tiny JIF with `objective` for 120 steps on the sliding-square demos: the loss's early
/// and late means, the smallest per-dimension std of the last batch's latents, and the probe's
/// R^2 before and after.
fn train_jif(objective: Objective) -> (f32, f32, f32, f64, f64) {
    let config = JifConfig {
        encoder: tiny_encoder(true, true),
        hidden_dim: 64,
        frame_offset: 3,
        objective,
        ..JifConfig::default()
    };
    let jif = Jif::new(config.clone(), 0, &Device::Cpu).expect("jif");
    let mut opt = AdamW::new(jif.student_params.clone(), AdamWConfig { lr: 1e-3, ..AdamWConfig::default() });
    let mut rng = Rng::new(1);
    let data = demos(&mut rng, 32);
    let steps = 120;
    let encode = |jif: &Jif, input: &EncoderInput| jif.student.encoder.forward(input).expect("encode");
    let r2_before = probe_r2(|i| encode(&jif, i), &data, &mut Rng::new(9));
    let mut losses = Vec::new();
    let mut last_latents = None;
    for step in 0..steps {
        let now: Vec<(usize, usize)> =
            (0..16).map(|_| (rng.below(data.len()), rng.below(LENGTH - config.frame_offset))).collect();
        let later: Vec<(usize, usize)> = now.iter().map(|&(d, t)| (d, t + config.frame_offset)).collect();
        let loss = jif
            .student
            .loss(&config, &jif.teacher, &batch_of(&now, &data), &batch_of(&later, &data), &mut rng)
            .expect("loss");
        losses.push(loss.total.to_scalar::<f32>().expect("scalar"));
        opt.step(&loss.total.backward().expect("backward")).expect("step");
        jif.update_teacher(step + 1, steps).expect("teacher");
        last_latents = Some(loss.latents.detach());
    }
    let (early, late) = (mean(&losses[..10]), mean(&losses[steps as usize - 10..]));
    let spread = min_std_per_dim(&last_latents.expect("latents"));
    let r2_after = probe_r2(|i| encode(&jif, i), &data, &mut Rng::new(9));
    eprintln!(
        "{objective:?}: loss {early:.4} -> {late:.4}; smallest per-dimension std {spread:.4}; linear probe R^2 \
         {r2_before:.3} -> {r2_after:.3}"
    );
    (early, late, spread, r2_before, r2_after)
}

#[test]
fn jif_pretraining_lowers_its_loss_and_keeps_the_latents_spread() {
    // The literal reading: the loss falls and the state survives on this easy data.
    let (early, late, spread, r2_before, r2_after) = train_jif(Objective::literal());
    assert!(late < 0.7 * early, "the loss fell from {early} to {late} only");
    assert!(spread > 1e-3, "a latent dimension collapsed (std {spread})");
    // A collapsed encoder maps every frame to one point, and a probe reads nothing (R^2 <= 0).
    assert!(
        r2_after > 0.3 && r2_after > r2_before - 0.02,
        "the latents lost the state: probe R^2 {r2_before} -> {r2_after}"
    );
    // The default: the variance floor holds every dimension near std 1, and a probe still reads
    // the square's position.
    let (early, late, spread, _, r2_after) = train_jif(Objective::anti_collapse());
    assert!(late < 0.7 * early, "the loss fell from {early} to {late} only");
    assert!(spread > 0.5, "the variance floor let a dimension shrink to std {spread}");
    assert!(r2_after > 0.3, "the latents lost the state: probe R^2 {r2_after}");
}

#[test]
fn tcl_pretraining_lowers_its_loss() {
    let params = Params::new(0, &Device::Cpu);
    let model = TclModel::new(&TclConfig { encoder: tiny_encoder(true, true) }, params.var_builder()).expect("tcl");
    let mut opt = AdamW::new(params.clone(), AdamWConfig { lr: 1e-3, ..AdamWConfig::default() });
    let mut rng = Rng::new(2);
    let data = demos(&mut rng, 32);
    let mut losses = Vec::new();
    for _ in 0..80 {
        let mut groups = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
        for _ in 0..12 {
            let d = rng.below(data.len());
            let i = rng.below(LENGTH - 8);
            let j = i + 1 + rng.below(3);
            let k = j + 4 + rng.below(LENGTH - j - 4);
            let other = (d + 1 + rng.below(data.len() - 1)) % data.len();
            groups[0].push((d, i));
            groups[1].push((d, j));
            groups[2].push((d, k));
            groups[3].push((other, rng.below(LENGTH)));
        }
        let batch = TclBatch {
            anchor: batch_of(&groups[0], &data),
            closer: batch_of(&groups[1], &data),
            farther: batch_of(&groups[2], &data),
            other_demo: batch_of(&groups[3], &data),
        };
        let loss = model.loss(&batch).expect("loss");
        losses.push(loss.to_scalar::<f32>().expect("scalar"));
        opt.step(&loss.backward().expect("backward")).expect("step");
    }
    let (early, late) = (mean(&losses[..10]), mean(&losses[70..]));
    eprintln!("TCL loss {early:.4} -> {late:.4}");
    assert!(late < 0.8 * early, "the loss fell from {early} to {late} only");
}

#[test]
fn jif_steps_give_the_same_weights_bit_for_bit_on_one_and_two_threads() {
    // On two threads the student and the teacher encode side by side, the convolutions' gradients
    // are computed side by side and the larger ops split their work: none of it may change a bit.
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
        pool.install(|| {
            let config = JifConfig { encoder: tiny_encoder(true, true), ..JifConfig::default() };
            let jif = Jif::new(config.clone(), 5, &Device::Cpu).expect("jif");
            let mut opt = AdamW::new(jif.student_params.clone(), AdamWConfig { lr: 1e-3, ..AdamWConfig::default() });
            let mut rng = Rng::new(9);
            let (now, later) =
                (common::random_input(&mut rng, 8, SIZE, true), common::random_input(&mut rng, 8, SIZE, true));
            for _ in 0..3 {
                let loss = jif.student.loss(&config, &jif.teacher, &now, &later, &mut rng).expect("loss").total;
                opt.step(&loss.backward().expect("backward")).expect("step");
                jif.update_teacher(opt.step_count(), 10).expect("teacher");
            }
            let bits = |params: &Params| -> Vec<(String, Vec<u32>)> {
                let tensors = params.tensors().expect("tensors");
                let values = |t: &Tensor| t.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("values");
                tensors
                    .iter()
                    .map(|(name, t)| (name.clone(), values(t).iter().map(|v| v.to_bits()).collect()))
                    .collect()
            };
            (bits(&jif.student_params), bits(&jif.teacher_params))
        })
    };
    let (one, two) = (run(1), run(2));
    assert!(!one.0.is_empty() && !one.1.is_empty());
    assert_eq!(one, two);
}
