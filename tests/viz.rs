//! Rerun recordings, read back by the `rerun` CLI of the Python `rerun-sdk` of the same version
//! (the harness's environment: tests/support): the file verifies, and every episode's entities
//! hold all its frames.

mod support;

use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::process::Command;

use flywheel::data::trajectory::ImageEncoding;
use flywheel::sim::policy::Scripted;
use flywheel::sim::rollout::run_episode;
use flywheel::sim::{EnvConfig, TaskKind, World};
use flywheel::stages::artifacts::dataset_meta;

fn rerun(args: &[&str], home: &std::path::Path) -> String {
    let out = support::program("rerun")
        .args(args)
        .env("XDG_CONFIG_HOME", home.join("config"))
        .env("XDG_DATA_HOME", home.join("data"))
        .output()
        .expect("the `rerun` CLI runs");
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
        &dataset_meta(&World::Builtin(cfg), ImageEncoding::Png).expect("meta"),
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
        &dataset_meta(&World::Builtin(cfg), ImageEncoding::Png).expect("meta"),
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

/// The imagined-beside-real recording names itself after its stage and carries its layout:
/// a grid of titled views, each episode's real frames beside its imagined ones.
#[test]
fn imagined_beside_real_is_laid_out_in_a_grid_of_pairs() {
    let dir = tempfile::tempdir().unwrap();
    let frame = vec![128u8; 8 * 8 * 3];
    let pairs: Vec<flywheel::viz::RolloutPair> = [4, 9]
        .into_iter()
        .map(|episode| flywheel::viz::RolloutPair {
            episode,
            real: vec![frame.clone(); 3],
            imagined: vec![frame.clone(); 3],
        })
        .collect();
    let path = dir.path().join("rollouts.rrd");
    flywheel::viz::save_rollouts(&path, "fidelity", 8, &pairs).unwrap();
    let _ = rerun(&["analytics", "disable"], dir.path());
    let rows = rows_per_entity(&path, dir.path());
    assert_eq!(rows.get("/episode/9/imagined/camera"), Some(&3), "{rows:?}");
    let file = path.to_str().unwrap();
    let name = rerun(
        &["rrd", "print", "-vvv", "--entity", "/__properties", file],
        dir.path(),
    );
    assert!(name.contains("[flywheel fidelity]"), "{name}");
    let layout = rerun(&["rrd", "print", "-vvv", file], dir.path());
    for episode in [4, 9] {
        for which in ["real", "imagined"] {
            // A 2-D view titled and rooted at the episode's stream.
            let view = format!("[episode {episode}: {which}]");
            let origin = format!("[/episode/{episode}/{which}]");
            assert!(
                layout
                    .lines()
                    .any(|l| l.contains("[2D]") && l.contains(&view) && l.contains(&origin)),
                "no view {view} at {origin}"
            );
        }
    }
    // One grid holds the views, each real frame beside its imagined one (`viz`'s unit test
    // checks the columns), with the side panels collapsed so the frames fill the window.
    assert!(
        layout.contains("ContainerBlueprint:grid_columns"),
        "no grid in the layout"
    );
    for panel in ["/blueprint_panel", "/selection_panel", "/time_panel"] {
        assert!(
            layout
                .lines()
                .any(|l| l.contains(&format!(" - {panel} - "))),
            "no {panel} state"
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

/// A small pipeline whose stages all write recordings: data, a world model and its report.
const PIPELINE: &str = "name: live\nseed: 2\nstages:\n  collect:\n    kind: collect\n    params: {task: push, image_size: 16, behaviours: [{policy: expert, episodes: 3}, {policy: random, episodes: 1}]}\n  world_model:\n    kind: train_world_model\n    inputs: {data: collect.data}\n    params: {steps: 4, batch_size: 4, channels: [8, 16], cond_dim: 16, context_frames: 2}\n  reward:\n    kind: train_reward\n    inputs: {data: collect.data, heldout: collect.data}\n    params: {steps: 4, channels: 8, batch_size: 8}\n  fidelity:\n    kind: world_model_eval\n    inputs: {world_model: world_model.model, reward: reward.model, heldout: collect.data}\n    params: {horizons: [1, 5], episodes: 2, sampler_steps: 1}\n";

fn flywheel(dir: &std::path::Path, args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_flywheel"))
        .args(args)
        .current_dir(dir)
        .env("PATH", support::path_with_venv())
        .env("XDG_CONFIG_HOME", dir.join("config"))
        .env("XDG_DATA_HOME", dir.join("data"))
        .output()
        .expect("flywheel runs");
    assert!(
        out.status.success(),
        "flywheel {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn a_run_streams_its_recordings_live_to_a_viewer() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("live.yaml"), PIPELINE).unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let received = dir.path().join("received.rrd");
    // A headless gRPC server standing in for the viewer, saving what reaches it.
    // Started as the executable itself with SIGINT at its default, so the signal below reaches
    // it even when this test process was started with SIGINT ignored (`cmd &` in a script).
    let mut server = Command::new(support::rerun_executable());
    unsafe {
        server.pre_exec(|| {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            Ok(())
        })
    };
    let mut server = server
        .args(["--serve-grpc", "--port", &port.to_string(), "--save"])
        .arg(&received)
        .env("XDG_CONFIG_HOME", dir.path().join("config"))
        .env("XDG_DATA_HOME", dir.path().join("data"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("the `rerun` CLI runs");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            std::time::Instant::now() < deadline,
            "the server never listened"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    flywheel(dir.path(), &["run", "live.yaml", "-q", "--connect", &url]);
    // SIGINT lets the server finish its file.
    unsafe { libc::kill(server.id() as i32, libc::SIGINT) };
    server.wait().unwrap();
    let printed = rerun(&["rrd", "print", received.to_str().unwrap()], dir.path());
    for stage in ["collect", "world_model", "fidelity"] {
        let id = format!("\"flywheel-{stage}\"");
        assert!(printed.contains(&id), "{id} never arrived:\n{printed}");
    }
}

#[test]
fn connecting_to_no_viewer_is_refused_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("live.yaml"), PIPELINE).unwrap();
    // A port nothing listens on: bound, then released.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    let out = Command::new(env!("CARGO_BIN_EXE_flywheel"))
        .args(["run", "live.yaml", "-q", "--connect", &url])
        .current_dir(dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("no Rerun viewer is listening"), "{stderr}");
    assert!(
        !dir.path().join("artifacts/collect").exists(),
        "nothing ran"
    );
}

#[test]
fn a_headless_viewer_screenshots_imagined_beside_real_frames() {
    support::require_vulkan();
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("live.yaml"), PIPELINE).unwrap();
    flywheel(dir.path(), &["run", "live.yaml", "-q"]);
    let png = dir.path().join("fidelity.png");
    flywheel(
        dir.path(),
        &[
            "view",
            "fidelity",
            "--screenshot",
            png.to_str().unwrap(),
            "--window-size",
            "640x360",
        ],
    );
    let shot = image::open(&png).expect("a PNG").into_rgb8();
    // Without a viewer on PATH there is no screenshot, and the exit status says so.
    let missing = dir.path().join("missing.png");
    let out = Command::new(env!("CARGO_BIN_EXE_flywheel"))
        .args(["view", "fidelity", "--screenshot"])
        .arg(&missing)
        .current_dir(dir.path())
        .env("PATH", "/nonexistent")
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!missing.exists());
    assert!(
        shot.width() >= 640 && shot.height() >= 360,
        "{}x{}",
        shot.width(),
        shot.height()
    );
    // A rendered viewer, not a blank frame: many distinct colours.
    let mut colours: Vec<[u8; 3]> = shot.pixels().map(|p| p.0).collect();
    colours.sort_unstable();
    colours.dedup();
    assert!(colours.len() > 100, "{} colours", colours.len());
}

#[test]
fn a_report_charts_the_run_in_markdown_and_png() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("live.yaml"), PIPELINE).unwrap();
    flywheel(dir.path(), &["run", "live.yaml", "-q"]);
    let out = dir.path().join("report");
    flywheel(dir.path(), &["report", "--out", out.to_str().unwrap()]);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("## Training losses") && md.contains("world-model fidelity"),
        "{md}"
    );
    // One H1, the report's title; every other heading below it.
    assert_eq!(
        md.lines().filter(|l| l.starts_with("# ")).count(),
        1,
        "{md}"
    );
    let images: Vec<&str> = md
        .lines()
        .filter_map(|l| l.strip_prefix("![")?.split_once("](")?.1.strip_suffix(')'))
        .collect();
    assert_eq!(
        images,
        vec!["training_loss.png", "fidelity_psnr.png"],
        "{md}"
    );
    for image in images {
        let chart = image::open(out.join(image)).expect("a PNG").into_rgb8();
        // Losses get a panel per stage: taller than a one-panel chart.
        assert!(chart.width() == 900 && chart.height() >= 420, "{image}");
        // Axes, labels and lines, not a blank canvas.
        let dark = chart
            .pixels()
            .filter(|p| p.0.iter().all(|&c| c < 100))
            .count();
        assert!(dark > 500, "{image}: {dark} dark pixels");
    }
}
