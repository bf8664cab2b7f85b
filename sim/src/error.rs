use scenarios::{ActionError, NameError};
use std::path::PathBuf;

/// Everything that can go wrong in the simulator, each naming what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("asset file {path} could not be read")]
    Asset {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("MuJoCo rejected the MJCF of scene {scene}: {message}")]
    Mjcf { scene: String, message: String },
    #[error("scene {scene} has no {kind} named `{name}`")]
    MissingElement { scene: String, kind: &'static str, name: String },
    #[error(transparent)]
    Name(#[from] NameError),
    #[error("invalid action: {0}")]
    Action(#[from] ActionError),
    #[error("invalid simulator configuration: {0}")]
    Config(String),
    #[error("rendering failed: {0}")]
    Render(String),
    #[error("the environment has not been reset yet: call reset first")]
    NotReset,
    #[error("the episode is over ({0}); call reset to start another")]
    EpisodeOver(String),
    #[error("could not write {path}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}
