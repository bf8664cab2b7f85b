//! Layer normalisation over the last dimension as one op with its own backward. Written with
//! candle's ops it is six nodes each way, and the transformer's tensors are so small that candle's
//! per-op cost and its strided reductions (the broadcast scale's and shift's gradients) are the
//! whole of it (docs/benchmarks.md).

use crate::slices::{contiguous_inputs, mean_and_rstd, norm_gradients};
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use std::sync::OnceLock;

/// Layer normalisation of `xs` over its last dimension, with a per-feature scale `weight` and
/// shift `bias`.
pub fn layer_norm(xs: &Tensor, weight: &Tensor, bias: &Tensor, eps: f32) -> Result<Tensor> {
    let features = weight.elem_count();
    if xs.dims().last() != Some(&features) || features == 0 || weight.rank() != 1 || bias.dims() != weight.dims() {
        candle_core::bail!("LayerNorm over {features} features applied to {:?}", xs.dims());
    }
    if xs.dtype() != candle_core::DType::F32 {
        candle_core::bail!("LayerNorm is implemented for f32 tensors, got {:?}", xs.dtype());
    }
    let op = LayerNormOp { eps, statistics: OnceLock::new() };
    xs.contiguous()?.apply_op3(weight, bias, op)
}

struct LayerNormOp {
    eps: f32,
    /// Each row's (mean, 1 / std), from the forward, for the backward.
    statistics: OnceLock<Vec<(f32, f32)>>,
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "layer-norm"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let [x, weight, bias] = contiguous_inputs([(xs, xl), (ws, wl), (bs, bl)], "LayerNorm")?;
        let statistics: Vec<_> = x.chunks_exact(weight.len()).map(|row| mean_and_rstd(row, self.eps)).collect();
        let mut y = Vec::with_capacity(x.len());
        for (row, &(mean, rstd)) in x.chunks_exact(weight.len()).zip(&statistics) {
            y.extend(row.iter().zip(weight.iter().zip(bias)).map(|(&x, (&w, &b))| (x - mean) * rstd * w + b));
        }
        // An op runs its forward once: a second `set` cannot happen.
        let _ = self.statistics.set(statistics);
        Ok((CpuStorage::F32(y), xl.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        _y: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let Some(statistics) = self.statistics.get() else {
            candle_core::bail!("a LayerNorm's backward ran before its forward")
        };
        let packed = x.apply_op3_no_bwd(&grad.contiguous()?, weight, &LayerNormGrad { statistics })?;
        norm_gradients(&packed, x, weight.dim(0)?)
    }
}

/// LayerNorm's gradients from (x, output gradient, weight), packed into one vector: the input's,
/// then the weight's, then the bias's. With x_hat the normalised input and g = grad * weight,
/// dx = rstd * (g - mean(g) - x_hat * mean(g * x_hat)) over each row; the weight's gradient sums
/// grad * x_hat over the rows, the bias's grad.
struct LayerNormGrad<'a> {
    statistics: &'a [(f32, f32)],
}

impl CustomOp3 for LayerNormGrad<'_> {
    fn name(&self) -> &'static str {
        "layer-norm-grad"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let [x, grad, weight] = contiguous_inputs([(xs, xl), (gs, gl), (ws, wl)], "LayerNorm")?;
        let features = weight.len();
        let mut packed = vec![0f32; x.len() + 2 * features];
        let (dx, params) = packed.split_at_mut(x.len());
        let (d_weight, d_bias) = params.split_at_mut(features);
        let rows = x.chunks_exact(features).zip(grad.chunks_exact(features)).zip(dx.chunks_exact_mut(features));
        for (((x, grad), dx), &(mean, rstd)) in rows.zip(self.statistics) {
            let x_hat = |x: f32| (x - mean) * rstd;
            let (mut sum_g, mut sum_g_xhat) = (0f32, 0f32);
            for (c, (&x, &g)) in x.iter().zip(grad).enumerate() {
                d_weight[c] += g * x_hat(x);
                d_bias[c] += g;
                sum_g += g * weight[c];
                sum_g_xhat += g * weight[c] * x_hat(x);
            }
            let (mean_g, mean_g_xhat) = (sum_g / features as f32, sum_g_xhat / features as f32);
            for (c, (dx, (&x, &g))) in dx.iter_mut().zip(x.iter().zip(grad)).enumerate() {
                *dx = rstd * (g * weight[c] - mean_g - x_hat(x) * mean_g_xhat);
            }
        }
        let len = packed.len();
        Ok((CpuStorage::F32(packed), Shape::from(len)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{D, DType, Device, Var};

    /// Layer normalisation in candle's own ops, as this crate had it before the fused op.
    fn composed(xs: &Tensor, weight: &Tensor, bias: &Tensor) -> Tensor {
        let mean = xs.mean_keepdim(D::Minus1).expect("mean");
        let centred = xs.broadcast_sub(&mean).expect("centred");
        let var = centred.sqr().and_then(|c| c.mean_keepdim(D::Minus1)).expect("var");
        let scaled = centred.broadcast_div(&(var + 1e-5).and_then(|v| v.sqrt()).expect("std")).expect("scaled");
        scaled.broadcast_mul(weight).and_then(|s| s.broadcast_add(bias)).expect("affine")
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).and_then(|d| d.abs()?.flatten_all()?.max(D::Minus1)?.to_scalar()).expect("diff")
    }

    #[test]
    fn matches_candles_ops_in_values_and_gradients() {
        let dev = Device::Cpu;
        for dims in [vec![3, 4, 8], vec![5, 16], vec![7]] {
            let features = *dims.last().expect("dims");
            let x = Var::from_tensor(&(Tensor::randn(0f32, 2.0, dims.as_slice(), &dev).expect("x") + 0.7).expect("x"))
                .expect("var");
            let weight = Var::from_tensor(&Tensor::randn(1f32, 0.5, features, &dev).expect("w")).expect("var");
            let bias = Var::from_tensor(&Tensor::randn(0f32, 0.5, features, &dev).expect("b")).expect("var");
            let a = layer_norm(x.as_tensor(), weight.as_tensor(), bias.as_tensor(), 1e-5).expect("ours");
            let b = composed(x.as_tensor(), weight.as_tensor(), bias.as_tensor());
            assert!(max_diff(&a, &b) < 1e-5, "forward, {dims:?}");
            let probe = Tensor::randn(0f32, 1.0, a.dims(), &dev).expect("probe");
            let ga = (a * &probe).and_then(|t| t.sum_all()?.backward()).expect("bwd");
            let gb = (b * &probe).and_then(|t| t.sum_all()?.backward()).expect("bwd");
            for (var, name) in [(&x, "x"), (&weight, "weight"), (&bias, "bias")] {
                let (ga, gb) = (ga.get(var).expect("grad"), gb.get(var).expect("grad"));
                assert!(max_diff(ga, gb) < 1e-4, "gradient of {name}, {dims:?}");
            }
        }
    }

    #[test]
    fn refuses_inputs_of_another_width() {
        let zeros = |dims: &[usize]| Tensor::zeros(dims, DType::F32, &Device::Cpu).expect("zeros");
        let err = layer_norm(&zeros(&[2, 6]), &zeros(&[8]), &zeros(&[8]), 1e-5).expect_err("6 features for 8");
        assert!(err.to_string().contains("8 features"), "{err}");
    }
}
