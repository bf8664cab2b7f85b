//! Convolutions as im2col + gemm, with their own backward. candle 0.11's CPU conv2d backward is
//! slow (it runs transposed convolutions) and its conv1d kernel gradient is wrong for batches above
//! one. Here the patch matrix is laid out [C*kh*kw, B*Ho*Wo] (one row per kernel tap, the whole
//! batch along the columns), so the output, the kernel gradient and the input gradient are each
//! one matrix product over the whole batch, and a patch row is one shifted, masked copy of a phase
//! plane of the batch where the geometry allows (see `Patches::phased`), whole image lines else. An
//! optional ReLU is applied in the same pass that puts the output in [B, O, Ho, Wo] order, and its
//! mask in the pass that puts the gradient back: the elementwise passes around a convolution are
//! what dominated its time. A convolution is one op of the graph, with the patches inside it.
//! 3x3 "same" convolutions take [`crate::direct`]'s kernel for their input gradient and, where
//! neither input takes a gradient, for their output, when it applies.

use crate::direct::Geometry;
use crate::slices::{collect_rows, contiguous_f32, contiguous_inputs, for_each_chunk, map_zip, relu_gradient};
use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use std::borrow::Cow;
use std::ops::Range;
use std::sync::OnceLock;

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
    /// Output height and width.
    out: (usize, usize),
}

impl Patches {
    fn new(input: [usize; 3], kernel: (usize, usize), stride: usize, pad: (usize, usize)) -> Result<Self> {
        let [channels, height, width] = input;
        let stride = stride.max(1);
        let span = |len: usize, pad: usize, k: usize| (len + 2 * pad).checked_sub(k).map(|s| s / stride + 1);
        let (Some(ho), Some(wo)) = (span(height, pad.0, kernel.0), span(width, pad.1, kernel.1)) else {
            candle_core::bail!("convolution input {height}x{width} is smaller than its kernel")
        };
        Ok(Self { channels, height, width, kh: kernel.0, kw: kernel.1, stride, pad, out: (ho, wo) })
    }

    /// Patch rows: one per kernel tap.
    fn rows(&self) -> usize {
        self.channels * self.kh * self.kw
    }

    fn positions(&self) -> usize {
        self.out.0 * self.out.1
    }

    fn image(&self) -> usize {
        self.channels * self.height * self.width
    }

    /// The patch matrix of a batch, [rows, B*Ho*Wo].
    fn columns_layout(&self, batch: usize) -> Layout {
        Layout::contiguous((self.rows(), batch * self.positions()))
    }

    /// The output rows [lo, hi) whose tap at kernel row `ky` falls inside the image.
    fn valid_rows(&self, ky: usize) -> (usize, usize) {
        valid_span(self.height, self.pad.0, self.out.0, self.stride, ky)
    }

    /// The output columns [lo, hi) whose tap at kernel column `kx` falls inside the image.
    fn valid_columns(&self, kx: usize) -> (usize, usize) {
        valid_span(self.width, self.pad.1, self.out.1, self.stride, kx)
    }

    /// Where kernel tap (ky, kx) reads and writes: the valid output rows and columns, and the
    /// flat offset in the input plane of the first valid output position's input.
    fn tap(&self, ky: usize, kx: usize) -> Option<Tap> {
        let (rows, columns) = (self.valid_rows(ky), self.valid_columns(kx));
        if rows.0 == rows.1 || columns.0 == columns.1 {
            return None;
        }
        let y = rows.0 * self.stride + ky - self.pad.0;
        let x = columns.0 * self.stride + kx - self.pad.1;
        Some(Tap { rows, columns, first: y * self.width + x })
    }

    /// [`Patches::tap`] of every kernel tap, in row order within a channel: the same for every
    /// channel, so worked out once per convolution.
    fn taps(&self) -> Vec<Option<Tap>> {
        (0..self.kh * self.kw).map(|tap| self.tap(tap / self.kw, tap % self.kw)).collect()
    }

    /// Whether the input splits into stride x stride phase planes (the inputs at row y, column x
    /// with y and x fixed modulo the stride) each exactly the output's size: "same" padding at
    /// stride 1, or an image twice the output at stride 2. Then a tap reads one phase plane,
    /// shifted, and its patch row over the whole batch is one shifted, masked copy.
    fn phased(&self) -> bool {
        self.height == self.stride * self.out.0 && self.width == self.stride * self.out.1
    }

    /// For a phased convolution, the phase planes its taps read (phase py * stride + px, in
    /// order) and for each tap: which of them it reads, its shift in that plane (flat, over
    /// [B, Ho, Wo]) and which of the batch's output positions it reads inside the image (all
    /// ones) or in the padding (zero), as an AND mask for the values' bits.
    fn phase_taps(&self, batch: usize) -> (Vec<usize>, Vec<PhaseTap>) {
        let (ho, wo) = self.out;
        let split = |k: usize, pad: usize| {
            let d = k as isize - pad as isize;
            let s = self.stride as isize;
            (d.rem_euclid(s) as usize, d.div_euclid(s))
        };
        let taps: Vec<(usize, isize, isize)> = (0..self.kh * self.kw)
            .map(|tap| {
                let ((py, sy), (px, sx)) = (split(tap / self.kw, self.pad.0), split(tap % self.kw, self.pad.1));
                (py * self.stride + px, sy, sx)
            })
            .collect();
        let mut phases: Vec<usize> = taps.iter().map(|&(phase, ..)| phase).collect();
        phases.sort_unstable();
        phases.dedup();
        let inside = |o: usize, shift: isize, len: usize| (0..len as isize).contains(&(o as isize + shift));
        let taps = taps
            .into_iter()
            .map(|(phase, sy, sx)| {
                let image: Vec<u32> = (0..ho * wo)
                    .map(|q| if inside(q / wo, sy, ho) && inside(q % wo, sx, wo) { u32::MAX } else { 0 })
                    .collect();
                // Always found: `phases` holds every tap's phase.
                let plane = phases.iter().position(|&p| p == phase).unwrap_or(0);
                PhaseTap { plane, shift: sy * wo as isize + sx, mask: image.repeat(batch) }
            })
            .collect();
        (phases, taps)
    }

    /// A 3x3 kernel at stride 1 with padding 1, the geometry of [`crate::direct`].
    fn same_3x3(&self) -> bool {
        (self.kh, self.kw, self.stride, self.pad) == (3, 3, 1, (1, 1))
    }

    /// A 1x1 kernel without padding: its one patch row per channel is its phase plane itself.
    fn pointwise(&self) -> bool {
        self.kh * self.kw == 1 && self.pad == (0, 0)
    }
}

/// One kernel tap of a phased convolution (see [`Patches::phased`]).
#[derive(Debug, Clone)]
struct PhaseTap {
    /// Which of the convolution's phase planes it reads.
    plane: usize,
    shift: isize,
    mask: Vec<u32>,
}

impl PhaseTap {
    /// The positions of a patch row of `n` whose shifted source lies inside its phase block of
    /// `n` (the others are masked anyway), and where in the block those sources are.
    fn spans(&self, n: usize) -> (Range<usize>, Range<usize>) {
        let lo = self.shift.min(0).unsigned_abs().min(n);
        let hi = n.saturating_sub(self.shift.max(0).unsigned_abs()).max(lo);
        let from = lo.saturating_add_signed(self.shift);
        (lo..hi, from..from + (hi - lo))
    }
}

/// [B, C, H, W] to the phase planes `phases` of each channel, [C, phases, B, Ho, Wo] (see
/// [`Patches::phased`]).
fn to_phases(p: &Patches, x: &[f32], batch: usize, phases: &[usize]) -> Vec<f32> {
    let (ho, wo, s, n) = (p.out.0, p.out.1, p.stride, batch * p.positions());
    let mut planes = vec![0f32; p.channels * phases.len() * n];
    if s == 2 && phases == [0, 1, 2, 3] {
        // Every phase of stride 2 (a 3x3 kernel): each input row split into its even and odd
        // columns in one pass, where a phase at a time reads every row twice in short pieces.
        for_each_chunk(&mut planes, 4 * n, |c, block| {
            for (py, rows) in block.chunks_exact_mut(2 * n).enumerate() {
                let (even, odd) = rows.split_at_mut(n);
                let lines = even.chunks_exact_mut(wo).zip(odd.chunks_exact_mut(wo));
                let rows = (0..batch).flat_map(|b| {
                    let plane = &x[(b * p.channels + c) * p.height * p.width..][..p.height * p.width];
                    plane.chunks_exact(p.width).skip(py).step_by(2)
                });
                for ((even, odd), row) in lines.zip(rows) {
                    for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(row.chunks_exact(2)) {
                        (*e, *o) = (pair[0], pair[1]);
                    }
                }
            }
        });
        return planes;
    }
    for_each_chunk(&mut planes, n, |index, block| {
        let (c, phase) = (index / phases.len(), phases[index % phases.len()]);
        let (py, px) = (phase / s, phase % s);
        for (b, out) in block.chunks_exact_mut(ho * wo).enumerate() {
            let plane = &x[(b * p.channels + c) * p.height * p.width..][..p.height * p.width];
            if s == 1 {
                out.copy_from_slice(plane);
                continue;
            }
            for (i, line) in out.chunks_exact_mut(wo).enumerate() {
                let src = plane[(i * s + py) * p.width..][..p.width].chunks_exact(s);
                line.iter_mut().zip(src).for_each(|(v, x)| *v = x[px]);
            }
        }
    });
    planes
}

/// The adjoint of [`to_phases`]: each input element is in exactly one phase plane, and is zero
/// where no tap reads its phase.
fn from_phases(p: &Patches, planes: &[f32], batch: usize, phases: &[usize]) -> Vec<f32> {
    let (ho, wo, s, n) = (p.out.0, p.out.1, p.stride, batch * p.positions());
    let mut image = vec![0f32; batch * p.image()];
    for_each_chunk(&mut image, p.height * p.width, |index, plane| {
        let (b, c) = (index / p.channels, index % p.channels);
        if s == 2 && phases == [0, 1, 2, 3] {
            // Each image row from its even and odd columns' phase lines in one pass.
            let line = |phase: usize, i: usize| &planes[(c * 4 + phase) * n + b * ho * wo + i * wo..][..wo];
            for (y, row) in plane.chunks_exact_mut(p.width).enumerate() {
                let (even, odd) = (line(y % 2 * 2, y / 2), line(y % 2 * 2 + 1, y / 2));
                for (pair, (&e, &o)) in row.chunks_exact_mut(2).zip(even.iter().zip(odd)) {
                    (pair[0], pair[1]) = (e, o);
                }
            }
            return;
        }
        for (slot, &phase) in phases.iter().enumerate() {
            let src = &planes[(c * phases.len() + slot) * n + b * ho * wo..][..ho * wo];
            if s == 1 {
                plane.copy_from_slice(src);
                continue;
            }
            let (py, px) = (phase / s, phase % s);
            for (i, line) in src.chunks_exact(wo).enumerate() {
                let dst = plane[(i * s + py) * p.width..][..p.width].chunks_exact_mut(s);
                dst.zip(line).for_each(|(d, &v)| d[px] = v);
            }
        }
    });
    image
}

/// [`im2col`] of a phased convolution: each patch row one shifted, masked copy of a phase block.
fn im2col_phased(p: &Patches, x: &[f32], batch: usize) -> Vec<f32> {
    let n = batch * p.positions();
    let (phases, taps) = p.phase_taps(batch);
    let planes = to_phases(p, x, batch, &phases);
    if p.pointwise() {
        return planes;
    }
    collect_rows(p.rows(), n, |row| {
        let (c, tap) = (row / taps.len(), &taps[row % taps.len()]);
        let (inside, sources) = tap.spans(n);
        let src = &planes[(c * phases.len() + tap.plane) * n..][..n][sources];
        let values = src.iter().zip(&tap.mask[inside.clone()]).map(|(&v, &m)| f32::from_bits(v.to_bits() & m));
        std::iter::repeat_n(0.0, inside.start).chain(values).chain(std::iter::repeat_n(0.0, n - inside.end))
    })
}

/// [`col2im`] of a phased convolution: each channel's patch rows added, shifted and masked, into
/// its phase planes in tap order. A masked position adds +0.0, which leaves every sum unchanged
/// (no sum starting at +0.0 is ever -0.0), so the sums are the direct ones bit for bit.
fn col2im_phased(p: &Patches, cols: &[f32], batch: usize) -> Vec<f32> {
    let n = batch * p.positions();
    let (phases, taps) = p.phase_taps(batch);
    if p.pointwise() {
        return from_phases(p, cols, batch, &phases);
    }
    let mut planes = vec![0f32; p.channels * phases.len() * n];
    for_each_chunk(&mut planes, phases.len() * n, |c, blocks| {
        for (t, tap) in taps.iter().enumerate() {
            let row = &cols[(c * taps.len() + t) * n..][..n];
            let (inside, sources) = tap.spans(n);
            let dst = &mut blocks[tap.plane * n..][..n][sources];
            let sums = dst.iter_mut().zip(row[inside.clone()].iter().zip(&tap.mask[inside]));
            sums.for_each(|(d, (&v, &m))| *d += f32::from_bits(v.to_bits() & m));
        }
    });
    from_phases(p, &planes, batch, &phases)
}

/// The valid span of an axis for kernel offset `k`: output index o reads input o * stride + k -
/// pad, which must fall in [0, len).
fn valid_span(len: usize, pad: usize, out: usize, stride: usize, k: usize) -> (usize, usize) {
    let lo = pad.saturating_sub(k).div_ceil(stride).min(out);
    let hi = match (len + pad).checked_sub(k + 1) {
        Some(last) => (last / stride + 1).min(out),
        None => 0,
    };
    (lo, hi.max(lo))
}

/// One kernel tap's valid output rows and columns, and the input offset of the first of them.
#[derive(Debug, Clone, Copy)]
struct Tap {
    rows: (usize, usize),
    columns: (usize, usize),
    first: usize,
}

/// [B, C, H, W] to patches [C*kh*kw, B*Ho*Wo], zero where a tap falls in the padding.
fn im2col(p: &Patches, x: &[f32]) -> Vec<f32> {
    let batch = x.len() / p.image();
    if p.phased() {
        return im2col_phased(p, x, batch);
    }
    let (positions, wo, plane_len, stride) = (p.positions(), p.out.1, p.height * p.width, p.stride);
    let taps = p.taps();
    let mut cols = vec![0f32; p.rows() * batch * positions];
    // Rows are independent: large batches fill them on rayon's threads (as candle's gemm).
    for_each_chunk(&mut cols, batch * positions, |row, line| {
        let (c, tap) = (row / taps.len(), row % taps.len());
        let Some(tap) = taps[tap] else { return };
        let Tap { rows: (top, bottom), columns: (lo, hi), first } = tap;
        for (b, block) in line.chunks_exact_mut(positions).enumerate() {
            let plane = &x[(b * p.channels + c) * plane_len..][..plane_len];
            for (i, oy) in (top..bottom).enumerate() {
                let src = &plane[first + i * stride * p.width..];
                let out = &mut block[oy * wo + lo..oy * wo + hi];
                if stride == 1 {
                    out.copy_from_slice(&src[..hi - lo]);
                } else {
                    out.iter_mut().zip(src.iter().step_by(stride)).for_each(|(v, &s)| *v = s);
                }
            }
        }
    });
    cols
}

/// The adjoint of [`im2col`]: patches [C*kh*kw, B*Ho*Wo] back to [B, C, H, W], overlapping taps
/// summed in tap order (fixed, so the result does not depend on the thread count). Each channel's
/// taps are summed into a [B, H, W] block first, reading the patch rows front to back, then the
/// blocks are put in [B, C, H, W] order: summing plane by plane would read the rows at a stride.
fn col2im(p: &Patches, cols: &[f32], batch: usize) -> Vec<f32> {
    if p.phased() {
        return col2im_phased(p, cols, batch);
    }
    let (positions, wo, stride, plane_len) = (p.positions(), p.out.1, p.stride, p.height * p.width);
    let taps = p.taps();
    let mut by_channel = vec![0f32; batch * p.image()];
    for_each_chunk(&mut by_channel, batch * plane_len, |c, planes| {
        for (tap, geometry) in taps.iter().enumerate() {
            let Some(Tap { rows: (top, bottom), columns: (lo, hi), first }) = *geometry else { continue };
            let row = &cols[(c * taps.len() + tap) * batch * positions..][..batch * positions];
            for (plane, block) in planes.chunks_exact_mut(plane_len).zip(row.chunks_exact(positions)) {
                for (i, oy) in (top..bottom).enumerate() {
                    let dst = &mut plane[first + i * stride * p.width..];
                    let line = &block[oy * wo + lo..oy * wo + hi];
                    if stride == 1 {
                        dst[..hi - lo].iter_mut().zip(line).for_each(|(d, &v)| *d += v);
                    } else {
                        dst.iter_mut().step_by(stride).zip(line).for_each(|(d, &v)| *d += v);
                    }
                }
            }
        }
    });
    let mut image = vec![0f32; batch * p.image()];
    for_each_chunk(&mut image, plane_len, |index, plane| {
        let (b, c) = (index / p.channels, index % p.channels);
        plane.copy_from_slice(&by_channel[(c * batch + b) * plane_len..][..plane_len]);
    });
    image
}

/// Patch columns up to which [`few_columns_product`] replaces one product over the whole batch:
/// inference at batch 1, where a U-Net's layers see 2 to 8 positions.
const FEW_COLUMNS: usize = 8;

/// `weight` [O, K] (from `offset` in its storage) x `columns` [K, N] for a few columns, as
/// products of at most 256 outputs with K contiguous on both sides. gemm takes its dot-product
/// kernels for those and reads each weight once; for the whole [O, N] it repacks the weights on
/// every call, several times slower at inference (docs/benchmarks.md, the `ddim10_chunk` bench).
fn few_columns_product(
    ws: &CpuStorage,
    offset: usize,
    (out, k): (usize, usize),
    columns: &[f32],
    n: usize,
) -> Result<CpuStorage> {
    // [K, N] to [N, K], seen as [K, N] with K contiguous.
    let transposed: Vec<f32> = (0..n * k).map(|i| columns[i % k * n + i / k]).collect();
    let transposed = CpuStorage::F32(transposed);
    let rhs = Layout::contiguous((n, k)).transpose(0, 1)?;
    let block = (256 / n).max(1);
    let mut product = Vec::with_capacity(out * n);
    for start in (0..out).step_by(block) {
        let rows = block.min(out - start);
        let weight = Layout::contiguous_with_offset((rows, k), offset + start * k);
        let part = ws.matmul(&transposed, (1, rows, n, k), &weight, &rhs)?;
        product.extend_from_slice(part.as_slice::<f32>()?);
    }
    Ok(CpuStorage::F32(product))
}

/// One convolution over a batch: `x` [B, C, H, W] and `weight` [O, C, kh, kw] to the output
/// [B, O, Ho, Wo], optionally through a ReLU. The forward gathers the patch matrix once and keeps
/// it for the backward's kernel gradient; the patches never become a tensor of the graph, so
/// candle's gradient bookkeeping (a zeroed buffer and an addition per node) never touches them.
struct Convolution {
    patches: Patches,
    relu: bool,
    /// Whether a backward can follow (the input or the kernel takes a gradient): only then are
    /// the patches kept.
    trained: bool,
    /// The forward's patch matrix [C*kh*kw, B*Ho*Wo].
    columns: OnceLock<CpuStorage>,
}

impl CustomOp2 for Convolution {
    fn name(&self) -> &'static str {
        if self.relu { "conv2d-relu" } else { "conv2d" }
    }

    fn cpu_fwd(&self, xs: &CpuStorage, xl: &Layout, ws: &CpuStorage, wl: &Layout) -> Result<(CpuStorage, Shape)> {
        let p = &self.patches;
        let x = contiguous_f32(xs, xl, "the convolution")?;
        let (batch, out, positions) = (x.len() / p.image(), wl.dims()[0], p.positions());
        let shape = Shape::from((batch, out, p.out.0, p.out.1));
        // Without a backward, no patches: the direct forward where it applies. With one, the
        // patches are needed for the kernel's gradient anyway, and their product is as fast.
        if !self.trained
            && let Some(y) = self.direct(x, contiguous_f32(ws, wl, "the convolution")?, batch, out)
        {
            return Ok((CpuStorage::F32(y), shape));
        }
        let columns = CpuStorage::F32(im2col(p, x));
        // [O, rows] x [rows, B*Ho*Wo]: one product for the whole batch.
        let n = batch * positions;
        let product = if (1..=FEW_COLUMNS).contains(&n) {
            few_columns_product(ws, wl.start_offset(), (out, p.rows()), columns.as_slice::<f32>()?, n)?
        } else {
            let weight = Layout::contiguous_with_offset((out, p.rows()), wl.start_offset());
            ws.matmul(&columns, (1, out, n, p.rows()), &weight, &p.columns_layout(batch))?
        };
        let product = product.as_slice::<f32>()?;
        // [O, B, Ho*Wo] to [B, O, Ho*Wo], with the activation on the way.
        let relu = self.relu;
        let y = collect_rows(batch * out, positions, |i| {
            let (b, o) = (i / out, i % out);
            let src = &product[(o * batch + b) * positions..][..positions];
            src.iter().map(move |&v| if relu { v.max(0.0) } else { v })
        });
        // An op runs its forward once: a second `set` cannot happen, and would keep equal patches.
        if self.trained {
            let _ = self.columns.set(columns);
        }
        Ok((CpuStorage::F32(y), shape))
    }

    fn bwd(&self, x: &Tensor, weight: &Tensor, y: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let Some(columns) = self.columns.get() else {
            candle_core::bail!("a convolution's backward ran before its forward, or for inputs that took no gradient")
        };
        // No input gradient for inputs nothing trains (the images of a first layer).
        let input = x.track_op();
        let op = ConvolutionGrad { patches: self.patches, relu: self.relu, columns, input };
        let packed = grad.contiguous()?.apply_op3_no_bwd(y, weight, &op)?;
        let input_len = if input { x.elem_count() } else { 0 };
        let grad_x = if input { Some(packed.narrow(0, 0, input_len)?.reshape(x.shape())?) } else { None };
        let grad_weight = packed.narrow(0, input_len, weight.elem_count())?.reshape(weight.shape())?;
        Ok((grad_x, Some(grad_weight)))
    }
}

impl Convolution {
    /// The output of a 3x3 "same" convolution by [`crate::direct`], where it applies.
    fn direct(&self, x: &[f32], weight: &[f32], batch: usize, out: usize) -> Option<Vec<f32>> {
        let p = &self.patches;
        if !p.same_3x3() {
            return None;
        }
        let geometry = Geometry { batch, channels: p.channels, height: p.height, width: p.width, out };
        crate::direct::conv3x3(x, weight, geometry, self.relu)
    }
}

/// A convolution's gradients from its output's gradient (with the output itself, for the ReLU's
/// mask) and its kernel, packed [grad_x (when `input`); grad_weight].
struct ConvolutionGrad<'a> {
    patches: Patches,
    relu: bool,
    columns: &'a CpuStorage,
    input: bool,
}

impl CustomOp3 for ConvolutionGrad<'_> {
    fn name(&self) -> &'static str {
        "conv2d-grad"
    }

    fn cpu_fwd(
        &self,
        gs: &CpuStorage,
        gl: &Layout,
        ys: &CpuStorage,
        yl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let p = &self.patches;
        let [g, y, w] = contiguous_inputs([(gs, gl), (ys, yl), (ws, wl)], "the convolution")?;
        let &[batch, out, ..] = gl.dims() else { candle_core::bail!("a convolution gradient is 4D") };
        let (rows, n) = (p.rows(), batch * p.positions());
        let grad = CpuStorage::F32(output_grad_to_columns(g, y, self.relu, [batch, out, p.positions()]));
        let grad_layout = Layout::contiguous((out, n));
        // [rows, N] x [N, O]: the kernel gradient, transposed. gemm runs this orientation (many
        // rows, few columns) about twice as fast as [O, N] x [N, rows], with the same sums.
        let grad_t = grad_layout.transpose(0, 1)?;
        let kernel_grad = || self.columns.matmul(&grad, (1, rows, out, n), &p.columns_layout(batch), &grad_t);
        let input_grad = || -> Result<Vec<f32>> {
            if !self.input {
                return Ok(Vec::new());
            }
            if let Some(grad_x) = self.direct_input_grad(g, y, w, batch) {
                return Ok(grad_x);
            }
            // [rows, O] x [O, N]: the patches' gradient, summed back into the images.
            let weight_t = Layout::contiguous_with_offset((out, rows), wl.start_offset()).transpose(0, 1)?;
            let grad_columns = ws.matmul(&grad, (1, rows, n, out), &weight_t, &grad_layout)?;
            Ok(col2im(p, grad_columns.as_slice::<f32>()?, batch))
        };
        // Independent: side by side on two threads (gemm alone gains little from the second).
        let (grad_weight_t, packed) = rayon::join(kernel_grad, input_grad);
        let (grad_weight_t, mut packed) = (grad_weight_t?, packed?);
        let grad_weight_t = grad_weight_t.as_slice::<f32>()?;
        packed.reserve(out * rows);
        for o in 0..out {
            packed.extend(grad_weight_t[o..].iter().step_by(out).take(rows));
        }
        let len = packed.len();
        Ok((CpuStorage::F32(packed), Shape::from(len)))
    }
}

impl ConvolutionGrad<'_> {
    /// A 3x3 "same" convolution's input gradient is itself one, of the output's gradient (through
    /// the ReLU's mask) with the kernel turned around and its channels swapped: by the direct
    /// kernel where it applies, which writes no patch gradient to sum back.
    fn direct_input_grad(&self, g: &[f32], y: &[f32], weight: &[f32], batch: usize) -> Option<Vec<f32>> {
        let p = &self.patches;
        let (channels, out) = (p.channels, weight.len() / p.rows());
        let geometry = Geometry { batch, channels: out, height: p.height, width: p.width, out: channels };
        if !p.same_3x3() || !crate::direct::applies(geometry) {
            return None;
        }
        let grad: Cow<[f32]> =
            if self.relu { Cow::Owned(map_zip([g, y], |[g, y]| relu_gradient(g, y))) } else { Cow::Borrowed(g) };
        // turned[c][o][t] = weight[o][c][8 - t]: the kernel rotated half a turn, [C, O, 3, 3].
        let mut turned = vec![0f32; weight.len()];
        for (o, kernel) in weight.chunks_exact(channels * 9).enumerate() {
            for (c, taps) in kernel.chunks_exact(9).enumerate() {
                let dst = &mut turned[(c * out + o) * 9..][..9];
                dst.iter_mut().zip(taps.iter().rev()).for_each(|(d, &v)| *d = v);
            }
        }
        crate::direct::conv3x3(&grad, &turned, geometry, false)
    }
}

/// The gradient of an output [B, O, Ho*Wo] as [O, B*Ho*Wo], the order of the patch matrix's
/// columns; zero where the ReLU (if any) was off.
fn output_grad_to_columns(g: &[f32], y: &[f32], relu: bool, [batch, out, positions]: [usize; 3]) -> Vec<f32> {
    collect_rows(out * batch, positions, |i| {
        let (o, b) = (i / batch, i % batch);
        let at = (b * out + o) * positions;
        let (g, y) = (&g[at..][..positions], &y[at..][..positions]);
        g.iter().zip(y).map(move |(&g, &y)| if relu { relu_gradient(g, y) } else { g })
    })
}

fn convolve(x: &Tensor, weight: &Tensor, stride: usize, pad: (usize, usize), relu: bool) -> Result<Tensor> {
    let (batch, channels, height, width) = x.dims4()?;
    let (out, wc, kh, kw) = weight.dims4()?;
    if batch == 0 || out == 0 || channels == 0 {
        candle_core::bail!("convolution of {:?} with a kernel {:?}: an empty dimension", x.dims(), weight.dims());
    }
    if wc != channels {
        candle_core::bail!("convolution of {channels} input channels with a kernel for {wc}");
    }
    if x.dtype() != candle_core::DType::F32 || weight.dtype() != candle_core::DType::F32 {
        candle_core::bail!("the convolution is implemented for f32 tensors");
    }
    let patches = Patches::new([channels, height, width], (kh, kw), stride, pad)?;
    let trained = x.track_op() || weight.track_op();
    let op = Convolution { patches, relu, trained, columns: OnceLock::new() };
    x.contiguous()?.apply_op2(&weight.contiguous()?, op)
}

/// `x` [B, C, H, W] convolved with `weight` [O, C, kh, kw]: [B, O, Ho, Wo]. No dilation, no groups.
pub fn conv2d(x: &Tensor, weight: &Tensor, stride: usize, pad: (usize, usize)) -> Result<Tensor> {
    convolve(x, weight, stride, pad, false)
}

/// relu(conv2d(x, weight)) as one op; its backward masks the gradient by the output.
pub fn conv2d_relu(x: &Tensor, weight: &Tensor, stride: usize, pad: (usize, usize)) -> Result<Tensor> {
    convolve(x, weight, stride, pad, true)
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
    fn matches_candle_conv2d_forward_and_backward_with_and_without_relu() {
        let dev = Device::Cpu;
        // The last two have at most 8 output positions in all: the few-columns product.
        let cases = [
            (1, 1, 3, 7, 3),
            (2, 1, 3, 8, 3),
            (2, 0, 1, 9, 2),
            (1, 2, 5, 6, 1),
            (3, 2, 3, 11, 2),
            (1, 1, 3, 2, 1),
            (2, 1, 3, 3, 2),
        ];
        let shapes = cases.into_iter().flat_map(|c @ (.., size, _)| [(c, size), (c, size + 3)]);
        for (((stride, pad, k, size, batch), size_w), relu) in shapes.flat_map(|c| [(c, false), (c, true)]) {
            let x =
                Var::from_tensor(&Tensor::randn(0f32, 1.0, (batch, 4, size, size_w), &dev).expect("x")).expect("var");
            let w = Var::from_tensor(&Tensor::randn(0f32, 0.3, (5, 4, k, k), &dev).expect("w")).expect("var");
            let (xt, wt) = (x.as_tensor(), w.as_tensor());
            let ours = if relu { conv2d_relu(xt, wt, stride, (pad, pad)) } else { conv2d(xt, wt, stride, (pad, pad)) };
            let ours = ours.expect("ours");
            let theirs = xt.conv2d(wt, pad, stride, 1, 1).expect("candle");
            let theirs = if relu { theirs.relu().expect("relu") } else { theirs };
            let case = format!("stride {stride} pad {pad} k {k} {size}x{size_w} batch {batch} relu {relu}");
            assert_eq!(ours.dims(), theirs.dims(), "{case}");
            assert!(max_diff(&ours, &theirs) < 1e-4, "forward, {case}");
            // Linear in x and in w, so the gradients of <conv(x, w), probe> are the adjoints:
            // <grad_x, dx> = <conv(dx, w), probe> and <grad_w, dw> = <conv(x, dw), probe>.
            let probe = Tensor::randn(0f32, 1.0, ours.dims(), &dev).expect("probe");
            let (dx, dw) = (xt.randn_like(0.0, 1.0).expect("dx"), wt.randn_like(0.0, 1.0).expect("dw"));
            let dot = |a: &Tensor, b: &Tensor| (a * b).and_then(|t| t.sum_all()?.to_scalar::<f32>()).expect("dot");
            if !relu {
                let grads = (ours.clone() * &probe).and_then(|t| t.sum_all()?.backward()).expect("bwd");
                let (gx, gw) = (grads.get(&x).expect("gx"), grads.get(&w).expect("gw"));
                let along_x = dot(&conv2d(&dx, wt, stride, (pad, pad)).expect("conv"), &probe);
                let along_w = dot(&conv2d(xt, &dw, stride, (pad, pad)).expect("conv"), &probe);
                assert!((dot(gx, &dx) - along_x).abs() < 1e-3 * along_x.abs().max(1.0), "adjoint in x, {case}");
                assert!((dot(gw, &dw) - along_w).abs() < 1e-3 * along_w.abs().max(1.0), "adjoint in w, {case}");
            }
            // candle's conv2d gradients are right for square images (its conv1d's are not, and
            // its conv2d backward fails on some non-square ones); compare against them there.
            if size == size_w {
                let g_ours = (ours * &probe).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
                let g_theirs = (theirs * &probe).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
                for var in [&x, &w] {
                    let (a, b) = (g_ours.get(var).expect("grad"), g_theirs.get(var).expect("grad"));
                    assert!(max_diff(a, b) < 1e-3, "gradient, {case}");
                }
            }
        }
    }

    #[test]
    fn direct_products_give_candles_values_and_gradients() {
        let dev = Device::Cpu;
        // 3x3 "same" convolutions with 32 and 64 channels: the direct kernel computes the output
        // where nothing takes a gradient, and the input gradient of the trained ones.
        for (c, o, size, relu) in [(32, 32, 8, false), (32, 32, 8, true), (64, 32, 4, true), (32, 64, 4, false)] {
            let case = format!("{c}->{o} at {size}, relu {relu}");
            let conv =
                |x: &Tensor, w: &Tensor| if relu { conv2d_relu(x, w, 1, (1, 1)) } else { conv2d(x, w, 1, (1, 1)) };
            let x = Tensor::randn(0f32, 1.0, (3, c, size, size), &dev).expect("x");
            let w = Tensor::randn(0f32, 0.1, (o, c, 3, 3), &dev).expect("w");
            let theirs = x.conv2d(&w, 1, 1, 1, 1).expect("candle");
            let theirs = if relu { theirs.relu().expect("relu") } else { theirs };
            assert!(max_diff(&conv(&x, &w).expect("forward"), &theirs) < 1e-4, "forward, {case}");
            let (xv, wv) = (Var::from_tensor(&x).expect("var"), Var::from_tensor(&w).expect("var"));
            let (x, w) = (Var::from_tensor(&x).expect("var"), Var::from_tensor(&w).expect("var"));
            let ours = conv(xv.as_tensor(), wv.as_tensor()).expect("ours");
            let theirs = x.as_tensor().conv2d(w.as_tensor(), 1, 1, 1, 1).expect("candle");
            let theirs = if relu { theirs.relu().expect("relu") } else { theirs };
            let probe = Tensor::randn(0f32, 1.0, ours.dims(), &dev).expect("probe");
            let g_ours = (ours * &probe).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
            let g_theirs = (theirs * &probe).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
            for (mine, candles) in [(&xv, &x), (&wv, &w)] {
                let (a, b) = (g_ours.get(mine).expect("grad"), g_theirs.get(candles).expect("grad"));
                assert!(max_diff(a, b) < 1e-3, "gradient, {case}");
            }
        }
    }

    /// im2col and col2im written as direct loops over every output position and tap.
    fn direct_patches(p: &Patches, x: &[f32], batch: usize) -> Vec<f32> {
        let (n, wo) = (batch * p.positions(), p.out.1);
        let mut cols = vec![0f32; p.rows() * n];
        for (b, c, ky, kx, oy, ox) in taps(p, batch) {
            let (y, x_in) =
                ((oy * p.stride + ky) as isize - p.pad.0 as isize, (ox * p.stride + kx) as isize - p.pad.1 as isize);
            if (0..p.height as isize).contains(&y) && (0..p.width as isize).contains(&x_in) {
                let row = (c * p.kh + ky) * p.kw + kx;
                cols[row * n + b * p.positions() + oy * wo + ox] =
                    x[((b * p.channels + c) * p.height + y as usize) * p.width + x_in as usize];
            }
        }
        cols
    }

    fn direct_image(p: &Patches, cols: &[f32], batch: usize) -> Vec<f32> {
        let (n, wo) = (batch * p.positions(), p.out.1);
        let mut image = vec![0f32; batch * p.image()];
        for (b, c, ky, kx, oy, ox) in taps(p, batch) {
            let (y, x_in) =
                ((oy * p.stride + ky) as isize - p.pad.0 as isize, (ox * p.stride + kx) as isize - p.pad.1 as isize);
            if (0..p.height as isize).contains(&y) && (0..p.width as isize).contains(&x_in) {
                let row = (c * p.kh + ky) * p.kw + kx;
                image[((b * p.channels + c) * p.height + y as usize) * p.width + x_in as usize] +=
                    cols[row * n + b * p.positions() + oy * wo + ox];
            }
        }
        image
    }

    /// Every (b, c, ky, kx, oy, ox), taps before positions, so each pixel sums in tap order.
    fn taps(p: &Patches, batch: usize) -> Vec<(usize, usize, usize, usize, usize, usize)> {
        let mut all = Vec::new();
        for b in 0..batch {
            for c in 0..p.channels {
                for ky in 0..p.kh {
                    for kx in 0..p.kw {
                        for oy in 0..p.out.0 {
                            all.extend((0..p.out.1).map(|ox| (b, c, ky, kx, oy, ox)));
                        }
                    }
                }
            }
        }
        all
    }

    #[test]
    fn patches_and_their_adjoint_equal_direct_loops_bit_for_bit() {
        let dev = Device::Cpu;
        // (channels, height, width, kernel, stride, pad). By phase planes: "same" padding, stride
        // 2 on an even image, 1x1 kernels at strides 2 and 1 (their rows are the planes). Line by
        // line: no padding, a kernel wider than the padding allows, stride 2 on an odd image.
        let cases = [
            (3, 6, 5, 3, 1, 1),
            (2, 7, 7, 5, 1, 2),
            (3, 8, 6, 3, 2, 1),
            (4, 4, 4, 1, 2, 0),
            (3, 1, 9, 1, 1, 0),
            (2, 5, 6, 3, 1, 0),
            (2, 3, 4, 3, 1, 2),
            (2, 7, 7, 3, 2, 1),
        ];
        for (index, (channels, height, width, k, stride, pad)) in cases.into_iter().enumerate() {
            let p = Patches::new([channels, height, width], (k, k.min(width)), stride, (pad.min(height), pad))
                .expect("patches");
            assert_eq!(p.phased(), index < 5, "{p:?} takes the other path");
            let batch = 3;
            let x = Tensor::randn(0f32, 1.0, batch * p.image(), &dev).and_then(|t| t.to_vec1::<f32>()).expect("x");
            let case = format!("{p:?}");
            assert_eq!(im2col(&p, &x), direct_patches(&p, &x, batch), "im2col, {case}");
            let cols = Tensor::randn(0f32, 1.0, p.rows() * batch * p.positions(), &dev)
                .and_then(|t| t.to_vec1::<f32>())
                .expect("cols");
            let (ours, direct) = (col2im(&p, &cols, batch), direct_image(&p, &cols, batch));
            assert!(ours.iter().zip(&direct).all(|(a, b)| a.to_bits() == b.to_bits()), "col2im, {case}");
        }
    }

    #[test]
    fn few_columns_products_equal_one_product_over_all_outputs() {
        let dev = Device::Cpu;
        // 300 outputs: blocks of 256 / N that do not divide it, and an offset into the storage.
        let (out, k, offset) = (300, 37, 5);
        let weight = Tensor::randn(0f32, 1.0, offset + out * k, &dev).expect("w");
        let ws = CpuStorage::F32(weight.to_vec1::<f32>().expect("w"));
        for n in 1..=FEW_COLUMNS {
            let columns = Tensor::randn(0f32, 1.0, k * n, &dev).and_then(|t| t.to_vec1::<f32>()).expect("cols");
            let ours = few_columns_product(&ws, offset, (out, k), &columns, n).expect("ours");
            let lhs = Layout::contiguous_with_offset((out, k), offset);
            let one = ws.matmul(&CpuStorage::F32(columns), (1, out, n, k), &lhs, &Layout::contiguous((k, n)));
            let (ours, one) = (ours.as_slice::<f32>().expect("f32"), one.expect("one product"));
            let one = one.as_slice::<f32>().expect("f32");
            assert_eq!(ours.len(), out * n);
            let worst = ours.iter().zip(one).map(|(a, b)| (a - b).abs() / b.abs().max(1.0)).fold(0f32, f32::max);
            assert!(worst < 1e-5, "N = {n}: relative difference {worst}");
        }
    }

    #[test]
    fn empty_batches_and_kernels_are_refused_with_an_error() {
        let dev = Device::Cpu;
        let w = Tensor::zeros((4, 3, 3, 3), candle_core::DType::F32, &dev).expect("w");
        let empty = Tensor::zeros((0, 3, 6, 6), candle_core::DType::F32, &dev).expect("x");
        let err = conv2d(&empty, &w, 1, (1, 1)).expect_err("an empty batch");
        assert!(err.to_string().contains("empty dimension"), "{err}");
        let x = Tensor::zeros((2, 3, 6, 6), candle_core::DType::F32, &dev).expect("x");
        let no_outputs = Tensor::zeros((0, 3, 3, 3), candle_core::DType::F32, &dev).expect("w");
        assert!(conv2d(&x, &no_outputs, 1, (1, 1)).is_err());
        assert!(conv2d(&x, &w, 1, (1, 1)).is_ok());
    }

    #[test]
    fn an_input_nothing_trains_gets_no_gradient() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (2, 3, 6, 6), &dev).expect("x");
        let w = Var::from_tensor(&Tensor::randn(0f32, 0.3, (4, 3, 3, 3), &dev).expect("w")).expect("var");
        let grads = conv2d_relu(&x, w.as_tensor(), 2, (1, 1)).and_then(|y| y.sum_all()?.backward()).expect("bwd");
        assert!(grads.get(&x).is_none());
        assert!(grads.get(w.as_tensor()).is_some());
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let dev = Device::Cpu;
        // Large enough for the parallel paths (see `kernels`).
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (6, 8, 32, 32), &dev).expect("x")).expect("var");
        let w = Var::from_tensor(&Tensor::randn(0f32, 0.3, (16, 8, 3, 3), &dev).expect("w")).expect("var");
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
            pool.install(|| {
                let y = conv2d_relu(x.as_tensor(), w.as_tensor(), 2, (1, 1)).expect("y");
                let grads = (y.sqr().and_then(|s| s.sum_all())).and_then(|l| l.backward()).expect("bwd");
                [y, grads.get(&x).expect("gx").clone(), grads.get(&w).expect("gw").clone()]
                    .map(|t| t.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("values"))
            })
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn packing_the_products_operands_changes_no_value() {
        let dev = Device::Cpu;
        // 16 and 32 output channels: the products gemm leaves unpacked by default.
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (8, 8, 16, 16), &dev).expect("x")).expect("var");
        let weights = [(16, 8), (32, 16)]
            .map(|(o, c)| Var::from_tensor(&Tensor::randn(0f32, 0.3, (o, c, 3, 3), &dev).expect("w")).expect("var"));
        let run = || {
            let hidden = conv2d_relu(x.as_tensor(), weights[0].as_tensor(), 1, (1, 1)).expect("first");
            let y = conv2d(&hidden, weights[1].as_tensor(), 2, (1, 1)).expect("second");
            let grads = y.sqr().and_then(|s| s.sum_all()).and_then(|l| l.backward()).expect("bwd");
            let grads = [&x, &weights[0], &weights[1]].map(|v| grads.get(v).expect("grad").clone());
            [y, grads[0].clone(), grads[1].clone(), grads[2].clone()]
                .map(|t| t.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("values"))
        };
        let default = gemm::get_lhs_packing_threshold_single_thread();
        let unpacked = run();
        crate::tune_matrix_products();
        assert_eq!(gemm::get_lhs_packing_threshold_single_thread(), 0, "packing is not always on");
        let packed = run();
        gemm::set_lhs_packing_threshold_single_thread(default);
        for (a, b) in unpacked.iter().zip(&packed) {
            assert!(a.iter().zip(b).all(|(a, b)| a.to_bits() == b.to_bits()));
        }
    }
}
