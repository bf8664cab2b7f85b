//! A direct 3x3 "same" convolution (stride 1, padding 1) with AVX-512, through pulp's safe SIMD:
//! the output of such convolutions that nothing trains, and the input gradient of every one (a
//! convolution of the same shape). The patch-matrix product writes nine values a pixel and
//! channel and gemm reads them back (or col2im sums them); here a block of output positions and output channels stays in registers while the
//! taps and input channels stream through, the inputs broadcast from a channel-last copy of the
//! batch with a zero border and a panel of the kernel held in L1. The kernel rows that fall in the
//! padding above and below are skipped. Where it does not apply (other geometries, output channels
//! not a multiple of its block, a CPU without AVX-512) the caller takes the patch-matrix product.

use crate::slices::for_each_chunk;
use pulp::{Simd, WithSimd};

/// The shape of a convolution over a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Geometry {
    pub batch: usize,
    pub channels: usize,
    pub height: usize,
    pub width: usize,
    pub out: usize,
}

/// Lanes of an AVX-512 f32 vector: output channels a vector holds.
const LANES: usize = 16;

/// Input channels of a kernel panel: 128 channels of a tap for 64 output channels, 32 KiB.
const PANEL: usize = 128;

/// Output positions a pass over the kernel covers: its accumulators, 1024 positions of 64
/// channels, stay in L2.
const TILE_POSITIONS: usize = 1024;

/// `x` [B, C, H, W] convolved with `weight` [O, C, 3, 3] at stride 1 with padding 1, through a
/// ReLU when `relu`: [B, O, H, W]. None where the direct kernel does not apply.
pub(crate) fn conv3x3(x: &[f32], weight: &[f32], g: Geometry, relu: bool) -> Option<Vec<f32>> {
    let (positions, block) = blocking(g)?;
    let simd = avx512()?;
    if x.len() != g.batch * g.channels * g.height * g.width || weight.len() != g.out * g.channels * 9 {
        return None;
    }
    let input = bordered_channels_last(x, g);
    let panels = kernel_panels(weight, g, block * LANES);
    let plane = g.out * g.height * g.width;
    // Whole chunks of images: the largest count that divides the batch and fits the tile.
    let most = (TILE_POSITIONS / (g.height * g.width)).clamp(1, g.batch);
    let images = (1..=most).rev().find(|n| g.batch.is_multiple_of(*n)).unwrap_or(1);
    let mut y = vec![0f32; g.batch * plane];
    // Groups of images are independent: in parallel on rayon's threads for large batches.
    for_each_chunk(&mut y, images * plane, |chunk, y| {
        let first = chunk * images;
        let kernel = Kernel { input: &input, panels: &panels, g, first, y, relu };
        match (positions, block) {
            (8, 2) => Simd::vectorize(simd, Blocked::<'_, '_, 8, 2>(kernel)),
            (4, 4) => Simd::vectorize(simd, Blocked::<'_, '_, 4, 4>(kernel)),
            _ => Simd::vectorize(simd, Blocked::<'_, '_, 4, 2>(kernel)),
        }
    });
    Some(y)
}

/// Whether [`conv3x3`] takes a convolution of this shape on this CPU.
pub(crate) fn applies(g: Geometry) -> bool {
    blocking(g).is_some() && avx512().is_some()
}

/// Output positions along a row and output-channel vectors held in registers (their product is
/// the accumulators, 8 or 16 of AVX-512's 32 registers), for a geometry the kernel covers.
fn blocking(g: Geometry) -> Option<(usize, usize)> {
    let fits = |vectors: usize| g.out.is_multiple_of(vectors * LANES);
    if g.batch == 0 || g.channels == 0 || g.height == 0 {
        return None;
    }
    if g.width.is_multiple_of(8) && fits(2) {
        Some((8, 2))
    } else if g.width.is_multiple_of(4) && fits(4) {
        Some((4, 4))
    } else if g.width.is_multiple_of(4) && fits(2) {
        Some((4, 2))
    } else {
        None
    }
}

#[cfg(target_arch = "x86_64")]
fn avx512() -> Option<pulp::x86::V4> {
    pulp::x86::V4::try_new()
}

#[cfg(not(target_arch = "x86_64"))]
fn avx512() -> Option<pulp::Scalar> {
    None
}

/// [B, C, H, W] to [B, H + 2, W + 2, C] with a zero border: each position's channels side by side,
/// so that a block of positions reads its inputs from one run.
fn bordered_channels_last(x: &[f32], g: Geometry) -> Vec<f32> {
    let (c, h, w) = (g.channels, g.height, g.width);
    let mut bordered = vec![0f32; g.batch * (h + 2) * (w + 2) * c];
    for (image, out) in x.chunks_exact(c * h * w).zip(bordered.chunks_exact_mut((h + 2) * (w + 2) * c)) {
        for (channel, plane) in image.chunks_exact(h * w).enumerate() {
            for (y, row) in plane.chunks_exact(w).enumerate() {
                let line = &mut out[((y + 1) * (w + 2) + 1) * c..][..w * c];
                line.iter_mut().skip(channel).step_by(c).zip(row).for_each(|(d, &v)| *d = v);
            }
        }
    }
    bordered
}

/// [O, C, 3, 3] to panels [O / width][9][C][width]: for each block of `width` output channels
/// and each tap, one run per input channel.
fn kernel_panels(weight: &[f32], g: Geometry, width: usize) -> Vec<f32> {
    let c = g.channels;
    let mut panels = vec![0f32; weight.len()];
    for (o, kernel) in weight.chunks_exact(c * 9).enumerate() {
        let (block, lane) = (o / width, o % width);
        for (channel, taps) in kernel.chunks_exact(9).enumerate() {
            for (tap, &v) in taps.iter().enumerate() {
                panels[((block * 9 + tap) * c + channel) * width + lane] = v;
            }
        }
    }
    panels
}

/// The images from `first` on whose outputs `y` holds: [images, O, H, W].
struct Kernel<'a, 'y> {
    input: &'a [f32],
    panels: &'a [f32],
    g: Geometry,
    first: usize,
    y: &'y mut [f32],
    relu: bool,
}

/// [`Kernel`] with `P` positions and `V` output-channel vectors in registers.
struct Blocked<'a, 'y, const P: usize, const V: usize>(Kernel<'a, 'y>);

impl<const P: usize, const V: usize> WithSimd for Blocked<'_, '_, P, V> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let Kernel { input, panels, g, first, y, relu } = self.0;
        // The panels are laid out in blocks of LANES output channels: only AVX-512 runs this.
        debug_assert_eq!(S::F32_LANES, LANES, "a kernel for {LANES}-lane vectors");
        let (c, h, w) = (g.channels, g.height, g.width);
        let (plane, bordered) = (h * w, (h + 2) * (w + 2) * c);
        let images = y.len() / (g.out * plane);
        let (panels, _) = S::as_simd_f32s(panels);
        // Per position of these images, V vectors of accumulated outputs.
        let mut sums = vec![simd.splat_f32s(0.0); images * plane * V];
        let mut lanes = vec![0f32; S::F32_LANES];
        for block in 0..g.out / (V * LANES) {
            sums.iter_mut().for_each(|v| *v = simd.splat_f32s(0.0));
            for tap in 0..9 {
                let (ky, kx) = (tap / 3, tap % 3);
                for start in (0..c).step_by(PANEL) {
                    let len = PANEL.min(c - start);
                    let panel = &panels[((block * 9 + tap) * c + start) * V..][..len * V];
                    for image in 0..images {
                        let input = &input[(first + image) * bordered..][..bordered];
                        // Rows whose tap at this kernel row reads the zero border add nothing.
                        for row in (0..h).filter(|&r| (1..=h).contains(&(r + ky))) {
                            for x0 in (0..w).step_by(P) {
                                let inputs = &input[((row + ky) * (w + 2) + x0 + kx) * c + start..];
                                let at = ((image * h + row) * w + x0) * V;
                                accumulate::<S, P, V>(simd, &mut sums[at..][..P * V], panel, inputs, c, len);
                            }
                        }
                    }
                }
            }
            // [positions][vectors] to [O, H, W] for each image.
            for (position, vectors) in sums.chunks_exact(V).enumerate() {
                let (image, pixel) = (position / plane, position % plane);
                for (v, &vector) in vectors.iter().enumerate() {
                    let (head, _) = S::as_mut_simd_f32s(&mut lanes);
                    head[0] = vector;
                    let o = (block * V + v) * LANES;
                    let out = y[(image * g.out + o) * plane + pixel..].iter_mut().step_by(plane);
                    out.zip(&lanes).for_each(|(d, &s)| *d = if relu { s.max(0.0) } else { s });
                }
            }
        }
    }
}

/// One block of `P` positions and `V` vectors: `sums += panel^T inputs` over `len` input
/// channels, the position p's channel k at `inputs[p * stride + k]`.
#[inline(always)]
fn accumulate<S: Simd, const P: usize, const V: usize>(
    simd: S,
    sums: &mut [S::f32s],
    panel: &[S::f32s],
    inputs: &[f32],
    stride: usize,
    len: usize,
) {
    let mut acc: [[S::f32s; V]; P] = core::array::from_fn(|p| core::array::from_fn(|v| sums[p * V + v]));
    let inputs: [&[f32]; P] = core::array::from_fn(|p| &inputs[p * stride..][..len]);
    for (k, weights) in panel.chunks_exact(V).enumerate().take(len) {
        let weights: [S::f32s; V] = core::array::from_fn(|v| weights[v]);
        for (acc, input) in acc.iter_mut().zip(&inputs) {
            let x = simd.splat_f32s(input[k]);
            for (a, &w) in acc.iter_mut().zip(&weights) {
                *a = simd.mul_add_e_f32s(x, w, *a);
            }
        }
    }
    for (p, acc) in acc.iter().enumerate() {
        sums[p * V..][..V].copy_from_slice(acc);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("values")
    }

    #[test]
    fn matches_candle_conv2d_at_every_blocking() {
        let dev = Device::Cpu;
        // (channels, out, height, width, batch): 8 positions x 2 vectors, 4 x 4, 4 x 2 with more
        // input channels than a panel, a non-square map, and 70 images of 4x4 in two chunks.
        let cases = [(3, 32, 8, 8, 2), (5, 64, 4, 4, 3), (130, 32, 4, 4, 2), (4, 32, 16, 8, 1), (6, 64, 4, 4, 70)];
        for (c, o, h, w, batch) in cases {
            let x = Tensor::randn(0f32, 1.0, (batch, c, h, w), &dev).expect("x");
            let weight = Tensor::randn(0f32, 0.3, (o, c, 3, 3), &dev).expect("w");
            let g = Geometry { batch, channels: c, height: h, width: w, out: o };
            for relu in [false, true] {
                let ours = conv3x3(&values(&x), &values(&weight), g, relu);
                let Some(ours) = ours else {
                    assert!(avx512().is_none(), "{g:?} not taken with AVX-512");
                    continue;
                };
                let theirs = x.conv2d(&weight, 1, 1, 1, 1).expect("candle");
                let theirs = values(&if relu { theirs.relu().expect("relu") } else { theirs });
                assert_eq!(ours.len(), theirs.len(), "{g:?}");
                let worst = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
                assert!(worst < 1e-4, "{g:?} relu {relu}: off by {worst}");
            }
        }
    }

    #[test]
    fn geometries_outside_its_blocks_are_left_to_the_patch_product() {
        let g = Geometry { batch: 2, channels: 3, height: 4, width: 4, out: 32 };
        let x = vec![0.5f32; 2 * 3 * 16];
        let weight = |o: usize| vec![0.1f32; o * 3 * 9];
        assert_eq!(conv3x3(&x, &weight(32), g, false).is_some(), avx512().is_some());
        // Output channels not a multiple of 32, a width not a multiple of 4, an empty batch.
        assert!(conv3x3(&x, &weight(5), Geometry { out: 5, ..g }, false).is_none());
        assert!(conv3x3(&x, &weight(32), Geometry { width: 6, height: 1, ..g }, false).is_none());
        assert!(conv3x3(&[], &weight(32), Geometry { batch: 0, ..g }, false).is_none());
    }
}
