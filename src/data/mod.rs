//! Trajectory data: the canonical table (`trajectory`), and the polars queries over it
//! (`inspect`). Readers and writers for other formats (LeRobot, MCAP) plug in here.

pub mod inspect;
pub mod scalars;
pub mod trajectory;

/// Reads a JSON side file of an artifact (a model's `spec.json`, a `policy.json`), naming the
/// file in the error.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}
