//! The core of multi-head attention (scores, softmax, weighted values) as one op each way. Written
//! with candle's ops the core is about sixteen nodes (the heads split out by reshapes, transposes
//! and copies, two batched products, a scale, the softmax, the heads merged back), and at the
//! encoder's sizes (two queries, up to five tokens, 16 features a head) each node's bookkeeping
//! costs more than its arithmetic. Here the heads are read in place from the projections.

use crate::activation::softmax_in_place;
use crate::slices::contiguous_inputs;
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use std::sync::OnceLock;

/// softmax(q k^T / sqrt(d)) v for each head: `q` [B, Q, dim], `k` and `v` [B, K, dim], head h being
/// features h * d .. (h + 1) * d of each token (d = dim / heads); the result [B, Q, dim] in the
/// same order.
pub fn attend(q: &Tensor, k: &Tensor, v: &Tensor, heads: usize) -> Result<Tensor> {
    let (batch, queries, dim) = q.dims3()?;
    let (kb, tokens, kd) = k.dims3()?;
    if heads == 0 || !dim.is_multiple_of(heads) || (kb, kd) != (batch, dim) || v.dims() != k.dims() || tokens == 0 {
        candle_core::bail!("attention of {:?} over {:?} and {:?} in {heads} heads", q.dims(), k.dims(), v.dims());
    }
    let shape = Heads { batch, queries, tokens, dim, heads };
    let op = Attend { shape, weights: OnceLock::new() };
    q.contiguous()?.apply_op3(&k.contiguous()?, &v.contiguous()?, op)
}

#[derive(Debug, Clone, Copy)]
struct Heads {
    batch: usize,
    queries: usize,
    tokens: usize,
    dim: usize,
    heads: usize,
}

impl Heads {
    fn width(&self) -> usize {
        self.dim / self.heads
    }

    fn scale(&self) -> f32 {
        1.0 / (self.width() as f32).sqrt()
    }

    /// Head `h` of token `t` of sample `b` in a [B, T, dim] tensor with `per_sample` tokens.
    fn head<'a>(&self, x: &'a [f32], per_sample: usize, b: usize, t: usize, h: usize) -> &'a [f32] {
        &x[(b * per_sample + t) * self.dim + h * self.width()..][..self.width()]
    }

    /// The attention weights' place: [B, heads, Q, K].
    fn weights(&self, b: usize, h: usize) -> std::ops::Range<usize> {
        let len = self.queries * self.tokens;
        let at = (b * self.heads + h) * len;
        at..at + len
    }
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(a, b)| a * b).sum()
}

/// `target += scale * source`.
fn add_scaled(target: &mut [f32], scale: f32, source: &[f32]) {
    target.iter_mut().zip(source).for_each(|(t, &s)| *t += scale * s);
}

struct Attend {
    shape: Heads,
    /// The softmax weights [B, heads, Q, K], from the forward, for the backward.
    weights: OnceLock<Vec<f32>>,
}

impl CustomOp3 for Attend {
    fn name(&self) -> &'static str {
        "attention"
    }

    fn cpu_fwd(
        &self,
        qs: &CpuStorage,
        ql: &Layout,
        ks: &CpuStorage,
        kl: &Layout,
        vs: &CpuStorage,
        vl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (s, scale) = (self.shape, self.shape.scale());
        let [q, k, v] = contiguous_inputs([(qs, ql), (ks, kl), (vs, vl)], "attention")?;
        let mut weights = vec![0f32; s.batch * s.heads * s.queries * s.tokens];
        let mut out = vec![0f32; q.len()];
        for b in 0..s.batch {
            for h in 0..s.heads {
                let w = &mut weights[s.weights(b, h)];
                for (i, row) in w.chunks_exact_mut(s.tokens).enumerate() {
                    let query = s.head(q, s.queries, b, i, h);
                    row.iter_mut().enumerate().for_each(|(j, r)| *r = dot(query, s.head(k, s.tokens, b, j, h)) * scale);
                    softmax_in_place(row);
                    let at = (b * s.queries + i) * s.dim + h * s.width();
                    let target = &mut out[at..at + s.width()];
                    for (j, &weight) in row.iter().enumerate() {
                        add_scaled(target, weight, s.head(v, s.tokens, b, j, h));
                    }
                }
            }
        }
        // An op runs its forward once: a second `set` cannot happen.
        let _ = self.weights.set(weights);
        Ok((CpuStorage::F32(out), ql.shape().clone()))
    }

    fn bwd(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        _out: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let Some(weights) = self.weights.get() else {
            candle_core::bail!("an attention's backward ran before its forward")
        };
        let inputs = Tensor::cat(&[q.flatten_all()?, k.flatten_all()?, v.flatten_all()?], 0)?;
        let packed = inputs.apply_op2_no_bwd(&grad.contiguous()?, &AttendGrad { shape: self.shape, weights })?;
        let (nq, nk) = (q.elem_count(), k.elem_count());
        Ok((
            Some(packed.narrow(0, 0, nq)?.reshape(q.shape())?),
            Some(packed.narrow(0, nq, nk)?.reshape(k.shape())?),
            Some(packed.narrow(0, nq + nk, nk)?.reshape(v.shape())?),
        ))
    }
}

/// The gradients of [`Attend`] from q, k and v packed [q; k; v] and the output's gradient, packed
/// the same way. With weights W and dW = grad v^T: dv = W^T grad, the scores' gradient
/// dS = W * (dW - rowsum(W * dW)), dq = scale * dS k and dk = scale * dS^T q.
struct AttendGrad<'a> {
    shape: Heads,
    weights: &'a [f32],
}

impl candle_core::CustomOp2 for AttendGrad<'_> {
    fn name(&self) -> &'static str {
        "attention-grad"
    }

    fn cpu_fwd(&self, xs: &CpuStorage, xl: &Layout, gs: &CpuStorage, gl: &Layout) -> Result<(CpuStorage, Shape)> {
        let (s, scale) = (self.shape, self.shape.scale());
        let [inputs, g] = contiguous_inputs([(xs, xl), (gs, gl)], "attention")?;
        let (nq, nk) = (s.batch * s.queries * s.dim, s.batch * s.tokens * s.dim);
        let (q, rest) = inputs.split_at(nq);
        let (k, v) = rest.split_at(nk);
        let mut packed = vec![0f32; nq + 2 * nk];
        let (dq, rest) = packed.split_at_mut(nq);
        let (dk, dv) = rest.split_at_mut(nk);
        let mut scores_grad = vec![0f32; s.tokens];
        for b in 0..s.batch {
            for h in 0..s.heads {
                let w = &self.weights[s.weights(b, h)];
                for (i, row) in w.chunks_exact(s.tokens).enumerate() {
                    let g_out = s.head(g, s.queries, b, i, h);
                    for (j, (d, &weight)) in scores_grad.iter_mut().zip(row).enumerate() {
                        *d = dot(g_out, s.head(v, s.tokens, b, j, h));
                        let at = (b * s.tokens + j) * s.dim + h * s.width();
                        add_scaled(&mut dv[at..at + s.width()], weight, g_out);
                    }
                    let mean: f32 = row.iter().zip(&scores_grad).map(|(w, d)| w * d).sum();
                    let query = s.head(q, s.queries, b, i, h);
                    let at_q = (b * s.queries + i) * s.dim + h * s.width();
                    for (j, (&weight, &d)) in row.iter().zip(&scores_grad).enumerate() {
                        let score_grad = weight * (d - mean) * scale;
                        add_scaled(&mut dq[at_q..at_q + s.width()], score_grad, s.head(k, s.tokens, b, j, h));
                        let at_k = (b * s.tokens + j) * s.dim + h * s.width();
                        add_scaled(&mut dk[at_k..at_k + s.width()], score_grad, query);
                    }
                }
            }
        }
        let len = packed.len();
        Ok((CpuStorage::F32(packed), Shape::from(len)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::activation::softmax_last_dim;
    use candle_core::{Device, Var};

    /// The same attention from candle's ops: heads split out, two batched products, a softmax.
    fn by_candle_ops(q: &Tensor, k: &Tensor, v: &Tensor, heads: usize) -> Tensor {
        let (b, nq, dim) = q.dims3().expect("q");
        let nk = k.dim(1).expect("k");
        let hd = dim / heads;
        let split = |x: &Tensor, n: usize| {
            x.reshape((b, n, heads, hd)).and_then(|x| x.transpose(1, 2)).and_then(|x| x.contiguous()).expect("split")
        };
        let (qh, kh, vh) = (split(q, nq), split(k, nk), split(v, nk));
        let scores = (qh.matmul(&kh.t().expect("t")).expect("scores") / (hd as f64).sqrt()).expect("scale");
        let weights = softmax_last_dim(&scores).expect("softmax");
        weights.matmul(&vh).and_then(|m| m.transpose(1, 2)).and_then(|m| m.reshape((b, nq, dim))).expect("merge")
    }

    #[test]
    fn matches_candles_ops_in_values_and_gradients() {
        let dev = Device::Cpu;
        // Self-attention's shape (queries over queries) and cross-attention's (over more tokens).
        for (queries, tokens, heads) in [(2, 2, 4), (3, 5, 2), (1, 1, 1)] {
            let var = |n: usize, scale: f64| {
                Var::from_tensor(&(Tensor::randn(0f32, 1.0, (4, n, 8), &dev).expect("x") * scale).expect("x"))
                    .expect("var")
            };
            // Large scores too: the row's maximum keeps every exponential finite.
            let (q, k, v) = (var(queries, 3.0), var(tokens, 3.0), var(tokens, 1.0));
            let ours = attend(q.as_tensor(), k.as_tensor(), v.as_tensor(), heads).expect("ours");
            let theirs = by_candle_ops(q.as_tensor(), k.as_tensor(), v.as_tensor(), heads);
            let values = |t: &Tensor| t.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("values");
            let worst = |a: &Tensor, b: &Tensor| {
                values(a).iter().zip(values(b)).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max)
            };
            assert!(worst(&ours, &theirs) < 1e-5, "values, {queries} queries over {tokens} tokens");
            let probe = Tensor::randn(0f32, 1.0, ours.dims(), &dev).expect("probe");
            let grads = |y: &Tensor| (y * &probe).and_then(|t| t.sum_all()?.backward()).expect("backward");
            let (g_ours, g_theirs) = (grads(&ours), grads(&theirs));
            for (name, x) in [("q", &q), ("k", &k), ("v", &v)] {
                let (a, b) = (g_ours.get(x).expect("ours"), g_theirs.get(x).expect("candle's"));
                assert!(worst(a, b) < 1e-4, "{name}'s gradient, {queries} queries over {tokens} tokens");
                // Over one token the weights are 1 whatever q and k: only v can get a gradient.
                let moves = tokens > 1 || name == "v";
                assert_eq!(values(a).iter().any(|g| *g != 0.0), moves, "{name}'s gradient, {tokens} tokens");
            }
        }
    }

    #[test]
    fn mismatched_shapes_are_refused() {
        let dev = Device::Cpu;
        let x = |b: usize, n: usize, d: usize| Tensor::zeros((b, n, d), candle_core::DType::F32, &dev).expect("x");
        assert!(attend(&x(2, 2, 8), &x(2, 3, 8), &x(2, 3, 8), 3).is_err(), "8 features in 3 heads");
        assert!(attend(&x(2, 2, 8), &x(3, 3, 8), &x(3, 3, 8), 2).is_err(), "batches differ");
        assert!(attend(&x(2, 2, 8), &x(2, 3, 8), &x(2, 4, 8), 2).is_err(), "keys and values differ");
        assert!(attend(&x(2, 2, 8), &x(2, 3, 8), &x(2, 3, 8), 2).is_ok());
    }
}
