use std::path::PathBuf;

/// What is wrong with a dataset, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: invalid JSON: {message}")]
    Json { path: PathBuf, message: String },
    #[error("{path}: unreadable parquet ({message}); the file may be truncated or corrupt")]
    Parquet { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{dir} is an unfinished dataset (no meta/info.json); rerun the same command to resume it")]
    Incomplete { dir: PathBuf },
    #[error("{dir} is not a dataset (no meta/info.json)")]
    NotADataset { dir: PathBuf },
    #[error("{dir} holds a dataset made with another configuration: {message}")]
    SpecMismatch { dir: PathBuf, message: String },
    #[error("bad frame: {0}")]
    Frame(String),
}

impl DatasetError {
    pub(crate) fn invalid(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Invalid { path: path.into(), message: message.into() }
    }

    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self::Io { path, source }
    }

    pub(crate) fn parquet(path: impl Into<PathBuf>) -> impl FnOnce(parquet::errors::ParquetError) -> Self {
        let path = path.into();
        move |e| Self::Parquet { path, message: e.to_string() }
    }
}
