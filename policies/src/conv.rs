//! Convolutions as im2col + matrix multiply. candle 0.11's CPU conv2d backward is slow (it runs
//! transposed convolutions), and its conv1d kernel gradient is wrong for batches above one; here
//! the patch gathering and its adjoint are two small custom ops and candle's gemm does the rest,
//! so forward and backward are both one copy and one matrix product.

use candle_core::{CpuStorage, CustomOp1, Layout, Module, Result, Shape, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

/// Patch geometry of a convolution over [B, C, H, W] with a kh x kw kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Patches {
    channels: usize,
    height: usize,
    width: usize,
    kh: usize,
    kw: usize,
    stride: usize,
    /// Zero padding of height and width.
    pad: (usize, usize),
}

impl Patches {
    fn out_size(&self) -> Result<(usize, usize)> {
        let span = |len: usize, pad: usize, k: usize| (len + 2 * pad).checked_sub(k).map(|s| s / self.stride + 1);
        match (span(self.height, self.pad.0, self.kh), span(self.width, self.pad.1, self.kw)) {
            (Some(h), Some(w)) => Ok((h, w)),
            _ => candle_core::bail!("convolution input {}x{} is smaller than its kernel", self.height, self.width),
        }
    }

    /// Calls `f(output position, patch row, input index)` for every in-bounds tap of one image.
    fn for_each_tap(&self, mut f: impl FnMut(usize, usize, usize)) -> Result<()> {
        let (ho, wo) = self.out_size()?;
        for c in 0..self.channels {
            for ky in 0..self.kh {
                for kx in 0..self.kw {
                    let row = (c * self.kh + ky) * self.kw + kx;
                    for oy in 0..ho {
                        let Some(y) = (oy * self.stride + ky).checked_sub(self.pad.0).filter(|y| *y < self.height)
                        else {
                            continue;
                        };
                        for ox in 0..wo {
                            let Some(x) = (ox * self.stride + kx).checked_sub(self.pad.1).filter(|x| *x < self.width)
                            else {
                                continue;
                            };
                            f(oy * wo + ox, row, (c * self.height + y) * self.width + x);
                        }
                    }
                }
            }
        }
        Ok(())
    }

    fn rows(&self) -> usize {
        self.channels * self.kh * self.kw
    }
}

fn contiguous_f32<'a>(storage: &'a CpuStorage, layout: &Layout) -> Result<&'a [f32]> {
    let Some((start, end)) = layout.contiguous_offsets() else { candle_core::bail!("im2col needs a contiguous input") };
    Ok(&storage.as_slice::<f32>()?[start..end])
}

/// [B, C, H, W] to patches [B, Ho*Wo, C*kh*kw]: one row per output position.
struct Im2Col(Patches);

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(storage, layout)?;
        let p = self.0;
        let (ho, wo) = p.out_size()?;
        let image = p.channels * p.height * p.width;
        let (rows, column) = (p.rows(), p.rows() * ho * wo);
        let batch = x.len() / image;
        let mut out = vec![0f32; batch * column];
        // Images are independent: gather them on rayon's threads (candle's gemm uses the same pool).
        out.par_chunks_exact_mut(column)
            .zip(x.par_chunks_exact(image))
            .try_for_each(|(cols, img)| p.for_each_tap(|pos, row, i| cols[pos * rows + row] = img[i]))?;
        Ok((CpuStorage::F32(out), Shape::from((batch, ho * wo, rows))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.contiguous()?.apply_op1_no_bwd(&Col2Im(self.0))?))
    }
}

/// The adjoint of [`Im2Col`]: columns back to [B, C, H, W], overlapping taps summed.
struct Col2Im(Patches);

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "col2im"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let cols = contiguous_f32(storage, layout)?;
        let p = self.0;
        let (ho, wo) = p.out_size()?;
        let image = p.channels * p.height * p.width;
        let (rows, column) = (p.rows(), p.rows() * ho * wo);
        let batch = cols.len() / column;
        let mut out = vec![0f32; batch * image];
        out.par_chunks_exact_mut(image)
            .zip(cols.par_chunks_exact(column))
            .try_for_each(|(img, c)| p.for_each_tap(|pos, row, i| img[i] += c[pos * rows + row]))?;
        Ok((CpuStorage::F32(out), Shape::from((batch, p.channels, p.height, p.width))))
    }
}

/// `x` [B, C, H, W] convolved with `weight` [O, C, kh, kw]: [B, O, Ho, Wo]. No dilation, no groups.
pub fn conv2d(x: &Tensor, weight: &Tensor, stride: usize, pad: (usize, usize)) -> Result<Tensor> {
    let (b, channels, height, width) = x.dims4()?;
    let (out, wc, kh, kw) = weight.dims4()?;
    if wc != channels {
        candle_core::bail!("convolution of {channels} input channels with a kernel for {wc}");
    }
    let patches = Patches { channels, height, width, kh, kw, stride: stride.max(1), pad };
    let (ho, wo) = patches.out_size()?;
    // One matrix product for the whole batch: [B*Ho*Wo, C*kh*kw] x [C*kh*kw, O].
    let cols = x.contiguous()?.apply_op1(Im2Col(patches))?.reshape((b * ho * wo, patches.rows()))?;
    let product = cols.matmul(&weight.reshape((out, patches.rows()))?.t()?)?;
    product.reshape((b, ho * wo, out))?.transpose(1, 2)?.contiguous()?.reshape((b, out, ho, wo))
}

/// A 2D convolution layer without bias (a norm follows), with `candle_nn::conv2d_no_bias`'s
/// parameter name and initialisation.
#[derive(Debug, Clone)]
pub struct Conv2d {
    weight: Tensor,
    stride: usize,
    padding: usize,
}

impl Conv2d {
    pub fn new(
        input: usize,
        output: usize,
        kernel: usize,
        stride: usize,
        padding: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let weight =
            vb.get_with_hints((output, input, kernel, kernel), "weight", candle_nn::init::DEFAULT_KAIMING_NORMAL)?;
        Ok(Self { weight, stride, padding })
    }
}

impl Module for Conv2d {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        conv2d(xs, &self.weight, self.stride, (self.padding, self.padding))
    }
}

/// A 1D convolution over [B, C, L], with bias; parameters as `candle_nn::conv1d`'s: `weight`
/// [out, in, kernel] (Kaiming normal) and `bias` [out].
#[derive(Debug, Clone)]
pub struct Conv1d {
    weight: Tensor,
    bias: Tensor,
    padding: usize,
    stride: usize,
}

impl Conv1d {
    pub fn new(
        input: usize,
        output: usize,
        kernel: usize,
        padding: usize,
        stride: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let weight = vb.get_with_hints((output, input, kernel), "weight", candle_nn::init::DEFAULT_KAIMING_NORMAL)?;
        let bound = 1.0 / ((input * kernel) as f64).sqrt();
        let bias = vb.get_with_hints(output, "bias", candle_nn::Init::Uniform { lo: -bound, up: bound })?;
        Ok(Self { weight: weight.unsqueeze(2)?, bias: bias.reshape((1, output, 1))?, padding, stride })
    }
}

impl Module for Conv1d {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let out = conv2d(&xs.unsqueeze(2)?, &self.weight, self.stride, (0, self.padding))?.squeeze(2)?;
        out.broadcast_add(&self.bias)
    }
}

/// A 1D convolution with "same" padding for odd kernels.
pub fn conv1d_same(input: usize, output: usize, kernel: usize, vb: VarBuilder) -> Result<Conv1d> {
    Conv1d::new(input, output, kernel, kernel / 2, 1, vb)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{D, Device, Var};

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .and_then(|d| d.abs())
            .and_then(|d| d.flatten_all())
            .and_then(|d| d.max(D::Minus1))
            .and_then(|d| d.to_scalar())
            .expect("diff")
    }

    #[test]
    fn matches_candle_conv2d_forward_and_backward() {
        let dev = Device::Cpu;
        for (stride, pad, k, size) in [(1, 1, 3, 7), (2, 1, 3, 8), (2, 0, 1, 9), (1, 2, 5, 6)] {
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (3, 4, size, size), &dev).expect("x")).expect("var");
            let w = Var::from_tensor(&Tensor::randn(0f32, 0.3, (5, 4, k, k), &dev).expect("w")).expect("var");
            let ours = conv2d(x.as_tensor(), w.as_tensor(), stride, (pad, pad)).expect("ours");
            let theirs = x.as_tensor().conv2d(w.as_tensor(), pad, stride, 1, 1).expect("candle");
            assert_eq!(ours.dims(), theirs.dims());
            assert!(max_diff(&ours, &theirs) < 1e-4, "forward, stride {stride} pad {pad} k {k}");
            // candle's conv2d gradients are right (its conv1d's are not); compare against them.
            let probe = Tensor::randn(0f32, 1.0, ours.dims(), &dev).expect("probe");
            let g_ours = (ours * &probe).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
            let g_theirs = (theirs * &probe).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
            for var in [&x, &w] {
                let (a, b) = (g_ours.get(var).expect("grad"), g_theirs.get(var).expect("grad"));
                assert!(max_diff(a, b) < 1e-3, "gradient, stride {stride} pad {pad} k {k}");
            }
        }
    }

    #[test]
    fn conv1d_matches_a_hand_computed_example() {
        let vb = candle_nn::VarBuilder::zeros(candle_core::DType::F32, &Device::Cpu);
        let mut conv = conv1d_same(1, 1, 3, vb).expect("conv");
        conv.weight = Tensor::new(&[[[[1f32, 2.0, 3.0]]]], &Device::Cpu).expect("w");
        let x = Tensor::new(&[[[1f32, 0.0, 2.0]]], &Device::Cpu).expect("x");
        // Padded [0, 1, 0, 2, 0]: 0*1 + 1*2 + 0*3 = 2; 1 + 0 + 6 = 7; 0 + 4 + 0 = 4.
        let y = conv.forward(&x).expect("y").flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("v");
        assert_eq!(y, vec![2.0, 7.0, 4.0]);
    }
}
