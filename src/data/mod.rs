//! Trajectory data: the canonical table (`trajectory`), and the polars queries over it
//! (`inspect`); foreign formats in (`ingest`: `lerobot`, `mcap`, with `frames` and `video`
//! decoding their images) and out (`lerobot::write`, `mcap::write`).

pub mod frames;
pub mod ingest;
pub mod inspect;
pub mod lerobot;
pub mod mcap;
pub mod scalars;
pub mod trajectory;
pub mod video;

/// Reads a JSON side file of an artifact (a model's `spec.json`, a `policy.json`), naming the
/// file in the error.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}
