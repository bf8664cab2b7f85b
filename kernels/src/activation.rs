//! Activations as fused ops with their own backward: Mish, GELU, the softmax over the last
//! dimension, and the ReLU that ends a residual block. candle's fused `softmax_last_dim` path
//! drops gradients silently, so these carry their own.

use crate::slices::{contiguous_inputs, map_zip};
use candle_core::{Result, Tensor};

/// Mish, x * tanh(softplus(x)), as in Diffusion Policy's U-Net: one fused op (with its own
/// backward) instead of nine elementwise ones, since the U-Net applies it after every convolution.
pub fn mish(xs: &Tensor) -> Result<Tensor> {
    if xs.dtype() != candle_core::DType::F32 {
        candle_core::bail!("mish is implemented for f32 tensors, got {:?}", xs.dtype())
    }
    xs.apply_op1(Mish::Value)
}

/// tanh(softplus(x)) and exp(x), with one exponential: with n = exp(x),
/// tanh(ln(1 + n)) = n(n + 2) / (n(n + 2) + 2). Branch-free so that it vectorises: from x = 20 on
/// it is 1 to f32 precision, so x is capped there.
fn tanh_softplus(x: f32) -> (f32, f32) {
    let n = exp(x.min(20.0));
    let a = n * (n + 2.0);
    (a / (a + 2.0), n)
}

fn mish_value(x: f32) -> f32 {
    x * tanh_softplus(x).0
}

/// d mish / dx = t + x (1 - t^2) sigmoid(x), with t = tanh(softplus(x)); from x = 20 on, 1 - t^2
/// is 0 and the slope 1.
fn mish_slope(x: f32) -> f32 {
    let (t, n) = tanh_softplus(x);
    t + x * (1.0 - t * t) * n / (1.0 + n)
}

/// Mish's value, or (without a backward) its slope, as one op over the whole tensor. An enum
/// rather than function pointers, so that each loop inlines its function and vectorises.
#[derive(Clone, Copy)]
enum Mish {
    Value,
    Slope,
}

impl candle_core::CustomOp1 for Mish {
    fn name(&self) -> &'static str {
        match self {
            Mish::Value => "mish",
            Mish::Slope => "mish_slope",
        }
    }

    fn cpu_fwd(
        &self,
        storage: &candle_core::CpuStorage,
        layout: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let input = crate::slices::contiguous_f32(storage, layout, self.name())?;
        let values = match self {
            Mish::Value => crate::slices::map_values(input, mish_value),
            Mish::Slope => crate::slices::map_values(input, mish_slope),
        };
        Ok((candle_core::CpuStorage::F32(values), layout.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        match self {
            Mish::Value => Ok(Some(grad_res.mul(&arg.contiguous()?.apply_op1_no_bwd(&Mish::Slope)?)?)),
            Mish::Slope => Ok(None),
        }
    }
}

/// GELU, x * Phi(x) in its exact (erf) form, as one op each way: candle's `gelu_erf` computes libm's
/// erf value by value and its backward is thirteen tensor ops. Here erf and exp are branch-free
/// polynomials that vectorise, each within 4e-7 of the exact value.
pub fn gelu(xs: &Tensor) -> Result<Tensor> {
    if xs.dtype() != candle_core::DType::F32 {
        candle_core::bail!("gelu is implemented for f32 tensors, got {:?}", xs.dtype())
    }
    xs.contiguous()?.apply_op1(Gelu)
}

/// erf as XLA's CPU backend computes it (Eigen's rational approximation in x^2), within 4e-7, and
/// exactly +-1 beyond |x| = 3.92, where erf rounds to 1 in f32 (so that GELU is exactly zero far
/// below zero, as candle's).
fn erf(x: f32) -> f32 {
    let saturated = x.abs() > 3.92;
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let numerator = [2.770_681_4e-8, -2.101_024e-6, -5.692_506_4e-5, -7.349_906_3e-4, -2.954_6e-3, -1.609_603_3e-2]
        .iter()
        .fold(-2.726_142e-10, |p, &c| p * x2 + c);
    let denominator =
        [-2.133_740_6e-4, -1.682_827e-3, -7.373_329e-3, -1.426_474e-2].iter().fold(-1.456_607_2e-5, |q, &c| q * x2 + c);
    if saturated { x.signum() } else { x * numerator / denominator }
}

/// e^x for x <= 88 (Cephes' expf: e^x = 2^n e^r with |r| <= ln 2 / 2 and a degree-6 polynomial for
/// e^r), within 2 ulp; below -87 it is 2^-126 times e^r, near zero as e^x is.
fn exp(x: f32) -> f32 {
    // Adding 1.5 * 2^23 rounds to an integer, kept in the low bits of the sum's mantissa.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * std::f32::consts::LOG2_E + ROUND;
    let n = shifted - ROUND;
    let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let p = [1.398_199_9e-3, 8.333_452e-3, 4.166_579_6e-2, 1.666_666_5e-1, 5e-1]
        .iter()
        .fold(1.987_569_1e-4, |p, &c| p * r + c);
    let power = (shifted.to_bits().wrapping_sub(ROUND.to_bits()) as i32 + 127) as u32;
    (p * r * r + r + 1.0) * f32::from_bits(power << 23)
}

fn gelu_value(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// d gelu / dx = Phi(x) + x phi(x), phi the standard normal density.
fn gelu_slope(x: f32) -> f32 {
    const FRAC_1_SQRT_2PI: f32 = 0.398_942_3;
    0.5 * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2)) + x * FRAC_1_SQRT_2PI * exp(-0.5 * x * x)
}

struct Gelu;

impl candle_core::CustomOp1 for Gelu {
    fn name(&self) -> &'static str {
        "gelu"
    }

    fn cpu_fwd(
        &self,
        storage: &candle_core::CpuStorage,
        layout: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let input = crate::slices::contiguous_f32(storage, layout, "gelu")?;
        Ok((candle_core::CpuStorage::F32(crate::slices::map_values(input, gelu_value)), layout.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.contiguous()?.apply_op2_no_bwd(arg, &GeluGrad)?))
    }
}

/// The incoming gradient times GELU's slope at the input.
struct GeluGrad;

impl candle_core::CustomOp2 for GeluGrad {
    fn name(&self) -> &'static str {
        "gelu-grad"
    }

    fn cpu_fwd(
        &self,
        gs: &candle_core::CpuStorage,
        gl: &candle_core::Layout,
        xs: &candle_core::CpuStorage,
        xl: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let [g, x] = crate::slices::contiguous_inputs([(gs, gl), (xs, xl)], "gelu")?;
        let values = crate::slices::map_zip([g, x], |[g, x]| g * gelu_slope(x));
        Ok((candle_core::CpuStorage::F32(values), gl.shape().clone()))
    }
}

/// Softmax over the last dimension as one op with its own backward (candle_nn's is five ops each
/// way, with broadcast reductions whose per-op cost dominates at the transformer's sizes; candle's
/// fused `softmax_last_dim` drops gradients). The backward is y * (g - sum(g * y)) per row.
pub fn softmax_last_dim(xs: &Tensor) -> Result<Tensor> {
    if xs.dtype() != candle_core::DType::F32 || xs.rank() == 0 {
        candle_core::bail!(
            "softmax is implemented for f32 tensors of rank 1 or more, got {:?} {:?}",
            xs.dtype(),
            xs.dims()
        )
    }
    xs.contiguous()?.apply_op1(Softmax)
}

struct Softmax;

/// A row of logits replaced by its softmax, shifted by the row's maximum so that no exponential
/// overflows (also the attention op's).
pub(crate) fn softmax_in_place(row: &mut [f32]) {
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    row.iter_mut().for_each(|v| *v = (*v - max).exp());
    let sum: f32 = row.iter().sum();
    row.iter_mut().for_each(|v| *v /= sum);
}

impl candle_core::CustomOp1 for Softmax {
    fn name(&self) -> &'static str {
        "softmax"
    }

    fn cpu_fwd(
        &self,
        storage: &candle_core::CpuStorage,
        layout: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let x = crate::slices::contiguous_f32(storage, layout, "softmax")?;
        let width = layout.dims().last().copied().unwrap_or(1).max(1);
        let mut y = x.to_vec();
        y.chunks_exact_mut(width).for_each(softmax_in_place);
        Ok((candle_core::CpuStorage::F32(y), layout.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(res.apply_op2_no_bwd(&grad_res.contiguous()?, &SoftmaxGrad)?))
    }
}

/// The gradient of a softmax from its output y and the output's gradient g: y * (g - sum(g * y)).
struct SoftmaxGrad;

impl candle_core::CustomOp2 for SoftmaxGrad {
    fn name(&self) -> &'static str {
        "softmax-grad"
    }

    fn cpu_fwd(
        &self,
        ys: &candle_core::CpuStorage,
        yl: &candle_core::Layout,
        gs: &candle_core::CpuStorage,
        gl: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let [y, g] = crate::slices::contiguous_inputs([(ys, yl), (gs, gl)], "softmax")?;
        let width = yl.dims().last().copied().unwrap_or(1).max(1);
        let mut dx = Vec::with_capacity(y.len());
        for (y, g) in y.chunks_exact(width).zip(g.chunks_exact(width)) {
            let dot: f32 = y.iter().zip(g).map(|(y, g)| y * g).sum();
            dx.extend(y.iter().zip(g).map(|(y, g)| y * (g - dot)));
        }
        Ok((candle_core::CpuStorage::F32(dx), yl.shape().clone()))
    }
}

/// relu(h + skip) as one op (see [`ResidualRelu`]).
pub fn residual_relu(h: &Tensor, skip: &Tensor) -> Result<Tensor> {
    h.apply_op2(skip, ResidualRelu)
}

/// relu(h + skip), the end of a residual block, as one op: candle's add and relu would be two
/// nodes and seven passes over the block's output in the backward. Values and gradients are
/// candle's: the gradient passes where h + skip >= 0.
struct ResidualRelu;

impl candle_core::CustomOp2 for ResidualRelu {
    fn name(&self) -> &'static str {
        "residual-relu"
    }

    fn cpu_fwd(
        &self,
        hs: &candle_core::CpuStorage,
        hl: &candle_core::Layout,
        ss: &candle_core::CpuStorage,
        sl: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        if hl.shape() != sl.shape() {
            candle_core::bail!("residual-relu of {:?} and {:?}", hl.shape(), sl.shape())
        }
        let [h, skip] = contiguous_inputs([(hs, hl), (ss, sl)], "residual-relu")?;
        let values = map_zip([h, skip], |[h, s]| (h + s).max(0.0));
        Ok((candle_core::CpuStorage::F32(values), hl.shape().clone()))
    }

    fn bwd(&self, h: &Tensor, skip: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let masked = grad.contiguous()?.apply_op3_no_bwd(&h.contiguous()?, &skip.contiguous()?, &ResidualReluGrad)?;
        Ok((Some(masked.clone()), Some(masked)))
    }
}

/// The incoming gradient where h + skip >= 0, zero elsewhere.
struct ResidualReluGrad;

impl candle_core::CustomOp3 for ResidualReluGrad {
    fn name(&self) -> &'static str {
        "residual-relu-grad"
    }

    fn cpu_fwd(
        &self,
        gs: &candle_core::CpuStorage,
        gl: &candle_core::Layout,
        hs: &candle_core::CpuStorage,
        hl: &candle_core::Layout,
        ss: &candle_core::CpuStorage,
        sl: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let [g, h, skip] = contiguous_inputs([(gs, gl), (hs, hl), (ss, sl)], "residual-relu")?;
        // `>=` as candle's relu: a NaN sum passes no gradient.
        let masked = map_zip([g, h, skip], |[g, h, s]| if h + s >= 0.0 { g } else { 0.0 });
        Ok((candle_core::CpuStorage::F32(masked), gl.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{D, Device, Var};

    #[test]
    fn residual_relu_matches_candles_add_and_relu_in_values_and_gradients() {
        // Sums below, above and exactly at zero (candle's relu passes the gradient at zero), on
        // a short tensor and a long one.
        for len in [6, 1 << 16] {
            let pattern = [-2.0f32, -0.5, 0.0, 0.5, 1.0, 3.0];
            let h: Vec<f32> = (0..len).map(|i| pattern[i % 6] * (1.0 + (i / 6) as f32 * 1e-3)).collect();
            let skip: Vec<f32> = (0..len).map(|i| if i % 6 == 2 { 0.0 } else { 0.25 * (i % 5) as f32 }).collect();
            let h = Var::new(h, &Device::Cpu).expect("h");
            let skip = Var::new(skip, &Device::Cpu).expect("skip");
            let probe = Tensor::arange(0f32, len as f32, &Device::Cpu).expect("probe");
            let ours = h.as_tensor().apply_op2(skip.as_tensor(), ResidualRelu).expect("ours");
            let theirs = (h.as_tensor() + skip.as_tensor()).and_then(|t| t.relu()).expect("candle");
            let values = |t: &Tensor| t.to_vec1::<f32>().expect("values");
            assert_eq!(values(&ours), values(&theirs), "values, length {len}");
            let grads = |y: &Tensor| (y * &probe).and_then(|t| t.sum_all()?.backward()).expect("backward");
            let (g_ours, g_theirs) = (grads(&ours), grads(&theirs));
            for var in [&h, &skip] {
                let (a, b) = (g_ours.get(var).expect("ours"), g_theirs.get(var).expect("candle's"));
                assert_eq!(values(a), values(b), "gradients, length {len}");
            }
            assert_eq!(values(g_ours.get(&h).expect("grad"))[2], 2.0, "an exact zero sum passes its gradient");
        }
    }

    #[test]
    fn fused_softmax_matches_candle_nns_in_values_and_gradients() {
        let dev = Device::Cpu;
        for dims in [vec![3, 4, 7], vec![6, 16], vec![5]] {
            // Large logits too: the shift by the row's maximum keeps them finite.
            let x = Var::from_tensor(&(Tensor::randn(0f32, 3.0, dims.as_slice(), &dev).expect("x") * 10.0).expect("x"))
                .expect("var");
            let ours = softmax_last_dim(x.as_tensor()).expect("ours");
            let theirs = candle_nn::ops::softmax(x.as_tensor(), D::Minus1).expect("candle");
            let values = |t: &Tensor| t.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("values");
            let worst = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
            assert!(values(&ours).iter().all(|v| v.is_finite()), "{dims:?}");
            assert!(worst(&values(&ours), &values(&theirs)) < 1e-6, "values, {dims:?}");
            let probe = Tensor::randn(0f32, 1.0, ours.dims(), &dev).expect("probe");
            let grads = |y: &Tensor| (y * &probe).and_then(|t| t.sum_all()?.backward()).expect("backward");
            let (g_ours, g_theirs) = (grads(&ours), grads(&theirs));
            let (a, b) = (g_ours.get(&x).expect("ours"), g_theirs.get(&x).expect("candle's"));
            assert!(worst(&values(a), &values(b)) < 1e-5, "gradients, {dims:?}");
        }
        assert!(softmax_last_dim(&Tensor::new(&[1.0f64], &Device::Cpu).expect("f64")).is_err());
    }

    #[test]
    fn the_polynomial_exp_is_within_two_ulp_of_the_exact_value() {
        for i in -8700..=8800 {
            let x = i as f32 * 0.01;
            let (got, want) = (f64::from(exp(x)), f64::from(x).exp());
            // 2 ulp of a value in [2^e, 2^(e + 1)) is at most 2^(e - 22) <= want * 2^-22.
            assert!((got - want).abs() <= want * 2f64.powi(-22), "exp({x}) = {got}, want {want}");
        }
    }

    #[test]
    fn gelu_and_its_gradient_match_the_exact_erf_form() {
        // erf in f64: its Taylor series near zero, the continued fraction of erfc beyond.
        let erf = |x: f64| {
            if x.abs() > 2.5 {
                let z = x.abs();
                let fraction = (1..80).rev().fold(z, |k, n| z + n as f64 / 2.0 / k);
                return x.signum() * (1.0 - (-z * z).exp() / std::f64::consts::PI.sqrt() / fraction);
            }
            let (mut term, mut sum) = (x, x);
            for n in 1..200 {
                term *= -x * x / n as f64;
                sum += term / (2 * n + 1) as f64;
            }
            sum * 2.0 / std::f64::consts::PI.sqrt()
        };
        let values: Vec<f32> = (-400..=400).map(|i| i as f32 * 0.025).chain([-30.0, -9.5, 12.0, 40.0]).collect();
        let x = Var::new(values.as_slice(), &Device::Cpu).expect("x");
        let y = gelu(x.as_tensor()).expect("gelu");
        let grad = y.sum_all().and_then(|s| s.backward()).expect("backward");
        let slopes = grad.get(&x).expect("gradient").to_vec1::<f32>().expect("slopes");
        for ((&v, &got), &slope) in values.iter().zip(&y.to_vec1::<f32>().expect("y")).zip(&slopes) {
            let v64 = f64::from(v);
            let phi = 0.5 * (1.0 + erf(v64 / std::f64::consts::SQRT_2));
            let density = (-0.5 * v64 * v64).exp() / (2.0 * std::f64::consts::PI).sqrt();
            let tolerance = 1e-6 * v64.abs().max(1.0);
            assert!((f64::from(got) - v64 * phi).abs() < tolerance, "gelu({v}) = {got}, want {}", v64 * phi);
            let want = phi + v64 * density;
            assert!((f64::from(slope) - want).abs() < 1e-6, "gelu'({v}) = {slope}, want {want}");
        }
        // And candle's own gelu_erf to the same precision.
        let theirs = x.as_tensor().gelu_erf().and_then(|t| t.to_vec1::<f32>()).expect("candle");
        let ours = y.to_vec1::<f32>().expect("y");
        for ((v, a), b) in values.iter().zip(&ours).zip(&theirs) {
            assert!((a - b).abs() <= 1e-6 * a.abs().max(1.0), "gelu({v}): ours {a}, candle's {b}");
        }
        assert!(gelu(&Tensor::new(&[1.0f64], &Device::Cpu).expect("f64")).is_err());
    }

    #[test]
    fn fused_mish_matches_its_formula_and_its_gradient_matches_finite_differences() {
        let values = [-30.0f32, -3.0, -0.5, 0.0, 0.7, 2.0, 25.0];
        let x = Var::new(&values[..], &Device::Cpu).expect("x");
        let y = mish(x.as_tensor()).expect("mish").to_vec1::<f32>().expect("y");
        for (&v, &got) in values.iter().zip(&y) {
            let want = f64::from(v) * (f64::from(v).exp().ln_1p()).tanh();
            assert!((f64::from(got) - want).abs() < 1e-5, "mish({v}) = {got}, want {want}");
        }
        let grads = mish(x.as_tensor()).expect("mish").sum_all().expect("sum").backward().expect("backward");
        let slope = grads.get(&x).expect("grad").to_vec1::<f32>().expect("slope");
        for (&v, &got) in values.iter().zip(&slope) {
            let h = 1e-3;
            let f = |x: f64| x * (x.exp().ln_1p()).tanh();
            let want = (f(f64::from(v) + h) - f(f64::from(v) - h)) / (2.0 * h);
            assert!((f64::from(got) - want).abs() < 1e-3, "mish'({v}) = {got}, want {want}");
        }
        assert!(mish(&Tensor::new(&[1.0f64], &Device::Cpu).expect("f64")).is_err());
    }
}
