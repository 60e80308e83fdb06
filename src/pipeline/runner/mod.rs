//! Runs a resolved pipeline against a store: plans what is cached, runs the rest in parallel
//! (parents first), and keeps a run record under `STORE/runs/<id>/`.

use std::borrow::Cow;
use std::collections::HashSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::mpsc;

use super::executor::JobEvent;
use super::graph::{InputRef, Pipeline};
use super::progress::Reporter;
use crate::store::remote::{self, Remote, RemoteError};
use crate::store::{Store, StoreError};

mod cluster;
mod local;
mod plan;
mod record;

use cluster::{Cluster, cancel_on_signal};
use local::{RunEnv, execute};
pub use local::{StageFailure, StageJob, run_stage};
use plan::Finished;
pub use plan::{PlanEntry, PlanState, plan, staleness};
use record::{RunDir, now};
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
    #[error(transparent)]
    Stage(#[from] Box<StageFailure>),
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

impl From<StageFailure> for RunError {
    fn from(e: StageFailure) -> Self {
        RunError::Stage(Box::new(e))
    }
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

pub use record::{
    JobRecord, RunRecord, RunState, StageRecord, StageState, last_run, last_run_with, stale_runs,
};

/// The outcome of a run.
pub struct RunSummary {
    pub run_id: String,
    pub record: RunRecord,
    pub failed: usize,
}

/// One attempt at computing a node's artifact, under the lock someone holds for it (this
/// run's, or for `run-stage` the `flywheel run` that submitted the job): what computing it
/// here ([`local`]) and submitting it as a cluster job ([`cluster`]) both need.
struct Attempt<'a> {
    node: &'a super::graph::StageNode,
    store: &'a Store,
    /// With a bucket, checkpoints are kept there too (an attempt elsewhere resumes them), and
    /// the artifact is published there.
    remote: Option<&'a Remote>,
    fingerprint: &'a str,
    /// Start from scratch, whatever checkpoint an earlier attempt left (`--force`).
    fresh: bool,
    run_id: &'a str,
    /// The stage's log (the run's `logs/STAGE.log`).
    log_path: &'a Path,
    /// The lock holder's token, which a committing writer shows.
    writer: &'a str,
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
    let failed = schedule(&env, &run, &modes, opts.jobs.max(1))?;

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

/// Runs every stage `modes` does not skip, up to `jobs` at a time, each once its parents
/// have their artifacts, on scoped threads; a stage whose parent failed is skipped. Returns
/// how many stages failed.
fn schedule(
    env: &RunEnv<'_>,
    run: &RunDir,
    modes: &[Mode],
    jobs: usize,
) -> Result<usize, RunError> {
    let pipeline = env.pipeline;
    let n = pipeline.nodes.len();
    let mut finished: Vec<Option<Finished>> = vec![None; n];
    let mut state: Vec<StageState> = modes
        .iter()
        .map(|m| match m {
            Mode::Skip => StageState::Skipped,
            _ => StageState::Pending,
        })
        .collect();
    let (tx, rx) = mpsc::channel::<(usize, Outcome)>();
    let mut failed = 0;
    std::thread::scope(|scope| -> Result<(), RunError> {
        let mut running = 0;
        loop {
            // Skip what cannot run any more, then start what is ready.
            skip_blocked(pipeline, &mut state, run)?;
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
                let (parents, tx, mode) = (finished.clone(), tx.clone(), modes[i]);
                scope.spawn(move || {
                    let on_job = |event: &JobEvent| {
                        let executor = env.cluster.map_or("", |c| c.executor.name());
                        let _ = run.update(|r| r.stages[i].job_event(executor, event));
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
            let name = &pipeline.nodes[i].name;
            state[i] = record(run, env.reporter, name, i, outcome, &mut finished)?;
            if state[i] == StageState::Failed {
                failed += 1;
            }
        }
        Ok(())
    })?;
    Ok(failed)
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
        r.state = if failed == 0 {
            RunState::Ok
        } else {
            RunState::Failed
        };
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
