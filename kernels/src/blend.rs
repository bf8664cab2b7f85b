//! The EMA update of a variable: `a * rate + b * (1 - rate)` in one pass.

use crate::slices::{contiguous_inputs, map_zip};
use candle_core::{Shape, Tensor};

/// `a * rate + b * (1 - rate)`, untracked.
pub fn blend(a: &Tensor, b: &Tensor, rate: f32) -> candle_core::Result<Tensor> {
    a.contiguous()?.apply_op2_no_bwd(&b.contiguous()?, &Blend(rate))
}

/// `a * rate + b * (1 - rate)` in one pass: the EMA update of one variable.
struct Blend(f32);

impl candle_core::CustomOp2 for Blend {
    fn name(&self) -> &'static str {
        "blend"
    }

    fn cpu_fwd(
        &self,
        a: &candle_core::CpuStorage,
        al: &candle_core::Layout,
        b: &candle_core::CpuStorage,
        bl: &candle_core::Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, Shape)> {
        let [a_values, b_values] = contiguous_inputs([(a, al), (b, bl)], "blend")?;
        if a_values.len() != b_values.len() {
            candle_core::bail!("blend of {} and {} values", a_values.len(), b_values.len());
        }
        let rate = self.0;
        let values = map_zip([a_values, b_values], |[a, b]| a * rate + b * (1.0 - rate));
        Ok((candle_core::CpuStorage::F32(values), al.shape().clone()))
    }
}
