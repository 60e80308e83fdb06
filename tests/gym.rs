//! Gymnasium environments as tasks: the real `flywheel` binary on pipelines whose ground truth is
//! a real Meta-World task (from PyPI, rendered headless by MuJoCo on Mesa's EGL) or a small
//! environment of `tests/python/flywheel_test_envs.py` that fails on purpose, all through the
//! Python workers the binary starts.

mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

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

    fn write(&self, rel: &str, text: &str) -> PathBuf {
        let path = self.dir.path().join(rel);
        std::fs::write(&path, text).unwrap();
        path
    }

    /// The binary with the test venv's Python and the test environments importable.
    fn cmd(&self, args: &[&str]) -> Command {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_flywheel"));
        cmd.args(args)
            .current_dir(self.dir.path())
            .env("FLYWHEEL_PYTHON", support::gym_python())
            .env(
                "PYTHONPATH",
                Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python"),
            );
        cmd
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

    /// A path the last run recorded for `stage` (`artifact`, `log`).
    fn status_path(&self, stage: &str, field: &str) -> PathBuf {
        let status: Value = serde_json::from_str(&self.ok(&["status", "--json"])).unwrap();
        let stages = status["stages"].as_array().unwrap();
        let found = stages
            .iter()
            .find(|s| s["name"] == stage)
            .unwrap_or_else(|| panic!("no stage {stage} in {status}"));
        self.dir.path().join(found[field].as_str().unwrap())
    }

    /// The committed artifact directory of `stage` in the last run.
    fn artifact_of(&self, stage: &str) -> PathBuf {
        self.status_path(stage, "artifact")
    }

    /// Whether any artifact of `stage` was committed to the store.
    fn committed(&self, stage: &str) -> bool {
        std::fs::read_dir(self.dir.path().join("artifacts").join(stage))
            .map(|d| {
                d.filter_map(Result::ok)
                    .any(|e| e.path().join("manifest.json").exists())
            })
            .unwrap_or(false)
    }
}

/// Meta-World's coffee-pull with its scripted expert, frames from the corner camera (upside
/// down there), a new start per seed and two simulator steps per flywheel step.
const COFFEE_PULL: &str = "{gym: 'metaworld:Meta-World/goal_observable', \
    kwargs: {env_name: coffee-pull-v3, seed: 0}, name: coffee-pull, camera: corner, \
    flip: vertical, expert: 'metaworld.policies:SawyerCoffeePullV3Policy', action_repeat: 2, \
    seed_method: seed, unwrapped_attrs: {_freeze_rand_vec: false, seeded_rand_vec: true}}";

#[test]
fn a_metaworld_task_runs_the_smoke_flywheel_through_the_bridge() {
    let p = Project::new();
    let task = COFFEE_PULL;
    let expert = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/policies/expert.json");
    let run_on = format!(
        "{}, stop_on_success: false}}",
        task.strip_suffix('}').unwrap_or(task)
    );
    let pipeline = format!(
        "name: metaworld_smoke
seed: 7
store: artifacts
defaults:
  collect: {{task: {task}, image_size: 32, max_steps: 50}}   # the expert needs about 40 steps
  fold: {{task: {task}, image_size: 32, max_steps: 12, episodes: 2}}
  online_ppo: {{task: {task}, image_size: 32, max_steps: 12, episodes: 4, starts: 2}}
  evaluate: {{task: {task}, image_size: 32, max_steps: 12, episodes: 3, imagined_episodes: 2}}
stages:
  collect:
    kind: collect
    params:
      behaviours:
        - {{policy: expert, episodes: 3}}
        - {{policy: noisy, std: 0.3, episodes: 3}}
        - {{policy: random, episodes: 2}}
  heldout:
    kind: collect
    params:
      split: validation
      # World4RL's fixed-length episodes: on past the first success to the step limit.
      task: {run_on}
      behaviours: [{{policy: expert, episodes: 2}}, {{policy: random, episodes: 2}}]
  world_model:
    kind: train_world_model
    inputs: {{data: collect.data}}
    params: {{steps: 4, batch_size: 4, channels: [8, 16], cond_dim: 16, context_frames: 2}}
  reward:
    kind: train_reward
    inputs: {{data: collect.data, heldout: heldout.data}}
    params: {{steps: 4, channels: 8, batch_size: 8}}
  bc:
    kind: pretrain_policy
    inputs: {{data: collect.data}}
    params: {{steps: 5, batch_size: 8, channels: 4, hidden: 16}}
  refine:
    kind: refine
    inputs: {{policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}}
    params: {{iterations: 1, starts: 2, horizon: 3, ppo: {{minibatch: 4}}}}
  oracle:
    kind: refine
    inputs: {{policy: bc.policy, data: collect.data}}
    params: {{dynamics: simulator, task: {task}, keyframes: false, iterations: 1, starts: 2, horizon: 3, keep_rollouts_every: 1, ppo: {{minibatch: 4}}}}
  fold:
    kind: fold
    inputs: {{data: collect.data, policy: refine.policy}}
  # The refined policy's folded Meta-World episodes in its next updates (Dyna), scored by
  # the environment's recorded success.
  again:
    kind: refine
    inputs: {{policy: refine.policy, world_model: world_model.model, reward: reward.model, data: fold.data}}
    params: {{iterations: 1, starts: 2, horizon: 3, real_rollouts: true, ppo: {{minibatch: 4}}}}
  online:
    kind: online_ppo
    inputs: {{policy: bc.policy}}
    params: {{ppo: {{minibatch: 4}}}}
  evaluate:
    kind: evaluate
    inputs:
      expert: file:{expert}
      bc: bc.policy
      refined: refine.policy
      online: online.policy
      oracle: oracle.policy
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data
",
        expert = expert.display(),
        run_on = run_on,
    );
    p.write("metaworld.yaml", &pipeline);
    p.ok(&["run", "metaworld.yaml", "--quiet"]);

    // The collected table: the environment's own success, its state and action sizes.
    let table = support::python_json(
        "import sys, json, pyarrow.parquet as pq
t = pq.read_table(sys.argv[1]).to_pydict()
eps = {}
for e, p, s in zip(t['episode_index'], t['policy'], t['next.success']):
    eps.setdefault(e, [p, False])[1] |= s
print(json.dumps({'tasks': sorted(set(t['task'])), 'state': len(t['observation.state'][0]),
  'action': len(t['action'][0]), 'episodes': [eps[k] for k in sorted(eps)]}))",
        &p.artifact_of("collect").join("data/trajectories.parquet"),
    );
    assert_eq!(
        table["tasks"],
        serde_json::json!(["coffee-pull"]),
        "{table}"
    );
    assert_eq!(table["state"], 39, "{table}");
    assert_eq!(table["action"], 4, "{table}");
    let episodes = table["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 8, "{table}");
    // Meta-World's own success: the scripted expert solves coffee-pull within 50 steps.
    assert!(
        episodes.iter().any(|e| e[0] == "expert" && e[1] == true),
        "{table}"
    );

    // With `stop_on_success: false` the expert's episodes run to the 50-step limit, every
    // frame from the first success on flagged.
    let runs_on = support::python_json(
        "import sys, json, pyarrow.parquet as pq
t = pq.read_table(sys.argv[1]).to_pydict()
eps = {}
for e, p, s, x in zip(t['episode_index'], t['policy'], t['next.success'], t['is_terminal']):
    if p == 'expert' and not x:
        eps.setdefault(e, []).append(s)
print(json.dumps([[len(f), f.index(True) if True in f else None, sum(f)] for f in eps.values()]))",
        &p.artifact_of("heldout").join("data/trajectories.parquet"),
    );
    for e in runs_on.as_array().unwrap() {
        let (len, first, flagged) = (&e[0], e[1].as_u64(), e[2].as_u64().unwrap());
        assert_eq!(len, 50, "{runs_on}");
        let first = first.expect("the expert succeeds");
        assert!(
            first < 49 && flagged > 1,
            "success flagged after the first: {runs_on}"
        );
    }

    // Evaluated in the environment: the expert row is the scripted expert in Meta-World.
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(p.artifact_of("evaluate").join("summary/summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(summary["task"], "coffee-pull", "{summary}");
    for policy in ["expert", "bc", "refined", "online", "oracle"] {
        assert_eq!(summary["policies"][policy]["episodes"], 3, "{summary}");
    }
    assert!(
        summary["policies"]["refined"]["imagined_success_rate"].is_number(),
        "{summary}"
    );
    // The online baseline spent its 4 real episodes in Meta-World.
    assert_eq!(
        summary["policies"]["online"]["real_episodes"], 4,
        "{summary}"
    );
    // The fold appended the refined policy's real episodes, and the next refinement learned
    // from them beside its imagined rollouts.
    let fold = p.artifact_of("fold");
    assert!(fold.join("data/trajectories.parquet").exists());
    let again = std::fs::read_to_string(p.status_path("again", "log")).unwrap();
    assert!(
        again.contains("2 real episodes of `refine`") && again.contains("join every update"),
        "{again}"
    );

    // The packages that define the environment are in the fingerprint's params.
    let manifest: Value = serde_json::from_str(
        &std::fs::read_to_string(p.artifact_of("collect").join("manifest.json")).unwrap(),
    )
    .unwrap();
    let text = manifest.to_string();
    assert!(
        text.contains("\"metaworld\":\"3.1.2\"") && text.contains("\"mujoco\""),
        "{manifest}"
    );

    // A second run recomputes nothing: the probe's versions are the same.
    let again = p.run(&["run", "metaworld.yaml", "--json"]);
    assert!(again.status.success());
    let record: Value = serde_json::from_slice(&again.stdout).unwrap();
    for stage in record["stages"].as_array().unwrap() {
        assert_eq!(stage["state"], "cached", "{stage}");
    }
}

/// A pipeline that collects random episodes of the faulty test environment.
fn faulty(p: &Project, kwargs: &str, extra: &str) {
    p.write(
        "faulty.yaml",
        &format!(
            "name: faulty
store: artifacts
stages:
  collect:
    kind: collect
    params:
      task: {{gym: 'flywheel_test_envs:Faulty-v0', kwargs: {kwargs}{extra}}}
      image_size: 16
      max_steps: 8
      behaviours: [{{policy: random, episodes: 2}}]
"
        ),
    );
}

fn fails_with(out: &Output, code: i32, needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(code),
        "{needles:?}: {:?}: {stderr}",
        out.status
    );
    for needle in needles {
        assert!(stderr.contains(needle), "no {needle:?} in:\n{stderr}");
    }
}

#[test]
fn an_environment_that_cannot_be_made_is_refused_before_anything_runs() {
    let p = Project::new();
    // No Python.
    faulty(&p, "{}", "");
    let out = p
        .cmd(&["plan", "faulty.yaml"])
        .env("FLYWHEEL_PYTHON", "/nonexistent/python3")
        .output()
        .unwrap();
    fails_with(
        &out,
        2,
        &["Faulty-v0", "cannot start Python `/nonexistent/python3`"],
    );
    // A module that does not import, and an id its module does not register.
    for (gym, said) in [
        (
            "no_such_module_xyz:Thing-v0",
            "No module named 'no_such_module_xyz'",
        ),
        ("flywheel_test_envs:Nope-v0", "Nope"),
    ] {
        p.write(
            "bad.yaml",
            &format!(
                "name: bad
stages:
  collect:
    kind: collect
    params: {{task: {{gym: '{gym}'}}, behaviours: [{{policy: random, episodes: 1}}]}}
"
            ),
        );
        let out = p.run(&["plan", "bad.yaml"]);
        fails_with(
            &out,
            2,
            &["bad.yaml", gym.rsplit(':').next().unwrap(), said],
        );
        assert!(!p.committed("collect"));
    }
    // A scripted behaviour needs an expert the task names.
    p.write(
        "noexpert.yaml",
        "name: noexpert
stages:
  collect:
    kind: collect
    params: {task: {gym: 'flywheel_test_envs:Faulty-v0'}, behaviours: [{policy: expert, episodes: 1}]}
",
    );
    let out = p.run(&["plan", "noexpert.yaml"]);
    fails_with(&out, 2, &["task.expert"]);
}

#[test]
fn a_worker_that_fails_mid_episode_fails_the_stage_with_no_artifact() {
    let p = Project::new();
    for (kwargs, extra, said) in [
        (
            "{fault: raise, at: 3}",
            "",
            "RuntimeError: the arm left the table",
        ),
        ("{fault: die, at: 3}", "", "the worker exited"),
        ("{fault: hang, at: 3}", "", "did not answer within 3 s"),
        (
            "{fault: frame, at: 3}",
            ", render: env",
            "frames of [8, 8, 3], not 16x16x3",
        ),
    ] {
        faulty(&p, kwargs, extra);
        let mut cmd = p.cmd(&["run", "faulty.yaml", "--quiet"]);
        // A short wait for the hung worker only: on a busy machine starting a worker and
        // rendering its first frame can take longer than 3 s.
        if kwargs.contains("hang") {
            cmd.env("FLYWHEEL_GYM_TIMEOUT_S", "3");
        }
        let out = cmd.output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{kwargs}: {stderr}");
        assert!(
            stderr.contains("Faulty-v0") && stderr.contains(said),
            "{kwargs}: no {said:?} in:\n{stderr}"
        );
        assert!(!p.committed("collect"), "{kwargs}");
    }
    // No worker outlives the stage.
    let left = Command::new("pgrep")
        .args(["-f", "\"fault\":\""])
        .output()
        .unwrap();
    assert!(
        left.stdout.is_empty(),
        "workers left: {}",
        String::from_utf8_lossy(&left.stdout)
    );
}

#[test]
fn episodes_are_seeded_through_reset_and_reproduce() {
    let p = Project::new();
    faulty(&p, "{}", "");
    p.ok(&["run", "faulty.yaml", "--quiet"]);
    let first = std::fs::read(p.artifact_of("collect").join("data/trajectories.parquet")).unwrap();
    std::fs::remove_dir_all(p.dir.path().join("artifacts")).unwrap();
    p.ok(&["run", "faulty.yaml", "--quiet"]);
    let second = std::fs::read(p.artifact_of("collect").join("data/trajectories.parquet")).unwrap();
    assert_eq!(first, second, "the same seeds gave other episodes");
}
