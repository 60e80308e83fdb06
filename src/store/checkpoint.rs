//! In-progress state of a long stage, kept beside its future artifact so that a killed run
//! resumes where it stopped. Removed once the artifact is committed.

use std::fs;
use std::path::{Path, PathBuf};

use super::{StoreError, write_atomic};

/// Floats in a checkpoint's progress record, stored as their bit patterns: serde_json's
/// default float parsing is not exact, and a resumed run must continue bit for bit.
pub mod exact {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// `#[serde(with = "exact::f32s")]` on a `Vec<f32>`.
    pub mod f32s {
        use super::*;

        pub fn serialize<S: Serializer>(values: &[f32], s: S) -> Result<S::Ok, S::Error> {
            values
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<u32>>()
                .serialize(s)
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
            Ok(Vec::<u32>::deserialize(d)?
                .into_iter()
                .map(f32::from_bits)
                .collect())
        }
    }

    /// `#[serde(with = "exact::f64")]` on an `f64`.
    pub mod f64 {
        use super::*;

        pub fn serialize<S: Serializer>(value: &f64, s: S) -> Result<S::Ok, S::Error> {
            value.to_bits().serialize(s)
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
            Ok(f64::from_bits(u64::deserialize(d)?))
        }
    }
}

/// Writes one file of a training state at the path it is given; the error says why (the
/// path is added).
pub type StateWriter<'a> = Box<dyn FnOnce(&Path) -> Result<(), String> + 'a>;

const STATE: &str = "state.json";

/// A whole training state: its progress record and its files by name.
#[derive(Clone, Debug)]
pub struct SavedState {
    pub progress: serde_json::Value,
    pub files: std::collections::BTreeMap<String, PathBuf>,
}

impl SavedState {
    /// The path of file `name` of this state.
    pub fn file(&self, name: &str) -> Result<&Path, StoreError> {
        self.files.get(name).map(PathBuf::as_path).ok_or_else(|| {
            let dir = self.files.values().next().and_then(|f| f.parent());
            StoreError::Invalid {
                path: dir.map(|d| d.join(STATE)).unwrap_or_else(|| STATE.into()),
                message: format!("the saved training state has no `{name}`"),
            }
        })
    }
}

/// A second copy of a stage's checkpoints elsewhere (a bucket: `remote::CheckpointMirror`),
/// so that an attempt on another machine resumes where this one stopped. Every file the
/// checkpoint API writes is put there after it is whole locally, and deleted there when it is
/// deleted here; a saved state's files go before its `state.json`, as locally.
pub trait Mirror: Send + Sync + std::fmt::Debug {
    /// Puts checkpoint file `name`, whole at `path`.
    fn put(&self, name: &str, path: &Path) -> Result<(), StoreError>;
    /// Deletes checkpoint file `name` (none there: fine).
    fn delete(&self, name: &str) -> Result<(), StoreError>;
    /// Deletes every checkpoint file.
    fn clear(&self) -> Result<(), StoreError>;
    /// Writes every checkpoint file into `dir`; how many there were.
    fn restore(&self, dir: &Path) -> Result<usize, StoreError>;
}

#[derive(Clone, Debug)]
pub struct Checkpoints {
    dir: PathBuf,
    /// Why a damaged saved state was thrown away, for the runner to tell the user.
    discarded: std::sync::Arc<std::sync::Mutex<Option<String>>>,
    mirror: Option<std::sync::Arc<dyn Mirror>>,
}

fn file_digest(path: &Path) -> Result<String, StoreError> {
    let bytes = fs::read(path).map_err(|e| StoreError::io(path, e))?;
    Ok(blake3::hash(&bytes).to_hex().to_string())
}

impl Checkpoints {
    pub(super) fn new(dir: PathBuf) -> Self {
        Checkpoints {
            dir,
            discarded: Default::default(),
            mirror: None,
        }
    }

    /// These checkpoints, also kept in `mirror`. Where this machine has none and the mirror
    /// has some (an attempt elsewhere saved them), they are brought here first; how many.
    pub fn mirrored(
        mut self,
        mirror: std::sync::Arc<dyn Mirror>,
    ) -> Result<(Self, usize), StoreError> {
        let empty = fs::read_dir(&self.dir).map_or(true, |mut d| d.next().is_none());
        let restored = if empty {
            let dir = self.dir()?.to_path_buf();
            mirror.restore(&dir)?
        } else {
            0
        };
        self.mirror = Some(mirror);
        Ok((self, restored))
    }

    fn mirror_put(&self, name: &str, path: &Path) -> Result<(), StoreError> {
        self.mirror.as_ref().map_or(Ok(()), |m| m.put(name, path))
    }

    /// Why [`Checkpoints::load_state`] threw a damaged state away, if it did.
    pub fn discarded(&self) -> Option<String> {
        self.discarded.lock().ok().and_then(|d| d.clone())
    }

    /// The checkpoint directory (created on demand), for stages that write files themselves;
    /// use [`Checkpoints::save_with`] to keep such writes atomic.
    pub fn dir(&self) -> Result<&Path, StoreError> {
        fs::create_dir_all(&self.dir).map_err(|e| StoreError::io(&self.dir, e))?;
        Ok(&self.dir)
    }

    /// Replaces checkpoint `name` atomically.
    pub fn save(&self, name: &str, bytes: &[u8]) -> Result<(), StoreError> {
        let path = self.dir()?.join(name);
        write_atomic(&path, bytes)?;
        self.mirror_put(name, &path)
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
        self.mirror_put(name, &target)?;
        Ok(Ok(()))
    }

    /// Saves one consistent training state: every file is written under a name tagged with
    /// `tag` (`model.bpk` -> `model.800.bpk`), then `state.json` (the `progress` record and
    /// those names) replaces the previous one atomically, and only then are the previous
    /// state's files removed. Saving file by file under fixed names would let a kill between
    /// two of them pair new weights with old progress; here a kill at any point leaves one
    /// whole state, the new or the old.
    pub fn save_state(
        &self,
        tag: u64,
        progress: &serde_json::Value,
        files: Vec<(&str, StateWriter<'_>)>,
    ) -> Result<(), StoreError> {
        let previous = self.load_state()?;
        let mut names = serde_json::Map::new();
        let mut digests = serde_json::Map::new();
        for (name, write) in files {
            let tagged = match name.rsplit_once('.') {
                Some((stem, ext)) => format!("{stem}.{tag}.{ext}"),
                None => format!("{name}.{tag}"),
            };
            let path = self.dir.join(&tagged);
            self.save_with(&tagged, write)?
                .map_err(|message| StoreError::Invalid {
                    path: path.clone(),
                    message,
                })?;
            digests.insert(name.to_owned(), file_digest(&path)?.into());
            names.insert(name.to_owned(), tagged.into());
        }
        let state = serde_json::json!({
            "tag": tag, "progress": progress, "files": names, "digests": digests,
        });
        self.save(STATE, state.to_string().as_bytes())?;
        if let Some(previous) = previous {
            for old in previous.files.values() {
                if !names
                    .values()
                    .any(|n| n.as_str() == old.file_name().and_then(|f| f.to_str()))
                {
                    let _ = fs::remove_file(old);
                    if let (Some(m), Some(name)) =
                        (&self.mirror, old.file_name().and_then(|f| f.to_str()))
                    {
                        m.delete(name)?;
                    }
                }
            }
        }
        Ok(())
    }

    /// The last state [`Checkpoints::save_state`] saved, if any. A damaged one (unreadable
    /// `state.json`, a file missing or not matching its digest) is thrown away, so the stage
    /// starts afresh instead of failing on every resume; [`Checkpoints::discarded`] says why.
    pub fn load_state(&self) -> Result<Option<SavedState>, StoreError> {
        let Some(bytes) = self.load(STATE)? else {
            return Ok(None);
        };
        match self.parse_state(&bytes) {
            Ok(state) => Ok(Some(state)),
            Err(reason) => {
                let reason = format!("{}: {reason}", self.dir.join(STATE).display());
                self.clear();
                if let Ok(mut d) = self.discarded.lock() {
                    *d = Some(reason);
                }
                Ok(None)
            }
        }
    }

    fn parse_state(&self, bytes: &[u8]) -> Result<SavedState, String> {
        let state: serde_json::Value =
            serde_json::from_slice(bytes).map_err(|e| format!("not a saved state: {e}"))?;
        let digests = state["digests"].as_object();
        let files = state["files"]
            .as_object()
            .ok_or("no `files`")?
            .iter()
            .map(|(name, file)| {
                let file = file.as_str().ok_or("a file name is not a string")?;
                let path = self.dir.join(file);
                // States saved before digests were recorded are taken as they are.
                if let Some(expected) = digests.and_then(|d| d.get(name)) {
                    let found = file_digest(&path).map_err(|e| e.to_string())?;
                    if expected.as_str() != Some(found.as_str()) {
                        return Err(format!("{file} does not match its digest"));
                    }
                } else if !path.is_file() {
                    return Err(format!("{file} is missing"));
                }
                Ok((name.clone(), path))
            })
            .collect::<Result<_, String>>()?;
        Ok(SavedState {
            progress: state["progress"].clone(),
            files,
        })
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

    /// Deletes every checkpoint, here and in the mirror.
    pub(crate) fn clear(&self) {
        let _ = fs::remove_dir_all(&self.dir);
        if let Some(m) = &self.mirror {
            let _ = m.clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn writer(text: &'static str) -> StateWriter<'static> {
        Box::new(move |path: &Path| fs::write(path, text).map_err(|e| e.to_string()))
    }

    #[test]
    fn a_state_is_saved_whole_and_replaces_the_previous_one() {
        let dir = tempfile::tempdir().unwrap();
        let ckpt = Checkpoints::new(dir.path().join("ckpt"));
        assert!(ckpt.load_state().unwrap().is_none());
        ckpt.save_state(
            1,
            &serde_json::json!({"step": 1}),
            vec![("model.bpk", writer("m1")), ("optim.bpk", writer("o1"))],
        )
        .unwrap();
        // A failing writer leaves the previous state in force.
        let failing: StateWriter<'static> = Box::new(|_: &Path| Err("disk full".to_owned()));
        let err = ckpt
            .save_state(
                2,
                &serde_json::json!({"step": 2}),
                vec![("model.bpk", writer("m2")), ("optim.bpk", failing)],
            )
            .unwrap_err();
        assert!(err.to_string().contains("disk full"), "{err}");
        let state = ckpt.load_state().unwrap().unwrap();
        assert_eq!(state.progress["step"], 1);
        assert_eq!(
            fs::read_to_string(state.file("model.bpk").unwrap()).unwrap(),
            "m1"
        );
        ckpt.save_state(
            3,
            &serde_json::json!({"step": 3}),
            vec![("model.bpk", writer("m3")), ("optim.bpk", writer("o3"))],
        )
        .unwrap();
        let state = ckpt.load_state().unwrap().unwrap();
        assert_eq!(state.progress["step"], 3);
        assert_eq!(
            fs::read_to_string(state.file("optim.bpk").unwrap()).unwrap(),
            "o3"
        );
        assert!(
            !dir.path().join("ckpt/model.1.bpk").exists(),
            "the old state's files are gone"
        );
        assert!(state.file("progress.json").is_err());
    }

    #[test]
    fn a_damaged_state_is_thrown_away_with_its_reason() {
        let dir = tempfile::tempdir().unwrap();
        let ckpt = Checkpoints::new(dir.path().join("ckpt"));
        let save = || {
            ckpt.save_state(
                4,
                &serde_json::json!({"step": 4}),
                vec![("model.bpk", writer("weights"))],
            )
            .unwrap()
        };
        save();
        fs::write(dir.path().join("ckpt/model.4.bpk"), "weig").unwrap(); // truncated
        assert!(ckpt.load_state().unwrap().is_none());
        let reason = ckpt.discarded().unwrap();
        assert!(
            reason.contains("model.4.bpk") && reason.contains("digest"),
            "{reason}"
        );
        assert!(!dir.path().join("ckpt").exists());
        save();
        fs::remove_file(dir.path().join("ckpt/model.4.bpk")).unwrap();
        assert!(ckpt.load_state().unwrap().is_none());
        save();
        fs::write(dir.path().join("ckpt/state.json"), "garbage").unwrap();
        assert!(ckpt.load_state().unwrap().is_none());
        assert!(ckpt.discarded().unwrap().contains("state.json"));
        save();
        assert_eq!(ckpt.load_state().unwrap().unwrap().progress["step"], 4);
    }
}
