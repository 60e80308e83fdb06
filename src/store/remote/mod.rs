//! A store's second tier in object storage (`s3://BUCKET/PREFIX`, through the `object_store`
//! crate, configured the standard way: `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`,
//! `AWS_REGION`, `AWS_ENDPOINT` for an S3-compatible server, `AWS_ALLOW_HTTP=true` for one on
//! plain HTTP). Stages still read and write a local [`Store`], the read-through cache: an
//! artifact missing there is fetched from the bucket (every file's digest checked before it
//! is committed locally), and an artifact computed here is published to the bucket.
//!
//! Layout under PREFIX, per artifact `STAGE/FINGERPRINT/`:
//! - `DATA/OUTPUT/...`: the files, under a name (`DATA`) no other writer uses;
//! - `manifest.json`: `{"data": DATA, "manifest": ...}`, put create-only (`If-None-Match: *`)
//!   after every file is up, so of two writers exactly one wins, and a reader that finds a
//!   manifest finds every file it lists;
//! - `lease`: who computes it now, until when: create-only to take, compare-and-swap on its
//!   ETag to renew or to take over once expired, so runs on any machines compute each stage once.
//!
//! And `runs/RUN_ID/`: each run's record (`state.json`, put again whenever a stage changes
//! state, and `logs/STAGE.log` once a stage has ended), so `status` on any machine shows the
//! bucket's newest run. An artifact's files move [`TRANSFERS`] at a time
//! (`FLYWHEEL_S3_TRANSFERS=N` for another count).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use object_store::aws::AmazonS3Builder;
use object_store::path::Path as Key;
use object_store::{ObjectStore, ObjectStoreExt, PutMode, PutOptions, UpdateVersion};
use serde::{Deserialize, Serialize};

use super::{Lookup, Manifest, Store, StoreError};

mod mirror;
mod source;

pub use mirror::CheckpointMirror;
pub use source::fetch_source;

/// How long a lease lasts without renewal; its holder renews it every third of that.
const LEASE: Duration = Duration::from_secs(30);

/// How many objects an artifact's upload or download moves at once, unless
/// `FLYWHEEL_S3_TRANSFERS` says otherwise.
const TRANSFERS: usize = 8;

#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    #[error("{url}: {message}")]
    Url { url: String, message: String },
    #[error("{url}/{key}: {source}")]
    Object {
        url: String,
        key: String,
        #[source]
        source: object_store::Error,
    },
    #[error("{url}/{key}: {message}")]
    Invalid {
        url: String,
        key: String,
        message: String,
    },
    #[error(transparent)]
    Local(#[from] StoreError),
}

type Result<T, E = RemoteError> = std::result::Result<T, E>;

/// What the bucket's `manifest.json` holds.
#[derive(Serialize, Deserialize)]
struct Published {
    /// The directory under `STAGE/FINGERPRINT/` that holds the files.
    data: String,
    manifest: Manifest,
}

#[derive(Serialize, Deserialize)]
struct LeaseBody {
    holder: String,
    expires_unix_ms: u64,
}

/// What [`Remote::fetch`] found.
#[derive(Debug, PartialEq)]
pub enum Fetched {
    /// Committed in the local store, every digest checked against the bucket's manifest
    /// (the caller looks it up there: another process may be replacing it with the same).
    Valid,
    /// The bucket has no such artifact.
    Missing,
    /// The bucket's copy does not match its manifest (which file, how); it is recomputed.
    Corrupt(String),
}

/// What [`Remote::lease`] got.
pub enum Leased {
    /// This run computes the artifact; dropping the lease releases it.
    Held(Lease),
    /// Another writer published it while we waited.
    Published,
}

struct Inner {
    objects: Box<dyn ObjectStore>,
    runtime: tokio::runtime::Runtime,
    url: String,
    prefix: String,
    /// Objects moved at once ([`TRANSFERS`]).
    transfers: usize,
}

impl Inner {
    fn key(&self, rel: &str) -> Key {
        Key::from(format!("{}{rel}", self.prefix))
    }

    fn object_err(&self, rel: &str, source: object_store::Error) -> RemoteError {
        RemoteError::Object {
            url: self.url.clone(),
            key: rel.to_owned(),
            source,
        }
    }

    /// An object's bytes and ETag; None when there is none.
    fn get(&self, rel: &str) -> Result<Option<(Vec<u8>, Option<String>)>> {
        self.runtime.block_on(self.get_async(rel))
    }

    async fn get_async(&self, rel: &str) -> Result<Option<(Vec<u8>, Option<String>)>> {
        let key = self.key(rel);
        let got = async {
            let result = self.objects.get(&key).await?;
            let e_tag = result.meta.e_tag.clone();
            let bytes = result.bytes().await?;
            Ok::<_, object_store::Error>((bytes.to_vec(), e_tag))
        }
        .await;
        match got {
            Ok(x) => Ok(Some(x)),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(self.object_err(rel, e)),
        }
    }

    /// Puts an object; `Ok(None)` when `mode`'s precondition failed (it exists, or changed).
    fn put(&self, rel: &str, bytes: Vec<u8>, mode: PutMode) -> Result<Option<Option<String>>> {
        self.runtime.block_on(self.put_async(rel, bytes, mode))
    }

    async fn put_async(
        &self,
        rel: &str,
        bytes: Vec<u8>,
        mode: PutMode,
    ) -> Result<Option<Option<String>>> {
        let key = self.key(rel);
        let opts = PutOptions {
            mode,
            ..PutOptions::default()
        };
        match self.objects.put_opts(&key, bytes.into(), opts).await {
            Ok(r) => Ok(Some(r.e_tag)),
            Err(
                object_store::Error::AlreadyExists { .. }
                | object_store::Error::Precondition { .. },
            ) => Ok(None),
            Err(e) => Err(self.object_err(rel, e)),
        }
    }

    /// The objects under `rel` (a directory-like key below the prefix), with their full keys.
    fn list(&self, rel: &str) -> Result<Vec<object_store::ObjectMeta>> {
        use futures::TryStreamExt;
        let root = self.key(rel.trim_end_matches('/'));
        self.runtime
            .block_on(self.objects.list(Some(&root)).try_collect())
            .map_err(|e| self.object_err(rel, e))
    }

    /// Runs transfers `self.transfers` at a time; the first error, else the first reason one
    /// gave to stop (a missing object), else None.
    fn each_at_once<F>(&self, transfers: impl Iterator<Item = F>) -> Result<Option<String>>
    where
        F: std::future::Future<Output = Result<Option<String>>>,
    {
        use futures::StreamExt;
        self.runtime.block_on(async {
            let mut done = futures::stream::iter(transfers).buffer_unordered(self.transfers);
            let mut stop = None;
            while let Some(result) = done.next().await {
                if let Some(reason) = result? {
                    stop.get_or_insert(reason);
                }
            }
            Ok(stop)
        })
    }

    fn delete(&self, rel: &str) -> Result<()> {
        match self.runtime.block_on(self.objects.delete(&self.key(rel))) {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(self.object_err(rel, e)),
        }
    }
}

/// The bucket side of a store. Cheap to share between threads.
#[derive(Clone)]
pub struct Remote {
    inner: Arc<Inner>,
    /// Names this process's uploads and leases.
    writer: String,
}

impl std::fmt::Debug for Remote {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Remote({})", self.inner.url)
    }
}

/// The root of flywheel's local caches: `$FLYWHEEL_CACHE`, else `$XDG_CACHE_HOME/flywheel`,
/// else `~/.cache/flywheel`.
fn cache_base() -> PathBuf {
    std::env::var_os("FLYWHEEL_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("XDG_CACHE_HOME").map(|d| PathBuf::from(d).join("flywheel")))
        .or_else(|| std::env::var_os("HOME").map(|d| PathBuf::from(d).join(".cache/flywheel")))
        .unwrap_or_else(|| PathBuf::from(".flywheel-cache"))
}

/// Whether a store argument names object storage rather than a directory.
pub fn is_remote(store: &str) -> bool {
    store.starts_with("s3://")
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

impl Remote {
    /// Opens `s3://BUCKET/PREFIX` with credentials and endpoint from the environment.
    pub fn open(url: &str) -> Result<Remote> {
        let bad = |message: String| RemoteError::Url {
            url: url.to_owned(),
            message,
        };
        let rest = url
            .strip_prefix("s3://")
            .ok_or_else(|| bad("not an s3:// URL".into()))?;
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        if bucket.is_empty() {
            return Err(bad("names no bucket (s3://BUCKET/PREFIX)".into()));
        }
        let prefix = prefix.trim_matches('/');
        let objects = AmazonS3Builder::from_env()
            .with_bucket_name(bucket)
            .build()
            .map_err(|e| bad(e.to_string()))?;
        let transfers = match std::env::var("FLYWHEEL_S3_TRANSFERS") {
            Err(_) => TRANSFERS,
            Ok(n) => n.parse().ok().filter(|&n| n > 0).ok_or_else(|| {
                bad(format!(
                    "FLYWHEEL_S3_TRANSFERS is `{n}`, not a count of at least 1"
                ))
            })?,
        };
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| bad(format!("cannot start the I/O runtime: {e}")))?;
        Ok(Remote {
            inner: Arc::new(Inner {
                objects: Box::new(objects),
                runtime,
                url: format!("s3://{bucket}/{prefix}")
                    .trim_end_matches('/')
                    .to_owned(),
                prefix: if prefix.is_empty() {
                    String::new()
                } else {
                    format!("{prefix}/")
                },
                transfers,
            }),
            // Host, pid and a per-process counter.
            writer: format!(
                "{}-{}",
                gethostname::gethostname().to_string_lossy(),
                super::unique_suffix()
            ),
        })
    }

    pub fn url(&self) -> &str {
        &self.inner.url
    }

    /// The local read-through cache for this bucket and prefix: `$FLYWHEEL_CACHE/s3/...`, or
    /// the user's cache directory (`$XDG_CACHE_HOME` or `~/.cache`) under `flywheel/s3/...`.
    pub fn cache_dir(&self) -> PathBuf {
        cache_base()
            .join("s3")
            .join(self.inner.url.trim_start_matches("s3://"))
    }

    fn manifest_key(stage: &str, fingerprint: &str) -> String {
        format!("{stage}/{fingerprint}/manifest.json")
    }

    /// Whether the bucket holds a published artifact (its manifest; nothing is downloaded).
    pub fn has(&self, stage: &str, fingerprint: &str) -> Result<bool> {
        let key = self.inner.key(&Self::manifest_key(stage, fingerprint));
        match self.inner.runtime.block_on(self.inner.objects.head(&key)) {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(self
                .inner
                .object_err(&Self::manifest_key(stage, fingerprint), e)),
        }
    }

    /// The manifest of the bucket's artifact, if there is one (nothing else is downloaded).
    pub fn manifest(&self, stage: &str, fingerprint: &str) -> Result<Option<Manifest>> {
        let key = Self::manifest_key(stage, fingerprint);
        let Some((bytes, _)) = self.inner.get(&key)? else {
            return Ok(None);
        };
        let published: Published =
            serde_json::from_slice(&bytes).map_err(|e| RemoteError::Invalid {
                url: self.inner.url.clone(),
                key,
                message: format!("not a flywheel manifest: {e}"),
            })?;
        Ok(Some(published.manifest))
    }

    /// Where the bucket keeps an artifact, for display.
    pub fn artifact_url(&self, stage: &str, fingerprint: &str) -> String {
        format!("{}/{stage}/{fingerprint}", self.inner.url)
    }

    /// Brings the bucket's artifact into the local store, checking every file's digest
    /// before it is committed there.
    pub fn fetch(&self, local: &Store, stage: &str, fingerprint: &str) -> Result<Fetched> {
        let key = Self::manifest_key(stage, fingerprint);
        let Some((bytes, _)) = self.inner.get(&key)? else {
            return Ok(Fetched::Missing);
        };
        let published: Published =
            serde_json::from_slice(&bytes).map_err(|e| RemoteError::Invalid {
                url: self.inner.url.clone(),
                key: key.clone(),
                message: format!("not a flywheel manifest: {e}"),
            })?;
        let manifest = published.manifest;
        if manifest.fingerprint != fingerprint || manifest.stage != stage {
            return Ok(Fetched::Corrupt(format!(
                "{key} describes {}/{}",
                manifest.stage, manifest.fingerprint
            )));
        }
        let staging = local.begin_fetch(stage, fingerprint)?;
        let result = (|| -> Result<Option<String>> {
            let files: Vec<&str> = manifest
                .outputs
                .values()
                .flat_map(|entry| entry.files.iter().map(|f| f.path.as_str()))
                .collect();
            if let Some(bad) = files
                .iter()
                .find(|path| path.split('/').any(|p| p == ".." || p.is_empty()))
            {
                return Ok(Some(format!("{key} lists the path `{bad}`")));
            }
            let download = |file: &str| {
                let rel = format!("{stage}/{fingerprint}/{}/{file}", published.data);
                let path = staging.dir.join(file);
                async move {
                    let Some((bytes, _)) = self.inner.get_async(&rel).await? else {
                        return Ok(Some(format!("{rel} is missing")));
                    };
                    if let Some(parent) = path.parent() {
                        std::fs::create_dir_all(parent).map_err(|e| StoreError::io(parent, e))?;
                    }
                    std::fs::write(&path, &bytes).map_err(|e| StoreError::io(&path, e))?;
                    Ok(None)
                }
            };
            if let Some(reason) = self.inner.each_at_once(files.into_iter().map(download))? {
                return Ok(Some(reason));
            }
            let names: Vec<String> = manifest.outputs.keys().cloned().collect();
            let found = local.digest_staged(&staging, &names)?;
            for (name, entry) in &manifest.outputs {
                let Some(got) = found.get(name) else {
                    return Ok(Some(format!("output `{name}` is missing")));
                };
                for (want, have) in entry.files.iter().zip(&got.files) {
                    if want.path != have.path || want.digest != have.digest {
                        return Ok(Some(format!(
                            "{}/{}/{}/{}: digest {} where the manifest says {}",
                            stage, fingerprint, published.data, want.path, have.digest, want.digest
                        )));
                    }
                }
                if entry.files.len() != got.files.len() || entry.digest != got.digest {
                    return Ok(Some(format!("output `{name}` does not match its manifest")));
                }
            }
            Ok(None)
        })();
        match result {
            Ok(None) => {
                let dir = staging.dir.clone();
                if let Err(e) = local.commit(staging, &manifest) {
                    // Another process sharing the cache committed the same artifact first.
                    let _ = std::fs::remove_dir_all(&dir);
                    if !matches!(local.lookup(stage, fingerprint), Lookup::Valid(_)) {
                        return Err(e.into());
                    }
                }
                // The bucket's copy matched its manifest file by file. What the local store
                // shows now is the local store's business: another process sharing the
                // cache may be replacing the same artifact this instant, and reading that as
                // damage in the bucket once deleted a good manifest there.
                Ok(Fetched::Valid)
            }
            Ok(Some(reason)) => {
                local.abort(staging);
                Ok(Fetched::Corrupt(reason))
            }
            Err(e) => {
                local.abort(staging);
                Err(e)
            }
        }
    }

    /// Uploads a locally committed artifact: its files under a name of this writer's, then
    /// the manifest, create-only. Returns false when another writer's manifest was there
    /// first (theirs stands; ours is left for `gc`).
    pub fn publish(&self, local: &Store, stage: &str, fingerprint: &str) -> Result<bool> {
        let Lookup::Valid(manifest) = local.lookup(stage, fingerprint) else {
            return Err(RemoteError::Invalid {
                url: self.inner.url.clone(),
                key: Self::manifest_key(stage, fingerprint),
                message: "the local artifact to publish is not valid".into(),
            });
        };
        let dir = local.artifact_dir(stage, fingerprint);
        let upload = |file: &str| {
            let path = dir.join(file);
            let rel = format!("{stage}/{fingerprint}/{}/{file}", self.writer);
            async move {
                let bytes = std::fs::read(&path).map_err(|e| StoreError::io(&path, e))?;
                self.inner
                    .put_async(&rel, bytes, PutMode::Overwrite)
                    .await
                    .map(|_| None::<String>)
            }
        };
        self.inner.each_at_once(
            manifest
                .outputs
                .values()
                .flat_map(|entry| entry.files.iter().map(|f| upload(&f.path))),
        )?;
        let body = serde_json::to_vec_pretty(&Published {
            data: self.writer.clone(),
            manifest: *manifest,
        })
        .map_err(|e| RemoteError::Invalid {
            url: self.inner.url.clone(),
            key: Self::manifest_key(stage, fingerprint),
            message: e.to_string(),
        })?;
        Ok(self
            .inner
            .put(
                &Self::manifest_key(stage, fingerprint),
                body,
                PutMode::Create,
            )?
            .is_some())
    }

    /// Deletes the bucket's manifest of an artifact found corrupt, so that the recomputed
    /// one can be published in its place.
    pub fn forget(&self, stage: &str, fingerprint: &str) -> Result<()> {
        self.inner.delete(&Self::manifest_key(stage, fingerprint))
    }

    /// Takes the artifact's lease, waiting while another live writer holds it (`on_wait` is
    /// told the holder once) and taking over one that expired. Returns `Published` when the
    /// artifact appeared while waiting.
    pub fn lease(
        &self,
        stage: &str,
        fingerprint: &str,
        on_wait: &mut dyn FnMut(&str),
    ) -> Result<Leased> {
        let rel = format!("{stage}/{fingerprint}/lease");
        let body = |writer: &str| {
            serde_json::to_vec(&LeaseBody {
                holder: writer.to_owned(),
                expires_unix_ms: now_ms() + LEASE.as_millis() as u64,
            })
            .unwrap_or_default()
        };
        let mut told = false;
        loop {
            if let Some(e_tag) = self.inner.put(&rel, body(&self.writer), PutMode::Create)? {
                return Ok(Leased::Held(Lease::start(self, rel, e_tag)));
            }
            if self.has(stage, fingerprint)? {
                return Ok(Leased::Published);
            }
            if let Some((bytes, e_tag)) = self.inner.get(&rel)? {
                let held: Option<LeaseBody> = serde_json::from_slice(&bytes).ok();
                let expired = held.as_ref().is_none_or(|h| h.expires_unix_ms < now_ms());
                if expired {
                    let mode = PutMode::Update(UpdateVersion {
                        e_tag: e_tag.clone(),
                        version: None,
                    });
                    if let Some(e_tag) = self.inner.put(&rel, body(&self.writer), mode)? {
                        return Ok(Leased::Held(Lease::start(self, rel, e_tag)));
                    }
                } else if !told {
                    on_wait(held.as_ref().map_or("?", |h| h.holder.as_str()));
                    told = true;
                }
            }
            std::thread::sleep(Duration::from_millis(500));
        }
    }
}

/// What `gc` found of one artifact in the bucket.
#[derive(Debug, Default)]
pub struct BucketArtifact {
    pub stage: String,
    pub fingerprint: String,
    /// Every object under `STAGE/FINGERPRINT/`, with its size.
    pub objects: Vec<(String, u64)>,
    /// The data directory its manifest names; None without a manifest.
    pub published: Option<String>,
    /// A lease that has not expired: a writer is computing it now.
    pub leased: bool,
}

impl BucketArtifact {
    /// The objects `gc` may delete: every one of an artifact no pipeline keeps; of a kept
    /// one, only the files of writers whose manifest lost the race (those outside the data
    /// directory its manifest names, but not the manifest). Nothing while a writer holds a
    /// lease.
    pub fn removable(&self, kept: bool) -> Vec<&(String, u64)> {
        if self.leased {
            return Vec::new();
        }
        match (&self.published, kept) {
            (_, false) => self.objects.iter().collect(),
            (Some(data), true) => {
                let ours = format!("{}/{}/{data}/", self.stage, self.fingerprint);
                self.objects
                    .iter()
                    .filter(|(k, _)| !k.starts_with(&ours) && !k.ends_with("/manifest.json"))
                    .collect()
            }
            (None, true) => Vec::new(),
        }
    }
}

impl Remote {
    /// Every artifact the bucket holds under the prefix (published or not), for `gc`.
    pub fn artifacts(&self) -> Result<Vec<BucketArtifact>> {
        use futures::TryStreamExt;
        let inner = &self.inner;
        let root =
            (!inner.prefix.is_empty()).then(|| Key::from(inner.prefix.trim_end_matches('/')));
        let listed: Vec<object_store::ObjectMeta> = inner
            .runtime
            .block_on(inner.objects.list(root.as_ref()).try_collect())
            .map_err(|e| inner.object_err("", e))?;
        let mut found: std::collections::BTreeMap<(String, String), BucketArtifact> =
            std::collections::BTreeMap::new();
        for meta in listed {
            let key = meta.location.to_string();
            let rel = key.strip_prefix(&inner.prefix).unwrap_or(&key);
            let mut parts = rel.splitn(3, '/');
            let (Some(stage), Some(fp), Some(rest)) = (parts.next(), parts.next(), parts.next())
            else {
                continue;
            };
            if stage == RUNS {
                continue;
            }
            let entry = found
                .entry((stage.to_owned(), fp.to_owned()))
                .or_insert_with(|| BucketArtifact {
                    stage: stage.to_owned(),
                    fingerprint: fp.to_owned(),
                    ..BucketArtifact::default()
                });
            entry.objects.push((rel.to_owned(), meta.size));
            if rest == "lease" {
                let held: Option<LeaseBody> = inner
                    .get(rel)?
                    .and_then(|(bytes, _)| serde_json::from_slice(&bytes).ok());
                entry.leased = held.is_some_and(|h| h.expires_unix_ms >= now_ms());
            }
            if rest == "manifest.json" {
                entry.published = inner
                    .get(rel)?
                    .and_then(|(bytes, _)| serde_json::from_slice::<Published>(&bytes).ok())
                    .map(|p| p.data);
            }
        }
        Ok(found.into_values().collect())
    }

    /// Deletes objects by their keys under the prefix.
    pub fn delete(&self, keys: &[String]) -> Result<()> {
        keys.iter().try_for_each(|k| self.inner.delete(k))
    }
}

/// Where a bucket keeps its run records: `runs/RUN_ID/` under the prefix (`state.json`,
/// `spec.json` and `logs/STAGE.log`), the local store's layout (`runs` is no stage's name).
const RUNS: &str = "runs";

impl Remote {
    /// Puts one file of a run's record (`state.json`, `logs/STAGE.log`), replacing it.
    pub fn put_run_file(&self, run_id: &str, name: &str, bytes: Vec<u8>) -> Result<()> {
        self.inner
            .put(
                &format!("{RUNS}/{run_id}/{name}"),
                bytes,
                PutMode::Overwrite,
            )
            .map(|_| ())
    }

    /// Where the bucket keeps a file of a run's record, for display.
    pub fn run_url(&self, run_id: &str, name: &str) -> String {
        format!("{}/{RUNS}/{run_id}/{name}", self.inner.url)
    }

    /// A file of a run's record, if the bucket has it.
    pub fn run_file(&self, run_id: &str, name: &str) -> Result<Option<Vec<u8>>> {
        Ok(self
            .inner
            .get(&format!("{RUNS}/{run_id}/{name}"))?
            .map(|(bytes, _)| bytes))
    }

    /// The ids of the runs recorded in the bucket, sorted (by start time: ids begin with it).
    pub fn run_ids(&self) -> Result<Vec<String>> {
        let inner = &self.inner;
        let full = format!("{}{RUNS}/", inner.prefix);
        let mut ids: Vec<String> = inner
            .list(RUNS)?
            .into_iter()
            .filter_map(|m| {
                let key = m.location.to_string();
                let rest = key.strip_prefix(&full)?;
                rest.split_once('/').map(|(id, _)| id.to_owned())
            })
            .collect();
        ids.sort();
        ids.dedup();
        Ok(ids)
    }

    /// Deletes a run's record from the bucket.
    pub fn delete_run(&self, run_id: &str) -> Result<()> {
        let prefix = &self.inner.prefix;
        for meta in self.inner.list(&format!("{RUNS}/{run_id}/"))? {
            let key = meta.location.to_string();
            self.inner
                .delete(key.strip_prefix(prefix.as_str()).unwrap_or(&key))?;
        }
        Ok(())
    }
}

/// A held lease, renewed by a thread until dropped; dropping it deletes the lease object.
pub struct Lease {
    remote: Remote,
    rel: String,
    stop: Arc<AtomicBool>,
    renewer: Option<std::thread::JoinHandle<()>>,
}

impl Lease {
    fn start(remote: &Remote, rel: String, e_tag: Option<String>) -> Lease {
        let stop = Arc::new(AtomicBool::new(false));
        let renewer = {
            let (remote, rel, stop) = (remote.clone(), rel.clone(), Arc::clone(&stop));
            std::thread::spawn(move || {
                let mut e_tag = e_tag;
                let step = Duration::from_millis(200);
                let mut waited = Duration::ZERO;
                while !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(step);
                    waited += step;
                    if waited < LEASE / 3 {
                        continue;
                    }
                    waited = Duration::ZERO;
                    let body = serde_json::to_vec(&LeaseBody {
                        holder: remote.writer.clone(),
                        expires_unix_ms: now_ms() + LEASE.as_millis() as u64,
                    })
                    .unwrap_or_default();
                    let mode = PutMode::Update(UpdateVersion {
                        e_tag: e_tag.clone(),
                        version: None,
                    });
                    match remote.inner.put(&rel, body, mode) {
                        Ok(Some(tag)) => e_tag = tag,
                        // Taken over (we were presumed dead) or unreachable: stop renewing;
                        // the artifact's manifest stays create-only whoever finishes first.
                        _ => break,
                    }
                }
            })
        };
        Lease {
            remote: remote.clone(),
            rel,
            stop,
            renewer: Some(renewer),
        }
    }
}

impl Drop for Lease {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.renewer.take() {
            let _ = t.join();
        }
        let _ = self.remote.inner.delete(&self.rel);
    }
}

/// Where a store argument points: a local directory, or a bucket with its local cache.
pub fn local_root(store: &str) -> Result<(PathBuf, Option<Remote>)> {
    if is_remote(store) {
        let remote = Remote::open(store)?;
        Ok((remote.cache_dir(), Some(remote)))
    } else {
        Ok((Path::new(store).to_path_buf(), None))
    }
}
