//! Sources in object storage (`s3://BUCKET/KEY` as an ingest input): copied once into the
//! local cache, and again only when the bucket lists other keys, sizes or ETags.

use std::path::{Path, PathBuf};

use object_store::path::Path as Key;
use object_store::{ObjectMeta, ObjectStoreExt};
use serde::{Deserialize, Serialize};

use super::{Inner, Remote, RemoteError, Result, cache_base};
use crate::store::{StoreError, unique_suffix, write_atomic};

/// What a fetched source's copy was made from: every object's key (below the source), size
/// and ETag. A copy whose listing matches the bucket's is reused.
#[derive(Debug, PartialEq, Serialize, Deserialize)]
struct Listing {
    objects: Vec<(String, u64, Option<String>)>,
}

/// Brings a source in object storage to this machine and returns its local path: the object
/// `s3://BUCKET/KEY` as a file, or, where objects lie under `KEY/`, that prefix as a
/// directory (a LeRobot dataset, a rosbag2 directory). The copy lives in the local cache
/// (`$FLYWHEEL_CACHE/s3-sources/BUCKET/KEY`); while the bucket lists the same keys, sizes and
/// ETags it is reused, else it is downloaded again beside it and renamed into place, so a
/// reader never sees half a copy. Credentials and endpoint as for stores ([`Remote::open`]).
pub fn fetch_source(url: &str) -> Result<PathBuf> {
    let remote = Remote::open(url)?;
    let inner = &remote.inner;
    let key = inner.prefix.trim_end_matches('/').to_owned();
    if key.is_empty() {
        return Err(RemoteError::Url {
            url: url.to_owned(),
            message: "names a bucket, not an object or a prefix (s3://BUCKET/KEY)".into(),
        });
    }
    let (directory, listing) = list(inner, url, &key)?;
    let local = cache_base()
        .join("s3-sources")
        .join(url.trim_start_matches("s3://").trim_end_matches('/'));
    // Its listing, the next copy and the old one lie beside it, under dot names.
    let name = local
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("source")
        .to_owned();
    let beside = |what: &str| local.with_file_name(format!(".{name}.{what}"));
    let listing_path = beside("listing.json");
    let kept: Option<Listing> = std::fs::read(&listing_path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    if kept.as_ref() == Some(&listing) && local.exists() {
        return Ok(local);
    }
    let parent = local.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| StoreError::io(parent, e))?;
    let staging = beside(&format!("fetch-{}", unique_suffix()));
    let source = Source {
        inner,
        url,
        key: &key,
        directory,
    };
    if let Err(e) = source.download(&listing, &staging) {
        remove(&staging);
        return Err(e);
    }
    // The old copy goes aside first (a directory cannot be renamed over a full one).
    let _ = std::fs::remove_file(&listing_path);
    // Another process may be replacing it at the same time: whichever copy lands is whole.
    let old = beside(&format!("old-{}", unique_suffix()));
    if std::fs::rename(&local, &old).is_ok() {
        remove(&old);
    }
    if let Err(e) = std::fs::rename(&staging, &local) {
        remove(&staging);
        if !local.exists() {
            return Err(StoreError::io(&local, e).into());
        }
    }
    let listed = serde_json::to_vec(&listing).expect("a listing serialises");
    write_atomic(&listing_path, &listed)?;
    Ok(local)
}

/// What the bucket holds at `key`: whether it is a directory (objects under `KEY/`) and their
/// listing, or the one object `key`.
fn list(inner: &Inner, url: &str, key: &str) -> Result<(bool, Listing)> {
    use futures::TryStreamExt;
    let object_err = |e| inner.object_err("", e);
    let under: Vec<ObjectMeta> = inner
        .runtime
        .block_on(inner.objects.list(Some(&Key::from(key))).try_collect())
        .map_err(object_err)?;
    if under.is_empty() {
        return match inner.runtime.block_on(inner.objects.head(&Key::from(key))) {
            Ok(meta) => Ok((
                false,
                Listing {
                    objects: vec![(String::new(), meta.size, meta.e_tag)],
                },
            )),
            Err(object_store::Error::NotFound { .. }) => Err(RemoteError::Url {
                url: url.to_owned(),
                message: "no such object, and no objects under it".into(),
            }),
            Err(e) => Err(object_err(e)),
        };
    }
    let mut objects: Vec<(String, u64, Option<String>)> = under
        .into_iter()
        .filter_map(|m| {
            let full = m.location.to_string();
            let rel = full.strip_prefix(&format!("{key}/"))?.to_owned();
            // Folder markers (empty keys ending in `/`) hold no file.
            (!rel.is_empty() && !rel.ends_with('/')).then_some((rel, m.size, m.e_tag))
        })
        .collect();
    objects.sort();
    Ok((true, Listing { objects }))
}

/// A source being copied: the object `key`, or the objects under `KEY/` when a `directory`.
struct Source<'a> {
    inner: &'a Inner,
    url: &'a str,
    key: &'a str,
    directory: bool,
}

impl Source<'_> {
    /// Every object of `listing` into `staging` (a file, or a directory of them).
    fn download(&self, listing: &Listing, staging: &Path) -> Result<()> {
        let inner = self.inner;
        for (rel, _, _) in &listing.objects {
            if rel.split('/').any(|p| p == "..") {
                return Err(RemoteError::Invalid {
                    url: self.url.to_owned(),
                    key: rel.clone(),
                    message: "a key that climbs out of its prefix".into(),
                });
            }
            let (object, path) = if self.directory {
                (format!("{}/{rel}", self.key), staging.join(rel))
            } else {
                (self.key.to_owned(), staging.to_path_buf())
            };
            let bytes = inner.runtime.block_on(async {
                inner
                    .objects
                    .get(&Key::from(object.clone()))
                    .await?
                    .bytes()
                    .await
            });
            let bytes = bytes.map_err(|e| inner.object_err(&object, e))?;
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir).map_err(|e| StoreError::io(dir, e))?;
            }
            std::fs::write(&path, &bytes).map_err(|e| StoreError::io(&path, e))?;
        }
        Ok(())
    }
}

/// Removes a file or a directory, whichever `path` is, if it is there.
fn remove(path: &Path) {
    let _ = std::fs::remove_dir_all(path);
    let _ = std::fs::remove_file(path);
}
