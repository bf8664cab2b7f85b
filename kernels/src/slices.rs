//! What the CPU custom ops share: their inputs as slices, and work split over rayon's threads only
//! where it pays (waking the pool costs tens of microseconds, more than a whole small op at
//! inference, batch 1, so small tensors stay on the calling thread).

use candle_core::{CpuStorage, Layout, Result, Tensor};
use rayon::prelude::*;

/// The f32 values of a contiguous tensor; `op` names the op in the error for any other.
pub(crate) fn contiguous_f32<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [f32]> {
    let Some((start, end)) = layout.contiguous_offsets() else { candle_core::bail!("{op} needs contiguous inputs") };
    Ok(&storage.as_slice::<f32>()?[start..end])
}

/// [`contiguous_f32`] of each input of an op.
pub(crate) fn contiguous_inputs<'a, const N: usize>(
    inputs: [(&'a CpuStorage, &Layout); N],
    op: &str,
) -> Result<[&'a [f32]; N]> {
    let mut slices = [&[][..]; N];
    for (slice, (storage, layout)) in slices.iter_mut().zip(inputs) {
        *slice = contiguous_f32(storage, layout, op)?;
    }
    Ok(slices)
}

/// Mean and 1 / std of the values a norm normalises together (a group, a row), accumulated in f64.
pub(crate) fn mean_and_rstd(x: &[f32], eps: f32) -> (f32, f32) {
    let n = x.len() as f64;
    let mean = (sum_by_lanes(x, |v| v) / n) as f32;
    let var = sum_by_lanes(x, |v| (v - mean) * (v - mean)) / n;
    (mean, (1.0 / (var + f64::from(eps)).sqrt()) as f32)
}

/// Partial sums a reduction keeps side by side, so that its adds vectorise and none waits on the
/// one before (one running sum costs an add's latency per value, several times its throughput).
pub(crate) const LANES: usize = 16;

/// The sum of `f` over `x`: [`LANES`] f32 partial sums over interleaved values, then added up in
/// f64 with the values left over, in a fixed order.
pub(crate) fn sum_by_lanes(x: &[f32], f: impl Fn(f32) -> f32) -> f64 {
    let mut lanes = [0f32; LANES];
    let mut chunks = x.chunks_exact(LANES);
    for chunk in &mut chunks {
        for (lane, &v) in lanes.iter_mut().zip(chunk) {
            *lane += f(v);
        }
    }
    let rest: f64 = chunks.remainder().iter().map(|&v| f64::from(f(v))).sum();
    lanes.iter().map(|&l| f64::from(l)).sum::<f64>() + rest
}

/// A norm's gradients, packed by one op as [the input's; the scale's; the shift's] (`params`
/// values each), as its backward returns them.
pub(crate) fn norm_gradients(
    packed: &Tensor,
    x: &Tensor,
    params: usize,
) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
    let n = x.elem_count();
    Ok((
        Some(packed.narrow(0, 0, n)?.reshape(x.shape())?),
        Some(packed.narrow(0, n, params)?),
        Some(packed.narrow(0, n + params, params)?),
    ))
}

/// Elements below which an op runs on the calling thread.
const PARALLEL_MIN: usize = 1 << 15;

/// `f(index, chunk)` for every `chunk_len` chunk of `data`, in parallel for large data; the
/// results in chunk order. Chunks are independent, so the result does not depend on the threads.
pub(crate) fn map_chunks<T: Send, R: Send>(
    data: &mut [T],
    chunk_len: usize,
    f: impl Fn(usize, &mut [T]) -> R + Sync + Send,
) -> Vec<R> {
    if data.len() >= PARALLEL_MIN {
        data.par_chunks_exact_mut(chunk_len).enumerate().map(|(i, c)| f(i, c)).collect()
    } else {
        data.chunks_exact_mut(chunk_len).enumerate().map(|(i, c)| f(i, c)).collect()
    }
}

/// `f` of every value. On the calling thread at every size: these passes are memory-bound, and
/// rayon's collect writes value by value where this loop vectorises (in parallel the JIF step
/// was slower, docs/benchmarks.md).
pub(crate) fn map_values(input: &[f32], f: impl Fn(f32) -> f32) -> Vec<f32> {
    input.iter().map(|&x| f(x)).collect()
}

/// `f` of the values at each position of equally long `inputs`, on the calling thread (see
/// [`map_values`]).
pub(crate) fn map_zip<const N: usize>(inputs: [&[f32]; N], f: impl Fn([f32; N]) -> f32) -> Vec<f32> {
    let len = inputs.iter().map(|x| x.len()).min().unwrap_or(0);
    // Each input cut to `len`, so that the index checks below fold away.
    let inputs = inputs.map(|x| &x[..len]);
    (0..len).map(|i| f(inputs.map(|x| x[i]))).collect()
}

/// The gradient `g` through a ReLU whose output was `y`: zero where the output is zero (candle's
/// convention at an input of exactly zero). `y` comes from `f32::max`, so it is never NaN.
pub(crate) fn relu_gradient(g: f32, y: f32) -> f32 {
    if y > 0.0 { g } else { 0.0 }
}

/// `rows` rows of `len` values, row `r` being `values(r)`, appended in order on the calling
/// thread: the buffer is written once, where filling it on rayon's threads needs it zeroed first
/// (slower on the JIF step, docs/benchmarks.md).
pub(crate) fn collect_rows<I: Iterator<Item = f32>>(rows: usize, len: usize, values: impl Fn(usize) -> I) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows * len);
    for r in 0..rows {
        // Each row is `len` long; `take` here would make `extend` step its chain value by value.
        out.extend(values(r));
    }
    debug_assert_eq!(out.len(), rows * len, "every row is `len` long");
    out
}

/// [`map_chunks`] for its side effects.
pub(crate) fn for_each_chunk<T: Send>(data: &mut [T], chunk_len: usize, f: impl Fn(usize, &mut [T]) + Sync + Send) {
    map_chunks(data, chunk_len, f);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_by_lanes_count_every_value_once_at_every_length() {
        // Small integers sum exactly in any order, so each length's sum is known.
        for len in 0..3 * LANES + 5 {
            let x: Vec<f32> = (1..=len).map(|v| v as f32).collect();
            let expected = (len * (len + 1) / 2) as f64;
            assert_eq!(sum_by_lanes(&x, |v| v), expected, "length {len}");
            assert_eq!(sum_by_lanes(&x, |v| 2.0 * v), 2.0 * expected, "length {len}, f applied");
        }
    }

    #[test]
    fn mean_and_rstd_match_their_definitions() {
        let x = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0, 16.0, 17.0, 18.0];
        let (mean, rstd) = mean_and_rstd(&x, 0.0);
        assert_eq!(mean, 9.5);
        // The population variance of 1..=18 is (18^2 - 1) / 12.
        let expected = 1.0 / ((18.0f64 * 18.0 - 1.0) / 12.0).sqrt();
        assert!((f64::from(rstd) - expected).abs() < 1e-7, "{rstd} against {expected}");
    }
}
