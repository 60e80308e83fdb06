//! Content digests (blake3) of artifact files and outputs.

use std::fs;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{Manifest, OutputEntry, StoreError};

/// One file of an artifact, path relative to the artifact directory.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FileEntry {
    pub path: String,
    pub size: u64,
    pub digest: String,
}

fn hash_file(path: &Path) -> std::io::Result<String> {
    let mut hasher = blake3::Hasher::new();
    let file = fs::File::open(path)?;
    hasher.update_reader(file)?;
    Ok(hasher.finalize().to_hex().to_string())
}

/// Every file under `root/rel` (or `root/rel` itself when it is a file), sorted by path.
fn list_files(root: &Path, rel: &Path) -> Result<Vec<PathBuf>, StoreError> {
    let full = root.join(rel);
    let meta = fs::metadata(&full).map_err(|e| StoreError::io(&full, e))?;
    if meta.is_file() {
        return Ok(vec![rel.to_path_buf()]);
    }
    let mut out = Vec::new();
    let mut entries: Vec<_> = fs::read_dir(&full)
        .map_err(|e| StoreError::io(&full, e))?
        .filter_map(|e| e.ok())
        .collect();
    entries.sort_by_key(|e| e.file_name());
    for entry in entries {
        out.extend(list_files(root, &rel.join(entry.file_name()))?);
    }
    Ok(out)
}

/// Rerun recordings (`.rrd`) are views of an artifact, not its data: the Rerun SDK stamps
/// every chunk and row with an id made of the wall-clock time and randomness, so the same
/// data never gives the same bytes twice. Their files are listed and verified like any other,
/// but an artifact's output digest, which the fingerprints of the stages downstream hash, leaves
/// them out: two runs that compute the same data get the same digests and the same
/// fingerprints downstream.
pub fn is_view(path: &str) -> bool {
    path.ends_with(".rrd")
}

/// Digests one output of an artifact (`root/name`, a file or a directory) into its manifest
/// entry: every file with its own digest, and the output's digest over all but the views.
pub fn digest_output(root: &Path, name: &str) -> Result<OutputEntry, StoreError> {
    let files = file_entries(root, name)?;
    let data: Vec<FileEntry> = files
        .iter()
        .filter(|f| !is_view(&f.path))
        .cloned()
        .collect();
    Ok(OutputEntry {
        digest: combine(&data),
        files,
    })
}

/// Every file of `root/name` with its size and digest.
fn file_entries(root: &Path, name: &str) -> Result<Vec<FileEntry>, StoreError> {
    let files = list_files(root, Path::new(name))?;
    files
        .par_iter()
        .map(|rel| {
            let full = root.join(rel);
            let size = fs::metadata(&full)
                .map_err(|e| StoreError::io(&full, e))?
                .len();
            let digest = hash_file(&full).map_err(|e| StoreError::io(&full, e))?;
            Ok(FileEntry {
                path: rel.to_string_lossy().replace('\\', "/"),
                size,
                digest,
            })
        })
        .collect()
}

/// The digest of a set of files: their paths and contents, independent of where they live.
fn combine(files: &[FileEntry]) -> String {
    let mut hasher = blake3::Hasher::new();
    for f in files {
        // Paths are made relative to the output so that moving an artifact keeps its digest.
        let rel = f.path.split_once('/').map_or("", |(_, r)| r);
        hasher.update(rel.as_bytes());
        hasher.update(&[0]);
        hasher.update(f.digest.as_bytes());
        hasher.update(&[0]);
    }
    hasher.finalize().to_hex().to_string()
}

/// The digest of a user file or directory named by a `file:` input (every file counts: a
/// user's own recording is the user's data).
pub fn digest_path(path: &Path) -> Result<String, StoreError> {
    let parent = path.parent().unwrap_or(Path::new("."));
    let name = path.file_name().ok_or_else(|| StoreError::Invalid {
        path: path.to_path_buf(),
        message: "not a file name".into(),
    })?;
    let parent = if parent.as_os_str().is_empty() {
        Path::new(".")
    } else {
        parent
    };
    Ok(combine(&file_entries(parent, &name.to_string_lossy())?))
}

/// Checks that every file of a manifest exists with its size and digest, and that the
/// directory holds no other file (one dropped in later would reach readers unverified).
pub fn verify(dir: &Path, manifest: &Manifest) -> Result<(), StoreError> {
    let listed: std::collections::HashSet<&str> = manifest
        .outputs
        .values()
        .flat_map(|o| o.files.iter().map(|f| f.path.as_str()))
        .collect();
    let wrong = |path: PathBuf, message: String| StoreError::Invalid { path, message };
    for rel in list_files(dir, Path::new(""))? {
        let rel = rel.to_string_lossy().replace('\\', "/");
        if rel != super::MANIFEST && !listed.contains(rel.as_str()) {
            return Err(wrong(
                dir.join(&rel),
                "a file the manifest does not list".into(),
            ));
        }
    }
    manifest
        .outputs
        .values()
        .flat_map(|o| o.files.iter())
        .collect::<Vec<_>>()
        .par_iter()
        .try_for_each(|f| {
            let full = dir.join(&f.path);
            let size = fs::metadata(&full)
                .map_err(|e| StoreError::io(&full, e))?
                .len();
            if size != f.size {
                return Err(wrong(
                    full,
                    format!("size {size} differs from the manifest's {}", f.size),
                ));
            }
            let digest = hash_file(&full).map_err(|e| StoreError::io(&full, e))?;
            if digest != f.digest {
                return Err(wrong(full, "content differs from its digest".into()));
            }
            Ok(())
        })
}

/// Bytes under a directory, for gc's report.
pub fn tree_size(path: &Path) -> u64 {
    let Ok(meta) = fs::symlink_metadata(path) else {
        return 0;
    };
    if !meta.is_dir() {
        return meta.len();
    }
    fs::read_dir(path)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| tree_size(&e.path())).sum())
        .unwrap_or(0)
}
