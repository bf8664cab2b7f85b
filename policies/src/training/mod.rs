//! Training: encoder pre-training ([`pretrain`]) and policy training ([`policy`]), the optimiser,
//! checkpoints and validation; here, what the loops share: the per-step loss log, which a resumed
//! run truncates to its checkpoint, the output folder and the bounds of a schedule.

pub mod checkpoint;
pub mod optim;
pub mod policy;
pub mod pretrain;
pub mod validation;

pub use policy::{Demos, FrameSource, TrainConfig, TrainRow, TrainSummary, train_policy};
pub use pretrain::{PretrainConfig, pretrain};

use crate::{PolicyError, Result};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A row of a `losses.csv`: the optimiser step it was logged at.
pub trait LoggedStep: Serialize + DeserializeOwned {
    fn step(&self) -> u64;
}

/// `losses.csv`: a header and one row per optimiser step, rewritten with every checkpoint.
#[derive(Debug)]
pub(crate) struct LossLog<R> {
    path: PathBuf,
    rows: Vec<R>,
}

impl<R: LoggedStep> LossLog<R> {
    /// A log at `out/losses.csv`. When `resumed_at` is a checkpoint's step, the rows of an existing
    /// log up to that step are kept: later ones are redone. A log that cannot be read is started
    /// anew (the checkpoint, not the log, is the state a run resumes from).
    pub fn open(out: &Path, resumed_at: Option<u64>) -> Self {
        let path = out.join("losses.csv");
        let rows = match resumed_at {
            Some(step) => scenarios::read_csv::<R>(&path)
                .map(|rows| rows.into_iter().map(|(_, row)| row).filter(|row| row.step() <= step).collect())
                .unwrap_or_default(),
            None => Vec::new(),
        };
        Self { path, rows }
    }

    pub fn push(&mut self, row: R) {
        self.rows.push(row);
    }

    pub fn save(&self) -> Result<()> {
        Ok(scenarios::write_csv(&self.path, &self.rows)?)
    }
}

/// Creates the output folder.
pub(crate) fn create_out_dir(out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).map_err(|source| PolicyError::Write { path: out.to_owned(), source })
}

/// A loss value, refused when it is not finite: the caller stops and the last checkpoint on disk
/// stays the last good state.
pub(crate) fn finite_loss(loss: &candle_core::Tensor, step: u64) -> Result<f64> {
    let value = f64::from(loss.to_scalar::<f32>()?);
    if value.is_finite() { Ok(value) } else { Err(PolicyError::NonFinite { step, what: "the loss".into() }) }
}

/// The most optimiser steps of a run: far past any budget here, and a bound that keeps step
/// arithmetic and schedules in range.
pub const MAX_STEPS: u64 = 100_000_000;

/// The largest batch: far past what fits in memory at the paper's sizes.
pub const MAX_BATCH: usize = 65_536;

/// How long a training loop runs, on what batches, from which seed, checkpointing how often:
/// shared by encoder pre-training and policy training (flattened into their configs' JSON).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Schedule {
    /// Optimiser steps.
    pub steps: u64,
    pub batch_size: usize,
    /// Steps of linear learning-rate warm-up before the cosine decay.
    pub warmup_steps: u64,
    /// The run's seed (initial weights, batches, noise), already in the training seed domain.
    pub seed: u64,
    /// Steps between checkpoints.
    pub checkpoint_every: u64,
}

impl Schedule {
    /// Checks the settings every training loop shares, naming the field and its allowed range:
    /// step counts in 1..=MAX_STEPS, a batch in `min_batch..=MAX_BATCH`, a positive, finite
    /// learning rate `lr` (the command lines bound it further).
    pub fn check(&self, min_batch: usize, lr: f64) -> Result<()> {
        for (name, value) in [("steps", self.steps), ("checkpoint_every", self.checkpoint_every)] {
            if !(1..=MAX_STEPS).contains(&value) {
                return Err(PolicyError::Config(format!("{name} {value} must be in 1..={MAX_STEPS}")));
            }
        }
        let batch = self.batch_size;
        if !(min_batch..=MAX_BATCH).contains(&batch) {
            return Err(PolicyError::Config(format!("batch_size {batch} must be in {min_batch}..={MAX_BATCH}")));
        }
        if !(lr > 0.0 && lr.is_finite()) {
            return Err(PolicyError::Config(format!("learning rate {lr} must be positive and finite")));
        }
        Ok(())
    }
}
