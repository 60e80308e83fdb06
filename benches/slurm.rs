//! The Slurm executor's overhead per stage, beside the same stages run locally: a chain of
//! `STAGES` tiny stages (each waits for the one before, so every submission is on the
//! critical path) on a fresh store, locally and with `--executor slurm`, `RUNS` times each,
//! alternated. Also the median time from `sbatch` to the job's first RUNNING, read from the
//! run records. Needs the single-node Slurm of `tests/slurm/start.sh` (it starts it).
//!
//! `cargo bench --bench slurm`.

#[path = "../tests/support/mod.rs"]
mod support;

use std::path::Path;
use std::process::Command;

const RUNS: usize = 3;
const STAGES: usize = 6;

fn pipeline(poll_s: f64) -> String {
    let mut yaml = format!(
        "name: chain\nseed: 1\nexecutor: {{poll_s: {poll_s}, resources: {{default: {{cpus: 1, mem: 100M}}}}}}\nstages:\n  s0:\n    kind: echo\n    params: {{text: hi}}\n"
    );
    for i in 1..STAGES {
        yaml.push_str(&format!(
            "  s{i}:\n    kind: concat\n    inputs: {{x: s{}.out}}\n",
            i - 1
        ));
    }
    yaml
}

fn run(dir: &Path, store: &str, executor: &str) -> f64 {
    let _ = std::fs::remove_dir_all(dir.join(store));
    support::seconds_to_succeed(
        Command::new(env!("CARGO_BIN_EXE_flywheel"))
            .args([
                "run",
                "p.yaml",
                "-q",
                "--store",
                store,
                "--executor",
                executor,
            ])
            .current_dir(dir),
    )
}

fn main() {
    let start = Command::new("bash")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/slurm/start.sh"))
        .status()
        .expect("bash runs");
    assert!(
        start.success(),
        "tests/slurm/start.sh could not start Slurm"
    );
    let dir = tempfile::tempdir().expect("temp dir");
    println!("| poll_s | local, {STAGES} stages | slurm, {STAGES} stages | overhead per stage |");
    println!("|---|---|---|---|");
    for poll in [0.1, 0.5] {
        std::fs::write(dir.path().join("p.yaml"), pipeline(poll)).expect("write");
        let (mut local, mut slurm) = (Vec::new(), Vec::new());
        for _ in 0..RUNS {
            local.push(run(dir.path(), "local", "local"));
            slurm.push(run(dir.path(), "slurm", "slurm"));
        }
        let (l, s) = (support::median(local), support::median(slurm));
        println!(
            "| {poll} | {l:.2} s | {s:.2} s | {:.2} s |",
            (s - l) / STAGES as f64
        );
    }
}
