use std::path::PathBuf;

/// Everything that can go wrong in the learning stack, each naming what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("probe: {0}")]
    Probe(String),
    #[error("input {name} has shape {got:?}, expected {expected}")]
    Shape { name: &'static str, got: Vec<usize>, expected: String },
    #[error("checkpoint {path}: {problem}")]
    Checkpoint { path: PathBuf, problem: String },
    #[error("training diverged at step {step}: {what} is not finite")]
    NonFinite { step: u64, what: String },
    #[error(transparent)]
    Table(#[from] scenarios::TableError),
    #[error("could not write {path}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}
