//! The learning stack of JIF bench, on candle. Pure machine learning: it builds and tests without
//! MuJoCo.
//!
//! - [`encoder`]: the ViTacT visuo-tactile encoder (one token per camera view from a ResNet-style
//!   CNN, tactile tokens from 1D convolutions, fused by a transformer decoder).
//! - [`jif`] and [`tcl`]: encoder pre-training on action-free human demonstrations, by joint inverse
//!   and forward dynamics with an EMA teacher (the paper's method) or by time-contrastive learning
//!   (the R3M-style baseline). [`losses`] holds their losses.
//! - [`diffusion`] and [`unet`]: the DDPM/DDIM noise schedule and the 1D conditional U-Net of the
//!   diffusion policy.
//! - [`params`], [`optim`], [`rng`], [`checkpoint`]: seeded parameters, AdamW with saveable state,
//!   the project's own RNG (candle's CPU device cannot be seeded) and atomic safetensors
//!   checkpoints.
//!
//! Tensors are f32 and channel-first; batch is always the first dimension.

pub mod attention;
pub mod checkpoint;
pub mod conv;
pub mod diffusion;
mod direct;
pub mod encoder;
mod error;
pub mod group_norm;
pub mod jif;
mod kernels;
pub mod layer_norm;
pub mod layers;
pub mod linear;
pub mod losses;
pub mod optim;
pub mod params;
pub mod policy;
pub mod pretrain;
pub mod probe;
pub mod rng;
pub mod tcl;
pub mod train;
pub mod training;
pub mod unet;
pub mod validation;

pub use error::PolicyError;

/// Results of this crate.
pub type Result<T> = std::result::Result<T, PolicyError>;

/// Settings of the matrix products under candle (gemm's, global to the process): call once at
/// start, as the harness and the learning bench do. gemm multiplies a product's left operand in
/// place, without packing it, when the other side is at most 48 columns wide; here that is the
/// convolutions with 16 and 32 output channels, whose patch rows it then reads a whole batch
/// apart. Packing always: a JIF step on one thread 0.97 of the time (one process, both settings
/// alternated step by step, 7 x 30 pairs), no change on two; the same results bit for bit, since
/// packing moves the values and leaves every sum as it was.
pub fn tune_matrix_products() {
    gemm::set_lhs_packing_threshold_single_thread(0);
}
