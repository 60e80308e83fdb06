//! In-progress state of a long stage, kept beside its future artifact so that a killed run
//! resumes where it stopped. Removed once the artifact is committed.

use std::fs;
use std::path::{Path, PathBuf};

use super::{StoreError, write_atomic};

#[derive(Clone, Debug)]
pub struct Checkpoints {
    dir: PathBuf,
}

impl Checkpoints {
    pub(super) fn new(dir: PathBuf) -> Self {
        Checkpoints { dir }
    }

    /// The checkpoint directory (created on demand), for stages that write files themselves;
    /// use [`Checkpoints::save_with`] to keep such writes atomic.
    pub fn dir(&self) -> Result<&Path, StoreError> {
        fs::create_dir_all(&self.dir).map_err(|e| StoreError::io(&self.dir, e))?;
        Ok(&self.dir)
    }

    /// Replaces checkpoint `name` atomically.
    pub fn save(&self, name: &str, bytes: &[u8]) -> Result<(), StoreError> {
        write_atomic(&self.dir()?.join(name), bytes)
    }

    /// Lets `write` produce checkpoint `name` at a temporary path, then moves it into place.
    pub fn save_with<E>(
        &self,
        name: &str,
        write: impl FnOnce(&Path) -> Result<(), E>,
    ) -> Result<Result<(), E>, StoreError> {
        let target = self.dir()?.join(name);
        let tmp = self.dir.join(format!(".{name}.partial"));
        if let Err(e) = write(&tmp) {
            let _ = fs::remove_file(&tmp);
            return Ok(Err(e));
        }
        fs::rename(&tmp, &target).map_err(|e| StoreError::io(&target, e))?;
        Ok(Ok(()))
    }

    /// The last saved checkpoint `name`, if any.
    pub fn load(&self, name: &str) -> Result<Option<Vec<u8>>, StoreError> {
        let path = self.dir.join(name);
        match fs::read(&path) {
            Ok(bytes) => Ok(Some(bytes)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(StoreError::io(&path, e)),
        }
    }

    /// The path of checkpoint `name` if it exists.
    pub fn path(&self, name: &str) -> Option<PathBuf> {
        let path = self.dir.join(name);
        path.exists().then_some(path)
    }

    pub(crate) fn clear(&self) {
        let _ = fs::remove_dir_all(&self.dir);
    }
}
