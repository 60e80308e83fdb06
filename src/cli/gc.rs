//! `gc`: deletes the artifacts no given pipeline nor the last run uses, locally and in a bucket.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Result, anyhow};

use super::{Access, Usage, load, load_with_remote, open_remote, open_store};
use crate::pipeline::{Registry, RunOptions, runner};
use crate::store::Store;
use crate::store::remote::{self, Remote};

/// `gc --store s3://...`: deletes the bucket's artifacts that none of the pipelines (nor this
/// machine's last run) uses, and the data of writers that lost a race; an artifact a live
/// lease says is being computed is left alone. The local cache is a store of its own
/// (`gc --store CACHE_DIR`).
pub(super) fn gc_bucket(
    registry: &Registry,
    pipelines: &[PathBuf],
    store: &Path,
    dry_run: bool,
    keep_runs: usize,
    json: bool,
) -> Result<ExitCode> {
    let mut keep: HashSet<(String, String)> = HashSet::new();
    let mut bucket: Option<(Store, Remote)> = None;
    for path in pipelines {
        let (pipeline, local, remote) =
            load_with_remote(registry, path, &[], Some(store), Access::Read)?;
        let Some(remote) = remote else { continue };
        let opts = RunOptions {
            remote: Some(remote.clone()),
            ..RunOptions::default()
        };
        for e in runner::plan(&pipeline, &local, &opts)? {
            if let Some(fp) = e.fingerprint {
                keep.insert((e.name, fp));
            }
        }
        bucket = Some((local, remote));
    }
    let (local, remote) = match bucket {
        Some(b) => b,
        None => {
            let (root, remote) = open_remote(store)?;
            let remote = remote.ok_or_else(|| anyhow!("{} is not a bucket", store.display()))?;
            (open_store(&root, Access::Read)?, remote)
        }
    };
    keep_last_run(&local, Some(&remote), &mut keep)?;
    let mut removals = Removals::new(dry_run, json);
    // Run records beyond the newest `keep_runs` that have ended (a running one's state is
    // left alone: no lock in a bucket says whether it is still alive).
    let ids = remote.run_ids()?;
    for id in &ids[..ids.len().saturating_sub(keep_runs.max(1))] {
        let ended = match remote.run_file(id, "state.json")? {
            Some(bytes) => serde_json::from_slice::<crate::pipeline::RunRecord>(&bytes)
                .map_or(true, |r| r.state != crate::pipeline::RunState::Running),
            None => true,
        };
        if ended {
            removals.say(format!("{}/runs/{id}", remote.url()));
            if !dry_run {
                remote.delete_run(id)?;
            }
        }
    }
    for artifact in remote.artifacts()? {
        let kept = keep.contains(&(artifact.stage.clone(), artifact.fingerprint.clone()));
        let doomed = artifact.removable(kept);
        if doomed.is_empty() {
            continue;
        }
        if !kept {
            removals.count += 1;
        }
        removals.bytes += doomed.iter().map(|(_, size)| size).sum::<u64>();
        let keys: Vec<String> = doomed.iter().map(|(k, _)| k.clone()).collect();
        let place = format!(
            "{}{}",
            remote.artifact_url(&artifact.stage, &artifact.fingerprint),
            if kept { " (a lost writer's files)" } else { "" }
        );
        removals.say(place);
        if !dry_run {
            remote.delete(&keys)?;
        }
    }
    removals.summary(remote.url())
}

pub(super) fn gc(
    registry: &Registry,
    pipelines: Vec<PathBuf>,
    store: Option<PathBuf>,
    dry_run: bool,
    keep_runs: usize,
    json: bool,
) -> Result<ExitCode> {
    let pipelines = if pipelines.is_empty() {
        default_pipelines()?
    } else {
        pipelines
    };
    if let Some(s) = &store
        && remote::is_remote(&s.to_string_lossy())
    {
        return gc_bucket(registry, &pipelines, s, dry_run, keep_runs, json);
    }
    let (root, mut keep) = kept_by_pipelines(registry, &pipelines, store)?;
    let store = Store::open_marked(&root).map_err(|e| Usage(e.to_string()))?;
    // No run may be live while gc deletes: every run holds the store shared.
    let exclusive = store.hold_exclusive()?;
    keep_last_run(&store, None, &mut keep)?;
    let mut removals = Removals::new(dry_run, json);
    remove_unused(&store, &keep, keep_runs, &mut removals);
    if !dry_run {
        store.prune_locks(&exclusive);
    }
    removals.summary(&root.display().to_string())
}

/// `gc`'s pipelines when none are given: `pipelines/*.yaml` (and `.yml`), sorted.
pub(super) fn default_pipelines() -> Result<Vec<PathBuf>> {
    let mut found: Vec<PathBuf> = std::fs::read_dir("pipelines")
        .map_err(|e| {
            Usage(format!(
                "no pipelines given and no pipelines/ directory: {e}"
            ))
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "yaml" || x == "yml"))
        .collect();
    found.sort();
    Ok(found)
}

/// The store gc sweeps (`store`, else the first pipeline's) and the `(stage, fingerprint)`
/// pairs that the pipelines on that store would use; pipelines on other stores are not
/// about it.
pub(super) fn kept_by_pipelines(
    registry: &Registry,
    pipelines: &[PathBuf],
    store: Option<PathBuf>,
) -> Result<(PathBuf, HashSet<(String, String)>)> {
    let mut keep = HashSet::new();
    let mut store_root = store.clone();
    for path in pipelines {
        let (pipeline, s) = load(registry, path, &[], store.as_deref(), Access::Read)?;
        match &store_root {
            Some(root) if root != s.root() => continue,
            Some(_) => {}
            None => store_root = Some(s.root().to_path_buf()),
        }
        for e in runner::plan(&pipeline, &s, &RunOptions::default())? {
            if let Some(fp) = e.fingerprint {
                keep.insert((e.name, fp));
            }
        }
    }
    let root = store_root.ok_or_else(|| anyhow!("no pipeline and no --store"))?;
    Ok((root, keep))
}

/// Adds the artifacts of the last run recorded in the store (or its bucket) to `keep`:
/// `status` reads them.
pub(super) fn keep_last_run(
    store: &Store,
    remote: Option<&Remote>,
    keep: &mut HashSet<(String, String)>,
) -> Result<()> {
    if let Some(last) = runner::last_run_with(store, remote)? {
        keep.extend(
            last.stages
                .into_iter()
                .filter_map(|s| Some((s.name, s.fingerprint?))),
        );
    }
    Ok(())
}

/// Removes (or, dry, lists) the local store's artifacts outside `keep`, checkpoints no kept
/// artifact is still being computed from, leftovers of interrupted writes and all but the
/// newest `keep_runs` run records (at least the newest: `status` and gc itself read it).
pub(super) fn remove_unused(
    store: &Store,
    keep: &HashSet<(String, String)>,
    keep_runs: usize,
    removals: &mut Removals,
) {
    let dry_run = removals.dry_run;
    for (stage, fp) in store.all_artifacts() {
        if keep.contains(&(stage.clone(), fp.clone())) {
            continue;
        }
        let dir = store.artifact_dir(&stage, &fp);
        if !dry_run {
            match store.remove(&stage, &fp) {
                Ok(b) => removals.bytes += b,
                Err(e) => {
                    eprintln!("warning: {e}");
                    continue;
                }
            }
        }
        removals.say(dir.display().to_string());
        removals.count += 1;
    }
    // A checkpoint only matters while its artifact is still to be computed by some pipeline.
    let checkpoints = store
        .checkpoint_dirs()
        .into_iter()
        .filter(|(stage, fp, _)| {
            !keep.contains(&(stage.clone(), fp.clone())) && !store.is_being_written(stage, fp)
        })
        .map(|(_, _, dir)| dir);
    let runs = runner::stale_runs(store, keep_runs.max(1));
    for dir in checkpoints.chain(store.leftovers()).chain(runs) {
        removals.say(dir.display().to_string());
        if !dry_run {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
}

/// What gc removed (or, with `--dry-run`, would): each place printed as it goes unless
/// `json`, then [`Removals::summary`].
pub(super) struct Removals {
    pub(super) dry_run: bool,
    pub(super) json: bool,
    /// Artifacts removed.
    pub(super) count: usize,
    pub(super) bytes: u64,
    pub(super) places: Vec<String>,
}

impl Removals {
    pub(super) fn new(dry_run: bool, json: bool) -> Removals {
        Removals {
            dry_run,
            json,
            count: 0,
            bytes: 0,
            places: Vec::new(),
        }
    }

    pub(super) fn verb(&self) -> &'static str {
        if self.dry_run {
            "would remove"
        } else {
            "removed"
        }
    }

    pub(super) fn say(&mut self, place: String) {
        if !self.json {
            println!("{} {place}", self.verb());
        }
        self.places.push(place);
    }

    /// `gc`'s last word: the JSON result, or one line of what it removed (or would).
    pub(super) fn summary(self, store: &str) -> Result<ExitCode> {
        if self.json {
            let result = serde_json::json!({
                "store": store,
                "dry_run": self.dry_run,
                "artifacts": self.count,
                "bytes": self.bytes,
                "paths": self.places,
            });
            println!("{}", serde_json::to_string_pretty(&result)?);
        } else {
            println!(
                "{} {} artifacts ({:.1} MB) from {store}",
                self.verb(),
                self.count,
                self.bytes as f64 / 1e6
            );
        }
        Ok(ExitCode::SUCCESS)
    }
}
