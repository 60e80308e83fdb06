//! Submitting a stage to a cluster executor (Slurm) and following its job to the end;
//! SIGINT or SIGTERM cancels the run's jobs.

use std::fs;
use std::path::{Path, PathBuf};

use super::local::find;
use super::plan::Finished;
use super::{Attempt, Outcome, RunError};
use crate::pipeline::executor::slurm::Slurm;
use crate::pipeline::executor::{Executor, JobEvent, JobRequest};
use crate::pipeline::graph::Pipeline;
use crate::pipeline::progress::Reporter;
use crate::store::{self, Lookup, StoreError};

/// A stage to hand to a cluster executor.
pub(super) struct Job<'a> {
    pub(super) attempt: Attempt<'a>,
    pub(super) pipeline: &'a Pipeline,
    /// The run's `--set`s, which the job's `run-stage` repeats.
    pub(super) overrides: &'a [String],
}

impl Job<'_> {
    /// `flywheel run-stage ...`: the same pipeline, overrides and store, this one stage.
    pub(super) fn request(&self, binary: &Path, workdir: &Path) -> Result<JobRequest, StoreError> {
        let a = &self.attempt;
        let absolute = |p: &Path| {
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                workdir.join(p)
            }
        };
        let logs = a.log_path.parent().unwrap_or(Path::new("."));
        let jobs = logs.with_file_name("jobs");
        fs::create_dir_all(&jobs).map_err(|e| StoreError::io(&jobs, e))?;
        let mut argv = vec![
            binary.display().to_string(),
            "run-stage".to_owned(),
            absolute(&self.pipeline.source).display().to_string(),
            "--stage".to_owned(),
            a.node.name.clone(),
            "--fingerprint".to_owned(),
            a.fingerprint.to_owned(),
            "--run-id".to_owned(),
            a.run_id.to_owned(),
            "--store".to_owned(),
            match a.remote {
                Some(r) => r.url().to_owned(),
                None => absolute(a.store.root()).display().to_string(),
            },
            "--log".to_owned(),
            absolute(a.log_path).display().to_string(),
        ];
        if a.fresh {
            argv.push("--fresh".to_owned());
        }
        for set in self.overrides {
            argv.push("--set".to_owned());
            argv.push(set.clone());
        }
        Ok(JobRequest {
            stage: a.node.name.clone(),
            argv,
            env: vec![(store::WRITER_ENV.to_owned(), a.writer.to_owned())],
            workdir: workdir.to_path_buf(),
            output: absolute(&logs.join(format!("{}.job.log", a.node.name))),
            script: absolute(&jobs.join(format!("{}.sh", a.node.name))),
            resources: a.node.placement.resources.clone(),
        })
    }
}

/// The cluster executor of a run and the binary its jobs run.
pub(super) struct Cluster {
    pub(super) executor: Box<dyn Executor>,
    pub(super) binary: PathBuf,
    pub(super) workdir: PathBuf,
}

impl Cluster {
    /// The cluster executor the pipeline's stages are placed on, if any is.
    pub(super) fn for_pipeline(
        pipeline: &Pipeline,
    ) -> Result<Option<std::sync::Arc<Cluster>>, RunError> {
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
pub(super) fn cancel_on_signal(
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
pub(super) fn submit(
    cluster: &Cluster,
    job: &Job<'_>,
    on_job: &(dyn Fn(&JobEvent) + Sync),
    reporter: &Reporter,
) -> Outcome {
    let a = &job.attempt;
    let node = a.node;
    let request = match job.request(&cluster.binary, &cluster.workdir) {
        Ok(r) => r,
        Err(e) => return Outcome::Failed(e.to_string()),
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
    let tails = || format!("{}{}", log_tail(&request.output), log_tail(a.log_path));
    // The job published to the bucket, if there is one: fetch it into the local cache.
    let lookup = match a.remote {
        Some(r) => match find(a.store, Some(r), node, a.fingerprint, reporter, true) {
            Ok(_) => a.store.lookup(&node.name, a.fingerprint),
            Err(e) => return Outcome::Failed(e.to_string()),
        },
        None => a.store.lookup(&node.name, a.fingerprint),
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
            Outcome::Done(Finished::from_manifest(a.store, node, &m), m.duration_s)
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
pub(super) fn log_tail(path: &Path) -> String {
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
