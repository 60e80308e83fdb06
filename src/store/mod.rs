//! The artifact store: `ROOT/<stage>/<fingerprint>/` directories, each with the outputs of one
//! stage run and a `manifest.json` that lists every file with its size and blake3 digest.
//!
//! Invariants:
//! - An artifact directory appears only by `rename` of a finished staging directory, so a
//!   reader never sees a partial artifact; a killed writer leaves only a `.tmp-*` directory.
//! - An artifact directory holds its declared outputs and `manifest.json`, nothing else; an
//!   artifact whose files no longer match their manifest (or that holds a file it does not
//!   list) is reported as corrupt and treated as missing.
//! - At most one process computes a given artifact: an OS file lock guards each one, and the
//!   kernel releases it when the holder dies.
//!
//! - A store is a directory that carries the [`MARKER`] file, written when flywheel created it
//!   (or adopted a store that an older flywheel wrote). `gc` works only on marked stores, never
//!   follows a symbolic link, and deletes only directories whose manifest it read.
//! - Every run holds a shared lock on the marker for its whole duration; `gc` takes it
//!   exclusively, so it never deletes what a live run is using.
//!
//! The store knows nothing about pipelines: fingerprints and their parts are opaque to it.

mod checkpoint;
mod digest;
mod lock;
pub mod remote;

use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

pub use checkpoint::{Checkpoints, Mirror, SavedState, StateWriter, exact};
pub use digest::{FileEntry, digest_output, digest_path};
pub use lock::{ArtifactLock, LockEvent, StoreUse, WRITER_ENV, kill_writers};

pub const MANIFEST: &str = "manifest.json";
/// The file that marks a directory as a flywheel store, and whose lock tells runs and `gc`
/// apart.
pub const MARKER: &str = ".flywheel-store";
const MARKER_TEXT: &str = "{\"flywheel_store\": 1}\n";
/// Names under the store root that are not stages.
pub const RESERVED: &[&str] = &["runs"];

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    /// The directory exists but is not a store flywheel made (no marker, and it holds things
    /// that are not artifacts).
    #[error("{}: not a flywheel store: {reason}", path.display())]
    NotAStore { path: PathBuf, reason: String },
    /// `gc` found the store in use by a live run.
    #[error("{}: in use by a running `flywheel run`; gc removes nothing while a run is live", path.display())]
    Busy { path: PathBuf },
}

impl StoreError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        StoreError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

pub type Result<T, E = StoreError> = std::result::Result<T, E>;

/// One output of an artifact: a file or a directory tree.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct OutputEntry {
    /// Digest over the output's files (relative paths and contents).
    pub digest: String,
    pub files: Vec<FileEntry>,
}

/// Where an input of this artifact came from.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Parent {
    pub input: String,
    /// `stage` and `fingerprint` for an artifact input; `path` for a user file.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub stage: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub fingerprint: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub output: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub path: Option<String>,
    pub digest: String,
}

/// `manifest.json`: what an artifact holds and how it was made.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Manifest {
    pub stage: String,
    pub kind: String,
    pub fingerprint: String,
    /// Everything the fingerprint hashes, so `explain` can say what changed.
    pub fingerprint_parts: serde_json::Value,
    pub params: serde_json::Value,
    pub outputs: BTreeMap<String, OutputEntry>,
    pub parents: Vec<Parent>,
    pub run_id: String,
    pub started_at: String,
    pub finished_at: String,
    pub duration_s: f64,
    pub host: String,
    pub flywheel_version: String,
}

/// The result of looking an artifact up.
#[derive(Debug)]
pub enum Lookup {
    Missing,
    Valid(Box<Manifest>),
    /// The directory exists but does not match its manifest; the reason says which file.
    Corrupt(String),
}

/// A directory being filled by a running stage; becomes an artifact with [`Store::commit`].
#[derive(Debug)]
pub struct Staging {
    pub stage: String,
    pub fingerprint: String,
    pub dir: PathBuf,
}

/// What [`Store::inspect`] found at a store's root.
enum Place {
    Marked,
    Missing,
    Empty,
    Unmarked,
}

#[derive(Clone, Debug)]
pub struct Store {
    root: PathBuf,
}

static UNIQUE: AtomicU64 = AtomicU64::new(0);

/// A name no other writer uses: pid plus a per-process counter.
pub(crate) fn unique_suffix() -> String {
    format!(
        "{}-{}",
        std::process::id(),
        UNIQUE.fetch_add(1, Ordering::Relaxed)
    )
}

/// A directory entry that is a directory itself, not a link to one.
fn is_real_dir(entry: &fs::DirEntry) -> bool {
    entry.file_type().is_ok_and(|t| t.is_dir())
}

/// Writes a file so that readers see the old content or the new, never a mix: a temporary
/// file beside it (created exclusively, removed if anything fails), synced, then renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let write = || -> std::io::Result<()> {
        // Created as `File::create` creates (0o666 under the umask), not owner-only as
        // tempfile's default: a store is shared by whoever may read it.
        let mut tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}.tmp-"))
            .permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666))
            .tempfile_in(dir)?;
        tmp.write_all(bytes)?;
        tmp.as_file().sync_all()?;
        tmp.persist(path).map_err(|e| e.error)?;
        Ok(())
    };
    write().map_err(|e| StoreError::io(path, e))
}

impl Store {
    /// Opens the store at `root` for writing, creating it when the directory is missing or
    /// holds nothing but hidden files. A directory written by an older flywheel (run records and
    /// artifacts only) is adopted and marked; any other directory is refused.
    pub fn open(root: impl Into<PathBuf>) -> Result<Store> {
        let root = root.into();
        match Self::inspect(&root)? {
            Place::Marked => {}
            Place::Missing | Place::Empty | Place::Unmarked => {
                fs::create_dir_all(&root).map_err(|e| StoreError::io(&root, e))?;
                let marker = root.join(MARKER);
                if !marker.exists() {
                    write_atomic(&marker, MARKER_TEXT.as_bytes())?;
                }
            }
        }
        Ok(Store { root })
    }

    /// Opens the store at `root` for reading (`plan`, `status`, `explain`, `view`, `report`):
    /// nothing is created, and a missing directory reads as an empty store.
    pub fn open_existing(root: impl Into<PathBuf>) -> Result<Store> {
        let root = root.into();
        Self::inspect(&root)?;
        Ok(Store { root })
    }

    /// Opens the store at `root` for deleting from it: it must exist and carry the marker.
    pub fn open_marked(root: impl Into<PathBuf>) -> Result<Store> {
        let root = root.into();
        match Self::inspect(&root)? {
            Place::Marked => Ok(Store { root }),
            Place::Missing => Err(StoreError::NotAStore {
                path: root,
                reason: "no such directory".into(),
            }),
            Place::Empty | Place::Unmarked => Err(StoreError::NotAStore {
                path: root,
                reason: format!(
                    "it has no {MARKER} marker (flywheel writes one when it creates a store; \
                     a store of an older flywheel gets it on its next `flywheel run`)"
                ),
            }),
        }
    }

    /// What is at `root`: a marked store, nothing, an empty directory, an older flywheel's
    /// unmarked store, or (an error) something else.
    fn inspect(root: &Path) -> Result<Place> {
        let meta = match fs::metadata(root) {
            Ok(m) => m,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Place::Missing),
            Err(e) => return Err(StoreError::io(root, e)),
        };
        let not_a_store = |reason: String| StoreError::NotAStore {
            path: root.to_path_buf(),
            reason,
        };
        if !meta.is_dir() {
            return Err(not_a_store("it is not a directory".into()));
        }
        if root.join(MARKER).is_file() {
            return Ok(Place::Marked);
        }
        let entries: Vec<fs::DirEntry> = fs::read_dir(root)
            .map_err(|e| StoreError::io(root, e))?
            .filter_map(|e| e.ok())
            .collect();
        let visible: Vec<&fs::DirEntry> = entries
            .iter()
            .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
            .collect();
        let hidden_dirs = entries.iter().any(|e| {
            e.file_name().to_string_lossy().starts_with('.')
                && e.file_type().is_ok_and(|t| t.is_dir())
                && e.file_name() != ".locks"
        });
        if visible.is_empty() && !hidden_dirs {
            return Ok(Place::Empty);
        }
        // An older flywheel's store: run records, and stage directories holding only artifacts
        // (each with its manifest) and hidden staging, trash and checkpoint directories.
        let mut has_runs = false;
        for entry in &visible {
            let name = entry.file_name().to_string_lossy().into_owned();
            let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
            if name == "runs" && is_dir {
                has_runs = true;
                continue;
            }
            let artifacts_only = is_dir
                && fs::read_dir(entry.path()).is_ok_and(|d| {
                    d.filter_map(|e| e.ok()).all(|a| {
                        a.file_name().to_string_lossy().starts_with('.')
                            || (a.file_type().is_ok_and(|t| t.is_dir())
                                && a.path().join(MANIFEST).is_file())
                    })
                });
            if !artifacts_only {
                return Err(not_a_store(format!(
                    "it has no {MARKER} marker and `{name}` is not a stage's artifacts; \
                     give an empty or new directory"
                )));
            }
        }
        if !has_runs {
            return Err(not_a_store(format!(
                "it has no {MARKER} marker and no run records; give an empty or new directory"
            )));
        }
        Ok(Place::Unmarked)
    }

    /// Held by a run for its duration, so `gc` waits for no one and deletes nothing in use.
    /// Blocks while a `gc` is deleting.
    pub fn hold(&self, on_wait: &mut dyn FnMut()) -> Result<StoreUse> {
        StoreUse::shared(&self.root.join(MARKER), on_wait)
    }

    /// Taken by `gc`: fails with [`StoreError::Busy`] while any run holds the store.
    pub fn hold_exclusive(&self) -> Result<StoreUse> {
        StoreUse::exclusive(&self.root.join(MARKER))
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn artifact_dir(&self, stage: &str, fingerprint: &str) -> PathBuf {
        self.root.join(stage).join(fingerprint)
    }

    fn stage_dir(&self, stage: &str) -> PathBuf {
        self.root.join(stage)
    }

    fn read_manifest(path: &Path) -> Result<Manifest> {
        let text = fs::read_to_string(path).map_err(|e| StoreError::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| StoreError::Invalid {
            path: path.to_path_buf(),
            message: format!("not a manifest: {e}"),
        })
    }

    /// Looks an artifact up and checks every file against its manifest.
    pub fn lookup(&self, stage: &str, fingerprint: &str) -> Lookup {
        let dir = self.artifact_dir(stage, fingerprint);
        let manifest_path = dir.join(MANIFEST);
        if !dir.exists() {
            return Lookup::Missing;
        }
        let manifest = match Self::read_manifest(&manifest_path) {
            Ok(m) => m,
            Err(e) => return Lookup::Corrupt(e.to_string()),
        };
        if manifest.fingerprint != fingerprint {
            return Lookup::Corrupt(format!(
                "{} names fingerprint {}",
                manifest_path.display(),
                manifest.fingerprint
            ));
        }
        match digest::verify(&dir, &manifest) {
            Ok(()) => Lookup::Valid(Box::new(manifest)),
            Err(reason) => Lookup::Corrupt(reason.to_string()),
        }
    }

    /// Takes the lock that lets this process compute `stage/fingerprint`, blocking while another
    /// live process holds it. `on_event` hears about waits and about locks taken over from dead
    /// processes.
    pub fn lock(
        &self,
        stage: &str,
        fingerprint: &str,
        on_event: &mut dyn FnMut(LockEvent),
    ) -> Result<ArtifactLock> {
        let dir = self.root.join(".locks");
        fs::create_dir_all(&dir).map_err(|e| StoreError::io(&dir, e))?;
        ArtifactLock::acquire(&dir.join(format!("{stage}--{fingerprint}.lock")), on_event)
    }

    /// A fresh staging directory for `stage/fingerprint`. Leftovers of killed writers of the
    /// same artifact are removed first; call this only while holding the artifact's lock.
    pub fn begin(&self, stage: &str, fingerprint: &str) -> Result<Staging> {
        let stage_dir = self.stage_dir(stage);
        fs::create_dir_all(&stage_dir).map_err(|e| StoreError::io(&stage_dir, e))?;
        let prefix = format!(".tmp-{fingerprint}-");
        for entry in fs::read_dir(&stage_dir).map_err(|e| StoreError::io(&stage_dir, e))? {
            let entry = entry.map_err(|e| StoreError::io(&stage_dir, e))?;
            if entry.file_name().to_string_lossy().starts_with(&prefix) {
                let path = entry.path();
                fs::remove_dir_all(&path).map_err(|e| StoreError::io(&path, e))?;
            }
        }
        let dir = stage_dir.join(format!("{prefix}{}", unique_suffix()));
        fs::create_dir(&dir).map_err(|e| StoreError::io(&dir, e))?;
        Ok(Staging {
            stage: stage.to_owned(),
            fingerprint: fingerprint.to_owned(),
            dir,
        })
    }

    /// A fresh directory to download `stage/fingerprint` into from a bucket
    /// ([`remote::Remote::fetch`]). Unlike [`Store::begin`] it takes no lock and so leaves
    /// other such directories alone: two processes sharing a cache may fetch the same
    /// artifact at once, and the second commit replaces the first with the same bytes.
    pub fn begin_fetch(&self, stage: &str, fingerprint: &str) -> Result<Staging> {
        let stage_dir = self.stage_dir(stage);
        fs::create_dir_all(&stage_dir).map_err(|e| StoreError::io(&stage_dir, e))?;
        let dir = stage_dir.join(format!(".fetch-{fingerprint}-{}", unique_suffix()));
        fs::create_dir(&dir).map_err(|e| StoreError::io(&dir, e))?;
        Ok(Staging {
            stage: stage.to_owned(),
            fingerprint: fingerprint.to_owned(),
            dir,
        })
    }

    /// Digests the staged outputs; `outputs` are the names the stage declared, each of which
    /// must exist.
    pub fn digest_staged(
        &self,
        staging: &Staging,
        outputs: &[String],
    ) -> Result<BTreeMap<String, OutputEntry>> {
        // An artifact holds its declared outputs and its manifest, nothing else: `lookup`
        // takes any other file for damage.
        let entries = fs::read_dir(&staging.dir).map_err(|e| StoreError::io(&staging.dir, e))?;
        for entry in entries.filter_map(|e| e.ok()) {
            let name = entry.file_name().to_string_lossy().into_owned();
            if !outputs.contains(&name) {
                return Err(StoreError::Invalid {
                    path: entry.path(),
                    message: format!(
                        "the stage wrote `{name}`, which is not one of its outputs {outputs:?}"
                    ),
                });
            }
        }
        outputs
            .iter()
            .map(|name| {
                let path = staging.dir.join(name);
                if !path.exists() {
                    return Err(StoreError::Invalid {
                        path,
                        message: format!("the stage did not write its output `{name}`"),
                    });
                }
                Ok((name.clone(), digest_output(&staging.dir, name)?))
            })
            .collect()
    }

    /// Writes the manifest and renames the staging directory into place. An existing artifact
    /// at the same place (forced rerun or corrupt copy) is moved aside first and deleted after.
    pub fn commit(&self, staging: Staging, manifest: &Manifest) -> Result<PathBuf> {
        let json = serde_json::to_vec_pretty(manifest).map_err(|e| StoreError::Invalid {
            path: staging.dir.clone(),
            message: e.to_string(),
        })?;
        write_atomic(&staging.dir.join(MANIFEST), &json)?;
        let target = self.artifact_dir(&staging.stage, &staging.fingerprint);
        let mut trash = None;
        if target.exists() {
            let aside = target.with_file_name(format!(
                ".trash-{}-{}",
                staging.fingerprint,
                unique_suffix()
            ));
            fs::rename(&target, &aside).map_err(|e| StoreError::io(&target, e))?;
            trash = Some(aside);
        }
        fs::rename(&staging.dir, &target).map_err(|e| StoreError::io(&target, e))?;
        if let Some(parent) = target.parent()
            && let Ok(d) = fs::File::open(parent)
        {
            let _ = d.sync_all();
        }
        if let Some(aside) = trash {
            fs::remove_dir_all(&aside).map_err(|e| StoreError::io(&aside, e))?;
        }
        Ok(target)
    }

    /// Throws a staging directory away (the stage failed).
    pub fn abort(&self, staging: Staging) {
        let _ = fs::remove_dir_all(&staging.dir);
    }

    pub fn checkpoints(&self, stage: &str, fingerprint: &str) -> Checkpoints {
        Checkpoints::new(self.stage_dir(stage).join(format!(".ckpt-{fingerprint}")))
    }

    /// Every committed artifact of a stage, newest first.
    pub fn manifests_of(&self, stage: &str) -> Vec<Manifest> {
        let mut found: Vec<Manifest> = self
            .fingerprints_of(stage)
            .into_iter()
            .filter_map(|fp| {
                Self::read_manifest(&self.artifact_dir(stage, &fp).join(MANIFEST)).ok()
            })
            .collect();
        found.sort_by(|a, b| b.finished_at.cmp(&a.finished_at));
        found
    }

    fn fingerprints_of(&self, stage: &str) -> Vec<String> {
        let Ok(entries) = fs::read_dir(self.stage_dir(stage)) else {
            return Vec::new();
        };
        entries
            .filter_map(|e| e.ok())
            .filter(is_real_dir)
            .filter_map(|e| e.file_name().into_string().ok())
            .filter(|n| !n.starts_with('.'))
            .collect()
    }

    /// Every `(stage, fingerprint)` in the store.
    pub fn all_artifacts(&self) -> Vec<(String, String)> {
        let Ok(entries) = fs::read_dir(&self.root) else {
            return Vec::new();
        };
        let mut stages: Vec<String> = entries
            .filter_map(|e| e.ok())
            .filter(is_real_dir)
            .filter_map(|e| e.file_name().into_string().ok())
            .filter(|n| !n.starts_with('.') && !RESERVED.contains(&n.as_str()))
            .collect();
        stages.sort();
        let mut all = Vec::new();
        for stage in stages {
            let mut fps = self.fingerprints_of(&stage);
            fps.sort();
            all.extend(fps.into_iter().map(|fp| (stage.clone(), fp)));
        }
        all
    }

    /// Deletes an artifact (gc). Only a real directory (not a link) whose manifest names this
    /// very stage and fingerprint is deleted; anything else is an error and stays. The directory
    /// is renamed away first so no reader sees a half-deleted artifact.
    pub fn remove(&self, stage: &str, fingerprint: &str) -> Result<u64> {
        let dir = self.artifact_dir(stage, fingerprint);
        let real_dir = |p: &Path| fs::symlink_metadata(p).is_ok_and(|m| m.is_dir());
        if !real_dir(&self.stage_dir(stage)) || !real_dir(&dir) {
            return Err(StoreError::Invalid {
                path: dir,
                message: "not a directory of this store (a link?): left alone".into(),
            });
        }
        let manifest = Self::read_manifest(&dir.join(MANIFEST))?;
        if manifest.stage != stage || manifest.fingerprint != fingerprint {
            return Err(StoreError::Invalid {
                path: dir,
                message: format!(
                    "its manifest is for {}/{}: left alone",
                    manifest.stage, manifest.fingerprint
                ),
            });
        }
        let bytes = digest::tree_size(&dir);
        let aside = dir.with_file_name(format!(".trash-{fingerprint}-{}", unique_suffix()));
        fs::rename(&dir, &aside).map_err(|e| StoreError::io(&dir, e))?;
        fs::remove_dir_all(&aside).map_err(|e| StoreError::io(&aside, e))?;
        let stage_dir = self.stage_dir(stage);
        if fs::read_dir(&stage_dir).is_ok_and(|mut d| d.next().is_none()) {
            let _ = fs::remove_dir(&stage_dir);
        }
        Ok(bytes)
    }

    /// Leftover staging and trash directories of killed writers. Each is only reported when its
    /// artifact's lock is free (nobody is writing it).
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let mut found = Vec::new();
        let Ok(stages) = fs::read_dir(&self.root) else {
            return found;
        };
        for stage in stages.filter_map(|e| e.ok()).filter(is_real_dir) {
            let stage_name = stage.file_name().to_string_lossy().into_owned();
            if stage_name.starts_with('.') || RESERVED.contains(&stage_name.as_str()) {
                continue;
            }
            let Ok(entries) = fs::read_dir(stage.path()) else {
                continue;
            };
            for entry in entries.filter_map(|e| e.ok()).filter(is_real_dir) {
                let name = entry.file_name().to_string_lossy().into_owned();
                let fingerprint = [".tmp-", ".trash-", ".fetch-"]
                    .iter()
                    .find_map(|p| name.strip_prefix(p))
                    .map(|rest| rest.split('-').next().unwrap_or(rest).to_owned());
                if let Some(fp) = fingerprint
                    && !self.is_being_written(&stage_name, &fp)
                {
                    found.push(entry.path());
                }
            }
        }
        found.sort();
        found
    }

    /// Whether some live process holds the lock of `stage/fingerprint`.
    pub fn is_being_written(&self, stage: &str, fingerprint: &str) -> bool {
        let lock = self
            .root
            .join(".locks")
            .join(format!("{stage}--{fingerprint}.lock"));
        !ArtifactLock::is_free(&lock)
    }

    /// Removes the lock files of artifacts nobody is computing and whose last holder left
    /// cleanly (an empty file; a dead holder's name stays, so that the next run still ends
    /// the writers it left). For gc, holding the store alone. Returns how many went.
    pub fn prune_locks(&self, _exclusive: &StoreUse) -> usize {
        let dir = self.root.join(".locks");
        let Ok(entries) = fs::read_dir(&dir) else {
            return 0;
        };
        entries
            .filter_map(|e| e.ok())
            .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
            .filter(|e| e.metadata().is_ok_and(|m| m.len() == 0))
            .filter(|e| ArtifactLock::is_free(&e.path()))
            .filter(|e| fs::remove_file(e.path()).is_ok())
            .count()
    }

    /// In-progress checkpoints: `(stage, fingerprint, directory)`.
    pub fn checkpoint_dirs(&self) -> Vec<(String, String, PathBuf)> {
        let mut found = Vec::new();
        let Ok(stages) = fs::read_dir(&self.root) else {
            return found;
        };
        for stage in stages.filter_map(|e| e.ok()).filter(is_real_dir) {
            let stage_name = stage.file_name().to_string_lossy().into_owned();
            if stage_name.starts_with('.') || RESERVED.contains(&stage_name.as_str()) {
                continue;
            }
            let Ok(entries) = fs::read_dir(stage.path()) else {
                continue;
            };
            for entry in entries.filter_map(|e| e.ok()).filter(is_real_dir) {
                let name = entry.file_name().to_string_lossy().into_owned();
                if let Some(fp) = name.strip_prefix(".ckpt-") {
                    found.push((stage_name.clone(), fp.to_owned(), entry.path()));
                }
            }
        }
        found.sort();
        found
    }

    pub fn runs_dir(&self) -> PathBuf {
        self.root.join("runs")
    }
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt;

    /// Files written atomically get the permissions a plain write gets, so others who may read
    /// the store can read its manifests and records.
    #[test]
    fn an_atomic_write_is_as_readable_as_a_plain_one() {
        let dir = tempfile::tempdir().expect("temp dir");
        let (atomic, plain) = (dir.path().join("a.json"), dir.path().join("b.json"));
        super::write_atomic(&atomic, b"{}").expect("written");
        std::fs::write(&plain, b"{}").expect("written");
        let mode = |p: &std::path::Path| p.metadata().expect("metadata").permissions().mode();
        assert_eq!(mode(&atomic), mode(&plain));
        assert_eq!(std::fs::read(&atomic).expect("read"), b"{}");
        // Nothing but the file itself is left beside it.
        assert_eq!(std::fs::read_dir(dir.path()).expect("listed").count(), 2);
    }
}
