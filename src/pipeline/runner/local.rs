//! Computing a stage here: the artifact lock, the remote cache (fetch before, publish
//! after) and the stage itself in a staging directory committed atomically; also the
//! command a cluster job runs (`run-stage`).

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use super::cluster::{Cluster, Job, log_tail, submit};
use super::plan::{Finished, ResolvedInputs, parts_of};
use super::record::now;
use super::{Attempt, Mode, Outcome, RunError, with_files};
use crate::pipeline::cache::{FLYWHEEL_VERSION, FingerprintParts};
use crate::pipeline::executor::JobEvent;
use crate::pipeline::graph::{Pipeline, StageNode};
use crate::pipeline::progress::Reporter;
use crate::pipeline::spec::ExecutorKind;
use crate::pipeline::stage::StageContext;
use crate::store::remote::{Fetched, Leased, Remote, RemoteError};
use crate::store::{self, LockEvent, Lookup, Manifest, Store, StoreError};

/// What a cluster job asks `flywheel run-stage` to compute.
#[derive(Debug)]
pub struct StageJob<'a> {
    pub stage: &'a str,
    /// The fingerprint the submitting run computed: the job refuses to compute anything else.
    pub fingerprint: &'a str,
    pub run_id: &'a str,
    /// The stage's log (the submitting run's `logs/STAGE.log`).
    pub log: &'a Path,
    /// Start from scratch (the run was `--force`d).
    pub fresh: bool,
}

/// Computes one stage whose inputs are committed in `store` and commits its artifact: the
/// command of a cluster job. It takes no artifact lock: the `flywheel run` that submitted
/// the job holds it while the job lives, and passes its writer token in the environment.
pub fn run_stage(
    pipeline: &Pipeline,
    store: &Store,
    remote: Option<&Remote>,
    job: &StageJob<'_>,
    reporter: &Reporter,
) -> Result<(), RunError> {
    let _in_use = store.hold(&mut || reporter.warn("waiting for a `flywheel gc` on this store"))?;
    let pipeline = &*with_files(pipeline)?;
    let nodes = &pipeline.nodes;
    let target = nodes
        .iter()
        .position(|n| n.name == job.stage)
        .ok_or_else(|| {
            RunError::Usage(format!(
                "pipeline `{}` has no stage `{}`",
                pipeline.name, job.stage
            ))
        })?;
    let finished = committed_upstream(pipeline, store, remote, target, reporter)?;
    let node = &nodes[target];
    let resolved = parts_of(pipeline, node, &finished)?;
    let fingerprint = resolved.parts.fingerprint();
    if fingerprint != job.fingerprint {
        return Err(RunError::Usage(format!(
            "stage `{}` has fingerprint {fingerprint} here, and the run asked for {}: the \
             pipeline file, an input file or the flywheel binary differ between the two",
            job.stage, job.fingerprint
        )));
    }
    // A forced rerun recomputes what is cached, as it does in the submitting process.
    if !job.fresh
        && find(store, remote, node, &fingerprint, reporter, true)
            .map_err(RunError::from)?
            .is_some()
    {
        reporter.event(&format!("cached  {}", node.name));
        return Ok(());
    }
    let writer = std::env::var(store::WRITER_ENV).unwrap_or_default();
    reporter.event(&format!("run     {}  ({})", node.name, node.kind));
    let attempt = Attempt {
        node,
        store,
        remote,
        fingerprint: &fingerprint,
        fresh: job.fresh,
        run_id: job.run_id,
        log_path: job.log,
        writer: &writer,
    };
    let (f, secs) = attempt
        .run_here(resolved, reporter)
        .map_err(RunError::from)?;
    if let Some(r) = remote {
        publish(r, store, node, &fingerprint, reporter).map_err(RunError::from)?;
    }
    reporter.event(&format!(
        "done    {}  {secs:.1}s  {}",
        node.name,
        f.artifact.display()
    ));
    Ok(())
}

/// The committed artifacts of everything stage `target` needs (transitively), found in the
/// store or the bucket; refused when one is missing.
fn committed_upstream(
    pipeline: &Pipeline,
    store: &Store,
    remote: Option<&Remote>,
    target: usize,
    reporter: &Reporter,
) -> Result<Vec<Option<Finished>>, RunError> {
    let nodes = &pipeline.nodes;
    let mut needed = vec![false; nodes.len()];
    needed[target] = true;
    for i in (0..=target).rev() {
        if needed[i] {
            for p in nodes[i].parents() {
                needed[p] = true;
            }
        }
    }
    let mut finished: Vec<Option<Finished>> = vec![None; nodes.len()];
    for i in (0..target).filter(|&i| needed[i]) {
        let fingerprint = parts_of(pipeline, &nodes[i], &finished)?
            .parts
            .fingerprint();
        match find(store, remote, &nodes[i], &fingerprint, reporter, true)
            .map_err(RunError::from)?
        {
            Some(f) => finished[i] = Some(f),
            None => {
                return Err(RunError::Usage(format!(
                    "stage `{}` needs `{}`, which is not committed in {}",
                    nodes[target].name,
                    nodes[i].name,
                    store.root().display()
                )));
            }
        }
    }
    Ok(finished)
}

/// Brings one node's artifact into existence: from the cache, or by running the stage.
/// What every stage of one run shares.
pub(super) struct RunEnv<'a> {
    pub(super) pipeline: &'a Pipeline,
    pub(super) store: &'a Store,
    pub(super) run_id: &'a str,
    pub(super) reporter: &'a Reporter,
    /// Where stages placed on a cluster go; None when none is.
    pub(super) cluster: Option<&'a Cluster>,
    pub(super) overrides: &'a [String],
    /// The bucket behind `store`, when the store is `s3://`.
    pub(super) remote: Option<&'a Remote>,
}

pub(super) fn execute(
    env: &RunEnv<'_>,
    i: usize,
    finished: &[Option<Finished>],
    mode: Mode,
    log_path: &Path,
    on_job: &(dyn Fn(&JobEvent) + Sync),
) -> Outcome {
    let RunEnv {
        pipeline,
        store,
        run_id,
        reporter,
        cluster,
        overrides,
        remote,
    } = *env;
    let node = &pipeline.nodes[i];
    let fail = |e: &dyn std::fmt::Display| Outcome::Failed(e.to_string());
    let resolved = match parts_of(pipeline, node, finished) {
        Ok(x) => x,
        Err(e) => return fail(&e),
    };
    let fingerprint = resolved.parts.fingerprint();
    // The second look (after the lock) stays quiet about a corrupt copy the first reported.
    let cached = |warn| find(store, remote, node, &fingerprint, reporter, warn);
    if let Some(known) = first_look(mode, node, cached(true)) {
        return known;
    }

    let (lock, _lease) = match claim(store, remote, node, &fingerprint, reporter) {
        Ok(claimed) => claimed,
        Err(e) => return fail(&e),
    };
    // Another run may have finished it while we waited.
    if mode != Mode::Forced
        && let Ok(Some(f)) = cached(false)
    {
        return Outcome::Cached(f);
    }
    let attempt = Attempt {
        node,
        store,
        remote,
        fingerprint: &fingerprint,
        fresh: mode == Mode::Forced,
        run_id,
        log_path,
        writer: lock.writer_token(),
    };
    let outcome = match cluster {
        Some(executor) if node.placement.executor != ExecutorKind::Local => {
            let job = Job {
                attempt,
                pipeline,
                overrides,
            };
            return submit(executor, &job, on_job, reporter);
        }
        _ => {
            reporter.event(&format!("run     {}  ({})", node.name, node.kind));
            match attempt.run_here(resolved, reporter) {
                Ok((f, secs)) => Outcome::Done(f, secs),
                Err(e) => return fail(&e),
            }
        }
    };
    match remote.map(|r| publish(r, store, node, &fingerprint, reporter)) {
        Some(Err(e)) => fail(&e),
        _ => outcome,
    }
}

/// The outcome the cache decides before any lock is taken, if it decides one: the artifact
/// is cached (and not `--force`d), or `--only` needs it and it is missing, or the cache failed.
fn first_look(
    mode: Mode,
    node: &StageNode,
    cached: Result<Option<Finished>, StageFailure>,
) -> Option<Outcome> {
    if mode == Mode::Forced {
        return None;
    }
    match cached {
        Ok(Some(f)) => Some(Outcome::Cached(f)),
        Ok(None) if mode == Mode::CacheOnly => Some(Outcome::Failed(format!(
            "--only needs `{}` cached, and it is not; run without --only first",
            node.name
        ))),
        Ok(None) => None,
        Err(e) => Some(Outcome::Failed(e.to_string())),
    }
}

/// Why a stage could not be computed here: the store or the bucket failed around it, or
/// the stage itself failed.
#[derive(Debug, thiserror::Error)]
pub enum StageFailure {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Remote(Box<RemoteError>),
    #[error("committed in {} but not published to {bucket}: {source}", store.display())]
    NotPublished {
        store: PathBuf,
        bucket: String,
        source: Box<RemoteError>,
    },
    /// The stage's own error, with the last lines of its log.
    #[error("{message}{log_tail}")]
    Stage { message: String, log_tail: String },
}

impl From<RemoteError> for StageFailure {
    fn from(e: RemoteError) -> Self {
        StageFailure::Remote(Box::new(e))
    }
}

/// Takes the store's lock on a node's artifact and, with a bucket, its lease: runs on this
/// machine wait for each other, runs on other machines against the same bucket wait for the
/// one that computes to publish its manifest (then no lease is held).
fn claim(
    store: &Store,
    remote: Option<&Remote>,
    node: &StageNode,
    fingerprint: &str,
    reporter: &Reporter,
) -> Result<(store::ArtifactLock, Option<store::remote::Lease>), StageFailure> {
    let mut on_lock = |event: LockEvent| match event {
        LockEvent::Waiting { holder } => reporter.event(&format!(
            "wait    {}  another run ({holder}) is computing it",
            node.name
        )),
        LockEvent::TakenOver { holder } => reporter.warn(&format!(
            "stage `{}`: taking over the lock left by {holder}, which is no longer running",
            node.name
        )),
    };
    let lock = store.lock(&node.name, fingerprint, &mut on_lock)?;
    let lease = match remote {
        Some(r) => {
            let mut on_wait = |holder: &str| {
                reporter.event(&format!(
                    "wait    {}  another writer ({holder}) is computing it in {}",
                    node.name,
                    r.url()
                ))
            };
            match r.lease(&node.name, fingerprint, &mut on_wait)? {
                Leased::Held(lease) => Some(lease),
                Leased::Published => None,
            }
        }
        None => None,
    };
    Ok((lock, lease))
}

/// A node's artifact if the store has it: the local one, else (with a bucket) the bucket's,
/// fetched into the local store with every digest checked. A corrupt copy, local or in the
/// bucket, is reported (when `warn`) and reads as missing, so the stage is recomputed.
pub(super) fn find(
    store: &Store,
    remote: Option<&Remote>,
    node: &StageNode,
    fingerprint: &str,
    reporter: &Reporter,
    warn: bool,
) -> Result<Option<Finished>, StageFailure> {
    match store.lookup(&node.name, fingerprint) {
        Lookup::Valid(m) => return Ok(Some(Finished::from_manifest(store, node, &m))),
        Lookup::Missing => {}
        Lookup::Corrupt(_) if !warn => {}
        Lookup::Corrupt(reason) => reporter.warn(&format!(
            "artifact {}/{fingerprint} is corrupt and will be recomputed: {reason}",
            node.name
        )),
    }
    let Some(remote) = remote else {
        return Ok(None);
    };
    match remote.fetch(store, &node.name, fingerprint)? {
        Fetched::Valid => match store.lookup(&node.name, fingerprint) {
            Lookup::Valid(m) => Ok(Some(Finished::from_manifest(store, node, &m))),
            _ => Ok(None),
        },
        Fetched::Missing => Ok(None),
        Fetched::Corrupt(reason) => {
            if warn {
                reporter.warn(&format!(
                    "artifact {}/{fingerprint} in {} is corrupt and will be recomputed: {reason}",
                    node.name,
                    remote.url()
                ));
            }
            remote.forget(&node.name, fingerprint)?;
            Ok(None)
        }
    }
}

/// Uploads a freshly committed artifact to the bucket.
fn publish(
    remote: &Remote,
    store: &Store,
    node: &StageNode,
    fingerprint: &str,
    reporter: &Reporter,
) -> Result<(), StageFailure> {
    match remote.publish(store, &node.name, fingerprint) {
        Ok(true) => Ok(()),
        Ok(false) => {
            reporter.warn(&format!(
                "stage `{}`: another writer published {fingerprint} to {} first; its copy stands",
                node.name,
                remote.url()
            ));
            Ok(())
        }
        Err(source) => Err(StageFailure::NotPublished {
            store: store.root().to_path_buf(),
            bucket: remote.url().to_owned(),
            source: Box::new(source),
        }),
    }
}

impl Attempt<'_> {
    /// The stage's checkpoints from an earlier attempt (none when `fresh`), mirrored to the
    /// bucket when there is one (and restored from it).
    fn checkpoints(&self, reporter: &Reporter) -> Result<store::Checkpoints, StageFailure> {
        let (node, fingerprint) = (self.node, self.fingerprint);
        let checkpoints = self.store.checkpoints(&node.name, fingerprint);
        if self.fresh {
            checkpoints.clear();
        }
        Ok(match self.remote {
            None => checkpoints,
            Some(remote) => {
                let mirror = remote.checkpoint_mirror(&node.name, fingerprint);
                if self.fresh {
                    store::Mirror::clear(&mirror)?;
                }
                let (checkpoints, restored) = checkpoints.mirrored(std::sync::Arc::new(mirror))?;
                if restored > 0 {
                    reporter.event(&format!(
                        "resume  {}  from its {restored} checkpoint files in {}",
                        node.name,
                        remote.url()
                    ));
                }
                checkpoints
            }
        })
    }

    /// The manifest of what was computed from `parts` (with `parents`' artifacts) into
    /// `outputs`, from `started_at` for `duration_s`, here and now.
    fn manifest(
        &self,
        parts: &FingerprintParts,
        parents: Vec<store::Parent>,
        outputs: BTreeMap<String, store::OutputEntry>,
        (started_at, duration_s): (String, f64),
    ) -> Manifest {
        let node = self.node;
        Manifest {
            stage: node.name.clone(),
            kind: node.kind.clone(),
            fingerprint: self.fingerprint.to_owned(),
            fingerprint_parts: serde_json::to_value(parts).unwrap_or_default(),
            params: node.prepared.params.clone(),
            outputs,
            parents,
            run_id: self.run_id.to_owned(),
            started_at,
            finished_at: now(),
            duration_s,
            host: gethostname::gethostname().to_string_lossy().into_owned(),
            flywheel_version: FLYWHEEL_VERSION.to_owned(),
        }
    }

    /// Computes the stage in this process: stages, runs, digests and commits it; its
    /// artifact and how long it took.
    fn run_here(
        &self,
        resolved: ResolvedInputs,
        reporter: &Reporter,
    ) -> Result<(Finished, f64), StageFailure> {
        let Attempt {
            node,
            store,
            fingerprint,
            log_path,
            ..
        } = *self;
        let ResolvedInputs {
            parts,
            paths: inputs,
            parents,
        } = resolved;
        // The checkpoints first: an error here leaves no staging directory behind.
        let checkpoints = self.checkpoints(reporter)?;
        let staging = store.begin(&node.name, fingerprint)?;
        let log_file = match File::create(log_path) {
            Ok(f) => f,
            Err(e) => {
                store.abort(staging);
                return Err(StoreError::io(log_path, e).into());
            }
        };
        let progress = reporter.stage(&node.name);
        let started_at = now();
        let started = Instant::now();
        let mut ctx = StageContext {
            stage: &node.name,
            seed: node.seed,
            inputs: &inputs,
            output_dir: &staging.dir,
            checkpoints: checkpoints.clone(),
            progress: &progress,
            log_path,
            log: Mutex::new(log_file),
            writer: self.writer,
        };
        let result = node.prepared.run(&mut ctx);
        progress.finish();
        if let Some(reason) = checkpoints.discarded() {
            reporter.warn(&format!(
                "stage `{}`: its checkpoint was damaged and was discarded; it started afresh ({reason})",
                node.name
            ));
        }
        if let Err(e) = result {
            store.abort(staging);
            return Err(StageFailure::Stage {
                message: e.to_string(),
                log_tail: log_tail(log_path),
            });
        }
        let outputs = match store.digest_staged(&staging, node.outputs()) {
            Ok(o) => o,
            Err(e) => {
                store.abort(staging);
                return Err(e.into());
            }
        };
        let duration = started.elapsed().as_secs_f64();
        let manifest = self.manifest(&parts, parents, outputs, (started_at, duration));
        store.commit(staging, &manifest)?;
        checkpoints.clear();
        Ok((Finished::from_manifest(store, node, &manifest), duration))
    }
}
