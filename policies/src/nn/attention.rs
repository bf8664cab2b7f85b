//! Multi-head attention: its projections here, its core one op of the `kernels` crate.

use super::{Linear, linear, linear_no_bias};
use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;
use kernels::attend;

/// Multi-head attention of `queries` [B, Q, dim] over `keys` [B, K, dim].
#[derive(Debug, Clone)]
pub struct Attention {
    q: Linear,
    k: Linear,
    v: Linear,
    out: Linear,
    heads: usize,
}

impl Attention {
    pub fn new(dim: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        if heads == 0 || !dim.is_multiple_of(heads) {
            candle_core::bail!("attention width {dim} is not divisible into {heads} heads")
        }
        Ok(Self {
            q: linear(dim, dim, vb.pp("q"))?,
            // No key bias: softmax is invariant to it, so it could never learn.
            k: linear_no_bias(dim, dim, vb.pp("k"))?,
            v: linear(dim, dim, vb.pp("v"))?,
            out: linear(dim, dim, vb.pp("out"))?,
            heads,
        })
    }

    pub fn forward(&self, queries: &Tensor, keys: &Tensor) -> Result<Tensor> {
        let (q, k, v) = (self.q.forward(queries)?, self.k.forward(keys)?, self.v.forward(keys)?);
        self.out.forward(&attend(&q, &k, &v, self.heads)?)
    }
}
