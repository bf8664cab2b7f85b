//! Each op of this crate against the same computation in candle's own ops, forward and backward,
//! timed in turn in one process at the shapes the small networks use. Prints one line per op:
//! `name ours_ms candle_ms ratio` (the median of 30 calls each, after 5 warm-up calls; ratio below
//! 1 means ours is faster).
//!
//! `cargo bench -p kernels --bench kernels [NAME...]` runs the ops whose names contain a NAME.
//! Run it with `CANDLE_NUM_THREADS=1` to time one core, as the learning bench does.

use candle_core::{D, DType, Device, Module, Result, Tensor, Var};
use std::time::Instant;

fn median_ms(mut call: impl FnMut() -> Result<()>) -> Result<f64> {
    for _ in 0..5 {
        call()?;
    }
    let mut times = Vec::with_capacity(30);
    for _ in 0..30 {
        let started = Instant::now();
        call()?;
        times.push(started.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

/// Forward, then backward of the sum of the output times a fixed probe.
fn forward_backward(f: &dyn Fn() -> Result<Tensor>, probe: &Tensor) -> Result<()> {
    let y = f()?;
    (y * probe)?.sum_all()?.backward()?;
    Ok(())
}

fn var(dims: &[usize], mean: f32) -> Result<Var> {
    Var::from_tensor(&Tensor::randn(mean, 1.0, dims, &Device::Cpu)?)
}

type Op = Box<dyn Fn() -> Result<Tensor>>;

fn main() -> Result<()> {
    kernels::tune_matrix_products();
    let wanted: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    let dev = Device::Cpu;

    let x = var(&[32, 32, 16, 16], 0.0)?;
    let w = var(&[32, 32, 3, 3], 0.0)?;
    let (xc, wc) = (x.as_tensor().clone(), w.as_tensor().clone());
    let (xc2, wc2) = (xc.clone(), wc.clone());
    let conv: (Op, Op) =
        (Box::new(move || kernels::conv2d(&xc, &wc, 1, (1, 1))), Box::new(move || xc2.conv2d(&wc2, 1, 1, 1, 1)));

    let g = var(&[64, 64, 16, 16], 0.5)?;
    let (gw, gb) = (var(&[64], 1.0)?, var(&[64], 0.0)?);
    let (gx, gwt, gbt) = (g.as_tensor().clone(), gw.as_tensor().clone(), gb.as_tensor().clone());
    let theirs = candle_nn::GroupNorm::new(gwt.clone(), gbt.clone(), 64, 8, 1e-5)?;
    let gx2 = gx.clone();
    let group_norm: (Op, Op) = (
        Box::new(move || kernels::group_norm(&gx, &gwt, &gbt, 8, 1e-5, true)),
        Box::new(move || theirs.forward(&gx2)?.relu()),
    );

    let l = var(&[16, 5, 64], 0.0)?;
    let (lw, lb) = (var(&[64], 1.0)?, var(&[64], 0.0)?);
    let (lx, lwt, lbt) = (l.as_tensor().clone(), lw.as_tensor().clone(), lb.as_tensor().clone());
    let (lx2, lwt2, lbt2) = (lx.clone(), lwt.clone(), lbt.clone());
    let layer_norm: (Op, Op) = (
        Box::new(move || kernels::layer_norm(&lx, &lwt, &lbt, 1e-5)),
        Box::new(move || {
            let mean = lx2.mean_keepdim(D::Minus1)?;
            let centred = lx2.broadcast_sub(&mean)?;
            let std = (centred.sqr()?.mean_keepdim(D::Minus1)? + 1e-5)?.sqrt()?;
            centred.broadcast_div(&std)?.broadcast_mul(&lwt2)?.broadcast_add(&lbt2)
        }),
    );

    let (q, k, v) = (var(&[16, 2, 64], 0.0)?, var(&[16, 5, 64], 0.0)?, var(&[16, 5, 64], 0.0)?);
    let (qt, kt, vt) = (q.as_tensor().clone(), k.as_tensor().clone(), v.as_tensor().clone());
    let (qt2, kt2, vt2) = (qt.clone(), kt.clone(), vt.clone());
    let attention: (Op, Op) = (
        Box::new(move || kernels::attend(&qt, &kt, &vt, 4)),
        Box::new(move || {
            let split = |x: &Tensor, n: usize| x.reshape((16, n, 4, 16))?.transpose(1, 2)?.contiguous();
            let (qh, kh, vh) = (split(&qt2, 2)?, split(&kt2, 5)?, split(&vt2, 5)?);
            let scores = (qh.matmul(&kh.t()?)? / 4.0)?;
            let weights = candle_nn::ops::softmax(&scores, D::Minus1)?;
            weights.matmul(&vh)?.transpose(1, 2)?.reshape((16, 2, 64))
        }),
    );

    let m = var(&[64, 128, 16], 0.0)?;
    let (mt, mt2) = (m.as_tensor().clone(), m.as_tensor().clone());
    let mish: (Op, Op) =
        (Box::new(move || kernels::mish(&mt)), Box::new(move || &mt2 * mt2.exp()?.affine(1.0, 1.0)?.log()?.tanh()?));

    let b = var(&[64, 128, 16], 0.0)?;
    let bias = var(&[128], 0.0)?;
    let (bt, biast) = (b.as_tensor().clone(), bias.as_tensor().clone());
    let (bt2, biast2) = (bt.clone(), biast.clone());
    let add_bias: (Op, Op) = (
        Box::new(move || kernels::add_bias(&bt, &biast, 16)),
        Box::new(move || bt2.broadcast_add(&biast2.reshape((128, 1))?)),
    );

    let ops: Vec<(&str, (Op, Op))> = vec![
        ("conv3x3", conv),
        ("group_norm_relu", group_norm),
        ("layer_norm", layer_norm),
        ("attention", attention),
        ("mish", mish),
        ("add_bias", add_bias),
    ];
    println!("# op ours_ms candle_ms ratio (forward and backward, median of 30)");
    for (name, (ours, theirs)) in ops {
        if !wanted.is_empty() && !wanted.iter().any(|w| name.contains(w.as_str())) {
            continue;
        }
        let probe = Tensor::randn(0f32, 1.0, ours()?.dims(), &dev)?.to_dtype(DType::F32)?;
        let a = median_ms(|| forward_backward(&ours, &probe))?;
        let b = median_ms(|| forward_backward(&theirs, &probe))?;
        println!("{name} {a:.3} {b:.3} {:.2}", a / b);
    }
    Ok(())
}
