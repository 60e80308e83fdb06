//! The orchestrator as users meet it: the real `flywheel` binary on pipelines in a temp dir.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

struct Project {
    dir: tempfile::TempDir,
}

impl Project {
    fn new() -> Project {
        Project {
            dir: tempfile::tempdir().expect("temp dir"),
        }
    }

    fn path(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }

    fn write(&self, rel: &str, text: &str) -> PathBuf {
        let path = self.path(rel);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, text).unwrap();
        path
    }

    fn cmd(&self, args: &[&str]) -> Command {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_flywheel"));
        cmd.args(args).current_dir(self.dir.path());
        cmd
    }

    /// Starts the binary in the background with its output discarded.
    fn spawn_quiet(&self, args: &[&str]) -> std::process::Child {
        self.cmd(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    }

    fn run(&self, args: &[&str]) -> Output {
        self.cmd(args).output().expect("flywheel runs")
    }

    fn ok(&self, args: &[&str]) -> String {
        let out = self.run(args);
        assert!(
            out.status.success(),
            "flywheel {args:?} failed:\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// `status --json`, as name -> state.
    fn states(&self) -> Vec<(String, String)> {
        let json: Value = serde_json::from_str(&self.ok(&["status", "--json"])).unwrap();
        json["stages"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| {
                (
                    s["name"].as_str().unwrap().to_owned(),
                    s["state"].as_str().unwrap().to_owned(),
                )
            })
            .collect()
    }

    fn state_of(&self, stage: &str) -> String {
        self.states()
            .into_iter()
            .find(|(n, _)| n == stage)
            .map(|(_, s)| s)
            .unwrap_or_else(|| panic!("no stage {stage}"))
    }

    /// A path field (`artifact`, `log`) of `stage` in the last run's `status --json`.
    fn status_path(&self, stage: &str, field: &str) -> PathBuf {
        let json: Value = serde_json::from_str(&self.ok(&["status", "--json"])).unwrap();
        let s = json["stages"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == stage)
            .unwrap();
        self.dir.path().join(s[field].as_str().unwrap())
    }

    fn artifact_of(&self, stage: &str) -> PathBuf {
        self.status_path(stage, "artifact")
    }
}

const CHAIN: &str = r#"
name: chain
seed: 3
stages:
  a:
    kind: echo
    params: {text: "alpha"}
  b:
    kind: command
    inputs: {src: a.out}
    params:
      run: "tr a-z A-Z < {inputs.src} > {outputs.up}; printf ' {params.tag}' >> {outputs.up}"
      outputs: [up]
      tag: one
  c:
    kind: concat
    inputs: {x: b.up, y: a.out}
  d:
    kind: echo
    params: {text: "independent"}
"#;

fn assert_states(p: &Project, expected: &[(&str, &str)]) {
    let states = p.states();
    for (name, state) in expected {
        let got = states
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, s)| s.as_str());
        assert_eq!(got, Some(*state), "stage {name}: {states:?}");
    }
}

#[test]
fn shell_completions_name_every_command() {
    let p = Project::new();
    for shell in ["bash", "zsh", "fish"] {
        let script = p.ok(&["completions", shell]);
        for command in ["run", "ingest", "export", "gc", "completions"] {
            assert!(script.contains(command), "{shell}: no `{command}`");
        }
    }
    let out = p.run(&["completions", "tcsh"]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "an unknown shell is a usage error"
    );
}

#[test]
fn a_second_run_recomputes_nothing() {
    let p = Project::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml"]);
    assert_states(
        &p,
        &[("a", "done"), ("b", "done"), ("c", "done"), ("d", "done")],
    );
    let c = std::fs::read_to_string(p.artifact_of("c").join("out")).unwrap();
    assert_eq!(c, "ALPHA one\nalpha");
    p.ok(&["run", "p.yaml"]);
    assert_states(
        &p,
        &[
            ("a", "cached"),
            ("b", "cached"),
            ("c", "cached"),
            ("d", "cached"),
        ],
    );
    let plan = p.ok(&["plan", "p.yaml"]);
    assert_eq!(plan.matches("cached").count(), 4, "{plan}");
}

#[test]
fn json_results_go_to_stdout_and_events_to_stderr() {
    let p = Project::new();
    p.write("pipelines/p.yaml", CHAIN);
    let out = p.run(&["run", "pipelines/p.yaml", "--json"]);
    assert!(out.status.success());
    // stdout is the run record and nothing else; the events went to stderr.
    let record: Value = serde_json::from_slice(&out.stdout).expect("stdout is one JSON value");
    assert_eq!(record["state"], "ok");
    let done: Vec<&str> = record["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["state"].as_str().unwrap())
        .collect();
    assert_eq!(done, ["done"; 4]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("4 done, 0 cached"), "{stderr}");
    let kinds: Value = serde_json::from_str(&p.ok(&["kinds", "--json"])).unwrap();
    assert!(
        kinds
            .as_array()
            .unwrap()
            .iter()
            .any(|k| k["kind"] == "command" && k["version"].is_u64()),
        "{kinds}"
    );
    p.ok(&["run", "pipelines/p.yaml", "--set", "d.params.text=other"]);
    p.ok(&["run", "pipelines/p.yaml"]);
    let gc: Value = serde_json::from_str(&p.ok(&["gc", "--dry-run", "--json"])).unwrap();
    assert_eq!(
        (gc["artifacts"].as_u64(), gc["dry_run"].as_bool()),
        (Some(1), Some(true))
    );
    assert!(
        gc["paths"][0].as_str().unwrap().contains("artifacts/d/"),
        "{gc}"
    );
}

#[test]
fn a_param_change_reruns_only_the_affected_sub_dag_and_explain_says_why() {
    let p = Project::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml"]);
    let plan = p.ok(&["run", "p.yaml", "--dry-run", "--set", "b.params.tag=two"]);
    assert!(plan.contains("params.tag: \"one\" -> \"two\""), "{plan}");
    let explain = p.ok(&["explain", "p.yaml", "b", "--set", "b.params.tag=two"]);
    assert!(
        explain.contains("b: stale") && explain.contains("params.tag: \"one\" -> \"two\""),
        "{explain}"
    );
    p.ok(&["run", "p.yaml", "--set", "b.params.tag=two"]);
    assert_states(
        &p,
        &[
            ("a", "cached"),
            ("b", "done"),
            ("c", "done"),
            ("d", "cached"),
        ],
    );
    // explain without a pipeline uses the last run's pipeline and overrides.
    let explain = p.ok(&["explain", "c"]);
    assert!(explain.contains("c: cached"), "{explain}");
    // Back to the original value: everything is still in the cache.
    p.ok(&["run", "p.yaml"]);
    assert_states(
        &p,
        &[
            ("a", "cached"),
            ("b", "cached"),
            ("c", "cached"),
            ("d", "cached"),
        ],
    );
}

#[test]
fn a_parent_that_reruns_to_the_same_bytes_leaves_children_cached() {
    let p = Project::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml"]);
    p.ok(&["run", "p.yaml", "--force", "a"]);
    assert_states(&p, &[("a", "done"), ("b", "cached"), ("c", "cached")]);
    p.ok(&["run", "p.yaml", "--from", "b"]);
    assert_states(
        &p,
        &[
            ("a", "cached"),
            ("b", "done"),
            ("c", "done"),
            ("d", "cached"),
        ],
    );
    p.ok(&["run", "p.yaml", "--only", "d", "--force", "d"]);
    assert_states(&p, &[("a", "skipped"), ("d", "done")]);
}

#[test]
fn only_needs_its_upstream_cached() {
    let p = Project::new();
    p.write("p.yaml", CHAIN);
    let out = p.run(&["run", "p.yaml", "--only", "c"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("run without --only first"));
    let out = p.run(&["run", "p.yaml", "--only", "nope"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn spec_errors_name_file_line_column_and_exit_2() {
    let p = Project::new();
    let cases = [
        (
            "cycle.yaml",
            "name: x\nstages:\n  a:\n    kind: concat\n    inputs: {i: c.out}\n  b:\n    kind: concat\n    inputs: {i: a.out}\n  c:\n    kind: concat\n    inputs: {i: b.out}\n",
            "cycle.yaml:3:3: the stages form a cycle: a -> b -> c -> a",
        ),
        (
            "dangling.yaml",
            "name: x\nstages:\n  a:\n    kind: concat\n    inputs:\n      i: ghost.out\n",
            "dangling.yaml:6:10: stage `a`: input `i` refers to stage `ghost`",
        ),
        (
            "unknown.yaml",
            "name: x\nstages:\n  a:\n    kind: echo\n    parms: {text: hi}\n",
            "unknown.yaml:5:5: unknown field `parms`",
        ),
        (
            "type.yaml",
            "name: x\nstages:\n  a:\n    kind: echo\n    params:\n      text: hi\n      repeat: lots\n",
            "type.yaml:7:15: stage `a` (kind `echo`): bad params at `repeat`: invalid type: string \"lots\", expected u64",
        ),
        (
            "ema.yaml",
            "name: x\nstages:\n  d:\n    kind: collect\n    params: {task: push, behaviours: [{policy: random, episodes: 1}]}\n  w:\n    kind: train_world_model\n    inputs: {data: d.data}\n    params: {steps: 2, ema_decay: 1.0}\n",
            "ema.yaml:9:35: stage `w` (kind `train_world_model`): bad params at `ema_decay`: ema_decay must be in [0, 1), not 1",
        ),
        (
            "kind.yaml",
            "name: x\nstages:\n  a:\n    kind: eccho\n",
            "kind.yaml:4:11: stage `a`: unknown kind `eccho`",
        ),
        (
            "rounds.yaml",
            "name: x\nstages:\n  a: {kind: echo, params: {text: hi}}\nrounds:\n  count: 2\n  stages: [b]\n",
            "rounds.yaml:6:12: rounds.stages names no stage `b`",
        ),
        (
            "skip.yaml",
            "name: x\nstages:\n  a: {kind: echo, params: {text: hi}}\n  b:\n    kind: concat\n    inputs: {i: a.out}\nrounds:\n  count: 2\n  stages: [b]\n  skip_in_last: [a]\n",
            "skip.yaml:10:18: rounds.skip_in_last: `a` is not one of rounds.stages",
        ),
        (
            "skipped.yaml",
            "name: x\nstages:\n  a: {kind: echo, params: {text: hi}}\n  b:\n    kind: concat\n    inputs: {i: a.out}\n  c:\n    kind: concat\n    inputs: {i: b.out}\nrounds:\n  count: 2\n  stages: [b]\n  skip_in_last: [b]\n",
            "skipped.yaml:9:17: stage `c`: `b.out` reads round 2 of `b`, which rounds.skip_in_last does not run",
        ),
    ];
    for (file, text, expected) in cases {
        p.write(file, text);
        let out = p.run(&["run", file]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{file}: {stderr}");
        assert!(
            stderr.contains(expected),
            "{file}: expected `{expected}` in:\n{stderr}"
        );
    }
    // A bad value given by `--set` is reported where the value it replaced was written, not
    // at its own position inside the override's text.
    let out = p.run(&[
        "run",
        "ema.yaml",
        "--set",
        "d.params.behaviours=[{policy: random, episodes: lots}]",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("ema.yaml:5:38: stage `d` (kind `collect`): bad params at `behaviours[0]`"),
        "{stderr}"
    );
    let out = p.run(&["run", "cycle.yaml", "--set", "nope"]);
    assert_eq!(out.status.code(), Some(2));
    let out = p.run(&["run", "missing.yaml"]);
    assert_eq!(out.status.code(), Some(2));
    // Values of the right type that no stage can use: refused before anything runs, with the
    // field named (they used to panic, hang or train on until a loss diverged).
    for (set, expected) in [
        ("w.params.lr=-1", "lr must be a positive number, not -1"),
        (
            "w.params.micro_batches=0",
            "bad params at `micro_batches`: invalid value: integer `0`, expected a nonzero",
        ),
        (
            "d.params.behaviours=[{policy: noisy, std: -1, episodes: 1}]",
            "std must be a number >= 0, not -1",
        ),
    ] {
        let out = p.run(&[
            "run",
            "ema.yaml",
            "--set",
            "w.params.ema_decay=0.9",
            "--set",
            set,
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{set}: {stderr}");
        assert!(stderr.contains(expected), "{set}: {stderr}");
    }
    p.write(
        "huge.yaml",
        "name: x\nstages:\n  a: {kind: echo, params: {text: hi, repeat: 18446744073709551615}}\n  s: {kind: steps, params: {steps: 1, sleep_ms: 18446744073709551615}}\n",
    );
    let out = p.run(&["run", "huge.yaml"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("repeat:") && !stderr.contains("panicked"),
        "{stderr}"
    );
    let out = p.run(&["run", "huge.yaml", "--set", "a.params.repeat=1"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("sleep_ms:"), "{stderr}");
    let out = p.run(&["run", "cycle.yaml", "--jobs", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        !p.path("artifacts/a").exists(),
        "a refused run computed something"
    );
}

#[test]
fn a_failing_stage_exits_1_skips_its_dependents_and_leaves_no_artifact() {
    let p = Project::new();
    p.write(
        "p.yaml",
        "name: f\nstages:\n  bad:\n    kind: command\n    params:\n      run: \"echo half > {outputs.o}; echo boom >&2; exit 3\"\n      outputs: [o]\n  after:\n    kind: concat\n    inputs: {x: bad.o}\n  fine:\n    kind: echo\n    params: {text: ok}\n",
    );
    let out = p.run(&["run", "p.yaml"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("exited with exit status: 3") && stderr.contains("boom"),
        "{stderr}"
    );
    assert_states(
        &p,
        &[("bad", "failed"), ("after", "skipped"), ("fine", "done")],
    );
    let bad_dir = p.path("artifacts/bad");
    let visible: Vec<_> = std::fs::read_dir(&bad_dir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
                .collect()
        })
        .unwrap_or_default();
    assert!(visible.is_empty(), "{visible:?}");
}

fn steps_pipeline(p: &Project) {
    p.write(
        "p.yaml",
        "name: s\nseed: 11\nstages:\n  train:\n    kind: steps\n    params: {steps: 60, sleep_ms: 25, checkpoint_every: 5}\n  after:\n    kind: concat\n    inputs: {m: train.out}\n",
    );
}

/// Polls until stage `stage` has written checkpoint file `file`; returns its path.
fn wait_for_checkpoint(p: &Project, stage: &str, file: &str) -> PathBuf {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let found = std::fs::read_dir(p.path(&format!("artifacts/{stage}")))
            .ok()
            .and_then(|d| {
                d.filter_map(|e| e.ok())
                    .find(|e| e.file_name().to_string_lossy().starts_with(".ckpt-"))
            })
            .map(|e| e.path().join(file));
        if let Some(path) = found.filter(|p| p.exists()) {
            return path;
        }
        assert!(
            Instant::now() < deadline,
            "no checkpoint of `{stage}` appeared"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn a_stage_killed_mid_run_leaves_no_artifact_and_resumes_from_its_checkpoint() {
    let p = Project::new();
    steps_pipeline(&p);
    let mut child = p.spawn_quiet(&["run", "p.yaml"]);
    // Wait for a checkpoint, then SIGKILL mid-stage.
    let ckpt = wait_for_checkpoint(&p, "train", "state.json");
    std::thread::sleep(Duration::from_millis(150));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(ckpt.exists());
    let visible: Vec<String> = std::fs::read_dir(p.path("artifacts/train"))
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.'))
        .collect();
    assert!(
        visible.is_empty(),
        "a partial artifact is visible: {visible:?}"
    );
    assert_eq!(p.state_of("train"), "failed"); // the dead run reads as interrupted

    let out = p.run(&["run", "p.yaml"]);
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("taking over the lock"), "{stderr}");
    let status: Value = serde_json::from_str(&p.ok(&["status", "--json"])).unwrap();
    let log =
        std::fs::read_to_string(p.path(status["stages"][0]["log"].as_str().unwrap())).unwrap();
    assert!(log.contains("resuming from step"), "log: {log}");
    assert_states(&p, &[("train", "done"), ("after", "done")]);
    let resumed = std::fs::read_to_string(p.artifact_of("train").join("out")).unwrap();

    // The same pipeline uninterrupted in another store gives the same bytes.
    let q = Project::new();
    q.write(
        "p.yaml",
        "name: s\nseed: 11\nstages:\n  train:\n    kind: steps\n    params: {steps: 60, sleep_ms: 0, checkpoint_every: 5}\n",
    );
    q.ok(&["run", "p.yaml"]);
    // sleep_ms is a parameter, so compare values, not fingerprints.
    assert_eq!(
        resumed,
        std::fs::read_to_string(q.artifact_of("train").join("out")).unwrap()
    );
    // And the checkpoint is gone once the artifact is committed.
    assert!(!ckpt.exists());
}

#[test]
fn a_corrupted_artifact_is_detected_and_recomputed() {
    let p = Project::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml"]);
    let b = p.artifact_of("b");
    std::fs::write(b.join("up"), "tampered").unwrap();
    let plan = p.ok(&["plan", "p.yaml"]);
    assert!(plan.contains("corrupt"), "{plan}");
    let out = p.run(&["run", "p.yaml"]);
    assert!(out.status.success());
    // Said once, though the run looks before and after taking the artifact's lock.
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        stderr.matches("is corrupt and will be recomputed").count(),
        1,
        "{stderr}"
    );
    assert_states(&p, &[("a", "cached"), ("b", "done"), ("c", "cached")]);
    assert_eq!(std::fs::read_to_string(b.join("up")).unwrap(), "ALPHA one");
    // A file dropped into an artifact is damage too.
    std::fs::write(b.join("extra"), "x").unwrap();
    let plan = p.ok(&["plan", "p.yaml"]);
    assert!(plan.contains("corrupt") && plan.contains("extra"), "{plan}");
    p.ok(&["run", "p.yaml"]);
    assert!(!b.join("extra").exists());
}

#[test]
fn two_concurrent_runs_on_one_store_stay_correct() {
    let p = Project::new();
    p.write(
        "p.yaml",
        "name: c\nstages:\n  slow:\n    kind: steps\n    params: {steps: 30, sleep_ms: 20}\n  a:\n    kind: command\n    inputs: {m: slow.out}\n    params:\n      run: \"cp {inputs.m} {outputs.o}\"\n      outputs: [o]\n",
    );
    let spawn = || {
        p.cmd(&["run", "p.yaml"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (x, y) = (spawn(), spawn());
    let (x, y) = (x.wait_with_output().unwrap(), y.wait_with_output().unwrap());
    assert!(x.status.success() && y.status.success());
    // Each stage computed once in all; the other run took it from the cache.
    // (Events go to stderr.)
    let both = format!(
        "{}{}",
        String::from_utf8_lossy(&x.stderr),
        String::from_utf8_lossy(&y.stderr)
    );
    assert_eq!(both.matches("done    slow").count(), 1, "{both}");
    assert_eq!(both.matches("done    a").count(), 1, "{both}");
    p.ok(&["run", "p.yaml"]);
    assert_states(&p, &[("slow", "cached"), ("a", "cached")]);
}

/// `flywheel plan --json` of a pipeline: its unrolled stages in order, and each one's parents.
struct Plan(Vec<Value>);

impl Plan {
    fn of(p: &Project, file: &str) -> Plan {
        let plan: Value = serde_json::from_str(&p.ok(&["plan", file, "--json"])).unwrap();
        Plan(plan.as_array().unwrap().clone())
    }

    fn names(&self) -> Vec<&str> {
        self.0.iter().map(|e| e["name"].as_str().unwrap()).collect()
    }

    fn parents(&self, name: &str) -> Vec<&str> {
        let entry = self.0.iter().find(|e| e["name"] == name).unwrap();
        entry["parents"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect()
    }
}

#[test]
fn rounds_unroll_into_a_plain_dag_with_the_carry_wired() {
    let p = Project::new();
    p.write(
        "p.yaml",
        "name: r\nstages:\n  data: {kind: echo, params: {text: d0}}\n  train:\n    kind: concat\n    inputs: {d: data.out}\n  fold:\n    kind: concat\n    inputs: {d: data.out, m: train.out}\n  report:\n    kind: concat\n    inputs: {last: fold.out, first: fold@1.out}\nrounds:\n  count: 3\n  stages: [train, fold]\n  carry: {data.out: fold.out}\n",
    );
    let plan = Plan::of(&p, "p.yaml");
    assert_eq!(
        plan.names(),
        [
            "data", "train@1", "fold@1", "train@2", "fold@2", "train@3", "fold@3", "report"
        ]
    );
    assert_eq!(plan.parents("train@1"), ["data"]);
    assert_eq!(plan.parents("fold@1"), ["data", "train@1"]);
    assert_eq!(plan.parents("train@2"), ["fold@1"]);
    assert_eq!(plan.parents("fold@3"), ["fold@2", "train@3"]);
    assert_eq!(plan.parents("report"), ["fold@1", "fold@3"]);
    p.ok(&["run", "p.yaml"]);
    let report = std::fs::read_to_string(p.artifact_of("report").join("out")).unwrap();
    // first = fold@1 = d0 + train@1(d0); last grows each round.
    assert!(report.starts_with("d0\nd0\n"), "{report}");
    assert_eq!(report.matches("d0").count(), 2 + 8, "{report}");
}

#[test]
fn the_last_round_skips_the_stages_that_only_prepare_a_next_round() {
    let p = Project::new();
    p.write(
        "p.yaml",
        "name: r\nstages:\n  data: {kind: echo, params: {text: d0}}\n  train:\n    kind: concat\n    inputs: {d: data.out}\n  fold:\n    kind: concat\n    inputs: {d: data.out, m: train.out}\n  report:\n    kind: concat\n    inputs: {last: train.out, second: fold@2.out}\nrounds:\n  count: 3\n  stages: [train, fold]\n  carry: {data.out: fold.out}\n  skip_in_last: [fold]\n",
    );
    let plan = Plan::of(&p, "p.yaml");
    assert_eq!(
        plan.names(),
        [
            "data", "train@1", "fold@1", "train@2", "fold@2", "train@3", "report"
        ]
    );
    assert_eq!(plan.parents("train@3"), ["fold@2"]);
    assert_eq!(plan.parents("report"), ["train@3", "fold@2"]);
    p.ok(&["run", "p.yaml"]);
    assert!(p.artifact_of("report").join("out").exists());
}

#[test]
fn a_damaged_run_record_is_named_not_taken_for_no_run() {
    let p = Project::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml"]);
    let runs: Vec<PathBuf> = std::fs::read_dir(p.path("artifacts/runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    let run = runs[0].file_name().unwrap().to_string_lossy().into_owned();
    std::fs::write(runs[0].join("state.json"), "{not json").unwrap();
    for args in [&["status"][..], &["report"], &["gc", "p.yaml", "--dry-run"]] {
        let out = p.run(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(
            stderr.contains("a damaged run record")
                && stderr.contains(&format!("{run}/state.json")),
            "{args:?}: {stderr}"
        );
    }
}

#[test]
fn status_json_lists_every_stage_with_its_artifact() {
    let p = Project::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml", "--quiet"]);
    let json: Value = serde_json::from_str(&p.ok(&["status", "--json"])).unwrap();
    assert_eq!(json["state"], "ok");
    for s in json["stages"].as_array().unwrap() {
        let artifact = p.dir.path().join(s["artifact"].as_str().unwrap());
        assert!(artifact.join("manifest.json").exists());
        let manifest: Value =
            serde_json::from_str(&std::fs::read_to_string(artifact.join("manifest.json")).unwrap())
                .unwrap();
        assert_eq!(manifest["fingerprint"], s["fingerprint"]);
        for key in [
            "outputs",
            "parents",
            "params",
            "duration_s",
            "host",
            "flywheel_version",
            "fingerprint_parts",
        ] {
            assert!(manifest.get(key).is_some(), "manifest lacks {key}");
        }
    }
}

#[test]
fn status_checks_the_store_as_it_is_now() {
    let p = Project::new();
    p.write("p.yaml", CHAIN);
    p.ok(&["run", "p.yaml"]);
    // A copied store shows its own paths, not the original's.
    let copy = p.path("copy");
    let status = Command::new("cp")
        .args(["-r", "artifacts", copy.to_str().unwrap()])
        .current_dir(p.path(""))
        .status()
        .unwrap();
    assert!(status.success());
    let json: Value =
        serde_json::from_str(&p.ok(&["status", "--json", "--store", copy.to_str().unwrap()]))
            .unwrap();
    for s in json["stages"].as_array().unwrap() {
        let artifact = s["artifact"].as_str().unwrap();
        assert!(artifact.starts_with(copy.to_str().unwrap()), "{artifact}");
        assert!(s.get("problem").is_none(), "{s}");
    }
    // A damaged and a removed artifact are reported, not replayed as done.
    let a = p.artifact_of("a");
    std::fs::write(a.join("out"), "tampered").unwrap();
    std::fs::remove_dir_all(p.artifact_of("b")).unwrap();
    let out = p.ok(&["status"]);
    assert!(
        out.contains("artifact damaged") && out.contains("out"),
        "{out}"
    );
    assert!(out.contains("artifact missing"), "{out}");
    assert!(
        out.contains("2 artifacts of this run are missing or damaged"),
        "{out}"
    );
}

#[test]
fn gc_removes_what_no_pipeline_uses() {
    let p = Project::new();
    p.write("pipelines/p.yaml", CHAIN);
    p.ok(&["run", "pipelines/p.yaml"]);
    p.ok(&["run", "pipelines/p.yaml", "--set", "d.params.text=other"]);
    p.ok(&["run", "pipelines/p.yaml"]);
    let out = p.ok(&["gc", "--dry-run"]);
    assert!(out.contains("would remove 1 artifacts"), "{out}");
    let locks = || {
        std::fs::read_dir(p.path("artifacts/.locks"))
            .unwrap()
            .count()
    };
    assert!(locks() > 0);
    let out = p.ok(&["gc"]);
    assert!(out.contains("removed 1 artifacts"), "{out}");
    assert_eq!(locks(), 0, "released locks are pruned");
    let runs = || std::fs::read_dir(p.path("artifacts/runs")).unwrap().count();
    assert_eq!(runs(), 3);
    let out = p.ok(&["gc", "--keep-runs", "1"]);
    assert!(out.contains("removed 0 artifacts"), "{out}");
    assert_eq!(runs(), 1, "old run records go: {out}");
    p.ok(&["run", "pipelines/p.yaml"]);
    assert_states(
        &p,
        &[
            ("a", "cached"),
            ("b", "cached"),
            ("c", "cached"),
            ("d", "cached"),
        ],
    );
}

#[test]
fn gc_deletes_nothing_outside_a_store_and_follows_no_link() {
    let p = Project::new();
    p.write("pipelines/p.yaml", CHAIN);
    // A directory flywheel did not make: gc refuses it whole, exit 2, every file kept.
    p.write("notes/docs/a", "x");
    p.write("notes/src/b/c", "y");
    let out = p.run(&["gc", "pipelines/p.yaml", "--store", "notes"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("not a flywheel store"), "{stderr}");
    assert!(p.path("notes/docs/a").exists() && p.path("notes/src/b/c").exists());
    // `run` will not write into it either, nor `status` create a mistyped store.
    let out = p.run(&["run", "pipelines/p.yaml", "--store", "notes"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let out = p.run(&["status", "--store", "typo"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(!p.path("typo").exists());

    // In a real store, a stage directory that links elsewhere and a look-alike directory
    // without a manifest are left alone.
    p.ok(&["run", "pipelines/p.yaml"]);
    p.write("outside/keep/manifest.json", "{}");
    p.write("outside/keep/data", "precious");
    std::os::unix::fs::symlink(p.path("outside"), p.path("artifacts/linked")).unwrap();
    p.write("artifacts/a/not-an-artifact/data", "mine");
    let out = p.ok(&["gc", "pipelines/p.yaml"]);
    assert!(out.contains("removed 0 artifacts"), "{out}");
    assert!(p.path("outside/keep/data").exists());
    assert!(p.path("artifacts/a/not-an-artifact/data").exists());
}

#[test]
fn gc_waits_for_no_run_and_removes_nothing_a_live_run_uses() {
    let p = Project::new();
    steps_pipeline(&p);
    p.ok(&["run", "p.yaml", "--set", "train.params.steps=2"]);
    // 200 steps of 25 ms: seconds of margin for gc to meet the run alive.
    let mut child = p.spawn_quiet(&["run", "p.yaml", "--set", "train.params.steps=200"]);
    wait_for_checkpoint(&p, "train", "state.json");
    // The live run's checkpoint and the other run's artifacts are not in p.yaml's plan, but
    // the run holds the store: gc refuses, exit 1.
    let out = p.run(&["gc", "p.yaml"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("in use by a running"),
        "{out:?}"
    );
    assert!(child.wait().unwrap().success());
    let out = p.ok(&["gc", "p.yaml"]);
    assert!(out.contains("removed 2 artifacts"), "{out}");
}

#[test]
fn command_parameters_reach_the_shell_as_one_word() {
    let p = Project::new();
    p.write(
        "p.yaml",
        "name: q\nstages:\n  a:\n    kind: command\n    params:\n      run: \"echo {params.m} > {outputs.o}; echo $FLYWHEEL_PARAM_M >> {outputs.o}\"\n      outputs: [o]\n      m: plain\n",
    );
    for payload in [
        "x; touch pwned",
        "$(touch pwned)",
        "`touch pwned`",
        "a'b\"c && touch pwned",
    ] {
        p.ok(&["run", "p.yaml", "--set", &format!("a.params.m={payload:?}")]);
        assert!(!p.path("pwned").exists(), "{payload} ran as shell code");
        let o = std::fs::read_to_string(p.artifact_of("a").join("o")).unwrap();
        assert_eq!(o, format!("{payload}\n{payload}\n"));
    }
}

#[test]
fn an_artifact_holds_its_declared_outputs_only() {
    let p = Project::new();
    // `{outputs.o}.tmp` lands beside the output, in the staging directory.
    p.write(
        "p.yaml",
        "name: x\nstages:\n  a:\n    kind: command\n    params:\n      run: \"echo x > {outputs.o}.tmp; echo y > {outputs.o}\"\n      outputs: [o]\n",
    );
    let out = p.run(&["run", "p.yaml"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("which is not one of its outputs"),
        "{stderr}"
    );
    assert!(
        !p.path("artifacts/a")
            .read_dir()
            .unwrap()
            .any(|e| { !e.unwrap().file_name().to_string_lossy().starts_with('.') })
    );
}

#[test]
fn a_killed_command_leaves_no_writer_behind() {
    let p = Project::new();
    // Appends lines 0..39 to its checkpoint from a background child of `sh`, resuming where
    // the file ends; a writer left over from a killed run would add lines of its own.
    p.write(
        "p.yaml",
        concat!(
            "name: w\nstages:\n  a:\n    kind: command\n    params:\n      outputs: [o]\n",
            "      run: \"f={checkpoint}/lines; (n=$(cat $f 2>/dev/null | wc -l); ",
            "while [ $n -lt 40 ]; do echo $n >> $f; n=$((n+1)); sleep 0.05; done) & wait; ",
            "cp $f {outputs.o}\"\n",
        ),
    );
    let mut child = p.spawn_quiet(&["run", "p.yaml"]);
    let lines = wait_for_checkpoint(&p, "a", "lines");
    std::thread::sleep(Duration::from_millis(300));
    child.kill().unwrap(); // SIGKILL: `sh` dies with flywheel, its child does not
    child.wait().unwrap();
    let before = std::fs::read_to_string(&lines).unwrap().lines().count();
    assert!(before < 40, "finished before the kill: {before} lines");
    let out = p.run(&["run", "p.yaml"]);
    assert!(out.status.success(), "{out:?}");
    let o = std::fs::read_to_string(p.artifact_of("a").join("o")).unwrap();
    let expected: String = (0..40).map(|i| format!("{i}\n")).collect();
    assert_eq!(o, expected, "the killed run's writer went on writing");
}

#[test]
fn file_inputs_are_digested_and_missing_ones_are_usage_errors() {
    let p = Project::new();
    p.write("script.sh", "echo v1");
    p.write(
        "p.yaml",
        "name: f\nstages:\n  s:\n    kind: command\n    inputs: {script: \"file:script.sh\"}\n    params:\n      run: \"sh {inputs.script} > {outputs.o}\"\n      outputs: [o]\n",
    );
    p.ok(&["run", "p.yaml"]);
    p.ok(&["run", "p.yaml"]);
    assert_eq!(p.state_of("s"), "cached");
    p.write("script.sh", "echo v2");
    let explain = p.ok(&["explain", "p.yaml", "s"]);
    assert!(
        explain.contains("input `script`: content changed"),
        "{explain}"
    );
    p.ok(&["run", "p.yaml"]);
    assert_eq!(p.state_of("s"), "done");
    std::fs::remove_file(p.path("script.sh")).unwrap();
    let out = p.run(&["run", "p.yaml"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn evaluate_judges_imagination_with_the_judge_it_is_given() {
    let p = Project::new();
    let pipeline = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/smoke.yaml");
    let run = |judge: &str| {
        p.run(&[
            "run",
            pipeline.to_str().unwrap(),
            "--set",
            &format!("evaluate.params.judge={judge}"),
        ])
    };
    // smoke's reward model has no state head: the state judge is refused, naming it.
    let out = run("state");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("judge: state needs a reward model with a state head"),
        "{stderr}"
    );
    let imagined = |judge: &str| -> Vec<Option<f64>> {
        assert!(run(judge).status.success());
        let summary: Value = serde_json::from_str(
            &std::fs::read_to_string(p.artifact_of("evaluate").join("summary/summary.json"))
                .unwrap(),
        )
        .unwrap();
        summary["policies"]
            .as_object()
            .unwrap()
            .values()
            .map(|v| v["imagined_success_rate"].as_f64())
            .collect()
    };
    // The classifier of a 4-step reward model grants nothing; the task's rule on the
    // imagined pixels does.
    let (model, pixels) = (imagined("model"), imagined("pixels"));
    assert!(model.iter().flatten().all(|r| *r == 0.0), "{model:?}");
    assert!(pixels.iter().flatten().any(|r| *r > 0.0), "{pixels:?}");
}

#[test]
fn refine_settings_that_cannot_apply_are_refused_before_anything_runs() {
    let p = Project::new();
    let pipeline = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/smoke.yaml");
    let store = p.path("store");
    for (set, expected) in [
        (
            "refine.params.confirm_frames=0",
            "bad params at `confirm_frames`: invalid value: integer `0`, expected a nonzero",
        ),
        (
            "refine.params.horizon=0",
            "bad params at `horizon`: invalid value: integer `0`, expected a nonzero",
        ),
        // smoke's refine judges with the reward classifier, not the state head.
        (
            "refine.params.judge_tolerance=0.5",
            "judge_tolerance is a positive fraction",
        ),
        // smoke's refine starts from keyframes, which the simulator cannot replay to.
        (
            "refine.params.audit=true",
            "audit replays imagined rollouts from first frames",
        ),
        (
            "oracle.params.audit=true",
            "audit replays imagined rollouts from first frames",
        ),
        (
            "oracle.params.real_rollouts=true",
            "real_rollouts mixes real episodes into PPO in imagination",
        ),
        // smoke's refine scores progress with the reward model's head, in its own units.
        (
            "refine.params.real_rollouts=true",
            "judge: model scores imagined ones in its progress head's units",
        ),
        (
            "refine.params.halt={members: 2, disagreement: 0.5}",
            "halt compares the goal distance the state judge reads",
        ),
        (
            "refine.params.halt={members: 1, disagreement: 0.5}",
            "halt.members counts the world models",
        ),
    ] {
        let out = p.run(&[
            "run",
            pipeline.to_str().unwrap(),
            "--store",
            store.to_str().unwrap(),
            "--set",
            set,
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{set}: {stderr}");
        assert!(stderr.contains(expected), "{set}: {stderr}");
    }
    assert!(
        !store.join("collect").exists(),
        "a refused run computed something"
    );
}

/// A toy ensemble (two world models trained apart) and a state judge, with refine halting at
/// the members' disagreement `{disagreement}`.
const HALT_PIPELINE: &str = r#"
name: halt
seed: 3
defaults:
  collect: {task: push_disc, image_size: 16}
  train_world_model: {steps: 6, batch_size: 4, channels: [8, 16], cond_dim: 16, context_frames: 2}
stages:
  collect:
    kind: collect
    params: {behaviours: [{policy: expert, episodes: 4}, {policy: random, episodes: 2}]}
  heldout:
    kind: collect
    params: {split: validation, behaviours: [{policy: expert, episodes: 2}]}
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
  world_model_b:
    kind: train_world_model
    seed: 4
    inputs: {data: collect.data}
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 6, channels: 8, batch_size: 8, progress: true, state: true}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {steps: 4, batch_size: 8, channels: 4, hidden: 16}
  refine:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, world_model_2: world_model_b.model, reward: reward.model, data: collect.data}
    params: {judge: state, iterations: 1, starts: 4, horizon: 4, keyframes: false, ppo: {minibatch: 8}, halt: {members: 2, disagreement: DISAGREEMENT}}
"#;

#[test]
fn the_ensembles_disagreement_halts_imagined_rollouts() {
    let p = Project::new();
    let halted = |disagreement: &str| -> (f64, f64) {
        let file = p.write(
            "halt.yaml",
            &HALT_PIPELINE.replace("DISAGREEMENT", disagreement),
        );
        p.ok(&["run", file.to_str().unwrap()]);
        let curve = p.artifact_of("refine").join("curves/learning.parquet");
        let rows = flywheel::data::scalars::read_columns(&curve).unwrap();
        let column = |name: &str| rows.iter().find(|(n, _)| n == name).unwrap().1[0];
        (column("halted_rate"), column("mean_length"))
    };
    // Two toy models trained apart soon disagree by more than a millionth of the success
    // distance: every rollout halts, early. Asked to disagree by a million times it, none does.
    let (rate, halted_length) = halted("1.0e-6");
    assert_eq!(rate, 1.0);
    let (rate, length) = halted("1.0e6");
    assert_eq!(rate, 0.0);
    assert!(halted_length < length, "{halted_length} against {length}");
}

/// The whole smoke flywheel on a latent world model: trained, imagined by the reward model's
/// training and the fidelity report, refined in, fine-tuned on the fold (the init's network
/// wins) and evaluated, with each artifact's spec naming the latent network.
#[test]
fn a_latent_world_model_runs_the_smoke_flywheel() {
    let p = smoke_with(&[
        "world_model.params.latent={channels: 8, latent_channels: 4, hidden: 16, blocks: 1, unroll: 2}",
    ]);
    for stage in ["world_model", "finetune@1"] {
        let spec: Value = serde_json::from_str(
            &std::fs::read_to_string(p.artifact_of(stage).join("model/spec.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(spec["latent"]["unroll"], 2, "{stage}: {spec}");
        assert!(spec.get("unet").is_none(), "{stage}: {spec}");
    }
    let fidelity: Value = serde_json::from_str(
        &std::fs::read_to_string(p.artifact_of("fidelity").join("report/fidelity.json")).unwrap(),
    )
    .unwrap();
    assert!(fidelity.is_object(), "{fidelity}");
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(p.artifact_of("evaluate").join("summary/summary.json")).unwrap(),
    )
    .unwrap();
    assert!(
        summary["policies"]["refined_2"]["imagined_success_rate"].is_number(),
        "{summary}"
    );
}

/// `pipelines/smoke.yaml` run in a new project with each of `sets` as a `--set`.
fn smoke_with(sets: &[&str]) -> Project {
    let p = Project::new();
    let pipeline = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/smoke.yaml");
    let mut args = vec!["run", pipeline.to_str().unwrap()];
    for set in sets {
        args.extend(["--set", set]);
    }
    p.ok(&args);
    p
}

/// The smoke flywheel with a policy that plays chunks of three actions: cloned, refined in
/// imagination (with its fold's real episodes in round 2's update) and in the simulator,
/// folded, trained online, planned with and evaluated for real and in imagination, every
/// later policy keeping the chunk.
#[test]
fn a_policy_with_action_chunks_runs_the_smoke_flywheel() {
    let p = smoke_with(&[
        "bc.params.chunk=3",
        "refine.params.real_rollouts=true",
        "refine.params.judge=pixels",
    ]);
    for stage in ["bc", "refine@1", "refine@2", "oracle", "online"] {
        let file: Value = serde_json::from_str(
            &std::fs::read_to_string(p.artifact_of(stage).join("policy/policy.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(file["spec"]["chunk"], 3, "{stage}: {file}");
    }
    let second = std::fs::read_to_string(p.status_path("refine@2", "log")).unwrap();
    assert!(second.contains("join every update"), "{second}");
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(p.artifact_of("evaluate").join("summary/summary.json")).unwrap(),
    )
    .unwrap();
    for policy in ["bc", "refined_2", "online_ppo"] {
        let rate = &summary["policies"][policy];
        assert!(rate["success_rate"].is_number(), "{policy}: {summary}");
        assert!(
            rate["imagined_success_rate"].is_number(),
            "{policy}: {summary}"
        );
    }
}

#[test]
fn real_rollouts_join_refinement_once_the_data_holds_the_policys_own_episodes() {
    let p = smoke_with(&[
        "refine.params.real_rollouts=true",
        "refine.params.judge=pixels",
    ]);
    let log = |stage: &str| std::fs::read_to_string(p.status_path(stage, "log")).unwrap();
    // Round 1 refines BC, of which the data holds no episode; round 2 refines round 1's
    // policy, whose fold (2 episodes) is in its data.
    let first = log("refine@1");
    assert!(first.contains("no real episodes of `bc`"), "{first}");
    let second = log("refine@2");
    assert!(
        second.contains("2 real episodes of `refine@1`") && second.contains("join every update"),
        "{second}"
    );
}

/// The attribution rows at smoke size: refine's protocol on a fold of BC with no rollouts
/// (`dynamics: real_only`), online PPO that learns the way refine does (progress reward,
/// reuse of each batch), and the evaluation's agreement of imagined with real success.
const ATTRIBUTION: &str = r#"
name: attribution
seed: 7
defaults:
  collect: {task: push, image_size: 16}
  evaluate: {task: push, image_size: 16, episodes: 6, imagined_episodes: 4}
stages:
  collect:
    kind: collect
    params:
      behaviours:
        - {policy: expert, episodes: 3}
        - {policy: random, episodes: 2}
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {steps: 4, batch_size: 4, channels: [8, 16], cond_dim: 16, context_frames: 2}
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: collect.data, world_model: world_model.model}
    params: {steps: 4, channels: 8, batch_size: 8}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {steps: 4, batch_size: 8, channels: 4, hidden: 16}
  fold_bc:
    kind: fold
    inputs: {data: collect.data, policy: bc.policy}
    params: {task: push, image_size: 16, episodes: 3}
  real_only:
    kind: refine
    inputs: {policy: bc.policy, data: fold_bc.data}
    params: {dynamics: real_only, iterations: 3, progress_reward: 1.0, ppo: {minibatch: 8, kl_coef: 0.1}}
  online:
    kind: online_ppo
    inputs: {policy: bc.policy, budget: real_only.policy}
    params: {task: push, image_size: 16, max_steps: 10, starts: 2, reuse: 3, progress_reward: 1.0, ppo: {minibatch: 8, kl_coef: 0.1}}
  evaluate:
    kind: evaluate
    inputs: {bc: bc.policy, real_only: real_only.policy, online: online.policy, world_model: world_model.model, reward: reward.model, starts: collect.data}
"#;

#[test]
fn the_real_only_ablation_and_the_matched_baseline_learn_from_real_episodes_alone() {
    let p = Project::new();
    p.write("attribution.yaml", ATTRIBUTION);
    p.ok(&["run", "attribution.yaml"]);
    let log = |stage: &str| std::fs::read_to_string(p.status_path(stage, "log")).unwrap();
    let refine = log("real_only");
    assert!(
        refine.contains("3 real episodes of `bc`") && refine.contains("join every update"),
        "{refine}"
    );
    let policy = |stage: &str| -> Value {
        serde_json::from_str(
            &std::fs::read_to_string(p.artifact_of(stage).join("policy/policy.json")).unwrap(),
        )
        .unwrap()
    };
    // The fold's 3 episodes and collect's 2 random ones are beyond BC's demonstrations, and
    // no rollout spent another; the baseline is allowed exactly as many, in batches of 2.
    assert_eq!(policy("real_only")["budget"]["real_episodes"], 5);
    assert_eq!(policy("online")["budget"]["real_episodes"], 5);
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(p.artifact_of("evaluate").join("summary/summary.json")).unwrap(),
    )
    .unwrap();
    let agreement = &summary["judge_agreement"];
    assert_eq!(agreement["policies"], 3, "{summary}");
    assert_eq!(agreement["imagined_episodes"], 4, "{summary}");
    // No rollouts: the real-only stage keeps none.
    let rollouts = p.artifact_of("real_only").join("rollouts");
    assert!(
        !std::fs::read_dir(&rollouts).unwrap().any(|e| e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .ends_with(".parquet")),
        "{rollouts:?}"
    );
    // Without episodes of the policy in its data, the ablation refuses to run.
    let bad = ATTRIBUTION.replace("data: fold_bc.data", "data: collect.data");
    p.write("bad.yaml", &bad);
    let out = p.run(&["run", "bad.yaml"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("real_only learns from real episodes of `bc`"),
        "{err}"
    );
}

#[test]
fn the_smoke_pipeline_runs() {
    let p = Project::new();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let pipeline = root.join("pipelines/smoke.yaml");
    let store = p.path("store");
    let args = [
        "run",
        pipeline.to_str().unwrap(),
        "--store",
        store.to_str().unwrap(),
    ];
    p.ok(&args);
    let out = p.run(&args);
    let events = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && events.contains("0 done"),
        "{events}"
    );
    let status = p.ok(&["status", "--json", "--store", store.to_str().unwrap()]);
    let status: Value = serde_json::from_str(&status).unwrap();
    let artifact = |name: &str| -> std::path::PathBuf {
        let stage = status["stages"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == name)
            .unwrap();
        Path::new(stage["artifact"].as_str().unwrap()).to_path_buf()
    };
    let report = std::fs::read_to_string(artifact("report").join("report")).unwrap();
    for policy in [
        "bc",
        "refined_1",
        "refined_2",
        "online_ppo",
        "oracle",
        "planner(refined_2)",
    ] {
        assert!(report.contains(&format!("| {policy} |")), "{report}");
    }
    assert!(report.contains("trajectories.parquet"), "{report}");
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(artifact("evaluate").join("summary/summary.json")).unwrap(),
    )
    .unwrap();
    // Reported on the test split, each policy with the real episodes it used beyond BC's
    // expert demonstrations (collect's 4 noisy + 2 random; round 2 adds fold@1's 2; the
    // online baseline is held to round 2's count; the oracle also spends its 2 x 4 rollouts).
    assert_eq!(summary["seed_split"], "test", "{summary}");
    for (policy, real) in [
        ("bc", 0),
        ("refined_1", 6),
        ("refined_2", 8),
        ("online_ppo", 8),
        ("oracle", 14),
    ] {
        assert_eq!(
            summary["policies"][policy]["real_episodes"], real,
            "{policy}: {summary}"
        );
    }
    // The reward model also learnt from, and was judged on, the world model's imagination.
    let metrics: Value = serde_json::from_str(
        &std::fs::read_to_string(artifact("reward").join("model/metrics.json")).unwrap(),
    )
    .unwrap();
    assert!(
        metrics["imagined"]["training_frames"].as_u64().unwrap() > 0
            && metrics["imagined"]["heldout_frames"].as_u64().unwrap() > 0,
        "{metrics}"
    );
    // With its progress head, judged on real and imagined held-out frames (refine and the
    // oracle use it as a dense reward).
    assert!(
        metrics["progress"]["rmse"].is_f64() && metrics["imagined"]["progress"]["r2"].is_f64(),
        "{metrics}"
    );
    let fidelity: Value = serde_json::from_str(
        &std::fs::read_to_string(artifact("fidelity").join("report/fidelity.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(fidelity["keyframe_horizon"], 10, "{fidelity}");
    // The held-out random episodes fail: what their imagination shows is read from the pixels.
    assert!(fidelity["failures_shown_succeeding"].is_f64(), "{fidelity}");
    let horizons = fidelity["horizons"].as_array().unwrap().len();
    assert_eq!(
        fidelity["psnr_other_actions"].as_array().map(Vec::len),
        Some(horizons),
        "{fidelity}"
    );
    // The contact sheet: a PNG of real, imagined and other-actions rows.
    let sheet = std::fs::read(artifact("fidelity").join("report/rollouts.png")).unwrap();
    assert_eq!(&sheet[1..4], b"PNG");
    let refined = &summary["policies"]["refined_2"];
    assert_eq!(refined["episodes"], 8);
    assert!(refined["ci_low"].as_f64().unwrap() <= refined["success_rate"].as_f64().unwrap());
    assert!(refined["imagined_success_rate"].is_f64(), "{refined}");
    // Push frames are read for success from their pixels too (16 px here).
    assert!(refined["imagined_depicted_rate"].is_f64(), "{refined}");
    // The imagined rollouts of each kept iteration, also as MCAP, read back to the same frames.
    let rollouts = artifact("refine@1").join("rollouts");
    let table = flywheel::data::ingest::load(&rollouts.join("iteration_0002.parquet")).unwrap();
    let source = flywheel::data::ingest::Source::Mcap(flywheel::data::mcap::export_mapping(true));
    let from_mcap = flywheel::data::ingest::read(
        &source,
        &rollouts.join("iteration_0002.mcap"),
        &Default::default(),
    )
    .unwrap();
    assert_eq!(from_mcap.episodes.len(), table.episodes.len());
    for (a, b) in table.episodes.iter().zip(&from_mcap.episodes) {
        let images = |e: &flywheel::data::trajectory::Episode| {
            e.frames.iter().map(|f| f.image.clone()).collect::<Vec<_>>()
        };
        assert_eq!(images(a), images(b));
        assert_eq!(a.frames[0].action, b.frames[0].action);
        assert!(
            b.frames[0].state.iter().all(|s| s.is_nan()),
            "imagined: no state"
        );
    }
    // The oracle's rollouts are real: simulator states, started from collected expert episodes.
    let collected = flywheel::data::ingest::load(&flywheel::data::trajectory::table_path(
        &artifact("collect").join("data"),
    ))
    .unwrap();
    let oracle =
        flywheel::data::ingest::load(&artifact("oracle").join("rollouts/iteration_0002.parquet"))
            .unwrap();
    assert_eq!(oracle.episodes.len(), 4);
    for e in &oracle.episodes {
        assert!(
            collected
                .episodes
                .iter()
                .any(|c| c.seed == e.seed && c.policy == "expert"),
            "seed {}",
            e.seed
        );
        assert!(
            e.frames
                .iter()
                .all(|f| f.state.iter().all(|s| s.is_finite()))
        );
    }
    // Round 2's fold appended to round 1's: 10 collected + 2 + 2 episodes.
    let folded = p.ok(&["inspect", artifact("fold@2").join("data").to_str().unwrap()]);
    assert!(
        folded.contains("14 episodes") && folded.contains("refine@1"),
        "{folded}"
    );
    let data = artifact("collect").join("data");
    let view = p.ok(&[
        "view",
        "fidelity",
        "--store",
        store.to_str().unwrap(),
        "--print",
    ]);
    assert!(view.trim_end().ends_with("report/rollouts.rrd"), "{view}");
    // A copied store's `view` and `report` read the copy's files, whatever the run record
    // says the store was called, and warn about nothing.
    let copy = p.path("copied");
    let copied = Command::new("cp")
        .arg("-a")
        .arg(&store)
        .arg(&copy)
        .status()
        .unwrap();
    assert!(copied.success());
    let out = p.run(&[
        "view",
        "fidelity",
        "--store",
        copy.to_str().unwrap(),
        "--print",
    ]);
    let (printed, said) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success() && said.is_empty(), "{said}");
    assert!(
        printed.trim_end().starts_with(copy.to_str().unwrap()),
        "{printed}"
    );
    let moved = p.path("moved");
    std::fs::rename(&copy, &moved).unwrap();
    let report = p.path("moved-report");
    p.ok(&[
        "report",
        "--store",
        moved.to_str().unwrap(),
        "--out",
        report.to_str().unwrap(),
    ]);
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("world-model fidelity"), "{md}");
    // After another pipeline's run, `view` finds the stage's newest artifact in the store.
    p.write("other.yaml", CHAIN);
    p.ok(&[
        "run",
        "other.yaml",
        "--store",
        store.to_str().unwrap(),
        "--quiet",
    ]);
    let again = p.ok(&[
        "view",
        "fidelity",
        "--store",
        store.to_str().unwrap(),
        "--print",
    ]);
    assert_eq!(again, view);
    let inspect = p.ok(&["inspect", data.to_str().unwrap()]);
    assert!(
        inspect.contains("10 episodes") && inspect.contains("expert") && inspect.contains("random"),
        "{inspect}"
    );
    // Starts restricted to a behaviour the data lacks: the run fails, naming the table and
    // what it does hold, and round 1's refinement artifact stays the one made above.
    let refined = artifact("refine@1");
    let out = p.run(&[
        "run",
        pipeline.to_str().unwrap(),
        "--store",
        store.to_str().unwrap(),
        "--only",
        "refine@1",
        "--set",
        "refine.params.start_policies=[nobody]",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("start_policies [\"nobody\"] have no episodes")
            && stderr.contains("trajectories.parquet")
            && stderr.contains("\"expert\""),
        "{stderr}"
    );
    assert!(refined.join("policy").is_dir(), "{}", refined.display());
}

#[test]
fn the_smoke_pipeline_gives_the_same_artifacts_twice() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let pipeline = root.join("pipelines/smoke.yaml");
    // Per store: its artifacts, their non-view files with digests, and the golden entries.
    type StoreView = (Vec<String>, Vec<String>, serde_json::Map<String, Value>);
    let results: Vec<StoreView> = (0..2)
        .map(|_| {
            let p = Project::new();
            let store = p.path("store");
            p.ok(&[
                "run",
                pipeline.to_str().unwrap(),
                "--store",
                store.to_str().unwrap(),
                "--jobs",
                "2",
            ]);
            // Every artifact's fingerprint: a stage's includes the content digests of its
            // inputs, so equal names mean every file upstream was byte-identical, `report`'s
            // included (it reads evaluate's summary beside its Rerun recording).
            let mut artifacts = walk_artifacts(&store);
            artifacts.sort();
            // And every file of every artifact but the Rerun views (whose chunk ids are the
            // SDK's, from the clock): weights, tables, MCAP copies, metrics, summaries.
            let mut files = Vec::new();
            for artifact in &artifacts {
                let manifest: Value = serde_json::from_str(
                    &std::fs::read_to_string(store.join(artifact).join("manifest.json")).unwrap(),
                )
                .unwrap();
                for output in manifest["outputs"].as_object().unwrap().values() {
                    for f in output["files"].as_array().unwrap() {
                        let path = f["path"].as_str().unwrap();
                        if !path.ends_with(".rrd") {
                            files.push(format!("{artifact}/{path} {}", f["digest"]));
                        }
                    }
                }
            }
            let golden = golden_entries(&store, &artifacts);
            (artifacts, files, golden)
        })
        .collect();
    assert!(results[0].0.len() > 10, "{:?}", results[0].0);
    assert!(
        results[0].1.iter().any(|f| f.contains(".mcap ")),
        "{:?}",
        results[0].1
    );
    assert_eq!(results[0].1, results[1].1);
    assert_eq!(results[0].0, results[1].0);
    check_golden(&results[0].2);
}

/// The committed per-stage outputs of `pipelines/smoke.yaml`: a kind whose code changes what
/// it computes without a `VERSION` bump would leave its fingerprint as it was and serve stale
/// artifacts from every store that holds it. This test catches that: a stage with its golden
/// fingerprint (same kind version, params and input digests) must give its golden output
/// digests. After a deliberate change (with its `VERSION` bumped), rewrite the file with
/// `FLYWHEEL_BLESS=1 cargo test --release --test orchestrator same_artifacts`. Float results
/// depend on the CPU's vector units, so the comparison runs where the file was written
/// (`platform`) and says so where it cannot.
const GOLDEN: &str = "tests/golden/smoke.json";

fn platform() -> String {
    let mut features = vec![std::env::consts::ARCH.to_owned()];
    #[cfg(target_arch = "x86_64")]
    for (name, present) in [
        ("avx2", std::arch::is_x86_feature_detected!("avx2")),
        ("fma", std::arch::is_x86_feature_detected!("fma")),
        ("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
    ] {
        if present {
            features.push(name.to_owned());
        }
    }
    features.join("+")
}

/// stage -> {kind, version, fingerprint, outputs: {name: digest}} of a store's manifests.
fn golden_entries(store: &Path, artifacts: &[String]) -> serde_json::Map<String, Value> {
    let mut out = serde_json::Map::new();
    for artifact in artifacts {
        let manifest: Value = serde_json::from_str(
            &std::fs::read_to_string(store.join(artifact).join("manifest.json")).unwrap(),
        )
        .unwrap();
        let outputs: serde_json::Map<String, Value> = manifest["outputs"]
            .as_object()
            .unwrap()
            .iter()
            .map(|(name, o)| (name.clone(), o["digest"].clone()))
            .collect();
        out.insert(
            manifest["stage"].as_str().unwrap().to_owned(),
            serde_json::json!({
                "kind": manifest["kind"],
                "version": manifest["fingerprint_parts"]["kind_version"],
                "fingerprint": manifest["fingerprint"],
                "outputs": outputs,
            }),
        );
    }
    out
}

fn check_golden(current: &serde_json::Map<String, Value>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(GOLDEN);
    if std::env::var_os("FLYWHEEL_BLESS").is_some() {
        let file = serde_json::json!({"platform": platform(), "stages": current});
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, serde_json::to_string_pretty(&file).unwrap() + "\n").unwrap();
        eprintln!("wrote {}", path.display());
        return;
    }
    let golden: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    if golden["platform"] != platform() {
        eprintln!(
            "{GOLDEN} was written on {}, this is {}: its digests are not compared here",
            golden["platform"],
            platform()
        );
        return;
    }
    let mut problems = Vec::new();
    for (stage, now) in current {
        let Some(then) = golden["stages"].get(stage) else {
            problems.push(format!("{stage}: not in {GOLDEN}"));
            continue;
        };
        if then["fingerprint"] != now["fingerprint"] {
            problems.push(format!(
                "{stage}: its fingerprint changed (a param, an input or a VERSION): re-bless"
            ));
        } else if then["outputs"] != now["outputs"] {
            problems.push(format!(
                "{stage}: kind `{}` VERSION {} computes other outputs from the same inputs and \
                 params: its code changed what it computes, so bump its VERSION (then re-bless)",
                now["kind"].as_str().unwrap_or("?"),
                now["version"]
            ));
        }
    }
    assert!(
        problems.is_empty(),
        "{GOLDEN} (rewrite with FLYWHEEL_BLESS=1 once every VERSION that must move has moved):\n{}",
        problems.join("\n")
    );
}

/// `stage/fingerprint` of every artifact in a store.
fn walk_artifacts(store: &Path) -> Vec<String> {
    let names = |dir: &Path| -> Vec<String> {
        std::fs::read_dir(dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_dir())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| !n.starts_with('.'))
            .collect()
    };
    names(store)
        .into_iter()
        .filter(|stage| stage != "runs")
        .flat_map(|stage| {
            names(&store.join(&stage))
                .into_iter()
                .map(move |fingerprint| format!("{stage}/{fingerprint}"))
        })
        .collect()
}

#[test]
fn collecting_twice_gives_identical_data() {
    let yaml = "name: c\nseed: 5\nstages:\n  collect:\n    kind: collect\n    params:\n      task: push\n      behaviours:\n        - {policy: noisy, std: 0.3, episodes: 6}\n        - {policy: random, episodes: 2}\n";
    let digests: Vec<String> = (0..2)
        .map(|_| {
            let p = Project::new();
            p.write("p.yaml", yaml);
            p.ok(&["run", "p.yaml", "--jobs", "1"]);
            let manifest =
                std::fs::read_to_string(p.artifact_of("collect").join("manifest.json")).unwrap();
            let manifest: Value = serde_json::from_str(&manifest).unwrap();
            manifest["outputs"]["data"]["digest"]
                .as_str()
                .unwrap()
                .to_owned()
        })
        .collect();
    assert_eq!(digests[0], digests[1]);
}

const REFINE: &str = "name: r\nseed: 3\ndefaults:\n  collect: {task: push, image_size: 16}\nstages:\n  collect:\n    kind: collect\n    params:\n      behaviours:\n        - {policy: expert, episodes: 3}\n        - {policy: random, episodes: 2}\n  world_model:\n    kind: train_world_model\n    inputs: {data: collect.data}\n    params: {steps: 4, batch_size: 4, channels: [8, 16], cond_dim: 16, context_frames: 2}\n  reward:\n    kind: train_reward\n    inputs: {data: collect.data, heldout: collect.data}\n    params: {steps: 4, channels: 8, batch_size: 8}\n  bc:\n    kind: pretrain_policy\n    inputs: {data: collect.data}\n    params: {steps: 5, batch_size: 8, channels: 4, hidden: 16}\n  refine:\n    kind: refine\n    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}\n    params: {iterations: 80, starts: 4, horizon: 3, checkpoint_every: 2, keep_rollouts_every: 20, ppo: {minibatch: 8}}\n";

/// Runs `yaml` in a new project, SIGKILLs it once `stage` has written a checkpoint, runs it
/// again to the end, and returns the project and the resumed run's log of `stage`.
fn killed_and_resumed(yaml: &str, stage: &str) -> (Project, String) {
    let p = Project::new();
    p.write("p.yaml", yaml);
    let mut child = p.spawn_quiet(&["run", "p.yaml"]);
    wait_for_checkpoint(&p, stage, "state.json");
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert_ne!(
        p.state_of(stage),
        "done",
        "killed too late to test resuming"
    );

    p.ok(&["run", "p.yaml"]);
    let status: Value = serde_json::from_str(&p.ok(&["status", "--json"])).unwrap();
    let entry = status["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == stage)
        .unwrap();
    let log = std::fs::read_to_string(p.path(entry["log"].as_str().unwrap())).unwrap();
    (p, log)
}

/// The same pipeline run once without interruption.
fn uninterrupted(yaml: &str) -> Project {
    let q = Project::new();
    q.write("p.yaml", yaml);
    q.ok(&["run", "p.yaml"]);
    q
}

#[test]
fn a_killed_refinement_resumes_exactly() {
    let (p, log) = killed_and_resumed(REFINE, "refine");
    assert!(log.contains("resuming from iteration"), "log: {log}");
    let curve = |q: &Project| {
        std::fs::read(q.artifact_of("refine").join("curves/learning.parquet")).unwrap()
    };
    assert_eq!(
        curve(&p),
        curve(&uninterrupted(REFINE)),
        "the resumed learning curve differs"
    );
}

const WORLD_MODEL: &str = "name: w\nseed: 3\nstages:\n  collect:\n    kind: collect\n    params:\n      task: push\n      image_size: 16\n      behaviours:\n        - {policy: noisy, std: 0.3, episodes: 3}\n  world_model:\n    kind: train_world_model\n    inputs: {data: collect.data}\n    params: {steps: 60, batch_size: 4, channels: [8, 16], cond_dim: 16, context_frames: 2, checkpoint_every: 2, lr_schedule: cosine, ema_decay: 0.9}\n";

#[test]
fn a_killed_world_model_training_resumes_exactly_with_its_weight_average() {
    let (p, log) = killed_and_resumed(WORLD_MODEL, "world_model");
    assert!(log.contains("resuming from step"), "log: {log}");
    let weights = |q: &Project| {
        std::fs::read(q.artifact_of("world_model").join("model/world_model.bpk")).unwrap()
    };
    assert!(
        weights(&p) == weights(&uninterrupted(WORLD_MODEL)),
        "the resumed training saved other weights"
    );
}

const ROUNDS: &str = "name: t\ndefaults:\n  echo: {repeat: 2}\nstages:\n  s:\n    kind: echo\n    params: {text: base}\n  u:\n    kind: echo\n    params: {text: once}\nrounds:\n  count: 3\n  stages: [s]\n  params:\n";

/// The unrolled params of each node of `ROUNDS` with `params` under `rounds.params`.
fn rounds_with(
    params: &str,
    overrides: &[&str],
) -> Result<Vec<(String, serde_json::Value)>, String> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.yaml");
    std::fs::write(&path, format!("{ROUNDS}{params}")).unwrap();
    let overrides: Vec<flywheel::pipeline::spec::Override> =
        overrides.iter().map(|o| o.parse().unwrap()).collect();
    let pipeline =
        flywheel::pipeline::Pipeline::load(&path, &overrides, &flywheel::stages::builtin())
            .map_err(|e| e.to_string())?;
    Ok(pipeline
        .nodes
        .into_iter()
        .map(|n| (n.name, n.prepared.params))
        .collect())
}

#[test]
fn one_rounds_copy_of_a_stage_takes_params_of_its_own() {
    let nodes = rounds_with("    s@1: {text: loose}\n", &["s@3.params.repeat=5"]).unwrap();
    let of = |name: &str| nodes.iter().find(|(n, _)| n == name).unwrap().1.clone();
    assert_eq!(of("s@1"), serde_json::json!({"text": "loose", "repeat": 2}));
    assert_eq!(of("s@2"), serde_json::json!({"text": "base", "repeat": 2}));
    assert_eq!(of("s@3"), serde_json::json!({"text": "base", "repeat": 5}));
    for (params, wanted) in [
        ("    x@1: {text: x}\n", "`x@1` is not STAGE@K"),
        ("    u@1: {text: x}\n", "`u@1`: no such round"),
        ("    s@4: {text: x}\n", "`s@4`: no such round"),
        (
            "    s@2: {text: 3.5}\n",
            "stage `s@2` (kind `echo`): bad params at `text`",
        ),
    ] {
        let e = rounds_with(params, &[]).unwrap_err();
        assert!(e.contains(wanted) && e.contains("t.yaml:"), "{e}");
    }
}

/// A state angle the data does not have fails the reward stage naming the field and the
/// data's fields, and leaves no artifact; `angles` without the state head is refused at its
/// line before anything runs.
#[test]
fn a_state_angle_the_data_lacks_is_named() {
    let p = Project::new();
    let pipeline = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/smoke.yaml");
    let pipeline = pipeline.to_str().unwrap();
    let out = p.run(&[
        "run",
        pipeline,
        "--set",
        "reward.params.state=true",
        "--set",
        "reward.params.angles=[heading]",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("angles: `heading` is not a state field of")
            && stderr.contains("(its fields: agent_x"),
        "{stderr}"
    );
    assert_eq!(p.state_of("reward"), "failed");
    let out = p.run(&["run", pipeline, "--set", "reward.params.angles=[heading]"]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("set `state: true`"), "{stderr}");
}
