//! The layers: plain structs built from a `VarBuilder`, each with one `forward`, their arithmetic
//! in the `kernels` crate. Everything here is differentiable: candle's fused `LayerNorm` and
//! `softmax_last_dim` paths drop gradients silently, so the ops used carry their own backward.

mod attention;
mod blocks;
mod conv;
mod linear;
mod norm;

pub use attention::Attention;
pub use blocks::{DecoderLayer, Mlp, ResidualBlock2d, groups_for};
pub use conv::{Conv1d, Conv2d, conv1d_same};
pub use kernels::{add_bias, gelu, mish, softmax_last_dim};
pub use linear::{Linear, linear, linear_no_bias};
pub use norm::{GroupNorm, LayerNorm};
