//! Executors: where a stage that is not cached gets computed. `local` is the runner itself
//! (the stage runs in the `flywheel run` process); every other executor implements
//! [`Executor`]: it runs one command, `flywheel run-stage`, as a job of an existing cluster
//! engine, and blocks until the job has left the engine. The DAG, the cache, the locks and the
//! fingerprints stay in the runner; the job computes exactly one stage against the shared store
//! and commits its artifact there, as a local run would. Adding an engine (Kubernetes Jobs,
//! another batch system) is one more file implementing the trait.

use std::path::PathBuf;

use super::spec::Resources;

pub mod slurm;

/// One stage to run as a job.
#[derive(Debug)]
pub struct JobRequest {
    /// The stage's (unrolled) name, for the job's name.
    pub stage: String,
    /// The command the job runs (`flywheel run-stage ...`), as an argument vector.
    pub argv: Vec<String>,
    /// Environment variables the job needs set, beyond what it inherits.
    pub env: Vec<(String, String)>,
    /// Where the job starts (the `flywheel run`'s working directory: relative paths in the
    /// pipeline resolve the same).
    pub workdir: PathBuf,
    /// Where the job's own stdout and stderr go.
    pub output: PathBuf,
    /// Where the job script is kept (readable, so a user can resubmit it by hand).
    pub script: PathBuf,
    pub resources: Resources,
}

/// What an executor reports while a job lives.
#[derive(Clone, Debug, PartialEq)]
pub enum JobEvent {
    Submitted {
        id: String,
    },
    /// The engine's name for the state, e.g. `PENDING`, `RUNNING`.
    State {
        id: String,
        state: String,
    },
}

/// How a job ended, as the engine tells it.
#[derive(Clone, Debug, PartialEq)]
pub struct JobEnd {
    pub id: String,
    /// e.g. `COMPLETED`, `FAILED`, `CANCELLED`, `TIMEOUT`, `PREEMPTED`, `NODE_FAIL`;
    /// `UNKNOWN` when the engine has forgotten the job.
    pub state: String,
    /// The job's exit code as the engine writes it (`0:0`, `1:0`, `0:15`).
    pub exit_code: Option<String>,
    /// Why the engine would never start it (e.g. Slurm's `PartitionConfig`: more than the
    /// partition's nodes have); the executor cancelled it.
    pub reason: Option<String>,
}

impl JobEnd {
    pub fn completed(&self) -> bool {
        self.state == "COMPLETED"
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    /// The engine's command could not be started (not installed, not on PATH).
    #[error("cannot run `{command}`: {source}")]
    Spawn {
        command: String,
        source: std::io::Error,
    },
    /// The engine refused the job or a query.
    #[error("`{command}` failed: {message}")]
    Refused { command: String, message: String },
    #[error("cannot write the job script {}: {source}", path.display())]
    Script {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// A cluster engine that runs one command as a job.
pub trait Executor: Send + Sync {
    fn name(&self) -> &'static str;
    /// Submits `job` and blocks until it has ended, reporting its id and state changes.
    fn run(
        &self,
        job: &JobRequest,
        on_event: &mut dyn FnMut(&JobEvent),
    ) -> Result<JobEnd, ExecError>;
    /// Cancels every job this executor submitted that has not ended (on Ctrl-C or SIGTERM of
    /// `flywheel run`). Returns the ids it cancelled.
    fn cancel_all(&self) -> Vec<String>;
}
