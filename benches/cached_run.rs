//! Wall time of a fully cached `flywheel run` of a 20-stage pipeline, next to the reference
//! cost of starting the binary at all (`flywheel --version`), so the figure reads as a ratio
//! that does not depend on how busy the machine is. Target: under 0.5 s.
//!
//! `cargo bench --bench cached_run` (after `cargo build --release` it reuses that build).

use std::process::Command;
use std::time::Instant;

const RUNS: usize = 15;

fn pipeline() -> String {
    // Four independent chains of five stages, fanning into each other: 20 stages in all, with
    // artifacts of ~1 MB each so the cache check hashes real bytes.
    let mut yaml = String::from("name: bench20\nseed: 1\nstages:\n");
    for chain in 0..4 {
        yaml.push_str(&format!(
            "  s{chain}_0:\n    kind: echo\n    params: {{text: \"chain {chain} \", repeat: 100000}}\n"
        ));
        for step in 1..5 {
            let cross = (chain + 1) % 4;
            let extra = if step > 1 {
                format!(", y: s{cross}_{}.out", step - 1)
            } else {
                String::new()
            };
            yaml.push_str(&format!(
                "  s{chain}_{step}:\n    kind: concat\n    inputs: {{x: s{chain}_{}.out{extra}}}\n",
                step - 1
            ));
        }
    }
    yaml
}

fn time(mut cmd: impl FnMut() -> Command) -> Vec<f64> {
    (0..RUNS)
        .map(|_| {
            let start = Instant::now();
            let out = cmd().output().expect("flywheel runs");
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            start.elapsed().as_secs_f64()
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let bin = env!("CARGO_BIN_EXE_flywheel");
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("p.yaml"), pipeline()).expect("write pipeline");
    let run = || {
        let mut c = Command::new(bin);
        c.args(["run", "p.yaml", "--quiet"]).current_dir(dir.path());
        c
    };
    let first = {
        let start = Instant::now();
        let out = run().output().expect("flywheel runs");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        start.elapsed().as_secs_f64()
    };
    let cached = median(time(run));
    let startup = median(time(|| {
        let mut c = Command::new(bin);
        c.arg("--version");
        c
    }));
    let bytes: u64 = walk(&dir.path().join("artifacts"));
    println!(
        "fully cached run of a 20-stage pipeline ({:.1} MB of artifacts), median of {RUNS}:",
        bytes as f64 / 1e6
    );
    println!("  flywheel run (all cached)   {:>8.1} ms", cached * 1e3);
    println!("  flywheel --version (floor)  {:>8.1} ms", startup * 1e3);
    println!("  ratio to process start       {:>8.1}x", cached / startup);
    println!("  (first, computing run        {:>8.1} ms)", first * 1e3);
    println!(
        "  target < 500 ms: {}",
        if cached < 0.5 { "met" } else { "NOT met" }
    );
}

fn walk(path: &std::path::Path) -> u64 {
    let Ok(meta) = std::fs::metadata(path) else {
        return 0;
    };
    if meta.is_file() {
        return meta.len();
    }
    std::fs::read_dir(path)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| walk(&e.path())).sum())
        .unwrap_or(0)
}
