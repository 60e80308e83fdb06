//! Trajectory data: the canonical table (`trajectory`), and the polars queries over it
//! (`inspect`); foreign formats in (`ingest`: `lerobot`, `mcap`, with `frames` and `video`
//! decoding their images) and out (`lerobot::write`, `mcap::write`).

pub mod dataset;
pub mod feature_stats;
pub mod frames;
pub mod ingest;
pub mod inspect;
pub mod lerobot;
pub mod locate;
pub mod mcap;
pub mod scalars;
pub mod trajectory;
pub mod video;

use std::path::{Path, PathBuf};

/// A JSON side file of an artifact that could not be read, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum JsonFileError {
    #[error("{}: {source}", .path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {source}", .path.display())]
    Parse {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
}

/// Reads a JSON side file of an artifact (a model's `spec.json`, a `policy.json`).
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, JsonFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| JsonFileError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| JsonFileError::Parse {
        path: path.to_path_buf(),
        source,
    })
}
