//! The MuJoCo side of JIF bench: scenes composed from the MJCF in `assets/`, an environment with
//! `reset` and `step` at 10 Hz, three offscreen cameras rendered headless through EGL, and tactile
//! pads read from MuJoCo `touch` sensors.
//!
//! Data lives apart from the code that steps it: [`SimConfig`] and [`SceneKey`] say what to build,
//! [`Env`] owns the MuJoCo model, data and renderer, and [`Observation`] is plain data.

pub mod demo;
mod env;
mod error;
pub mod grasp;
mod image;
mod render;
mod scene;

pub use env::{Env, Observation, Proprio, StepInfo, TactileReading};
pub use error::SimError;
pub use image::RgbImage;
pub use scene::{SceneKey, SimConfig, compose_scene};
