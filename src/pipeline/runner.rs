//! Runs a resolved pipeline against a store: plans what is cached, runs the rest in parallel
//! (parents first), and keeps a run record under `STORE/runs/<id>/`.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashSet};
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, mpsc};
use std::time::{Instant, SystemTime};

use serde::{Deserialize, Serialize};

use super::cache::{FLYWHEEL_VERSION, FingerprintParts};
use super::executor::{Executor, JobEvent, JobRequest, slurm::Slurm};
use super::graph::{InputRef, Pipeline, StageNode};
use super::progress::Reporter;
use super::spec::ExecutorKind;
use super::stage::StageContext;
use crate::store::remote::{self, Fetched, Leased, Remote, RemoteError};
use crate::store::{self, LockEvent, Lookup, Manifest, Parent, Store, StoreError};

/// Which stages to (re)compute.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// How many stages may run at once.
    pub jobs: usize,
    /// Recompute these even when cached (YAML names select every round).
    pub force: Vec<String>,
    /// Recompute this stage and everything downstream of it.
    pub from: Option<String>,
    /// Compute only these; their upstream must already be cached.
    pub only: Vec<String>,
    /// The bucket whose local cache `store` is (`--store s3://...`): artifacts missing
    /// locally are fetched from it, and computed ones published to it.
    pub remote: Option<Remote>,
    /// Called with the signal once SIGINT or SIGTERM has cancelled a cluster run's jobs (the
    /// CLI ends the process with 128 + the signal). `None`: the run goes on to its end, its
    /// cancelled jobs failed. The runner never ends the process itself.
    pub on_interrupt: Option<fn(i32)>,
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The command line or the pipeline cannot be run as asked (exit code 2).
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A bug or a broken invariant of flywheel itself (exit code 1, like a failed stage).
    #[error("internal error: {0}")]
    Internal(String),
    /// The stage `run-stage` computes failed (exit code 1).
    #[error("{0}")]
    Stage(String),
    /// Object storage failed to serve an `s3://` input (exit code 1).
    #[error(transparent)]
    Remote(#[from] RemoteError),
    /// A run record (`runs/ID/state.json`) that exists but cannot be read (exit code 1).
    #[error(
        "{}: a damaged run record ({message}); remove its directory to read the run before it",
        path.display()
    )]
    DamagedRecord { path: PathBuf, message: String },
}

/// Reads a run record, naming the file when it is damaged.
pub fn read_record(path: &Path) -> Result<RunRecord, RunError> {
    let damaged = |message: String| RunError::DamagedRecord {
        path: path.to_path_buf(),
        message,
    };
    let text = fs::read_to_string(path).map_err(|e| damaged(e.to_string()))?;
    serde_json::from_str(&text).map_err(|e| damaged(e.to_string()))
}

/// What the selection options make of each node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mode {
    /// Use the cache, compute if missing.
    Normal,
    /// Compute even if cached.
    Forced,
    /// Needed by an `--only` stage: must be cached.
    CacheOnly,
    /// Not part of this run.
    Skip,
}

fn modes(pipeline: &Pipeline, opts: &RunOptions) -> Result<Vec<Mode>, RunError> {
    let select = |name: &str, flag: &str| -> Result<Vec<usize>, RunError> {
        let found = pipeline.select(name);
        if found.is_empty() {
            let names: Vec<&str> = pipeline.nodes.iter().map(|n| n.name.as_str()).collect();
            return Err(RunError::Usage(format!(
                "{flag} {name}: no such stage (stages: {})",
                names.join(", ")
            )));
        }
        Ok(found)
    };
    let mut modes = vec![Mode::Normal; pipeline.nodes.len()];
    let mut forced: HashSet<usize> = HashSet::new();
    for name in &opts.force {
        forced.extend(select(name, "--force")?);
    }
    if let Some(name) = &opts.from {
        forced.extend(pipeline.downstream(&select(name, "--from")?));
    }
    if !opts.only.is_empty() {
        let mut only: HashSet<usize> = HashSet::new();
        for name in &opts.only {
            only.extend(select(name, "--only")?);
        }
        // Ancestors of the selected nodes, walking parents backwards.
        let mut needed: HashSet<usize> = HashSet::new();
        let mut stack: Vec<usize> = only.iter().copied().collect();
        while let Some(n) = stack.pop() {
            for p in pipeline.nodes[n].parents() {
                if needed.insert(p) {
                    stack.push(p);
                }
            }
        }
        for (i, mode) in modes.iter_mut().enumerate() {
            *mode = if only.contains(&i) {
                Mode::Normal
            } else if needed.contains(&i) {
                Mode::CacheOnly
            } else {
                Mode::Skip
            };
        }
    }
    for i in forced {
        if modes[i] != Mode::Skip && modes[i] != Mode::CacheOnly {
            modes[i] = Mode::Forced;
        }
    }
    Ok(modes)
}

/// Makes every `file:` input concrete before anything runs: a local path must exist; an
/// `s3://BUCKET/KEY` one (an object, or the objects under it as a directory) is fetched into
/// the local cache ([`remote::fetch_source`]) and read from there. Its fingerprint is the
/// digest of what was fetched, as for a local file.
fn with_files(pipeline: &Pipeline) -> Result<Cow<'_, Pipeline>, RunError> {
    let mut fetched: Option<Pipeline> = None;
    for (i, node) in pipeline.nodes.iter().enumerate() {
        for (name, input) in &node.inputs {
            let InputRef::File(path) = input else {
                continue;
            };
            let at = || {
                format!(
                    "{}: stage `{}` input `{name}`",
                    pipeline.source.display(),
                    node.name
                )
            };
            let text = path.to_string_lossy();
            if remote::is_remote(&text) {
                let local = remote::fetch_source(&text).map_err(|e| match e {
                    RemoteError::Url { .. } => RunError::Usage(format!("{}: {e}", at())),
                    e => RunError::Remote(e),
                })?;
                fetched.get_or_insert_with(|| pipeline.clone()).nodes[i]
                    .inputs
                    .insert(name.clone(), InputRef::File(local));
            } else if !path.exists() {
                return Err(RunError::Usage(format!(
                    "{}: file:{} does not exist",
                    at(),
                    path.display()
                )));
            }
        }
    }
    Ok(fetched.map_or(Cow::Borrowed(pipeline), Cow::Owned))
}

/// A node whose artifact is known (cached or just computed).
#[derive(Clone, Debug)]
struct Finished {
    fingerprint: String,
    artifact: PathBuf,
    /// Output name -> content digest.
    outputs: BTreeMap<String, String>,
}

impl Finished {
    fn from_manifest(store: &Store, node: &StageNode, manifest: &Manifest) -> Finished {
        Finished {
            fingerprint: manifest.fingerprint.clone(),
            artifact: store.artifact_dir(&node.name, &manifest.fingerprint),
            outputs: manifest
                .outputs
                .iter()
                .map(|(k, v)| (k.clone(), v.digest.clone()))
                .collect(),
        }
    }
}

/// A node's inputs made concrete: what its fingerprint hashes, where it reads, its lineage.
struct ResolvedInputs {
    parts: FingerprintParts,
    paths: BTreeMap<String, PathBuf>,
    parents: Vec<Parent>,
}

/// Resolves a node's inputs, given its finished parents.
fn parts_of(
    pipeline: &Pipeline,
    node: &StageNode,
    finished: &[Option<Finished>],
) -> Result<ResolvedInputs, StoreError> {
    let mut digests = BTreeMap::new();
    let mut paths = BTreeMap::new();
    let mut parents = Vec::new();
    for (name, input) in &node.inputs {
        match input {
            InputRef::Stage { node: p, output } => {
                let parent = finished[*p]
                    .as_ref()
                    .expect("parents finish before their children");
                let digest = parent.outputs.get(output).cloned().unwrap_or_default();
                paths.insert(name.clone(), parent.artifact.join(output));
                parents.push(Parent {
                    input: name.clone(),
                    stage: Some(pipeline.nodes[*p].name.clone()),
                    fingerprint: Some(parent.fingerprint.clone()),
                    output: Some(output.clone()),
                    path: None,
                    digest: digest.clone(),
                });
                digests.insert(name.clone(), digest);
            }
            InputRef::File(path) => {
                let digest = store::digest_path(path)?;
                paths.insert(name.clone(), path.clone());
                parents.push(Parent {
                    input: name.clone(),
                    stage: None,
                    fingerprint: None,
                    output: None,
                    path: Some(path.display().to_string()),
                    digest: digest.clone(),
                });
                digests.insert(name.clone(), digest);
            }
        }
    }
    let parts = FingerprintParts {
        kind: node.kind.clone(),
        kind_version: node.kind_version,
        params: node.prepared.params.clone(),
        inputs: digests,
        seed: node.seed,
        flywheel_version: FLYWHEEL_VERSION.to_owned(),
        backend: crate::build::BACKEND.to_owned(),
    };
    Ok(ResolvedInputs {
        parts,
        paths,
        parents,
    })
}

/// Why a stage would run, comparing with its newest artifact in the store.
pub fn staleness(store: &Store, node: &StageNode, parts: &FingerprintParts) -> Option<Vec<String>> {
    let previous = store.manifests_of(&node.name).into_iter().next()?;
    let old: FingerprintParts = serde_json::from_value(previous.fingerprint_parts).ok()?;
    let changes = parts.diff(&old);
    Some(if changes.is_empty() {
        vec![format!(
            "artifact {} is missing or corrupt",
            previous.fingerprint
        )]
    } else {
        changes
    })
}

// ---------------------------------------------------------------------------------------------
// Plan

#[derive(Clone, Debug, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum PlanState {
    Cached,
    Stale,
    New,
    /// Not part of this run (`--only`).
    Skipped,
}

#[derive(Clone, Debug, Serialize)]
pub struct PlanEntry {
    pub name: String,
    pub kind: String,
    pub state: PlanState,
    pub reasons: Vec<String>,
    pub fingerprint: Option<String>,
    pub artifact: Option<PathBuf>,
    pub parents: Vec<String>,
}

/// What a run would do, without running anything.
pub fn plan(
    pipeline: &Pipeline,
    store: &Store,
    opts: &RunOptions,
) -> Result<Vec<PlanEntry>, RunError> {
    let pipeline = &*with_files(pipeline)?;
    let modes = modes(pipeline, opts)?;
    let mut finished: Vec<Option<Finished>> = vec![None; pipeline.nodes.len()];
    let mut entries: Vec<PlanEntry> = Vec::new();
    for (i, node) in pipeline.nodes.iter().enumerate() {
        let parents: Vec<String> = node
            .parents()
            .map(|p| pipeline.nodes[p].name.clone())
            .collect();
        let mut entry = PlanEntry {
            name: node.name.clone(),
            kind: node.kind.clone(),
            state: PlanState::New,
            reasons: Vec::new(),
            fingerprint: None,
            artifact: None,
            parents: parents.clone(),
        };
        let rerunning: Vec<&str> = node
            .parents()
            .filter(|&p| finished[p].is_none())
            .map(|p| pipeline.nodes[p].name.as_str())
            .collect();
        if modes[i] == Mode::Skip {
            entry.state = PlanState::Skipped;
        } else if !rerunning.is_empty() {
            let has_history = !store.manifests_of(&node.name).is_empty();
            entry.state = if has_history {
                PlanState::Stale
            } else {
                PlanState::New
            };
            entry.reasons = rerunning
                .iter()
                .map(|p| format!("upstream `{p}` will run first"))
                .collect();
        } else {
            let parts = parts_of(pipeline, node, &finished)?.parts;
            let fp = parts.fingerprint();
            entry.fingerprint = Some(fp.clone());
            match store.lookup(&node.name, &fp) {
                Lookup::Valid(m) if modes[i] != Mode::Forced => {
                    entry.state = PlanState::Cached;
                    entry.artifact = Some(store.artifact_dir(&node.name, &fp));
                    finished[i] = Some(Finished::from_manifest(store, node, &m));
                }
                Lookup::Valid(_) => {
                    entry.state = PlanState::Stale;
                    entry.reasons = vec!["forced on the command line".into()];
                }
                Lookup::Corrupt(reason) => {
                    entry.state = PlanState::Stale;
                    entry.reasons = vec![format!("cached artifact is corrupt: {reason}")];
                }
                Lookup::Missing => {
                    let in_bucket = match &opts.remote {
                        Some(r) if modes[i] != Mode::Forced => r
                            .manifest(&node.name, &fp)
                            .map_err(|e| RunError::Usage(e.to_string()))?,
                        _ => None,
                    };
                    if let (Some(m), Some(r)) = (in_bucket, &opts.remote) {
                        entry.state = PlanState::Cached;
                        entry.artifact = Some(PathBuf::from(r.artifact_url(&node.name, &fp)));
                        finished[i] = Some(Finished::from_manifest(store, node, &m));
                    } else {
                        match staleness(store, node, &parts) {
                            Some(reasons) => {
                                entry.state = PlanState::Stale;
                                entry.reasons = reasons;
                            }
                            None => entry.state = PlanState::New,
                        }
                    }
                }
            }
        }
        entries.push(entry);
    }
    Ok(entries)
}

// ---------------------------------------------------------------------------------------------
// Run record

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum StageState {
    Pending,
    Running,
    Cached,
    Done,
    Failed,
    /// Not run: an upstream stage failed, or it was not selected.
    Skipped,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StageRecord {
    pub name: String,
    pub kind: String,
    pub state: StageState,
    pub fingerprint: Option<String>,
    /// The artifact directory.
    pub artifact: Option<String>,
    pub duration_s: Option<f64>,
    pub error: Option<String>,
    pub log: Option<String>,
    /// What `flywheel status` found wrong with the artifact since the run (missing, or which
    /// file no longer matches its manifest); never written by a run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub problem: Option<String>,
    /// The cluster job that computed it, for a stage not run locally.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub job: Option<JobRecord>,
}

/// A stage's cluster job as the run saw it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct JobRecord {
    pub executor: String,
    pub id: String,
    /// The engine's last reported state (`PENDING`, `RUNNING`, `COMPLETED`, `FAILED`, ...).
    pub state: String,
}

impl StageRecord {
    fn job_event(&mut self, executor: &str, event: &JobEvent) {
        match event {
            JobEvent::Submitted { id } => {
                self.job = Some(JobRecord {
                    executor: executor.to_owned(),
                    id: id.clone(),
                    state: "SUBMITTED".into(),
                });
            }
            JobEvent::State { state, .. } => {
                if let Some(job) = &mut self.job {
                    job.state = state.clone();
                }
            }
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunRecord {
    pub run_id: String,
    pub pipeline: String,
    pub name: String,
    pub store: String,
    /// `--set` overrides as given, so `explain` can rebuild the same pipeline.
    pub overrides: Vec<String>,
    pub pid: u32,
    pub host: String,
    pub started_at: String,
    pub finished_at: Option<String>,
    /// `running`, `ok`, `failed`; `status` reports a dead `running` run as `interrupted`.
    pub state: String,
    pub stages: Vec<StageRecord>,
}

fn now() -> String {
    humantime::format_rfc3339_millis(SystemTime::now()).to_string()
}

/// A sortable, unique run id: UTC time, then pid.
fn new_run_id() -> String {
    let t = humantime::format_rfc3339_millis(SystemTime::now()).to_string();
    let compact: String = t.chars().filter(|c| c.is_ascii_alphanumeric()).collect();
    format!("{compact}-{}", std::process::id())
}

/// The run record's directory, open for the run's duration. The held lock file tells `status`
/// that the run is alive. With a bucket, the record is copied there too.
struct RunDir {
    dir: PathBuf,
    record: Mutex<RunRecord>,
    bucket: Option<RunBucket>,
    _alive: File,
}

/// The bucket's copy of a run's record: `state.json` whenever it changes, each stage's log
/// once the stage has ended. A copy that fails is warned about once and does not fail the
/// run (the local record and the artifacts are what the run is for).
struct RunBucket {
    remote: Remote,
    reporter: Reporter,
    logs_sent: Mutex<HashSet<String>>,
    warned: std::sync::atomic::AtomicBool,
}

impl RunBucket {
    fn send(&self, run_id: &str, name: &str, bytes: Vec<u8>) {
        if let Err(e) = self.remote.put_run_file(run_id, name, bytes)
            && !self.warned.swap(true, std::sync::atomic::Ordering::Relaxed)
        {
            self.reporter.warn(&format!(
                "the run's record is not copied to {}: {e}",
                self.remote.url()
            ));
        }
    }
}

impl RunDir {
    fn create(
        store: &Store,
        pipeline: &Pipeline,
        overrides: &[String],
        bucket: Option<(Remote, Reporter)>,
    ) -> Result<RunDir, StoreError> {
        let run_id = new_run_id();
        let dir = store.runs_dir().join(&run_id);
        fs::create_dir_all(dir.join("logs")).map_err(|e| StoreError::io(&dir, e))?;
        let alive_path = dir.join("alive.lock");
        let alive = File::create(&alive_path).map_err(|e| StoreError::io(&alive_path, e))?;
        alive.lock().map_err(|e| StoreError::io(&alive_path, e))?;
        let spec = serde_json::to_vec_pretty(&pipeline.resolved).unwrap_or_default();
        store::write_atomic(&dir.join("spec.json"), &spec)?;
        let record = RunRecord {
            run_id,
            pipeline: pipeline.source.display().to_string(),
            name: pipeline.name.clone(),
            store: store.root().display().to_string(),
            overrides: overrides.to_vec(),
            pid: std::process::id(),
            host: gethostname::gethostname().to_string_lossy().into_owned(),
            started_at: now(),
            finished_at: None,
            state: "running".into(),
            stages: pipeline
                .nodes
                .iter()
                .map(|n| StageRecord {
                    name: n.name.clone(),
                    kind: n.kind.clone(),
                    state: StageState::Pending,
                    fingerprint: None,
                    artifact: None,
                    duration_s: None,
                    error: None,
                    log: None,
                    problem: None,
                    job: None,
                })
                .collect(),
        };
        let bucket = bucket.map(|(remote, reporter)| RunBucket {
            remote,
            reporter,
            logs_sent: Mutex::new(HashSet::new()),
            warned: Default::default(),
        });
        if let Some(b) = &bucket {
            b.send(&record.run_id, "spec.json", spec);
        }
        let run = RunDir {
            dir,
            record: Mutex::new(record),
            bucket,
            _alive: alive,
        };
        run.save()?;
        Ok(run)
    }

    fn update(&self, f: impl FnOnce(&mut RunRecord)) -> Result<(), StoreError> {
        if let Ok(mut r) = self.record.lock() {
            f(&mut r);
        }
        self.save()
    }

    fn save(&self) -> Result<(), StoreError> {
        let (json, run_id, ended) = match self.record.lock() {
            Ok(r) => {
                let ended: Vec<(String, String)> = r
                    .stages
                    .iter()
                    .filter(|s| matches!(s.state, StageState::Done | StageState::Failed))
                    .filter_map(|s| Some((s.name.clone(), s.log.clone()?)))
                    .collect();
                let json = serde_json::to_vec_pretty(&*r).unwrap_or_default();
                (json, r.run_id.clone(), ended)
            }
            Err(_) => return Ok(()),
        };
        store::write_atomic(&self.dir.join("state.json"), &json)?;
        if let Some(bucket) = &self.bucket {
            bucket.send(&run_id, "state.json", json);
            for (stage, log) in ended {
                let new = bucket
                    .logs_sent
                    .lock()
                    .is_ok_and(|mut sent| sent.insert(stage.clone()));
                if let (true, Ok(bytes)) = (new, fs::read(&log)) {
                    bucket.send(&run_id, &format!("logs/{stage}.log"), bytes);
                }
            }
        }
        Ok(())
    }
}

/// The newest run record of a store, with `running` turned into `interrupted` when its
/// process is gone.
pub fn last_run(store: &Store) -> Result<Option<RunRecord>, RunError> {
    let runs = store.runs_dir();
    let Ok(entries) = fs::read_dir(&runs) else {
        return Ok(None);
    };
    let mut ids: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().into_string().ok())
        .collect();
    ids.sort();
    for id in ids.iter().rev() {
        let dir = runs.join(id);
        // A directory whose record is not yet written (a run starting) is passed over; one
        // whose record cannot be read is damage, said as such.
        let state = dir.join("state.json");
        if !state.exists() {
            continue;
        }
        let mut record = read_record(&state)?;
        if record.state == "running" && run_is_dead(&dir) {
            record.state = "interrupted".into();
            for s in &mut record.stages {
                if s.state == StageState::Running {
                    s.state = StageState::Failed;
                    s.error = Some("interrupted".into());
                }
            }
        }
        return Ok(Some(record));
    }
    Ok(None)
}

/// The newest run record of a store or of its bucket: the bucket's when it is newer than any
/// in this machine's cache (a run from another machine; its state is what that run last
/// recorded there, as no lock here can tell whether it is still alive; its stages' logs are
/// named by their URLs in the bucket).
pub fn last_run_with(
    store: &Store,
    remote: Option<&Remote>,
) -> Result<Option<RunRecord>, RunError> {
    let local = last_run(store)?;
    let Some(remote) = remote else {
        return Ok(local);
    };
    for id in remote.run_ids()?.iter().rev() {
        if local.as_ref().is_some_and(|l| l.run_id >= *id) {
            break;
        }
        let Some(bytes) = remote.run_file(id, "state.json")? else {
            continue;
        };
        if let Ok(mut record) = serde_json::from_slice::<RunRecord>(&bytes) {
            // Its logs, where this machine can read them: the bucket's copies.
            for s in &mut record.stages {
                if matches!(s.state, StageState::Done | StageState::Failed) && s.log.is_some() {
                    s.log = Some(remote.run_url(id, &format!("logs/{}.log", s.name)));
                }
            }
            return Ok(Some(record));
        }
    }
    Ok(local)
}

/// The run records beyond the newest `keep`, oldest first, that no live run holds: what
/// `gc --keep-runs` removes. (A record whose run is alive is never listed.)
pub fn stale_runs(store: &Store, keep: usize) -> Vec<PathBuf> {
    let runs = store.runs_dir();
    let Ok(entries) = fs::read_dir(&runs) else {
        return Vec::new();
    };
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .map(|e| e.path())
        .collect();
    // Run ids start with their UTC start time, so names sort by age.
    dirs.sort();
    let old = dirs.len().saturating_sub(keep);
    dirs.truncate(old);
    dirs.retain(|dir| run_is_dead(dir));
    dirs
}

fn run_is_dead(dir: &Path) -> bool {
    match File::open(dir.join("alive.lock")) {
        Ok(f) => {
            let free = f.try_lock_shared().is_ok();
            let _ = f.unlock();
            free
        }
        Err(_) => true,
    }
}

// ---------------------------------------------------------------------------------------------
// Run

/// The outcome of a run.
pub struct RunSummary {
    pub run_id: String,
    pub record: RunRecord,
    pub failed: usize,
}

enum Outcome {
    Cached(Finished),
    Done(Finished, f64),
    Failed(String),
}

/// Runs the pipeline. Stage failures are reported in the summary, not as an error; an error
/// means the run could not proceed at all.
pub fn run(
    pipeline: &Pipeline,
    store: &Store,
    opts: &RunOptions,
    overrides: &[String],
    reporter: &Reporter,
) -> Result<RunSummary, RunError> {
    let modes = modes(pipeline, opts)?;
    let pipeline = &*with_files(pipeline)?;
    // Held until the run ends: `gc` deletes nothing while it is held.
    let _in_use = store.hold(&mut || reporter.warn("waiting for a `flywheel gc` on this store"))?;
    let (run, run_id) = open_run(pipeline, store, opts, overrides, &modes, reporter)?;

    let n = pipeline.nodes.len();
    let mut finished: Vec<Option<Finished>> = vec![None; n];
    let mut state = vec![StageState::Pending; n];
    for (i, m) in modes.iter().enumerate() {
        if *m == Mode::Skip {
            state[i] = StageState::Skipped;
        }
    }
    let jobs = opts.jobs.max(1);
    let (tx, rx) = mpsc::channel::<(usize, Outcome)>();
    let mut failed = 0;
    let cluster = Cluster::for_pipeline(pipeline)?;
    // Ctrl-C or SIGTERM cancels the run's cluster jobs before it ends; a run without any
    // keeps the default (the process ends, and the next run resumes from the checkpoints).
    let signals = match &cluster {
        Some(c) => Some(cancel_on_signal(
            std::sync::Arc::clone(c),
            opts.on_interrupt,
        )?),
        None => None,
    };
    let env = RunEnv {
        pipeline,
        store,
        run_id: &run_id,
        reporter,
        cluster: cluster.as_deref(),
        overrides,
        remote: opts.remote.as_ref(),
    };
    let env = &env;
    let run_dir = &run;

    std::thread::scope(|scope| -> Result<(), RunError> {
        let mut running = 0;
        loop {
            // Skip what cannot run any more, then start what is ready.
            skip_blocked(pipeline, &mut state, &run)?;
            for i in 0..n {
                if running >= jobs {
                    break;
                }
                let ready = state[i] == StageState::Pending
                    && pipeline.nodes[i].parents().all(|p| finished[p].is_some());
                if !ready {
                    continue;
                }
                state[i] = StageState::Running;
                running += 1;
                let log = run
                    .dir
                    .join("logs")
                    .join(format!("{}.log", pipeline.nodes[i].name));
                run.update(|r| {
                    r.stages[i].state = StageState::Running;
                    r.stages[i].log = Some(log.display().to_string());
                })?;
                let parents = finished.clone();
                let tx = tx.clone();
                let mode = modes[i];
                scope.spawn(move || {
                    let on_job = |event: &JobEvent| {
                        let executor = env.cluster.map_or("", |c| c.executor.name());
                        let _ = run_dir.update(|r| r.stages[i].job_event(executor, event));
                    };
                    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        execute(env, i, &parents, mode, &log, &on_job)
                    }))
                    .unwrap_or_else(|panic| {
                        Outcome::Failed(format!("the stage panicked: {}", panic_message(&*panic)))
                    });
                    let _ = tx.send((i, outcome));
                });
            }
            if running == 0 {
                break;
            }
            let Ok((i, outcome)) = rx.recv() else { break };
            running -= 1;
            state[i] = record(
                &run,
                reporter,
                &pipeline.nodes[i].name,
                i,
                outcome,
                &mut finished,
            )?;
            if state[i] == StageState::Failed {
                failed += 1;
            }
        }
        Ok(())
    })?;

    if let Some(signals) = signals {
        signals.close();
    }
    let record = close_run(&run, failed)?;
    Ok(RunSummary {
        run_id,
        record,
        failed,
    })
}

/// Creates the run's record with the stages `--only` leaves out marked skipped, and announces
/// the run; returns it with its id.
fn open_run(
    pipeline: &Pipeline,
    store: &Store,
    opts: &RunOptions,
    overrides: &[String],
    modes: &[Mode],
    reporter: &Reporter,
) -> Result<(RunDir, String), RunError> {
    let bucket = opts.remote.clone().map(|r| (r, reporter.clone()));
    let run = RunDir::create(store, pipeline, overrides, bucket)?;
    run.update(|r| {
        for (i, m) in modes.iter().enumerate() {
            if *m == Mode::Skip {
                r.stages[i].state = StageState::Skipped;
                r.stages[i].error = Some("not selected by --only".into());
            }
        }
    })?;
    let run_id = run
        .record
        .lock()
        .map(|r| r.run_id.clone())
        .unwrap_or_default();
    let place = match &opts.remote {
        Some(r) => format!("{} (cached in {})", r.url(), store.root().display()),
        None => store.root().display().to_string(),
    };
    reporter.event(&format!(
        "run {run_id}: pipeline `{}`, {} stages, store {place}, backend {}",
        pipeline.name,
        pipeline.nodes.len(),
        crate::build::BACKEND
    ));
    Ok((run, run_id))
}

/// Marks the run finished (failed if any stage failed) and returns its record.
fn close_run(run: &RunDir, failed: usize) -> Result<RunRecord, RunError> {
    run.update(|r| {
        r.finished_at = Some(now());
        r.state = if failed == 0 { "ok" } else { "failed" }.into();
    })?;
    run.record.lock().map(|r| r.clone()).map_err(|_| {
        RunError::Internal("the run record's lock was poisoned (a thread panicked)".into())
    })
}

/// Marks the pending stages with a failed or skipped parent as skipped.
fn skip_blocked(
    pipeline: &Pipeline,
    state: &mut [StageState],
    run: &RunDir,
) -> Result<(), RunError> {
    for i in 0..state.len() {
        if state[i] == StageState::Pending
            && pipeline.nodes[i]
                .parents()
                .any(|p| matches!(state[p], StageState::Failed | StageState::Skipped))
        {
            state[i] = StageState::Skipped;
            run.update(|r| {
                r.stages[i].state = StageState::Skipped;
                r.stages[i].error = Some("an upstream stage failed".into());
            })?;
        }
    }
    Ok(())
}

/// Reports stage `i`'s outcome, writes it into the run record and, when it has an artifact,
/// into `finished`; returns the stage's new state.
fn record(
    run: &RunDir,
    reporter: &Reporter,
    name: &str,
    i: usize,
    outcome: Outcome,
    finished: &mut [Option<Finished>],
) -> Result<StageState, RunError> {
    let (state, f, secs) = match outcome {
        Outcome::Cached(f) => {
            reporter.event(&format!("cached  {name}  {}", f.artifact.display()));
            (StageState::Cached, f, 0.0)
        }
        Outcome::Done(f, secs) => {
            reporter.event(&format!(
                "done    {name}  {secs:.1}s  {}",
                f.artifact.display()
            ));
            (StageState::Done, f, secs)
        }
        Outcome::Failed(error) => {
            reporter.warn(&format!("stage `{name}` failed: {error}"));
            run.update(|r| {
                r.stages[i].state = StageState::Failed;
                r.stages[i].error = Some(error.clone());
            })?;
            return Ok(StageState::Failed);
        }
    };
    run.update(|r| {
        r.stages[i].state = state;
        r.stages[i].fingerprint = Some(f.fingerprint.clone());
        r.stages[i].artifact = Some(f.artifact.display().to_string());
        r.stages[i].duration_s = Some(secs);
    })?;
    finished[i] = Some(f);
    Ok(state)
}

/// What a panic carried, when it was a message.
fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_default()
}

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
            .map_err(RunError::Stage)?
        {
            Some(f) => finished[i] = Some(f),
            None => {
                return Err(RunError::Usage(format!(
                    "stage `{}` needs `{}`, which is not committed in {}",
                    job.stage,
                    nodes[i].name,
                    store.root().display()
                )));
            }
        }
    }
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
            .map_err(RunError::Stage)?
            .is_some()
    {
        reporter.event(&format!("cached  {}", node.name));
        return Ok(());
    }
    let writer = std::env::var(store::WRITER_ENV).unwrap_or_default();
    reporter.event(&format!("run     {}  ({})", node.name, node.kind));
    let here = Here {
        node,
        store,
        remote,
        fingerprint: &fingerprint,
        fresh: job.fresh,
        run_id: job.run_id,
        log_path: job.log,
        writer: &writer,
    };
    let (f, secs) = here.run(resolved, reporter).map_err(RunError::Stage)?;
    if let Some(r) = remote {
        publish(r, store, node, &fingerprint, reporter).map_err(RunError::Stage)?;
    }
    reporter.event(&format!(
        "done    {}  {secs:.1}s  {}",
        node.name,
        f.artifact.display()
    ));
    Ok(())
}

/// Brings one node's artifact into existence: from the cache, or by running the stage.
/// What every stage of one run shares.
struct RunEnv<'a> {
    pipeline: &'a Pipeline,
    store: &'a Store,
    run_id: &'a str,
    reporter: &'a Reporter,
    /// Where stages placed on a cluster go; None when none is.
    cluster: Option<&'a Cluster>,
    overrides: &'a [String],
    /// The bucket behind `store`, when the store is `s3://`.
    remote: Option<&'a Remote>,
}

fn execute(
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
    let ResolvedInputs {
        parts,
        paths: inputs,
        parents,
    } = match parts_of(pipeline, node, finished) {
        Ok(x) => x,
        Err(e) => return fail(&e),
    };
    let fingerprint = parts.fingerprint();
    // The second look (after the lock) stays quiet about a corrupt copy the first reported.
    let cached = |warn| find(store, remote, node, &fingerprint, reporter, warn);
    if mode != Mode::Forced {
        match cached(true) {
            Ok(Some(f)) => return Outcome::Cached(f),
            Ok(None) if mode == Mode::CacheOnly => {
                return Outcome::Failed(format!(
                    "--only needs `{}` cached, and it is not; run without --only first",
                    node.name
                ));
            }
            Ok(None) => {}
            Err(e) => return Outcome::Failed(e),
        }
    }

    let (lock, _lease) = match claim(store, remote, node, &fingerprint, reporter) {
        Ok(claimed) => claimed,
        Err(e) => return Outcome::Failed(e),
    };
    // Another run may have finished it while we waited.
    if mode != Mode::Forced
        && let Ok(Some(f)) = cached(false)
    {
        return Outcome::Cached(f);
    }

    let resolved = ResolvedInputs {
        parts,
        paths: inputs,
        parents,
    };
    let outcome = match cluster {
        Some(executor) if node.placement.executor != ExecutorKind::Local => {
            let job = Job {
                pipeline,
                node,
                store,
                remote,
                fingerprint: &fingerprint,
                fresh: mode == Mode::Forced,
                run_id,
                log_path,
                writer: lock.writer_token(),
                overrides,
            };
            return submit(executor, &job, on_job, reporter);
        }
        _ => {
            reporter.event(&format!("run     {}  ({})", node.name, node.kind));
            let here = Here {
                node,
                store,
                remote,
                fingerprint: &fingerprint,
                fresh: mode == Mode::Forced,
                run_id,
                log_path,
                writer: lock.writer_token(),
            };
            match here.run(resolved, reporter) {
                Ok((f, secs)) => Outcome::Done(f, secs),
                Err(e) => return Outcome::Failed(e),
            }
        }
    };
    match remote.map(|r| publish(r, store, node, &fingerprint, reporter)) {
        Some(Err(e)) => Outcome::Failed(e),
        _ => outcome,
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
) -> Result<(store::ArtifactLock, Option<store::remote::Lease>), String> {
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
    let lock = store
        .lock(&node.name, fingerprint, &mut on_lock)
        .map_err(|e| e.to_string())?;
    let lease = match remote {
        Some(r) => {
            let mut on_wait = |holder: &str| {
                reporter.event(&format!(
                    "wait    {}  another writer ({holder}) is computing it in {}",
                    node.name,
                    r.url()
                ))
            };
            match r
                .lease(&node.name, fingerprint, &mut on_wait)
                .map_err(|e| e.to_string())?
            {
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
fn find(
    store: &Store,
    remote: Option<&Remote>,
    node: &StageNode,
    fingerprint: &str,
    reporter: &Reporter,
    warn: bool,
) -> Result<Option<Finished>, String> {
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
    match remote
        .fetch(store, &node.name, fingerprint)
        .map_err(|e| e.to_string())?
    {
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
            remote
                .forget(&node.name, fingerprint)
                .map_err(|e| e.to_string())?;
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
) -> Result<(), String> {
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
        Err(e) => Err(format!(
            "committed in {} but not published to {}: {e}",
            store.root().display(),
            remote.url()
        )),
    }
}

/// A stage computed in this process, under a lock someone holds for it: this run's, or (for
/// `run-stage`) the `flywheel run` that submitted the job.
struct Here<'a> {
    node: &'a StageNode,
    store: &'a Store,
    /// With a bucket, checkpoints are kept there too (an attempt elsewhere resumes them).
    remote: Option<&'a Remote>,
    fingerprint: &'a str,
    /// Start from scratch, whatever checkpoint an earlier attempt left (`--force`).
    fresh: bool,
    run_id: &'a str,
    log_path: &'a Path,
    writer: &'a str,
}

impl Here<'_> {
    /// Stages, runs, digests and commits the stage: its artifact and how long it took.
    fn run(
        &self,
        resolved: ResolvedInputs,
        reporter: &Reporter,
    ) -> Result<(Finished, f64), String> {
        let Here {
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
        let checkpoints = store.checkpoints(&node.name, fingerprint);
        if self.fresh {
            checkpoints.clear();
        }
        let checkpoints = match self.remote {
            None => checkpoints,
            Some(remote) => {
                let mirror = remote.checkpoint_mirror(&node.name, fingerprint);
                if self.fresh {
                    store::Mirror::clear(&mirror).map_err(|e| e.to_string())?;
                }
                let (checkpoints, restored) = checkpoints
                    .mirrored(std::sync::Arc::new(mirror))
                    .map_err(|e| e.to_string())?;
                if restored > 0 {
                    reporter.event(&format!(
                        "resume  {}  from its {restored} checkpoint files in {}",
                        node.name,
                        remote.url()
                    ));
                }
                checkpoints
            }
        };
        let staging = store
            .begin(&node.name, fingerprint)
            .map_err(|e| e.to_string())?;
        let log_file = match File::create(log_path) {
            Ok(f) => f,
            Err(e) => {
                store.abort(staging);
                return Err(StoreError::io(log_path, e).to_string());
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
            return Err(format!("{e}{}", log_tail(log_path)));
        }
        let outputs = match store.digest_staged(&staging, node.outputs()) {
            Ok(o) => o,
            Err(e) => {
                store.abort(staging);
                return Err(e.to_string());
            }
        };
        let duration = started.elapsed().as_secs_f64();
        let manifest = Manifest {
            stage: node.name.clone(),
            kind: node.kind.clone(),
            fingerprint: fingerprint.to_owned(),
            fingerprint_parts: serde_json::to_value(&parts).unwrap_or_default(),
            params: node.prepared.params.clone(),
            outputs,
            parents,
            run_id: self.run_id.to_owned(),
            started_at,
            finished_at: now(),
            duration_s: duration,
            host: gethostname::gethostname().to_string_lossy().into_owned(),
            flywheel_version: FLYWHEEL_VERSION.to_owned(),
        };
        store
            .commit(staging, &manifest)
            .map_err(|e| e.to_string())?;
        checkpoints.clear();
        Ok((Finished::from_manifest(store, node, &manifest), duration))
    }
}

/// A stage to hand to a cluster executor.
struct Job<'a> {
    pipeline: &'a Pipeline,
    node: &'a StageNode,
    store: &'a Store,
    remote: Option<&'a Remote>,
    fingerprint: &'a str,
    fresh: bool,
    run_id: &'a str,
    log_path: &'a Path,
    writer: &'a str,
    overrides: &'a [String],
}

impl Job<'_> {
    /// `flywheel run-stage ...`: the same pipeline, overrides and store, this one stage.
    fn request(&self, binary: &Path, workdir: &Path) -> Result<JobRequest, String> {
        let absolute = |p: &Path| {
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                workdir.join(p)
            }
        };
        let logs = self.log_path.parent().unwrap_or(Path::new("."));
        let jobs = logs.with_file_name("jobs");
        fs::create_dir_all(&jobs).map_err(|e| StoreError::io(&jobs, e).to_string())?;
        let mut argv = vec![
            binary.display().to_string(),
            "run-stage".to_owned(),
            absolute(&self.pipeline.source).display().to_string(),
            "--stage".to_owned(),
            self.node.name.clone(),
            "--fingerprint".to_owned(),
            self.fingerprint.to_owned(),
            "--run-id".to_owned(),
            self.run_id.to_owned(),
            "--store".to_owned(),
            match self.remote {
                Some(r) => r.url().to_owned(),
                None => absolute(self.store.root()).display().to_string(),
            },
            "--log".to_owned(),
            absolute(self.log_path).display().to_string(),
        ];
        if self.fresh {
            argv.push("--fresh".to_owned());
        }
        for set in self.overrides {
            argv.push("--set".to_owned());
            argv.push(set.clone());
        }
        Ok(JobRequest {
            stage: self.node.name.clone(),
            argv,
            env: vec![(store::WRITER_ENV.to_owned(), self.writer.to_owned())],
            workdir: workdir.to_path_buf(),
            output: absolute(&logs.join(format!("{}.job.log", self.node.name))),
            script: absolute(&jobs.join(format!("{}.sh", self.node.name))),
            resources: self.node.placement.resources.clone(),
        })
    }
}

/// The cluster executor of a run and the binary its jobs run.
struct Cluster {
    executor: Box<dyn Executor>,
    binary: PathBuf,
    workdir: PathBuf,
}

impl Cluster {
    /// The cluster executor the pipeline's stages are placed on, if any is.
    fn for_pipeline(pipeline: &Pipeline) -> Result<Option<std::sync::Arc<Cluster>>, RunError> {
        if !pipeline.uses_cluster() {
            return Ok(None);
        }
        let binary = match &pipeline.executor.binary {
            Some(b) => b.clone(),
            None => std::env::current_exe().map_err(|e| {
                RunError::Internal(format!("cannot find the flywheel binary for the jobs: {e}"))
            })?,
        };
        let workdir = std::env::current_dir()
            .map_err(|e| RunError::Usage(format!("cannot read the working directory: {e}")))?;
        Ok(Some(std::sync::Arc::new(Cluster {
            executor: Box::new(Slurm::new(pipeline.executor.poll)),
            binary,
            workdir,
        })))
    }
}

/// A thread that, on SIGINT or SIGTERM, cancels the cluster's jobs and then calls
/// `on_interrupt` with the signal. Closed when the run ends.
fn cancel_on_signal(
    cluster: std::sync::Arc<Cluster>,
    on_interrupt: Option<fn(i32)>,
) -> Result<signal_hook::iterator::Handle, RunError> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])
        .map_err(|e| RunError::Internal(format!("cannot watch for Ctrl-C: {e}")))?;
    let handle = signals.handle();
    std::thread::spawn(move || {
        if let Some(signal) = signals.forever().next() {
            let ids = cluster.executor.cancel_all();
            eprintln!(
                "warning: interrupted: cancelled {} {} job(s) {}; `flywheel run` again resumes",
                ids.len(),
                cluster.executor.name(),
                ids.join(" ")
            );
            if let Some(on_interrupt) = on_interrupt {
                on_interrupt(signal);
            }
        }
    });
    Ok(handle)
}

/// Runs a stage as a cluster job and reads what it committed. The job's failure, or an end
/// without a valid artifact, fails the stage with the tails of both logs; whatever checkpoint
/// the job left stays for the next run to resume from.
fn submit(
    cluster: &Cluster,
    job: &Job<'_>,
    on_job: &(dyn Fn(&JobEvent) + Sync),
    reporter: &Reporter,
) -> Outcome {
    let node = job.node;
    let request = match job.request(&cluster.binary, &cluster.workdir) {
        Ok(r) => r,
        Err(e) => return Outcome::Failed(e),
    };
    let name = cluster.executor.name();
    let mut on_event = |event: &JobEvent| {
        match event {
            JobEvent::Submitted { id } => reporter.event(&format!(
                "submit  {}  ({}) {name} job {id}",
                node.name, node.kind
            )),
            JobEvent::State { id, state } => {
                reporter.event(&format!("job     {}  {name} job {id} {state}", node.name))
            }
        }
        on_job(event);
    };
    let end = match cluster.executor.run(&request, &mut on_event) {
        Ok(end) => end,
        Err(e) => return Outcome::Failed(format!("{name}: {e}")),
    };
    on_job(&JobEvent::State {
        id: end.id.clone(),
        state: end.state.clone(),
    });
    let tails = || format!("{}{}", log_tail(&request.output), log_tail(job.log_path));
    // The job published to the bucket, if there is one: fetch it into the local cache.
    let lookup = match job.remote {
        Some(r) => match find(job.store, Some(r), node, job.fingerprint, reporter, true) {
            Ok(_) => job.store.lookup(&node.name, job.fingerprint),
            Err(e) => return Outcome::Failed(e),
        },
        None => job.store.lookup(&node.name, job.fingerprint),
    };
    match lookup {
        Lookup::Valid(m) => {
            if !end.completed() && end.state != "UNKNOWN" {
                // Committed, then ended (a cancel or time limit after the commit): the
                // artifact is whole all the same.
                reporter.warn(&format!(
                    "stage `{}`: {name} job {} ended {} after committing its artifact",
                    node.name, end.id, end.state
                ));
            }
            Outcome::Done(Finished::from_manifest(job.store, node, &m), m.duration_s)
        }
        _ if end.reason.is_some() => Outcome::Failed(format!(
            "{name} job {} would never start: {} holds it {} ({}), so it was cancelled; \
             ask for less (`resources:`) or another partition",
            end.id,
            name,
            end.state,
            end.reason.as_deref().unwrap_or_default(),
        )),
        _ => Outcome::Failed(format!(
            "{name} job {} ended {}{} without committing the artifact{}",
            end.id,
            end.state,
            end.exit_code
                .map(|c| format!(" (exit code {c})"))
                .unwrap_or_default(),
            tails()
        )),
    }
}

/// The last lines of a failed stage's log, to show with its error.
fn log_tail(path: &Path) -> String {
    let Ok(text) = fs::read_to_string(path) else {
        return String::new();
    };
    let lines: Vec<&str> = text.lines().collect();
    if lines.is_empty() {
        return String::new();
    }
    let tail = &lines[lines.len().saturating_sub(15)..];
    format!(
        "\n  last lines of {}:\n    {}",
        path.display(),
        tail.join("\n    ")
    )
}
