//! A stage's checkpoints mirrored in the bucket, so a stage resumes on another machine.

use std::path::{Path, PathBuf};

use object_store::PutMode;

use super::{Remote, RemoteError, Result};
use crate::store::StoreError;
use crate::store::checkpoint::Mirror;

/// A stage's checkpoints kept in the bucket too, under `STAGE/FINGERPRINT/checkpoint/`, so a
/// stage that fails or is preempted on one machine resumes on another
/// ([`Mirror`]).
#[derive(Debug)]
pub struct CheckpointMirror {
    remote: Remote,
    rel: String,
}

impl Remote {
    /// The bucket's copy of a stage's checkpoints.
    pub fn checkpoint_mirror(&self, stage: &str, fingerprint: &str) -> CheckpointMirror {
        CheckpointMirror {
            remote: self.clone(),
            rel: format!("{stage}/{fingerprint}/checkpoint/"),
        }
    }
}

impl CheckpointMirror {
    fn io(&self, e: RemoteError) -> StoreError {
        StoreError::Invalid {
            path: PathBuf::from(format!("{}/{}", self.remote.url(), self.rel)),
            message: e.to_string(),
        }
    }

    fn names(&self) -> Result<Vec<String>> {
        let inner = &self.remote.inner;
        let listed = inner.list(&self.rel)?;
        let full = format!("{}{}", inner.prefix, self.rel);
        Ok(listed
            .into_iter()
            .filter_map(|m| {
                m.location
                    .to_string()
                    .strip_prefix(&full)
                    .filter(|n| !n.contains('/') && !n.is_empty())
                    .map(str::to_owned)
            })
            .collect())
    }
}

impl Mirror for CheckpointMirror {
    fn put(&self, name: &str, path: &Path) -> Result<(), StoreError> {
        let bytes = std::fs::read(path).map_err(|e| StoreError::io(path, e))?;
        self.remote
            .inner
            .put(&format!("{}{name}", self.rel), bytes, PutMode::Overwrite)
            .map(|_| ())
            .map_err(|e| self.io(e))
    }

    fn delete(&self, name: &str) -> Result<(), StoreError> {
        self.remote
            .inner
            .delete(&format!("{}{name}", self.rel))
            .map_err(|e| self.io(e))
    }

    fn clear(&self) -> Result<(), StoreError> {
        for name in self.names().map_err(|e| self.io(e))? {
            self.delete(&name)?;
        }
        Ok(())
    }

    fn restore(&self, dir: &Path) -> Result<usize, StoreError> {
        let names = self.names().map_err(|e| self.io(e))?;
        for name in &names {
            let rel = format!("{}{name}", self.rel);
            if let Some((bytes, _)) = self.remote.inner.get(&rel).map_err(|e| self.io(e))? {
                crate::store::write_atomic(&dir.join(name), &bytes)?;
            }
        }
        Ok(names.len())
    }
}
