//! The CPU ops under JIF bench's networks, each a candle custom op with its own backward, so that
//! a layer is one node each way where candle's own ops would chain many small passes. Values and
//! gradients are candle's (tested against candle's ops here); results do not depend on the thread
//! count. The layers that use them (`policies::nn`) are thin structs built from a `VarBuilder`.
//!
//! - [`conv`]: 2D convolution (patches and one matrix product, or [`direct`]'s 3x3 kernel on
//!   AVX-512), with an optional fused ReLU.
//! - [`group_norm`], [`layer_norm`]: the norms, GroupNorm with an optional fused ReLU.
//! - [`bias`]: a per-channel bias, its gradient summed row by row.
//! - [`activation`]: Mish, GELU, the softmax over the last dimension, a residual block's ReLU.
//! - [`attention`]: softmax(q k^T / sqrt(d)) v over heads read in place.
//! - [`adamw`], [`blend`]: the optimiser's update and the EMA teacher's.
//!
//! Everything is f32 and CPU; [`slices`] holds what the ops share.

pub mod activation;
pub mod adamw;
pub mod attention;
pub mod bias;
pub mod blend;
pub mod conv;
mod direct;
pub mod group_norm;
pub mod layer_norm;
mod slices;

pub use activation::{gelu, mish, residual_relu, softmax_last_dim};
pub use adamw::{AdamWUpdate, sum_of_squares};
pub use attention::attend;
pub use bias::add_bias;
pub use blend::blend;
pub use conv::{conv2d, conv2d_relu};
pub use group_norm::group_norm;
pub use layer_norm::layer_norm;

/// Settings of the matrix products under candle (gemm's, global to the process): call once at
/// start, as the harness and the benches do. gemm multiplies a product's left operand in place,
/// without packing it, when the other side is at most 48 columns wide; here that is the
/// convolutions with 16 and 32 output channels, whose patch rows it then reads a whole batch
/// apart. Packing always is faster here (docs/benchmarks.md) and gives the same results bit for
/// bit, since packing moves the values and leaves every sum as it was.
pub fn tune_matrix_products() {
    gemm::set_lhs_packing_threshold_single_thread(0);
}
