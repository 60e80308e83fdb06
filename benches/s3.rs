//! Artifacts in a bucket beside the same artifacts on local disk: one stage writing a 64 MB
//! output, run on a local store and on an `s3://` store (SeaweedFS on loopback, from the
//! tests' Python environment), then fetched into a fresh cache, beside copying the local
//! artifact. Then an artifact of 256 files of 256 KiB each (a LeRobot export's shape), moved
//! one object at a time beside eight at once (`FLYWHEEL_S3_TRANSFERS`). Median of 3
//! alternated runs; MB/s counts the output's bytes.
//!
//! `cargo bench --bench s3`.

#[path = "../tests/support/mod.rs"]
mod support;

use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const RUNS: usize = 3;
const MB: f64 = 64.0;
const PORT: u16 = 19534;

fn flywheel(dir: &Path, cache: &str, args: &[&str]) -> f64 {
    flywheel_moving(dir, cache, args, 8)
}

/// `flywheel`, moving `transfers` objects at a time.
fn flywheel_moving(dir: &Path, cache: &str, args: &[&str], transfers: usize) -> f64 {
    support::seconds_to_succeed(
        Command::new(env!("CARGO_BIN_EXE_flywheel"))
            .args(args)
            .current_dir(dir)
            .env("FLYWHEEL_S3_TRANSFERS", transfers.to_string())
            .env("AWS_ACCESS_KEY_ID", "bench")
            .env("AWS_SECRET_ACCESS_KEY", "bench-secret")
            .env("AWS_REGION", "us-east-1")
            .env("AWS_ENDPOINT", format!("http://127.0.0.1:{PORT}"))
            .env("AWS_ALLOW_HTTP", "true")
            .env("FLYWHEEL_CACHE", dir.join(cache)),
    )
}

fn main() {
    let dir = tempfile::tempdir().expect("temp dir");
    let data = dir.path().join("weed");
    std::fs::create_dir_all(&data).expect("dir");
    let mut weed = Command::new(support::venv().join("bin/weed"));
    weed.arg("mini")
        .arg(format!("-dir={}", data.display()))
        .args([
            "-ip=127.0.0.1",
            "-ip.bind=127.0.0.1",
            "-master.port=19533",
            "-volume.port=19540",
            "-filer.port=19588",
            &format!("-s3.port={PORT}"),
            "-s3.port.iceberg=0",
            "-s3.port.lance=0",
            "-webdav=false",
            "-admin.ui=false",
            "-admin.port=19746",
            "-bucket=bench",
        ])
        .env("AWS_ACCESS_KEY_ID", "bench")
        .env("AWS_SECRET_ACCESS_KEY", "bench-secret")
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        weed.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    let mut server = weed.spawn().expect("weed starts");
    std::thread::sleep(Duration::from_secs(8));

    // 64 MiB: a 16-byte text, 4 Mi times.
    let yaml = "name: big\nstages:\n  big:\n    kind: echo\n    params: {text: \"0123456789abcdef\", repeat: 4194304}\n";
    std::fs::write(dir.path().join("p.yaml"), yaml).expect("write");
    let (mut local, mut upload, mut fetch, mut copy) = (vec![], vec![], vec![], vec![]);
    for i in 0..RUNS {
        let _ = std::fs::remove_dir_all(dir.path().join("local"));
        local.push(flywheel(
            dir.path(),
            "c",
            &["run", "p.yaml", "-q", "--store", "local"],
        ));
        let store = format!("s3://bench/run{i}");
        upload.push(flywheel(
            dir.path(),
            &format!("up{i}"),
            &["run", "p.yaml", "-q", "--store", &store],
        ));
        fetch.push(flywheel(
            dir.path(),
            &format!("down{i}"),
            &["run", "p.yaml", "-q", "--store", &store],
        ));
        let start = Instant::now();
        let status = Command::new("cp")
            .args(["-r", "local", &format!("copy{i}")])
            .current_dir(dir.path())
            .status()
            .expect("cp runs");
        assert!(status.success());
        copy.push(start.elapsed().as_secs_f64());
    }

    // 64 MiB in 256 files.
    let yaml = "name: many\nstages:\n  many:\n    kind: command\n    params:\n      outputs: [d]\n      run: \"mkdir {outputs.d} && for i in $(seq 256); do head -c 262144 /dev/urandom > {outputs.d}/f$i; done\"\n";
    std::fs::write(dir.path().join("many.yaml"), yaml).expect("write");
    let mut many: [[Vec<f64>; 2]; 2] = Default::default();
    for i in 0..RUNS {
        for (j, transfers) in [1, 8].into_iter().enumerate() {
            let store = format!("s3://bench/many{i}-{transfers}");
            let (up, down) = (
                format!("mup{i}-{transfers}"),
                format!("mdown{i}-{transfers}"),
            );
            let args = ["run", "many.yaml", "-q", "--store", &store];
            many[j][0].push(flywheel_moving(dir.path(), &up, &args, transfers));
            many[j][1].push(flywheel_moving(dir.path(), &down, &args, transfers));
        }
    }
    let _ = server.kill();
    let _ = server.wait();
    let (l, u, f, c) = (
        support::median(local),
        support::median(upload),
        support::median(fetch),
        support::median(copy),
    );
    println!("| 64 MB artifact | local disk | S3 (SeaweedFS, loopback) |");
    println!("|---|---|---|");
    println!(
        "| compute + commit | {l:.2} s | {u:.2} s (upload {:.0} MB/s) |",
        MB / (u - l).max(1e-3)
    );
    println!(
        "| read into a fresh store | {c:.2} s (`cp -r`, {:.0} MB/s) | {f:.2} s (fetch + digest check, {:.0} MB/s) |",
        MB / c,
        MB / f
    );
    let [[up1, down1], [up8, down8]] = many.map(|runs| runs.map(support::median));
    println!();
    println!("| 256 files of 256 KiB | one object at a time | eight at once | eight / one |");
    println!("|---|---|---|---|");
    println!(
        "| compute + commit | {up1:.2} s | {up8:.2} s | {:.2}x |",
        up8 / up1
    );
    println!(
        "| read into a fresh store | {down1:.2} s ({:.0} MB/s) | {down8:.2} s ({:.0} MB/s) | {:.2}x |",
        MB / down1,
        MB / down8,
        down8 / down1
    );
}
