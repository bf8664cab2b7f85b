//! The learning stack of JIF bench, on candle. Pure machine learning: it builds and tests without
//! MuJoCo. Arranged by role:
//!
//! - [`nn`]: the layers (linear, convolutions, norms, attention, blocks), thin structs built from
//!   a `VarBuilder` over the `kernels` crate's ops.
//! - [`models`]: the ViTacT visuo-tactile encoder, JIF and TCL pre-training, the diffusion policy
//!   (noise schedule, 1D conditional U-Net) and how observations become its features.
//! - [`training`]: the loops (encoder pre-training, policy training with validation), the
//!   optimiser, checkpoints and the loss logs.
//! - [`runner`]: a trained policy acting in closed loop.
//! - [`probe`]: linear probes and spread statistics of learned features.
//! - [`params`], [`rng`]: seeded parameters and the project's own RNG (candle's CPU device
//!   cannot be seeded).
//!
//! Tensors are f32 and channel-first; batch is always the first dimension.

mod error;
pub mod models;
pub mod nn;
pub mod params;
pub mod probe;
pub mod rng;
pub mod runner;
pub mod training;

pub use error::PolicyError;

/// Results of this crate.
pub type Result<T> = std::result::Result<T, PolicyError>;

pub use kernels::tune_matrix_products;
