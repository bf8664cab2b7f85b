//! The optimiser's passes: a gradient's sum of squares (for the global norm) and one fused AdamW
//! update of a parameter and its moments.

use crate::slices::{contiguous_f32, contiguous_inputs};
use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Shape, Tensor};

/// The sum of squares of `grad`'s values, accumulated in f64.
pub fn sum_of_squares(grad: &Tensor) -> candle_core::Result<f64> {
    grad.contiguous()?.apply_op1_no_bwd(&SumOfSquares)?.to_scalar::<f64>()
}

impl AdamWUpdate {
    /// (parameter, gradient, moments [m; v]) to [parameter; m; v], untracked.
    pub fn apply(&self, param: &Tensor, grad: &Tensor, moments: &Tensor) -> candle_core::Result<Tensor> {
        param.contiguous()?.apply_op3_no_bwd(&grad.contiguous()?, &moments.contiguous()?, self)
    }
}

/// The sum of squares of an f32 tensor, accumulated in f64: [] f64.
struct SumOfSquares;

impl CustomOp1 for SumOfSquares {
    fn name(&self) -> &'static str {
        "sum-of-squares"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let values = contiguous_f32(storage, layout, "AdamW")?;
        // Eight running sums, so that the loop vectorises; added up in a fixed order.
        let mut lanes = [0f64; 8];
        let chunks = values.chunks_exact(8);
        let tail: f64 = chunks.remainder().iter().map(|&g| f64::from(g) * f64::from(g)).sum();
        for chunk in chunks {
            lanes.iter_mut().zip(chunk).for_each(|(s, &g)| *s += f64::from(g) * f64::from(g));
        }
        let sum = lanes.iter().sum::<f64>() + tail;
        Ok((CpuStorage::F64(vec![sum]), Shape::from(())))
    }
}

/// One AdamW step of one parameter in one pass instead of fifteen tensor ops: (parameter,
/// gradient, moments [m; v]) to [parameter; m; v]. With g the clipped gradient:
/// m = b1 m + (1 - b1) g, v = b2 v + (1 - b2) g^2, and
/// p = p (1 - lr wd) - lr (m / bias1) / (sqrt(v / bias2) + eps).
#[derive(Debug, Clone, Copy)]
pub struct AdamWUpdate {
    pub scale: f32,
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// 1 - lr * weight_decay.
    pub decay: f32,
    pub inv_bias1: f32,
    pub inv_bias2: f32,
}

impl CustomOp3 for AdamWUpdate {
    fn name(&self) -> &'static str {
        "adamw"
    }

    fn cpu_fwd(
        &self,
        ps: &CpuStorage,
        pl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
        ms: &CpuStorage,
        ml: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let [param, grad, moments] = contiguous_inputs([(ps, pl), (gs, gl), (ms, ml)], "AdamW")?;
        let n = param.len();
        if grad.len() != n || moments.len() != 2 * n {
            candle_core::bail!("AdamW: {n} weights, {} gradients, {} moments", grad.len(), moments.len());
        }
        let (m, v) = moments.split_at(n);
        let mut packed = vec![0f32; 3 * n];
        let (new_param, new_moments) = packed.split_at_mut(n);
        let (new_m, new_v) = new_moments.split_at_mut(n);
        // Zipped iterators, so that the loop has no bounds checks and vectorises.
        let new = new_param.iter_mut().zip(new_m.iter_mut().zip(new_v));
        let old = param.iter().zip(grad).zip(m.iter().zip(v));
        for ((new_p, (new_m, new_v)), ((&p, &g), (&m, &v))) in new.zip(old) {
            let g = g * self.scale;
            *new_m = m * self.beta1 + g * (1.0 - self.beta1);
            *new_v = v * self.beta2 + g * g * (1.0 - self.beta2);
            let step = *new_m * self.inv_bias1 / ((*new_v * self.inv_bias2).sqrt() + self.eps);
            *new_p = p * self.decay - step * self.lr;
        }
        Ok((CpuStorage::F32(packed), Shape::from(3 * n)))
    }
}
