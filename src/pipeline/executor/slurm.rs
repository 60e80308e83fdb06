//! Slurm: each stage one batch job. `sbatch --parsable` submits a script that `exec`s the
//! job's command; the job's state is polled with `squeue` (no `sacct` needed: a cluster
//! without slurmdbd has none) and, once it has left the queue, read with `scontrol show job`.
//! flywheel submits a stage only when its inputs are committed, so it never relies on Slurm's
//! dependency chains.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;
use std::sync::Mutex;
use std::time::Duration;

use super::{ExecError, Executor, JobEnd, JobEvent, JobRequest};

/// States after which a job runs no more (Slurm's `JOB_STATE_BASE` names past PENDING,
/// RUNNING, SUSPENDED, COMPLETING and the transient ones).
const ENDED: [&str; 10] = [
    "COMPLETED",
    "FAILED",
    "CANCELLED",
    "TIMEOUT",
    "PREEMPTED",
    "NODE_FAIL",
    "BOOT_FAIL",
    "DEADLINE",
    "OUT_OF_MEMORY",
    "REVOKED",
];

/// Reasons a job stays PENDING that waiting does not cure: the request exceeds what the
/// partition or its nodes can ever give, or names what does not exist. Such a job is
/// cancelled and its stage fails, instead of waiting forever.
const HOPELESS: [&str; 9] = [
    "PartitionConfig",
    "BadConstraints",
    "PartitionNodeLimit",
    "PartitionTimeLimit",
    "PartitionDown",
    "InvalidAccount",
    "InvalidQOS",
    "DependencyNeverSatisfied",
    "QOSMaxCpuPerJobLimit",
];

/// How long `squeue` may keep failing (a restarting controller) before the job is given up.
const QUERY_PATIENCE: Duration = Duration::from_secs(60);

pub struct Slurm {
    poll: Duration,
    /// Submitted and not seen ending: what `cancel_all` cancels.
    live: Mutex<BTreeSet<String>>,
}

impl Slurm {
    pub fn new(poll: Duration) -> Slurm {
        Slurm {
            poll,
            live: Mutex::new(BTreeSet::new()),
        }
    }

    fn live(&self) -> std::sync::MutexGuard<'_, BTreeSet<String>> {
        self.live.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Runs a Slurm client command; its stdout, or its stderr as the error.
fn query(program: &str, args: &[String]) -> Result<String, ExecError> {
    let command = || format!("{program} {}", args.join(" "));
    let out = Command::new(program)
        .args(args)
        .output()
        .map_err(|source| ExecError::Spawn {
            command: command(),
            source,
        })?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        let stderr = String::from_utf8_lossy(&out.stderr);
        Err(ExecError::Refused {
            command: command(),
            message: format!("{} ({})", stderr.trim(), out.status),
        })
    }
}

/// A shell word for `s` (single-quoted where it needs to be).
fn quote(s: &str) -> String {
    shlex::try_quote(s).map_or_else(|_| format!("'{}'", s.replace('\0', "")), |q| q.into_owned())
}

/// The job script: the environment the command needs, then the command itself.
pub fn script(job: &JobRequest) -> String {
    let mut text = format!(
        "#!/bin/sh\n# flywheel stage `{}`, submitted by `flywheel run`. It computes that one stage\n\
         # against the shared store and commits its artifact there.\nset -e\n",
        job.stage
    );
    for (key, value) in &job.env {
        text.push_str(&format!("export {key}={}\n", quote(value)));
    }
    let argv: Vec<String> = job.argv.iter().map(|a| quote(a)).collect();
    text.push_str(&format!("exec {}\n", argv.join(" ")));
    text
}

/// `sbatch`'s arguments for `job` (its script last).
pub fn sbatch_args(job: &JobRequest) -> Vec<String> {
    let r = &job.resources;
    let mut args = vec![
        "--parsable".to_owned(),
        format!("--job-name=flywheel-{}", job.stage),
        format!("--output={}", job.output.display()),
        format!("--chdir={}", job.workdir.display()),
        // Never left pending on a dependency that cannot be met (flywheel uses none itself;
        // this guards the user's own `--dependency` in `sbatch_args`).
        "--kill-on-invalid-dep=yes".to_owned(),
    ];
    if let Some(cpus) = r.cpus {
        args.push(format!("--cpus-per-task={cpus}"));
    }
    if let Some(mem) = &r.mem {
        args.push(format!("--mem={mem}"));
    }
    if let Some(gpus) = r.gpus.filter(|&g| g > 0) {
        args.push(format!("--gres=gpu:{gpus}"));
    }
    if let Some(time) = &r.time {
        args.push(format!("--time={time}"));
    }
    if let Some(partition) = &r.partition {
        args.push(format!("--partition={partition}"));
    }
    args.extend(r.sbatch_args.iter().cloned());
    args.push(job.script.display().to_string());
    args
}

/// `JobState=` and `ExitCode=` of `scontrol show job -o ID`.
fn parse_scontrol(text: &str) -> (Option<String>, Option<String>) {
    let field = |name: &str| {
        text.split_whitespace()
            .find_map(|w| w.strip_prefix(name))
            .map(str::to_owned)
    };
    (field("JobState="), field("ExitCode="))
}

fn write_script(path: &Path, text: &str) -> Result<(), ExecError> {
    let err = |source| ExecError::Script {
        path: path.to_path_buf(),
        source,
    };
    std::fs::write(path, text).map_err(err)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).map_err(err)?;
    }
    Ok(())
}

impl Executor for Slurm {
    fn name(&self) -> &'static str {
        "slurm"
    }

    fn run(
        &self,
        job: &JobRequest,
        on_event: &mut dyn FnMut(&JobEvent),
    ) -> Result<JobEnd, ExecError> {
        write_script(&job.script, &script(job))?;
        let out = query("sbatch", &sbatch_args(job))?;
        // `--parsable` prints `ID` or `ID;CLUSTER`.
        let id = out.trim().split(';').next().unwrap_or("").to_owned();
        if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit() || b == b'_') {
            return Err(ExecError::Refused {
                command: "sbatch".into(),
                message: format!("printed no job id: {out:?}"),
            });
        }
        self.live().insert(id.clone());
        on_event(&JobEvent::Submitted { id: id.clone() });
        let mut last = String::new();
        let mut failing_since: Option<std::time::Instant> = None;
        loop {
            std::thread::sleep(self.poll);
            // With job ids given, squeue lists the job in any state while the controller
            // remembers it (MinJobAge); afterwards it says the id is invalid.
            let line = match query(
                "squeue",
                &[
                    "-h".into(),
                    "-j".into(),
                    id.clone(),
                    "-o".into(),
                    "%T %r".into(),
                ],
            ) {
                Ok(text) => {
                    failing_since = None;
                    text.trim().to_owned()
                }
                Err(e) => {
                    let since = *failing_since.get_or_insert_with(std::time::Instant::now);
                    if e.to_string().contains("Invalid job id") {
                        String::new()
                    } else if since.elapsed() < QUERY_PATIENCE {
                        continue;
                    } else {
                        self.live().remove(&id);
                        return Err(e);
                    }
                }
            };
            let (state, reason) = line.split_once(' ').unwrap_or((line.as_str(), ""));
            let state = state.to_owned();
            if state.is_empty() || ENDED.contains(&state.as_str()) {
                break;
            }
            if state == "PENDING" && HOPELESS.contains(&reason) {
                let _ = query("scancel", std::slice::from_ref(&id));
                self.live().remove(&id);
                return Ok(JobEnd {
                    id,
                    state,
                    exit_code: None,
                    reason: Some(reason.to_owned()),
                });
            }
            if state != last {
                on_event(&JobEvent::State {
                    id: id.clone(),
                    state: state.clone(),
                });
                last = state;
            }
        }
        self.live().remove(&id);
        let (state, exit_code) = query(
            "scontrol",
            &["show".into(), "job".into(), "-o".into(), id.clone()],
        )
        .map(|text| parse_scontrol(&text))
        .unwrap_or((None, None));
        Ok(JobEnd {
            id,
            state: state.unwrap_or_else(|| "UNKNOWN".into()),
            exit_code,
            reason: None,
        })
    }

    fn cancel_all(&self) -> Vec<String> {
        let ids: Vec<String> = self.live().iter().cloned().collect();
        if !ids.is_empty() {
            let _ = query("scancel", &ids);
        }
        ids
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::spec::Resources;
    use std::path::PathBuf;

    fn job() -> JobRequest {
        JobRequest {
            stage: "train@2".into(),
            argv: vec![
                "/opt/fly wheel".into(),
                "run-stage".into(),
                "it's.yaml".into(),
            ],
            env: vec![("FLYWHEEL_WRITER".into(), "host:1:2".into())],
            workdir: PathBuf::from("/work"),
            output: PathBuf::from("/work/runs/r/logs/train@2.job.log"),
            script: PathBuf::from("/work/runs/r/jobs/train@2.sh"),
            resources: Resources {
                cpus: Some(4),
                mem: Some("8G".into()),
                gpus: Some(1),
                time: Some("2:00:00".into()),
                partition: Some("gpu".into()),
                sbatch_args: vec!["--qos=normal".into()],
            },
        }
    }

    #[test]
    fn the_script_quotes_what_the_shell_would_split() {
        let text = script(&job());
        assert!(text.starts_with("#!/bin/sh\n"), "{text}");
        assert!(text.contains("export FLYWHEEL_WRITER=host:1:2\n"), "{text}");
        assert!(
            text.contains("exec '/opt/fly wheel' run-stage \"it's.yaml\"\n"),
            "{text}"
        );
    }

    #[test]
    fn resources_become_sbatch_flags() {
        let args = sbatch_args(&job());
        for flag in [
            "--parsable",
            "--job-name=flywheel-train@2",
            "--cpus-per-task=4",
            "--mem=8G",
            "--gres=gpu:1",
            "--time=2:00:00",
            "--partition=gpu",
            "--qos=normal",
        ] {
            assert!(
                args.iter().any(|a| a == flag),
                "{flag} missing from {args:?}"
            );
        }
        assert_eq!(
            args.last().map(String::as_str),
            Some("/work/runs/r/jobs/train@2.sh")
        );
        let bare = JobRequest {
            resources: Resources::default(),
            ..job()
        };
        assert!(
            !sbatch_args(&bare)
                .iter()
                .any(|a| a.starts_with("--gres") || a.starts_with("--mem"))
        );
    }

    #[test]
    fn scontrol_fields_are_read() {
        let text = "JobId=12 JobName=flywheel-x UserId=root(0) JobState=FAILED Reason=NonZeroExitCode Dependency=(null) ExitCode=1:0 RunTime=00:00:01";
        assert_eq!(
            parse_scontrol(text),
            (Some("FAILED".into()), Some("1:0".into()))
        );
        assert_eq!(parse_scontrol(""), (None, None));
    }
}
