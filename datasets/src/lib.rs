//! Demonstration datasets in the LeRobot v3 layout, written with the arrow and parquet crates:
//!
//! ```text
//! DIR/meta/info.json                         features, fps, paths, totals (written last)
//! DIR/meta/stats.json                        min, max, mean, std, count per feature
//! DIR/meta/tasks.parquet                     task_index, task ("grasp the eggplant", ...)
//! DIR/meta/episodes/chunk-000/file-000.parquet
//! DIR/data/chunk-000/file-NNN.parquet        one row per frame
//! ```
//!
//! Camera frames are `image` features (PNG bytes in `{bytes, path}` structs, as Hugging Face
//! `datasets` stores images); tactile readings and the state are fixed-size float lists; `action`
//! exists only in teleop datasets. Each frame also carries its phase label, episode and frame
//! indices and timestamp. Files are written atomically; until `info.json` exists a dataset is
//! incomplete, and `progress.json` lets an interrupted generation resume where it stopped.

mod error;
mod format;
mod reader;
mod stats;
mod verify;
mod writer;

pub use error::DatasetError;
pub use format::{
    CODEBASE_VERSION, DatasetSpec, ENVIRONMENT_STATE_LEN, ENVIRONMENT_STATE_NAMES, Frame, Image, Recording,
};
pub use reader::Dataset;
pub use stats::FeatureStats;
pub use writer::DatasetWriter;

/// Results of this crate.
pub type Result<T> = std::result::Result<T, DatasetError>;
