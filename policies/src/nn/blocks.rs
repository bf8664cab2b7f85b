//! Blocks built from the layers: the MLP, the transformer decoder layer and the ResNet basic
//! block.

use super::{Attention, Conv2d, GroupNorm, LayerNorm, Linear, linear};
use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;
use kernels::gelu;

/// Two linear layers with a GELU between.
#[derive(Debug, Clone)]
pub struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    pub fn new(input: usize, hidden: usize, output: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self { fc1: linear(input, hidden, vb.pp("fc1"))?, fc2: linear(hidden, output, vb.pp("fc2"))? })
    }
}

impl Module for Mlp {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        self.fc2.forward(&gelu(&self.fc1.forward(xs)?)?)
    }
}

/// A transformer decoder layer: self-attention among the queries, cross-attention to the context
/// tokens, then an MLP, each pre-normalised and residual.
#[derive(Debug, Clone)]
pub struct DecoderLayer {
    norm_self: LayerNorm,
    self_attn: Attention,
    norm_cross: LayerNorm,
    norm_context: LayerNorm,
    cross_attn: Attention,
    norm_mlp: LayerNorm,
    mlp: Mlp,
}

impl DecoderLayer {
    pub fn new(dim: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            norm_self: LayerNorm::new(dim, vb.pp("norm_self"))?,
            self_attn: Attention::new(dim, heads, vb.pp("self_attn"))?,
            norm_cross: LayerNorm::new(dim, vb.pp("norm_cross"))?,
            norm_context: LayerNorm::new(dim, vb.pp("norm_context"))?,
            cross_attn: Attention::new(dim, heads, vb.pp("cross_attn"))?,
            norm_mlp: LayerNorm::new(dim, vb.pp("norm_mlp"))?,
            mlp: Mlp::new(dim, 4 * dim, dim, vb.pp("mlp"))?,
        })
    }

    pub fn forward(&self, queries: &Tensor, context: &Tensor) -> Result<Tensor> {
        let q = self.norm_self.forward(queries)?;
        let x = (queries + self.self_attn.forward(&q, &q)?)?;
        let context = self.norm_context.forward(context)?;
        let x = (&x + self.cross_attn.forward(&self.norm_cross.forward(&x)?, &context)?)?;
        &x + self.mlp.forward(&self.norm_mlp.forward(&x)?)?
    }
}

/// Number of GroupNorm groups for `channels`: 8 where it divides, as in Diffusion Policy.
pub fn groups_for(channels: usize) -> usize {
    [8, 4, 2, 1].into_iter().find(|g| channels.is_multiple_of(*g)).unwrap_or(1)
}

/// A ResNet basic block: conv3x3(stride) - GN - ReLU - conv3x3 - GN, plus a projected skip.
#[derive(Debug, Clone)]
pub struct ResidualBlock2d {
    conv1: Conv2d,
    norm1: GroupNorm,
    conv2: Conv2d,
    norm2: GroupNorm,
    skip: Option<Conv2d>,
}

impl ResidualBlock2d {
    pub fn new(input: usize, output: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        let conv = |i, o, s, vb| Conv2d::new(i, o, 3, s, 1, vb);
        let skip = if stride != 1 || input != output {
            Some(Conv2d::new(input, output, 1, stride, 0, vb.pp("skip"))?)
        } else {
            None
        };
        Ok(Self {
            conv1: conv(input, output, stride, vb.pp("conv1"))?,
            norm1: GroupNorm::new(groups_for(output), output, 1e-5, vb.pp("norm1"))?.with_relu(),
            conv2: conv(output, output, 1, vb.pp("conv2"))?,
            norm2: GroupNorm::new(groups_for(output), output, 1e-5, vb.pp("norm2"))?,
            skip,
        })
    }
}

impl Module for ResidualBlock2d {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let h = self.norm1.forward(&self.conv1.forward(xs)?)?;
        let h = self.norm2.forward(&self.conv2.forward(&h)?)?;
        let skip = match &self.skip {
            Some(conv) => conv.forward(xs)?,
            None => xs.clone(),
        };
        kernels::residual_relu(&h, &skip)
    }
}
