//! Per-artifact locks on OS file locks (`flock`): the kernel drops a lock when its holder dies,
//! so a crashed run never blocks the next one. The holder writes its pid and host into the
//! file and empties it on release; finding a pid there on acquiring means the previous holder
//! died while computing.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

use super::StoreError;

/// Something worth telling the user while taking a lock.
#[derive(Debug)]
pub enum LockEvent {
    /// Another live process holds the lock; we wait for it.
    Waiting { holder: String },
    /// The previous holder died without releasing; we took over.
    TakenOver { holder: String },
}

/// Held until dropped.
#[derive(Debug)]
pub struct ArtifactLock {
    file: File,
}

fn holder_of(file: &mut File) -> String {
    let mut text = String::new();
    let _ = file.seek(SeekFrom::Start(0));
    let _ = file.read_to_string(&mut text);
    text.trim().to_owned()
}

impl ArtifactLock {
    pub(super) fn acquire(
        path: &Path,
        on_event: &mut dyn FnMut(LockEvent),
    ) -> Result<ArtifactLock, StoreError> {
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(|e| StoreError::io(path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                on_event(LockEvent::Waiting {
                    holder: holder_of(&mut file),
                });
                file.lock().map_err(|e| StoreError::io(path, e))?;
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(StoreError::io(path, e)),
        }
        let previous = holder_of(&mut file);
        if !previous.is_empty() {
            on_event(LockEvent::TakenOver { holder: previous });
        }
        let me = format!(
            "pid {} on {}",
            std::process::id(),
            gethostname::gethostname().to_string_lossy()
        );
        let write = |f: &mut File| -> std::io::Result<()> {
            f.set_len(0)?;
            f.seek(SeekFrom::Start(0))?;
            f.write_all(me.as_bytes())?;
            f.sync_data()
        };
        write(&mut file).map_err(|e| StoreError::io(path, e))?;
        Ok(ArtifactLock { file })
    }

    /// Whether nobody holds the lock at `path` right now.
    pub(super) fn is_free(path: &Path) -> bool {
        let Ok(file) = File::open(path) else {
            return true;
        };
        let free = file.try_lock_shared().is_ok();
        let _ = file.unlock();
        free
    }
}

impl Drop for ArtifactLock {
    fn drop(&mut self) {
        // An empty file tells the next holder that we left cleanly.
        let _ = self.file.set_len(0);
        let _ = self.file.unlock();
    }
}
