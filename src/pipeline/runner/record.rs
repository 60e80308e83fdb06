//! Run records: `STORE/runs/<id>/state.json`, written as stages change state, read by
//! `status`, `view`, `report` and `gc`.

use std::collections::HashSet;
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::SystemTime;

use serde::{Deserialize, Serialize};

use super::{RunError, read_record};
use crate::pipeline::executor::JobEvent;
use crate::pipeline::graph::Pipeline;
use crate::pipeline::progress::Reporter;
use crate::store::remote::Remote;
use crate::store::{self, Store, StoreError};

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
    pub(super) fn job_event(&mut self, executor: &str, event: &JobEvent) {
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

/// A run as its record says it stands.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum RunState {
    Running,
    /// Every stage done or cached.
    Ok,
    /// At least one stage failed (or was skipped for a failed upstream).
    Failed,
    /// Never written by a run: what `status` reads a `running` record as once its process is
    /// gone.
    Interrupted,
}

impl std::fmt::Display for RunState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RunState::Running => "running",
            RunState::Ok => "ok",
            RunState::Failed => "failed",
            RunState::Interrupted => "interrupted",
        })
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
    pub state: RunState,
    pub stages: Vec<StageRecord>,
}

pub(super) fn now() -> String {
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
pub(super) struct RunDir {
    pub(super) dir: PathBuf,
    pub(super) record: Mutex<RunRecord>,
    bucket: Option<RunBucket>,
    pub(super) _alive: File,
}

/// The bucket's copy of a run's record: `state.json` whenever it changes, each stage's log
/// once the stage has ended. A copy that fails is warned about once and does not fail the
/// run (the local record and the artifacts are what the run is for).
struct RunBucket {
    pub(super) remote: Remote,
    pub(super) reporter: Reporter,
    pub(super) logs_sent: Mutex<HashSet<String>>,
    pub(super) warned: std::sync::atomic::AtomicBool,
}

impl RunBucket {
    pub(super) fn send(&self, run_id: &str, name: &str, bytes: Vec<u8>) {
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
    pub(super) fn create(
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
            state: RunState::Running,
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

    pub(super) fn update(&self, f: impl FnOnce(&mut RunRecord)) -> Result<(), StoreError> {
        if let Ok(mut r) = self.record.lock() {
            f(&mut r);
        }
        self.save()
    }

    pub(super) fn save(&self) -> Result<(), StoreError> {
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
        if record.state == RunState::Running && run_is_dead(&dir) {
            record.state = RunState::Interrupted;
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
