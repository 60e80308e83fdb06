//! Where the trajectory table is in a path a user names on the command line: a Parquet file,
//! a dataset directory, or an artifact directory as `flywheel status` prints it; and, for a
//! file or directory of another format, which one it is and the command that reads it.

use std::fs::File;
use std::path::{Path, PathBuf};

use super::trajectory::{DataError, TRAJECTORIES};

/// The trajectory table a user names: a Parquet file, a dataset directory (holding
/// `trajectories.parquet`), or an artifact directory as `flywheel status` prints it (the one
/// output of its stage that holds a table, e.g. `collect/<fp>/data`). A file or directory of
/// another format is refused naming the format found and the command that reads it.
pub fn find_table(path: &Path) -> Result<PathBuf, DataError> {
    let refuse = |message: String| DataError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    if path.is_dir() {
        let direct = path.join(TRAJECTORIES);
        if direct.is_file() {
            return Ok(direct);
        }
        if path.join("meta/info.json").is_file() {
            return Err(refuse(format!(
                "a LeRobot dataset, not a trajectory table: `flywheel ingest --format lerobot {} \
                 --out FILE.parquet` reads it",
                path.display()
            )));
        }
        if !path.join("manifest.json").is_file() {
            return Err(refuse(format!(
                "no {TRAJECTORIES} here (a dataset directory holds one)"
            )));
        }
        let mut outputs: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(DataError::io(path))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        outputs.sort();
        let names = || {
            outputs
                .iter()
                .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let mut tables: Vec<PathBuf> = outputs
            .iter()
            .map(|p| p.join(TRAJECTORIES))
            .filter(|p| p.is_file())
            .collect();
        return match tables.len() {
            1 => Ok(tables.remove(0)),
            0 => Err(refuse(format!(
                "an artifact with no trajectory table among its outputs ({})",
                names()
            ))),
            _ => Err(refuse(format!(
                "an artifact with several trajectory tables; name one of its outputs ({})",
                names()
            ))),
        };
    }
    let mut head = Vec::with_capacity(8);
    std::io::Read::read_to_end(
        &mut std::io::Read::take(File::open(path).map_err(DataError::io(path))?, 8),
        &mut head,
    )
    .map_err(DataError::io(path))?;
    if head.starts_with(b"PAR1") {
        Ok(path.to_path_buf())
    } else if head.starts_with(b"\x89MCAP") {
        Err(refuse(format!(
            "an MCAP file, not a trajectory table: `flywheel ingest --format mcap {} --map \
             image_topic=... --map action_topic=... --out FILE.parquet` reads it",
            path.display()
        )))
    } else if head.starts_with(b"RRF") {
        Err(refuse(format!(
            "a Rerun recording, not a trajectory table: `rerun {}` opens it",
            path.display()
        )))
    } else {
        Err(refuse(
            "not a Parquet file (it does not start with PAR1)".into(),
        ))
    }
}
