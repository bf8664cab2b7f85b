//! Times one convolution layer forward and backward: candle's conv2d against ours (im2col + gemm).
//! `cargo run --release -p policies --example convbench`
use candle_core::{D, Device, Tensor, Var};
use std::time::Instant;

fn conv_gemm(x: &Tensor, w: &Tensor, stride: usize, pad: usize) -> candle_core::Result<Tensor> {
    policies::conv::conv2d(x, w, stride, (pad, pad))
}

fn main() -> candle_core::Result<()> {
    let dev = Device::Cpu;
    for &(b, c, o, s, stride) in
        &[(192usize, 3usize, 16usize, 64usize, 2usize), (192, 16, 32, 32, 2), (192, 32, 32, 16, 1), (64, 32, 64, 32, 2)]
    {
        let x = Var::from_tensor(&Tensor::randn(0f32, 1., (b, c, s, s), &dev)?)?;
        let w = Var::from_tensor(&Tensor::randn(0f32, 0.1, (o, c, 3, 3), &dev)?)?;
        let a = x.as_tensor().conv2d(w.as_tensor(), 1, stride, 1, 1)?;
        let g = conv_gemm(x.as_tensor(), w.as_tensor(), stride, 1)?;
        let diff = (a - g)?.abs()?.flatten_all()?.max(D::Minus1)?.to_scalar::<f32>()?;
        for (name, gemm) in [("candle", false), ("gemm", true)] {
            let t = Instant::now();
            let n = 3;
            for _ in 0..n {
                let y = if gemm {
                    conv_gemm(x.as_tensor(), w.as_tensor(), stride, 1)?
                } else {
                    x.as_tensor().conv2d(w.as_tensor(), 1, stride, 1, 1)?
                };
                let loss = y.sqr()?.mean_all()?;
                let grads = loss.backward()?;
                if let Some(g) = grads.get(&w) {
                    g.sum_all()?.to_scalar::<f32>()?;
                }
            }
            println!(
                "b{b} c{c} o{o} s{s} stride{stride} {name}: {:.1} ms (fwd diff {diff:.2e})",
                t.elapsed().as_secs_f64() * 1000.0 / n as f64
            );
        }
    }
    Ok(())
}
