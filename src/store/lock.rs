//! Per-artifact locks on OS file locks (`flock`): the kernel drops a lock when its holder dies,
//! so a crashed run never blocks the next one. The holder writes its pid and host into the
//! file and empties it on release; finding a pid there on acquiring means the previous holder
//! died while computing.

use std::fs::{self, File, OpenOptions};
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
    token: String,
}

/// The environment variable that marks every process a stage started (and their children,
/// which inherit it) as a writer of one artifact, so a later holder of its lock can find and
/// end writers a killed run left behind.
pub const WRITER_ENV: &str = "FLYWHEEL_WRITER";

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
        let token = fs::canonicalize(path)
            .unwrap_or_else(|_| path.to_path_buf())
            .display()
            .to_string();
        let previous = holder_of(&mut file);
        if !previous.is_empty() {
            on_event(LockEvent::TakenOver { holder: previous });
            // The dead holder's programs may live on (a `command` stage's children): end them
            // before anyone writes the artifact's staging or checkpoints again.
            kill_writers(&token);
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
        Ok(ArtifactLock { file, token })
    }

    /// The value of [`WRITER_ENV`] for processes that write this artifact.
    pub fn writer_token(&self) -> &str {
        &self.token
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

/// A run's hold on a whole store (shared), or `gc`'s (exclusive): a lock on the store's marker.
#[derive(Debug)]
pub struct StoreUse {
    file: File,
}

impl StoreUse {
    fn open(marker: &Path) -> Result<File, StoreError> {
        File::open(marker).map_err(|e| StoreError::io(marker, e))
    }

    pub(super) fn shared(marker: &Path, on_wait: &mut dyn FnMut()) -> Result<StoreUse, StoreError> {
        let file = Self::open(marker)?;
        match file.try_lock_shared() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                on_wait();
                file.lock_shared().map_err(|e| StoreError::io(marker, e))?;
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(StoreError::io(marker, e)),
        }
        Ok(StoreUse { file })
    }

    pub(super) fn exclusive(marker: &Path) -> Result<StoreUse, StoreError> {
        let file = Self::open(marker)?;
        match file.try_lock() {
            Ok(()) => Ok(StoreUse { file }),
            Err(std::fs::TryLockError::WouldBlock) => Err(StoreError::Busy {
                path: marker.parent().unwrap_or(marker).to_path_buf(),
            }),
            Err(std::fs::TryLockError::Error(e)) => Err(StoreError::io(marker, e)),
        }
    }
}

impl Drop for StoreUse {
    fn drop(&mut self) {
        let _ = self.file.unlock();
    }
}

/// Ends (SIGKILL) every process whose environment says it writes the artifact `token` names, and
/// waits until they are gone. Processes of other users are skipped (their environment cannot be
/// read); so is this process.
#[cfg(target_os = "linux")]
pub fn kill_writers(token: &str) {
    let needle = format!("{WRITER_ENV}={token}\0");
    let me = std::process::id();
    let find = || -> Vec<i32> {
        let Ok(procs) = fs::read_dir("/proc") else {
            return Vec::new();
        };
        procs
            .filter_map(|e| e.ok())
            .filter_map(|e| e.file_name().to_str()?.parse::<i32>().ok())
            .filter(|&pid| pid as u32 != me)
            .filter(|pid| {
                fs::read(format!("/proc/{pid}/environ"))
                    .is_ok_and(|env| env.windows(needle.len()).any(|w| w == needle.as_bytes()))
            })
            .collect()
    };
    for _ in 0..50 {
        let pids = find();
        if pids.is_empty() {
            return;
        }
        for pid in pids {
            // SAFETY: kill(2) with a pid read from /proc; a pid that exited in between gives ESRCH.
            unsafe {
                libc::kill(pid, libc::SIGKILL);
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

#[cfg(not(target_os = "linux"))]
pub fn kill_writers(_token: &str) {}
