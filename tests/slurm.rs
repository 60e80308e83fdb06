//! The Slurm executor against a real single-node Slurm (Debian's slurm-wlm and munge) that
//! `tests/slurm/start.sh` starts on this machine: the first test here runs it (installing
//! the packages when missing, which needs root) and every test fails if it cannot. No mock
//! stands in for sbatch, squeue, scontrol or scancel.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use serde_json::Value;

mod support;

const START: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/slurm/start.sh");
const SMOKE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/pipelines/smoke.yaml");

/// Starts Slurm once per test binary; panics with the script's output if it cannot.
fn slurm() {
    static UP: OnceLock<Result<(), String>> = OnceLock::new();
    let up = UP.get_or_init(|| {
        let out = Command::new("bash")
            .arg(START)
            .output()
            .map_err(|e| format!("cannot run {START}: {e}"))?;
        if out.status.success() {
            Ok(())
        } else {
            Err(format!(
                "{START} could not start Slurm ({}):\n{}{}",
                out.status,
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ))
        }
    });
    if let Err(e) = up {
        panic!("{e}");
    }
}

fn flywheel(dir: &Path, args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_flywheel"));
    cmd.args(args).current_dir(dir);
    cmd
}

fn run(dir: &Path, args: &[&str]) -> Output {
    flywheel(dir, args).output().expect("flywheel runs")
}

fn text(out: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn status(dir: &Path, store: &str) -> Value {
    let out = run(dir, &["status", "--json", "--store", store]);
    assert!(out.status.success(), "{}", text(&out));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The record of `stage` in the store's last run, once it satisfies `ready`.
fn wait_for(dir: &Path, store: &str, stage: &str, ready: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        if let Ok(out) = flywheel(dir, &["status", "--json", "--store", store]).output()
            && out.status.success()
            && let Ok(record) = serde_json::from_slice::<Value>(&out.stdout)
            && let Some(s) = record["stages"]
                .as_array()
                .and_then(|a| a.iter().find(|s| s["name"] == stage))
            && ready(s)
        {
            return s.clone();
        }
        assert!(Instant::now() < deadline, "stage `{stage}` never got ready");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn squeue_state(id: &str) -> String {
    let out = Command::new("squeue")
        .args(["-h", "-j", id, "-o", "%T"])
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout).trim().to_owned()
}

fn steps_pipeline(dir: &Path, steps: u32, sleep_ms: u32) -> PathBuf {
    let path = dir.join("p.yaml");
    std::fs::write(
        &path,
        format!(
            "name: s\nseed: 11\nexecutor:\n  kind: slurm\n  poll_s: 0.2\n  resources:\n    default: {{cpus: 1, mem: 200M, time: \"10\"}}\nstages:\n  train:\n    kind: steps\n    params: {{steps: {steps}, sleep_ms: {sleep_ms}, checkpoint_every: 5}}\n  after:\n    kind: concat\n    inputs: {{m: train.out}}\n"
        ),
    )
    .unwrap();
    path
}

#[test]
fn the_smoke_pipeline_on_slurm_gives_the_local_artifacts() {
    slurm();
    let dir = tempfile::tempdir().unwrap();
    let out = run(
        dir.path(),
        &[
            "run",
            SMOKE,
            "--store",
            "cluster",
            "--executor",
            "slurm",
            "-j",
            "4",
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let record = status(dir.path(), "cluster");
    for s in record["stages"].as_array().unwrap() {
        assert_eq!(s["state"], "done", "{s}");
        assert_eq!(s["job"]["executor"], "slurm", "{s}");
        assert_eq!(s["job"]["state"], "COMPLETED", "{s}");
        assert!(!s["job"]["id"].as_str().unwrap().is_empty(), "{s}");
    }
    let out = run(dir.path(), &["run", SMOKE, "--store", "local", "-q"]);
    assert!(out.status.success(), "{}", text(&out));
    let (cluster, local) = (
        support::committed(&dir.path().join("cluster")),
        support::committed(&dir.path().join("local")),
    );
    assert_eq!(cluster.len(), record["stages"].as_array().unwrap().len());
    assert_eq!(
        cluster, local,
        "the same stages give other artifacts on Slurm"
    );

    // Cached stages submit nothing.
    let out = run(
        dir.path(),
        &["run", SMOKE, "--store", "cluster", "--executor", "slurm"],
    );
    assert!(out.status.success(), "{}", text(&out));
    assert!(!text(&out).contains("submit "), "{}", text(&out));
}

#[test]
fn a_cancelled_job_fails_its_stage_and_the_next_run_resumes_it() {
    slurm();
    let dir = tempfile::tempdir().unwrap();
    steps_pipeline(dir.path(), 60, 100);
    let child = flywheel(dir.path(), &["run", "p.yaml", "--store", "s"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Cancel the job once it has checkpointed (every 5 steps of 0.1 s).
    let running = wait_for(dir.path(), "s", "train", |s| s["job"]["state"] == "RUNNING");
    let id = running["job"]["id"].as_str().unwrap().to_owned();
    let checkpointed = || {
        std::fs::read_dir(dir.path().join("s/train")).is_ok_and(|entries| {
            entries.flatten().any(|e| {
                e.file_name().to_string_lossy().starts_with(".ckpt-")
                    && std::fs::read_dir(e.path()).is_ok_and(|mut d| d.next().is_some())
            })
        })
    };
    let deadline = Instant::now() + Duration::from_secs(60);
    while !checkpointed() {
        assert!(Instant::now() < deadline, "no checkpoint appeared");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(600));
    assert!(Command::new("scancel").arg(&id).status().unwrap().success());
    let out = child.wait_with_output().unwrap();
    let said = text(&out);
    assert_eq!(out.status.code(), Some(1), "{said}");
    assert!(
        said.contains(&format!("slurm job {id} ended CANCELLED")),
        "{said}"
    );
    assert!(said.contains("without committing the artifact"), "{said}");
    let record = status(dir.path(), "s");
    assert_eq!(record["stages"][0]["state"], "failed");
    assert_eq!(record["stages"][1]["state"], "skipped");

    let out = run(dir.path(), &["run", "p.yaml", "--store", "s"]);
    assert!(out.status.success(), "{}", text(&out));
    let record = status(dir.path(), "s");
    let log = dir
        .path()
        .join(record["stages"][0]["log"].as_str().unwrap());
    let log = std::fs::read_to_string(log).unwrap();
    assert!(log.contains("resuming from step"), "log: {log}");

    // The resumed artifact is the uninterrupted one, computed here in this process.
    let out = run(
        dir.path(),
        &["run", "p.yaml", "--store", "l", "--executor", "local", "-q"],
    );
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(
        support::committed(&dir.path().join("s")),
        support::committed(&dir.path().join("l"))
    );
}

/// The run id in the manifest of `stage`'s one committed artifact.
fn committed_by(store: &Path, stage: &str) -> String {
    let mut ids = Vec::new();
    for artifact in std::fs::read_dir(store.join(stage)).unwrap().flatten() {
        if let Ok(bytes) = std::fs::read(artifact.path().join("manifest.json")) {
            let m: Value = serde_json::from_slice(&bytes).unwrap();
            ids.push(m["run_id"].as_str().unwrap().to_owned());
        }
    }
    assert_eq!(ids.len(), 1, "{stage}: {ids:?}");
    ids.remove(0)
}

#[test]
fn a_forced_stage_is_recomputed_in_its_job() {
    slurm();
    let dir = tempfile::tempdir().unwrap();
    steps_pipeline(dir.path(), 3, 0);
    let out = run(dir.path(), &["run", "p.yaml", "--store", "s"]);
    assert!(out.status.success(), "{}", text(&out));
    let store = dir.path().join("s");
    let (first, before) = (committed_by(&store, "train"), support::committed(&store));

    let out = run(
        dir.path(),
        &["run", "p.yaml", "--store", "s", "--force", "train"],
    );
    let said = text(&out);
    assert!(out.status.success(), "{said}");
    let record = status(dir.path(), "s");
    let train = &record["stages"][0];
    assert_eq!(train["state"], "done", "{train}");
    assert_eq!(train["job"]["state"], "COMPLETED", "{train}");
    // The job computed the artifact again (a job that found the old one cached would leave
    // the first run's id in its manifest), and the same bytes came out.
    let again = committed_by(&store, "train");
    assert_ne!(again, first, "{said}");
    assert_eq!(again, record["run_id"].as_str().unwrap());
    assert_eq!(support::committed(&store), before);
    // What depends on it is cached: its input did not change.
    assert_eq!(committed_by(&store, "after"), first);
    assert_eq!(
        record["stages"][1]["state"], "cached",
        "{}",
        record["stages"][1]
    );
}

#[test]
fn sigterm_of_the_run_cancels_its_jobs() {
    slurm();
    let dir = tempfile::tempdir().unwrap();
    steps_pipeline(dir.path(), 600, 100);
    let child = flywheel(dir.path(), &["run", "p.yaml", "--store", "s"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let running = wait_for(dir.path(), "s", "train", |s| s["job"]["state"] == "RUNNING");
    let id = running["job"]["id"].as_str().unwrap().to_owned();
    // SAFETY: kill(2) on our own child's pid.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    let out = child.wait_with_output().unwrap();
    let said = text(&out);
    assert_eq!(out.status.code(), Some(143), "{said}");
    assert!(
        said.contains(&format!("cancelled 1 slurm job(s) {id}")),
        "{said}"
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let state = squeue_state(&id);
        if state.is_empty() || state == "CANCELLED" {
            break;
        }
        assert!(Instant::now() < deadline, "job {id} still {state}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn a_job_that_would_never_start_fails_its_stage_with_slurm_s_reason() {
    slurm();
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("p.yaml"),
        "name: big\nexecutor: {kind: slurm}\nstages:\n  a:\n    kind: echo\n    params: {text: hi}\n    resources: {cpus: 4096}\n",
    )
    .unwrap();
    let out = run(dir.path(), &["run", "p.yaml", "--store", "s"]);
    let said = text(&out);
    assert_eq!(out.status.code(), Some(1), "{said}");
    assert!(said.contains("stage `a` failed: slurm job"), "{said}");
    assert!(
        said.contains("would never start: slurm holds it PENDING (PartitionConfig)"),
        "{said}"
    );
}

#[test]
fn bad_executor_settings_are_refused_at_their_line() {
    let dir = tempfile::tempdir().unwrap();
    for (yaml, wanted) in [
        (
            "name: x\nexecutor: {kind: slurm, resources: {train_world: {cpus: 2}}}\nstages:\n  a: {kind: echo, params: {text: hi}}\n",
            "p.yaml:2:37: executor.resources: unknown stage kind `train_world`",
        ),
        (
            "name: x\nstages:\n  a:\n    kind: echo\n    params: {text: hi}\n    resources: {mem: lots}\n",
            "p.yaml:6:16: resources: `mem: lots` is not a size",
        ),
        (
            "name: x\nstages:\n  a:\n    kind: echo\n    executor: kubernetes\n",
            "p.yaml:5:15: unknown variant `kubernetes`",
        ),
    ] {
        std::fs::write(dir.path().join("p.yaml"), yaml).unwrap();
        let out = run(dir.path(), &["run", "p.yaml", "--store", "s"]);
        let said = text(&out);
        assert_eq!(out.status.code(), Some(2), "{said}");
        assert!(said.contains(wanted), "wanted {wanted:?} in {said}");
    }
}
