//! Group normalisation as one op with its own backward, optionally followed by a ReLU. candle_nn's
//! GroupNorm is a chain of about ten elementwise and reduction ops (each a pass over the tensor,
//! and as many again backward), and every convolution of the encoder and the U-Net is followed by
//! one: fused, each direction is two passes.

use crate::slices::{LANES, contiguous_inputs, map_chunks, mean_and_rstd, norm_gradients, relu_gradient};
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use std::sync::OnceLock;

/// Group normalisation of `xs` [B, C, ...] over `groups` groups of channels, with a per-channel
/// scale `weight` [C] and shift `bias` [C], followed by a ReLU in the same pass when `relu`.
pub fn group_norm(xs: &Tensor, weight: &Tensor, bias: &Tensor, groups: usize, eps: f32, relu: bool) -> Result<Tensor> {
    let channels = xs.dims().get(1).copied().unwrap_or(0);
    if groups == 0 || !channels.is_multiple_of(groups) {
        candle_core::bail!("GroupNorm: {channels} channels do not split into {groups} groups");
    }
    if xs.rank() < 2 || weight.dims() != [channels] || bias.dims() != [channels] {
        candle_core::bail!("GroupNorm of {:?} channels applied to {:?}", weight.dims(), xs.dims());
    }
    if xs.dtype() != candle_core::DType::F32 {
        candle_core::bail!("GroupNorm is implemented for f32 tensors, got {:?}", xs.dtype());
    }
    let op = GroupNormOp { groups, eps, relu, statistics: OnceLock::new() };
    xs.contiguous()?.apply_op3(weight, bias, op)
}

/// The geometry of a [B, C, S...] tensor split into groups of channels.
#[derive(Debug, Clone, Copy)]
struct Groups {
    groups: usize,
    channels: usize,
    /// Elements per channel of one sample.
    spatial: usize,
}

impl Groups {
    fn of(dims: &[usize], groups: usize) -> Self {
        Self { groups, channels: dims[1], spatial: dims[2..].iter().product() }
    }

    fn per_group(&self) -> usize {
        self.channels / self.groups * self.spatial
    }

    /// The first channel of group block `index` (blocks run over samples, then groups).
    fn first_channel(&self, index: usize) -> usize {
        index % self.groups * (self.channels / self.groups)
    }
}

struct GroupNormOp {
    groups: usize,
    eps: f32,
    relu: bool,
    /// Each group's (mean, 1 / std), from the forward, for the backward.
    statistics: OnceLock<Vec<(f32, f32)>>,
}

impl CustomOp3 for GroupNormOp {
    fn name(&self) -> &'static str {
        if self.relu { "group-norm-relu" } else { "group-norm" }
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
        let [x, weight, bias] = contiguous_inputs([(xs, xl), (ws, wl), (bs, bl)], "GroupNorm")?;
        let geometry = Groups::of(xl.dims(), self.groups);
        let spatial = geometry.spatial;
        let mut y = vec![0f32; x.len()];
        let per_group = geometry.per_group();
        let statistics = map_chunks(&mut y, per_group, |index, y| {
            let x = &x[index * per_group..][..per_group];
            let (mean, rstd) = mean_and_rstd(x, self.eps);
            let first = geometry.first_channel(index);
            for (c, (y, x)) in y.chunks_exact_mut(spatial).zip(x.chunks_exact(spatial)).enumerate() {
                let (scale, shift) = (rstd * weight[first + c], bias[first + c] - mean * rstd * weight[first + c]);
                for (y, &x) in y.iter_mut().zip(x) {
                    let v = x * scale + shift;
                    *y = if self.relu { v.max(0.0) } else { v };
                }
            }
            (mean, rstd)
        });
        // An op runs its forward once: a second `set` cannot happen.
        let _ = self.statistics.set(statistics);
        Ok((CpuStorage::F32(y), xl.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let Some(statistics) = self.statistics.get() else {
            candle_core::bail!("a GroupNorm's backward ran before its forward")
        };
        let grad = grad.contiguous()?;
        let backward = GroupNormGrad { groups: self.groups, statistics, weight: weight.to_vec1()?, relu: self.relu };
        let packed = x.apply_op3_no_bwd(&grad, y, &backward)?;
        norm_gradients(&packed, x, weight.dim(0)?)
    }
}

/// GroupNorm's gradients from (x, output gradient, output), packed into one vector: the input's,
/// then the weight's, then the bias's. With x_hat the normalised input and g = grad * weight,
/// dx = rstd * (g - mean(g) - x_hat * mean(g * x_hat)) over each group. With the fused ReLU the
/// incoming gradient counts only where the output is positive.
struct GroupNormGrad<'a> {
    groups: usize,
    /// The forward's (mean, 1 / std) of each group.
    statistics: &'a [(f32, f32)],
    /// The per-channel scale (a few values, copied).
    weight: Vec<f32>,
    relu: bool,
}

impl CustomOp3 for GroupNormGrad<'_> {
    fn name(&self) -> &'static str {
        "group-norm-grad"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
        ys: &CpuStorage,
        yl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let [x, grad, y] = contiguous_inputs([(xs, xl), (gs, gl), (ys, yl)], "GroupNorm")?;
        let relu = self.relu;
        let masked = move |g: f32, y: f32| if relu { relu_gradient(g, y) } else { g };
        let weight = &self.weight;
        let geometry = Groups::of(xl.dims(), self.groups);
        let (spatial, per_group) = (geometry.spatial, geometry.per_group());
        let mut packed = vec![0f32; x.len() + 2 * geometry.channels];
        let (dx, params) = packed.split_at_mut(x.len());
        // Each group block gives its input gradient and its channels' (weight, bias) partial sums.
        let partials: Vec<Vec<(f32, f32)>> = map_chunks(dx, per_group, |index, dx| {
            let range = index * per_group..(index + 1) * per_group;
            let (x, grad, y) = (&x[range.clone()], &grad[range.clone()], &y[range]);
            let (mean, rstd) = self.statistics[index];
            let first = geometry.first_channel(index);
            // Each channel's (x, grad, y) lines.
            let lines = || x.chunks_exact(spatial).zip(grad.chunks_exact(spatial).zip(y.chunks_exact(spatial)));
            let (mut sum_g, mut sum_g_xhat) = (0f64, 0f64);
            let param_sums = lines()
                .enumerate()
                .map(|(c, (x, (grad, y)))| {
                    let (d_weight, d_bias) = channel_sums(x, grad, y, mean, rstd, masked);
                    sum_g += f64::from(d_bias * weight[first + c]);
                    sum_g_xhat += f64::from(d_weight * weight[first + c]);
                    (d_weight, d_bias)
                })
                .collect();
            let n = per_group as f64;
            let (mean_g, mean_g_xhat) = ((sum_g / n) as f32, (sum_g_xhat / n) as f32);
            for (c, (dx, (x, (grad, y)))) in dx.chunks_exact_mut(spatial).zip(lines()).enumerate() {
                let w = weight[first + c];
                for (dx, (&x, (&g, &y))) in dx.iter_mut().zip(x.iter().zip(grad.iter().zip(y))) {
                    let (x_hat, g) = ((x - mean) * rstd, masked(g, y));
                    *dx = rstd * (g * w - mean_g - x_hat * mean_g_xhat);
                }
            }
            param_sums
        });
        // Summed over the batch in a fixed order, so the result does not depend on the threads.
        let (d_weight, d_bias) = params.split_at_mut(geometry.channels);
        for (index, sums) in partials.iter().enumerate() {
            let first = geometry.first_channel(index);
            for (c, &(w, b)) in sums.iter().enumerate() {
                d_weight[first + c] += w;
                d_bias[first + c] += b;
            }
        }
        let len = packed.len();
        Ok((CpuStorage::F32(packed), Shape::from(len)))
    }
}

/// One channel's sums of g * x_hat and of g (the gradients of its scale and shift), g being the
/// output gradient through the ReLU's mask if any, in [`LANES`] partial sums added up in f64.
fn channel_sums(
    x: &[f32],
    grad: &[f32],
    y: &[f32],
    mean: f32,
    rstd: f32,
    masked: impl Fn(f32, f32) -> f32,
) -> (f32, f32) {
    let terms = |x: f32, g: f32, y: f32| {
        let g = masked(g, y);
        (g * ((x - mean) * rstd), g)
    };
    let (mut d_weight, mut d_bias) = ([0f32; LANES], [0f32; LANES]);
    let (xs, gs, ys) = (x.chunks_exact(LANES), grad.chunks_exact(LANES), y.chunks_exact(LANES));
    let rest = xs.remainder().iter().zip(gs.remainder().iter().zip(ys.remainder()));
    for (x, (g, y)) in xs.zip(gs.zip(ys)) {
        for k in 0..LANES {
            let (w, b) = terms(x[k], g[k], y[k]);
            d_weight[k] += w;
            d_bias[k] += b;
        }
    }
    let total = |lanes: [f32; LANES]| lanes.iter().map(|&v| f64::from(v)).sum::<f64>();
    let (mut w, mut b) = (total(d_weight), total(d_bias));
    for (&x, (&g, &y)) in rest {
        let (dw, db) = terms(x, g, y);
        w += f64::from(dw);
        b += f64::from(db);
    }
    (w as f32, b as f32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{D, DType, Device, Var};

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).and_then(|d| d.abs()?.flatten_all()?.max(D::Minus1)?.to_scalar()).expect("diff")
    }

    #[test]
    fn matches_candle_nn_group_norm_and_its_gradients_with_and_without_relu() {
        let dev = Device::Cpu;
        for (dims, groups) in [(vec![3, 8, 5, 4], 4), (vec![2, 6, 7], 3), (vec![4, 4, 3, 3], 1)] {
            for relu in [false, true] {
                let channels = dims[1];
                let x =
                    Var::from_tensor(&(Tensor::randn(0f32, 2.0, dims.as_slice(), &dev).expect("x") + 0.5).expect("x"))
                        .expect("var");
                // Shared, non-trivial scale and shift for both.
                let scale = Var::from_tensor(&Tensor::randn(1f32, 0.5, channels, &dev).expect("w")).expect("var");
                let shift = Var::from_tensor(&Tensor::randn(0f32, 0.5, channels, &dev).expect("b")).expect("var");
                let theirs = candle_nn::GroupNorm::new(
                    scale.as_tensor().clone(),
                    shift.as_tensor().clone(),
                    channels,
                    groups,
                    1e-5,
                )
                .expect("theirs");
                let a = group_norm(x.as_tensor(), scale.as_tensor(), shift.as_tensor(), groups, 1e-5, relu)
                    .expect("forward");
                let b = candle_core::Module::forward(&theirs, x.as_tensor()).expect("forward");
                let b = if relu { b.relu().expect("relu") } else { b };
                let case = format!("{dims:?} groups {groups} relu {relu}");
                assert!(max_diff(&a, &b) < 1e-4, "forward, {case}");
                let probe = Tensor::randn(0f32, 1.0, a.dims(), &dev).expect("probe");
                let ga = (a * &probe).and_then(|t| t.sum_all()?.backward()).expect("bwd");
                let gb = (b * &probe).and_then(|t| t.sum_all()?.backward()).expect("bwd");
                for (var, name) in [(&x, "x"), (&scale, "weight"), (&shift, "bias")] {
                    let (ga, gb) = (ga.get(var).expect("grad"), gb.get(var).expect("grad"));
                    assert!(max_diff(ga, gb) < 1e-3, "gradient of {name}, {case}");
                }
            }
        }
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let dev = Device::Cpu;
        // Large enough for the parallel paths (see `kernels`).
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (8, 16, 32, 32), &dev).expect("x")).expect("var");
        let weight = Tensor::randn(1f32, 0.5, 16, &dev).expect("w");
        let bias = Tensor::zeros(16, DType::F32, &dev).expect("b");
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
            pool.install(|| {
                let y = group_norm(x.as_tensor(), &weight, &bias, 4, 1e-5, true).expect("y");
                let grads = y.sqr().and_then(|s| s.sum_all()?.backward()).expect("bwd");
                [y, grads.get(&x).expect("gx").clone()]
                    .map(|t| t.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("values"))
            })
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn refuses_channels_that_do_not_split_into_groups_and_mismatched_inputs() {
        let zeros = |dims: &[usize]| Tensor::zeros(dims, DType::F32, &Device::Cpu).expect("zeros");
        let (weight, bias) = (zeros(&[8]), zeros(&[8]));
        let err = group_norm(&zeros(&[2, 8, 4]), &weight, &bias, 3, 1e-5, false).expect_err("8 into 3");
        assert!(err.to_string().contains("8 channels do not split into 3 groups"), "{err}");
        assert!(group_norm(&zeros(&[2, 6, 4]), &weight, &bias, 2, 1e-5, false).is_err(), "6 channels for 8");
    }
}
