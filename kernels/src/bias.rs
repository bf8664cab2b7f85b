//! The per-channel bias that linear layers and 1D convolutions add, as one op. candle's
//! `broadcast_add` takes the bias's gradient with a reduction over the leading dimensions that
//! works out each value's destination with divisions, a large share of the transformer's time
//! at its sizes (docs/benchmarks.md). Here the sums run row by row,
//! in the same order as candle's, so every value is the same bit for bit.

use crate::slices::contiguous_f32;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor};

/// `x` [outer, C, inner] (any shape with that element order) plus `bias` [C] at every outer and
/// inner index: a linear layer's bias with `inner` 1, a 1D convolution's with `inner` its length.
pub fn add_bias(xs: &Tensor, bias: &Tensor, inner: usize) -> Result<Tensor> {
    let channels = bias.elem_count();
    if bias.rank() != 1 || channels == 0 || inner == 0 || !xs.elem_count().is_multiple_of(channels * inner) {
        candle_core::bail!("a bias of {:?} does not fit {:?} with {inner} values a channel", bias.dims(), xs.dims());
    }
    xs.contiguous()?.apply_op2(&bias.contiguous()?, AddBias { inner })
}

struct AddBias {
    inner: usize,
}

impl CustomOp2 for AddBias {
    fn name(&self) -> &'static str {
        "add-bias"
    }

    fn cpu_fwd(&self, xs: &CpuStorage, xl: &Layout, bs: &CpuStorage, bl: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(xs, xl, "the bias")?;
        let bias = contiguous_f32(bs, bl, "the bias")?;
        let mut y = Vec::with_capacity(x.len());
        for block in x.chunks_exact(bias.len() * self.inner) {
            if self.inner == 1 {
                // One row: the whole bias added side by side.
                y.extend(block.iter().zip(bias).map(|(&v, &b)| v + b));
                continue;
            }
            for (values, &b) in block.chunks_exact(self.inner).zip(bias) {
                y.extend(values.iter().map(|&v| v + b));
            }
        }
        Ok((CpuStorage::F32(y), xl.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, bias: &Tensor, _y: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let op = BiasGrad { channels: bias.elem_count(), inner: self.inner };
        Ok((Some(grad.clone()), Some(grad.contiguous()?.apply_op1_no_bwd(&op)?)))
    }
}

/// The bias's gradient: each channel's sum of the output gradient, in memory order (candle's).
struct BiasGrad {
    channels: usize,
    inner: usize,
}

impl CustomOp1 for BiasGrad {
    fn name(&self) -> &'static str {
        "bias-grad"
    }

    fn cpu_fwd(&self, gs: &CpuStorage, gl: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = contiguous_f32(gs, gl, "the bias gradient")?;
        let mut sums = vec![0f32; self.channels];
        for block in g.chunks_exact(self.channels * self.inner) {
            if self.inner == 1 {
                // One row: its values add into every channel's sum side by side.
                sums.iter_mut().zip(block).for_each(|(s, &v)| *s += v);
                continue;
            }
            for (s, values) in sums.iter_mut().zip(block.chunks_exact(self.inner)) {
                *s = values.iter().fold(*s, |s, &v| s + v);
            }
        }
        Ok((CpuStorage::F32(sums), Shape::from(self.channels)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn a_bias_over_channels_and_lengths_adds_and_sums_by_hand() {
        let dev = Device::Cpu;
        // [outer 2, channels 2, inner 3].
        let x = Tensor::new(&[[[1f32, 2.0, 3.0], [4.0, 5.0, 6.0]], [[7.0, 8.0, 9.0], [10.0, 11.0, 12.0]]], &dev)
            .expect("x");
        let bias = Var::new(&[10f32, 20.0], &dev).expect("bias");
        let y = add_bias(&x, bias.as_tensor(), 3).expect("add");
        let want = [11f32, 12.0, 13.0, 24.0, 25.0, 26.0, 17.0, 18.0, 19.0, 30.0, 31.0, 32.0];
        assert_eq!(y.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("y"), want);
        // Gradient of sum(y * x): the bias gets each channel's sum of x.
        let grads = (y * &x).and_then(|p| p.sum_all()).and_then(|s| s.backward()).expect("backward");
        let g = grads.get(bias.as_tensor()).expect("bias gradient").to_vec1::<f32>().expect("g");
        assert_eq!(g, [1.0 + 2.0 + 3.0 + 7.0 + 8.0 + 9.0, 4.0 + 5.0 + 6.0 + 10.0 + 11.0 + 12.0]);
        assert!(add_bias(&x, bias.as_tensor(), 4).is_err(), "12 values are not whole blocks of 2 x 4");
        let empty = Tensor::zeros(0, candle_core::DType::F32, &dev).expect("empty");
        assert!(add_bias(&Tensor::zeros(0, candle_core::DType::F32, &dev).expect("x"), &empty, 1).is_err());
    }
}
