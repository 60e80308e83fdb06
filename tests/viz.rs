//! Rerun recordings, read back by the `rerun` CLI of the Python `rerun-sdk` of the same version
//! (installed by .ci/run): the file verifies, and every episode's entities hold all its frames.

use std::collections::BTreeMap;
use std::process::Command;

use flywheel::data::trajectory::ImageEncoding;
use flywheel::sim::policy::Scripted;
use flywheel::sim::rollout::run_episode;
use flywheel::sim::{EnvConfig, TaskKind};
use flywheel::stages::collect::dataset_meta;

fn rerun(args: &[&str], home: &std::path::Path) -> String {
    let out = Command::new("rerun")
        .args(args)
        .env("XDG_CONFIG_HOME", home.join("config"))
        .env("XDG_DATA_HOME", home.join("data"))
        .output()
        .expect("the `rerun` CLI runs (pip install rerun-sdk==0.36.3; .ci/run installs it)");
    assert!(
        out.status.success(),
        "rerun {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn episode_recordings_verify_and_hold_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = EnvConfig {
        task: TaskKind::Push,
        image_size: 32,
        max_steps: 30,
    };
    let episodes: Vec<_> = (0..3)
        .map(|i| run_episode(cfg, &Scripted::Noisy { std: 0.5 }, i, i as i64))
        .collect();
    let path = dir.path().join("episodes.rrd");
    // Two groups in one recording: ungrouped episodes and one under a policy prefix.
    flywheel::viz::save_episodes(
        &path,
        "test",
        &dataset_meta(cfg, ImageEncoding::Png),
        &[
            (String::new(), episodes[..2].to_vec()),
            ("policy/bc".to_owned(), episodes[2..].to_vec()),
        ],
        flywheel::viz::Camera::Real,
    )
    .unwrap();
    let imagined = dir.path().join("imagined.rrd");
    flywheel::viz::save_episodes(
        &imagined,
        "test",
        &dataset_meta(cfg, ImageEncoding::Png),
        &[("iteration/1".to_owned(), episodes[..1].to_vec())],
        flywheel::viz::Camera::Imagined,
    )
    .unwrap();
    let _ = rerun(&["analytics", "disable"], dir.path());
    let rows = rows_per_entity(&path, dir.path());
    let imagined_rows = rows_per_entity(&imagined, dir.path());
    assert_eq!(
        imagined_rows.get("/iteration/1/episode/0/imagined/camera"),
        Some(&episodes[0].frames.len()),
        "{imagined_rows:?}"
    );
    for e in &episodes {
        let frames = e.frames.len();
        let base = if e.index < 2 { "" } else { "/policy/bc" };
        assert_eq!(
            rows.get(&format!("{base}/episode/{}/real/camera", e.index)),
            Some(&frames),
            "{rows:?}"
        );
        assert_eq!(
            rows.get(&format!("{base}/episode/{}/reward", e.index)),
            Some(&frames),
            "{rows:?}"
        );
        assert_eq!(
            rows.get(&format!("{base}/episode/{}/action", e.index)),
            Some(&(frames - 1)),
            "{rows:?}"
        );
    }
}

/// Verifies a recording and counts the rows logged per entity path.
fn rows_per_entity(path: &std::path::Path, home: &std::path::Path) -> BTreeMap<String, usize> {
    rerun(&["rrd", "verify", path.to_str().unwrap()], home);
    let printed = rerun(&["rrd", "print", "-v", path.to_str().unwrap()], home);
    // "Chunk(..) with N rows (..) - /episode/I/real/camera - data columns: [..]"
    let mut rows: BTreeMap<String, usize> = BTreeMap::new();
    for line in printed.lines().filter(|l| l.starts_with("Chunk(")) {
        let n: Option<usize> = line
            .split(" with ")
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|n| n.parse().ok());
        let entity = line.split(" - ").nth(1).map(str::to_owned);
        if let (Some(n), Some(entity)) = (n, entity) {
            *rows.entry(entity).or_default() += n;
        }
    }
    rows
}
