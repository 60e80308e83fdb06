//! Real data in and out, checked against independent implementations: ROS 2 bags written by
//! `mcap-ros2-support`, LeRobot datasets written by pyarrow as the format documents, and our
//! exports read back by Python's `mcap` (+ `mcap-protobuf-support`) and pyarrow. The Python
//! packages come from tests/python/requirements.txt (the harness's environment: tests/support).

mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use flywheel::data::trajectory::{Episode, TrajectoryReader};

fn python(script: &str, args: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .join(script);
    let out = support::python()
        .arg(&script)
        .args(args)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "{} {args:?} failed:\n{}{}",
        script.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The arguments of `flywheel ingest --format FORMAT [--map M]... [EXTRA]... SOURCE --out OUT`.
fn ingest(format: &str, maps: &[&str], extra: &[&str], source: &str, out: &str) -> Vec<String> {
    let mut args = vec!["ingest".to_owned(), "--format".into(), format.into()];
    for map in maps {
        args.extend(["--map".to_owned(), (*map).to_owned()]);
    }
    args.extend(extra.iter().map(|e| (*e).to_owned()));
    args.extend([source.to_owned(), "--out".into(), out.to_owned()]);
    args
}

fn flywheel<S: AsRef<std::ffi::OsStr>>(dir: &Path, args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flywheel"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("flywheel runs")
}

fn ok<S: AsRef<std::ffi::OsStr> + std::fmt::Debug>(dir: &Path, args: &[S]) {
    let out = flywheel(dir, args);
    assert!(
        out.status.success(),
        "flywheel {args:?} failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Fails with exit code 2, an error containing every `needle`, and no `out` written.
fn fails<S: AsRef<std::ffi::OsStr> + std::fmt::Debug>(
    dir: &Path,
    args: &[S],
    needles: &[&str],
    out: &Path,
) {
    let result = flywheel(dir, args);
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert_eq!(result.status.code(), Some(2), "flywheel {args:?}: {stderr}");
    for needle in needles {
        assert!(stderr.contains(needle), "`{needle}` not in: {stderr}");
    }
    assert!(!out.exists(), "{} was written", out.display());
}

fn read(path: &Path) -> (flywheel::data::trajectory::DatasetMeta, Vec<Episode>) {
    TrajectoryReader::read_all(path).expect("a trajectory table")
}

/// Frames of the fixtures encode their position: red = 10 x frame, green = 100 + episode.
fn red_green(episode: &Episode, frame: usize) -> (u8, u8) {
    let image = &episode.frames[frame].image;
    (image[0], image[1])
}

struct Temp(tempfile::TempDir);

impl Temp {
    fn new() -> Temp {
        Temp(tempfile::tempdir().expect("temp dir"))
    }
    fn path(&self, rel: &str) -> PathBuf {
        self.0.path().join(rel)
    }
    fn dir(&self) -> &Path {
        self.0.path()
    }
}

#[test]
fn ros2_bags_are_aligned_to_a_fixed_rate_and_split_into_episodes() {
    let t = Temp::new();
    for kind in ["raw", "compressed"] {
        let bag = t.path(&format!("{kind}.mcap"));
        python("make_ros2_bag.py", &[bag.to_str().unwrap(), kind]);
        let out = t.path(&format!("{kind}.parquet"));
        ok(
            t.dir(),
            &ingest(
                "mcap",
                &[
                    "action_topic=/joint_states",
                    "state_topic=/cmd_vel",
                    "episodes.gap=1.0",
                    "align=hold",
                ],
                &[],
                bag.to_str().unwrap(),
                out.to_str().unwrap(),
            ),
        );
        let (meta, episodes) = read(&out);
        assert_eq!((meta.image_height, meta.image_width), (12, 16));
        assert_eq!(meta.fps, 10.0, "the image topic's rate");
        assert_eq!(meta.action_names, vec!["j0", "j1"]);
        assert_eq!(meta.state_names.len(), 6, "Twist: linear and angular xyz");
        assert_eq!(episodes.len(), 2, "the 3 s gap splits the bag");
        for (e, episode) in episodes.iter().enumerate() {
            assert_eq!(episode.frames.len(), 20);
            assert!(episode.frames[19].terminal);
            let start = 5.0 * e as f32;
            for k in [0, 7, 18] {
                assert_eq!(
                    red_green(episode, k),
                    (10 * k as u8, 100 + e as u8),
                    "{kind} {e} {k}"
                );
                // /joint_states runs at 50 Hz with position [t, -t]: held to the 10 Hz ticks.
                let action = &episode.frames[k].action;
                let time = start + k as f32 / 10.0;
                assert!((action[0] - time).abs() < 1e-4, "{action:?} at {time}");
                assert!((action[1] + time).abs() < 1e-4);
                assert!((episode.frames[k].state[0] - k as f32 / 10.0).abs() < 1e-4);
            }
        }
    }
    // The raw bag again as `ros2 bag record` leaves a split recording: a directory with
    // metadata.yaml and one MCAP file per episode reads the same as the single file.
    let dir = t.path("bag");
    python("make_ros2_bag.py", &[dir.to_str().unwrap(), "bag"]);
    let maps = [
        "action_topic=/joint_states",
        "state_topic=/cmd_vel",
        "episodes.gap=1.0",
        "align=hold",
    ];
    let out = t.path("bag.parquet");
    let args = ingest(
        "mcap",
        &maps,
        &[],
        dir.to_str().unwrap(),
        out.to_str().unwrap(),
    );
    ok(t.dir(), &args);
    let (bag, file) = (read(&out).1, read(&t.path("raw.parquet")).1);
    assert_eq!(bag.len(), file.len());
    for (b, f) in bag.iter().zip(&file) {
        // Only the task differs: it is named after the recording (`bag`, `raw`).
        assert!(
            b.frames == f.frames,
            "a rosbag2 directory reads as its single-file twin (episode {})",
            b.index
        );
        assert_eq!((&b.task, &f.task), (&"bag".to_owned(), &"raw".to_owned()));
    }
    std::fs::remove_file(dir.join("metadata.yaml")).unwrap();
    let out = t.path("bag_no_metadata.parquet");
    ok(
        t.dir(),
        &ingest(
            "mcap",
            &maps,
            &[],
            dir.to_str().unwrap(),
            out.to_str().unwrap(),
        ),
    );
    assert_eq!(
        read(&out).1.len(),
        2,
        "without metadata.yaml: every *.mcap by name"
    );
    // A Float32MultiArray action topic.
    let bag = t.path("raw.mcap");
    // The raw bag with `topic` as the action, its episodes split at the gap.
    let action_from = |topic: &str| {
        let out = t.path(&format!("{}.parquet", topic.trim_start_matches('/')));
        let action = format!("action_topic={topic}");
        ok(
            t.dir(),
            &ingest(
                "mcap",
                &[action.as_str(), "episodes.gap=1.0"],
                &[],
                bag.to_str().unwrap(),
                out.to_str().unwrap(),
            ),
        );
        read(&out)
    };
    let (meta, episodes) = action_from("/gripper");
    assert_eq!(
        meta.action_names,
        vec!["gripper_0", "gripper_1", "gripper_2"]
    );
    assert_eq!(episodes[1].frames[4].action, vec![4.0, 8.0, 0.5]);
    // A message type no library knows, read through the definition the bag carries: its
    // numbers in definition order, named by path; the header's stamp and the string left out.
    // Without `episodes.gap` the two episodes read as one, across the 3 s pause: a warning
    // says so; split at the gap, none.
    let warned = |maps: &[&str]| {
        let out = t.path(&format!("maps_{}.parquet", maps.len()));
        let result = flywheel(
            t.dir(),
            &ingest(
                "mcap",
                maps,
                &[],
                bag.to_str().unwrap(),
                out.to_str().unwrap(),
            ),
        );
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert!(result.status.success(), "{stderr}");
        stderr.contains("3.1 s pause in the camera stream")
    };
    assert!(warned(&["action_topic=/joint_states"]));
    assert!(!warned(&["action_topic=/joint_states", "episodes.gap=1.0"]));
    let (meta, episodes) = action_from("/arm_command");
    assert_eq!(
        meta.action_names,
        [
            "target[0]",
            "target[1]",
            "target[2]",
            "gripper",
            "closed",
            "offset.x",
            "offset.y",
            "offset.z",
            "extra[0]",
            "extra[1]"
        ]
    );
    for k in [0, 5, 18] {
        let kf = k as f32;
        let closed = (k % 2) as f32;
        let want = [
            kf / 10.0,
            -kf / 10.0,
            0.5,
            kf / 4.0,
            closed,
            1.0,
            2.0,
            3.0,
            kf,
            -kf,
        ];
        let got = &episodes[1].frames[k].action;
        assert!(
            got.len() == want.len() && got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-6),
            "frame {k}: {got:?}"
        );
    }
    // Nearest alignment at a lower rate picks every other frame.
    let out = t.path("5hz.parquet");
    ok(
        t.dir(),
        &ingest(
            "mcap",
            &["action_topic=/cmd_vel", "rate=5", "episodes.gap=1.0"],
            &["--image-size", "8x8"],
            bag.to_str().unwrap(),
            out.to_str().unwrap(),
        ),
    );
    let (meta, episodes) = read(&out);
    assert_eq!((meta.image_height, meta.image_width, meta.fps), (8, 8, 5.0));
    assert_eq!(episodes[0].frames.len(), 10);
    assert_eq!(red_green(&episodes[0], 3).0, 60);

    // The grid starts at the first camera frame, so one logged 3 ms before its action still
    // becomes a row; the summary line counts the camera frames no tick took (dropped) and
    // the ticks that repeat the frame before (duplicated).
    let late = t.path("late.mcap");
    python("make_ros2_bag.py", &[late.to_str().unwrap(), "late"]);
    // (rate, rows and camera frames spanned per episode, dropped, duplicated)
    for (rate, rows, spanned, dropped, duplicated) in [
        (None, 20, 20, 0, 0),
        (Some(5), 10, 19, 9, 0),
        (Some(20), 39, 20, 0, 19),
    ] {
        let out = t.path(&format!("late_{rate:?}.parquet"));
        let mut maps = vec![
            "action_topic=/gripper".to_owned(),
            "episodes.gap=1.0".into(),
        ];
        maps.extend(rate.map(|r| format!("rate={r}")));
        let maps: Vec<&str> = maps.iter().map(String::as_str).collect();
        let args = ingest(
            "mcap",
            &maps,
            &[],
            late.to_str().unwrap(),
            out.to_str().unwrap(),
        );
        let result = flywheel(t.dir(), &args);
        let stdout = String::from_utf8_lossy(&result.stdout);
        assert!(
            result.status.success(),
            "{stdout}{}",
            String::from_utf8_lossy(&result.stderr)
        );
        let (_, episodes) = read(&out);
        assert_eq!(episodes.len(), 2);
        for episode in &episodes {
            assert_eq!(episode.frames.len(), rows, "rate {rate:?}");
            assert_eq!(
                red_green(episode, 0).0,
                0,
                "the first camera frame is the first row"
            );
            assert_eq!(episode.frames[0].action, vec![0.0, 0.0, 0.5]);
        }
        let expect = format!(
            "of the {} camera frames they span, {} dropped, {} duplicated",
            2 * spanned,
            2 * dropped,
            2 * duplicated
        );
        assert!(stdout.contains(&expect), "rate {rate:?}: {stdout}");
    }
}

#[test]
fn foxglove_recordings_in_protobuf_and_json_are_read() {
    let t = Temp::new();
    for kind in ["protobuf", "json"] {
        let file = t.path(&format!("{kind}.mcap"));
        python("make_foxglove.py", &[file.to_str().unwrap(), kind]);
        let out = t.path(&format!("{kind}.parquet"));
        ok(
            t.dir(),
            &ingest(
                "mcap",
                &["action_topic=/command"],
                &[],
                file.to_str().unwrap(),
                out.to_str().unwrap(),
            ),
        );
        let (meta, episodes) = read(&out);
        assert_eq!(
            (meta.image_height, meta.image_width, meta.fps),
            (12, 16, 10.0)
        );
        assert_eq!(episodes.len(), 1);
        assert_eq!(episodes[0].frames.len(), 15);
        for k in [0, 9, 14] {
            // JSON frames are bgr8: the reader turns them into RGB.
            assert_eq!(
                red_green(&episodes[0], k),
                (10 * k as u8, 100),
                "{kind} {k}"
            );
        }
        assert!((episodes[0].frames[9].action[0] - 0.9).abs() < 1e-6);
    }
}

#[test]
fn lerobot_v2_1_and_v3_0_datasets_are_read() {
    let t = Temp::new();
    for version in ["v2.1", "v3.0"] {
        let dir = t.path(version);
        python("make_lerobot.py", &[dir.to_str().unwrap(), version]);
        let out = t.path(&format!("{version}.parquet"));
        ok(
            t.dir(),
            &ingest(
                "lerobot",
                &[],
                &[],
                dir.to_str().unwrap(),
                out.to_str().unwrap(),
            ),
        );
        let (meta, episodes) = read(&out);
        assert_eq!(meta.fps, 10.0);
        assert_eq!(
            meta.action_names,
            vec!["m0", "m1"],
            "names from {{\"motors\": [...]}}"
        );
        assert_eq!(meta.state_names, vec!["episode", "frame"]);
        assert_eq!(meta.tasks, vec!["push the block", "reach the goal"]);
        let lengths: Vec<usize> = episodes.iter().map(|e| e.frames.len()).collect();
        assert_eq!(lengths, vec![5, 6, 7], "{version}");
        let success: Vec<bool> = episodes.iter().map(|e| e.success).collect();
        assert_eq!(success, vec![true, false, true]);
        for (e, episode) in episodes.iter().enumerate() {
            assert_eq!(episode.task, meta.tasks[e % 2]);
            let last = episode.frames.len() - 1;
            for k in 0..=last {
                assert_eq!(red_green(episode, k), (10 * k as u8, 100 + e as u8));
                assert_eq!(episode.frames[k].state, vec![e as f32, k as f32]);
            }
            assert_eq!(episode.frames[2].action, vec![0.2, -0.2]);
            assert!(episode.frames[last].terminal && episode.frames[last].action == vec![0.0, 0.0]);
            // The last transition leads to the success frame.
            assert_eq!(episode.frames[last - 1].success, e != 1);
        }
    }
}

/// imageio-ffmpeg's static ffmpeg (a PyPI wheel), so the test needs no system ffmpeg.
fn pip_ffmpeg() -> String {
    let out = support::python()
        .args([
            "-c",
            "import imageio_ffmpeg; print(imageio_ffmpeg.get_ffmpeg_exe())",
        ])
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "imageio_ffmpeg: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_owned()
}

#[test]
fn lerobot_video_features_decode_through_ffmpeg() {
    let t = Temp::new();
    let ffmpeg = pip_ffmpeg();
    for version in ["v2.1", "v3.0"] {
        let dir = t.path(version);
        python(
            "make_lerobot.py",
            &[dir.to_str().unwrap(), version, "video"],
        );
        let out = t.path(&format!("{version}.parquet"));
        let result = Command::new(env!("CARGO_BIN_EXE_flywheel"))
            .args(ingest(
                "lerobot",
                &[],
                &[],
                dir.to_str().unwrap(),
                out.to_str().unwrap(),
            ))
            .env("FLYWHEEL_FFMPEG", &ffmpeg)
            .output()
            .expect("flywheel runs");
        assert!(
            result.status.success(),
            "{}",
            String::from_utf8_lossy(&result.stderr)
        );
        let (_, episodes) = read(&out);
        let lengths: Vec<usize> = episodes.iter().map(|e| e.frames.len()).collect();
        assert_eq!(lengths, vec![5, 6, 7], "{version}");
        for (e, episode) in episodes.iter().enumerate() {
            for k in 0..episode.frames.len() {
                // H.264 (lossless, but through YUV) leaves a level or two of colour error; the
                // frames are 10 levels apart, so each is the right one.
                let (red, green) = red_green(episode, k);
                assert!(
                    red.abs_diff(10 * k as u8) <= 3,
                    "{version} episode {e} frame {k}: {red}"
                );
                assert!(green.abs_diff(100 + e as u8) <= 3);
            }
        }
    }
    // Without ffmpeg, the error says what to install.
    let dir = t.path("v2.1");
    let out = t.path("none.parquet");
    let result = Command::new(env!("CARGO_BIN_EXE_flywheel"))
        .args(ingest(
            "lerobot",
            &[],
            &[],
            dir.to_str().unwrap(),
            out.to_str().unwrap(),
        ))
        .env("PATH", "/nonexistent")
        .env_remove("FLYWHEEL_FFMPEG")
        .output()
        .expect("flywheel runs");
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert_eq!(result.status.code(), Some(2));
    assert!(
        stderr.contains("video feature") && stderr.contains("ffmpeg"),
        "{stderr}"
    );
    assert!(!out.exists());
}

/// The real `lerobot` package (0.4.x; with torch, too heavy for the tests' own environment)
/// loads our LeRobot export offline, as it loads a dataset it wrote: the task string, a frame's
/// pixels and action, the normaliser's statistics. `FLYWHEEL_LEROBOT_PYTHON=VENV/bin/python3
/// cargo test --release --test ingest -- --ignored lerobot_itself` with a venv that has
/// `pip install lerobot`.
#[test]
#[ignore = "needs the lerobot package (and torch): FLYWHEEL_LEROBOT_PYTHON=VENV/bin/python3"]
fn lerobot_itself_loads_an_export() {
    let interpreter = std::env::var_os("FLYWHEEL_LEROBOT_PYTHON")
        .expect("FLYWHEEL_LEROBOT_PYTHON names a python3 with the lerobot package");
    let t = Temp::new();
    let source = t.path("source");
    python("make_lerobot.py", &[source.to_str().unwrap(), "v3.0"]);
    let table = t.path("data.parquet");
    let table_arg = table.to_str().unwrap();
    ok(
        t.dir(),
        &ingest("lerobot", &[], &[], source.to_str().unwrap(), table_arg),
    );
    let (_, episodes) = read(&table);
    let exported = t.path("exported");
    ok(
        t.dir(),
        &[
            "export",
            table_arg,
            "--format",
            "lerobot",
            "--out",
            exported.to_str().unwrap(),
        ],
    );
    // Episode 1's third frame, by its index over the whole dataset (LeRobot's rows are the
    // transitions: episode 0's terminal frame is no row).
    let (episode, frame) = (&episodes[1], 2);
    let index = episodes[0].transitions().count() + frame;
    let (red, green) = red_green(episode, frame);
    let mut args = vec![
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/python/check_lerobot_load.py")
            .display()
            .to_string(),
        exported.display().to_string(),
        episodes.len().to_string(),
        index.to_string(),
        episode.task.clone(),
        red.to_string(),
        green.to_string(),
    ];
    args.extend(episode.frames[frame].action.iter().map(|a| a.to_string()));
    let out = Command::new(interpreter)
        .args(&args)
        .output()
        .expect("the lerobot python runs");
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn exports_open_in_independent_readers_and_read_back_unchanged() {
    let t = Temp::new();
    let dir = t.path("lerobot");
    python("make_lerobot.py", &[dir.to_str().unwrap(), "v3.0"]);
    let table = t.path("data.parquet");
    ok(
        t.dir(),
        &ingest(
            "lerobot",
            &[],
            &[],
            dir.to_str().unwrap(),
            table.to_str().unwrap(),
        ),
    );
    let (_, original) = read(&table);

    // With `--json` each command's result is one JSON value on stdout.
    let json = |args: &[String]| -> serde_json::Value {
        let out = flywheel(t.dir(), args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON value")
    };
    let strings = |args: &[&str]| -> Vec<String> { args.iter().map(|a| (*a).to_owned()).collect() };
    let table_arg = table.to_str().unwrap();
    let inspected = json(&strings(&["inspect", table_arg, "--json"]));
    assert_eq!(inspected["episodes"], 3, "{inspected}");
    let (mcap, back) = (t.path("json.mcap"), t.path("json.parquet"));
    let (mcap, back) = (mcap.to_str().unwrap(), back.to_str().unwrap());
    let exported = json(&strings(&[
        "export", table_arg, "--format", "mcap", "--out", mcap, "--json",
    ]));
    assert_eq!(
        (&exported["episodes"], &exported["frames"]),
        (&3.into(), &18.into())
    );
    let ingested = json(&ingest("mcap", &[], &["--json"], mcap, back));
    assert_eq!(
        ingested["camera"],
        serde_json::json!({"frames": 18, "dropped": 0, "duplicated": 0}),
        "{ingested}"
    );

    // MCAP, raw and PNG frames: python's mcap reader (CRCs checked) and protobuf decoder.
    for (name, extra, images) in [
        ("raw.mcap", None, "raw"),
        ("png.mcap", Some("--compressed"), "compressed"),
    ] {
        let out = t.path(name);
        let mut args = vec![
            "export",
            table.to_str().unwrap(),
            "--format",
            "mcap",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(extra);
        ok(t.dir(), &args);
        python(
            "check_exports.py",
            &["mcap", out.to_str().unwrap(), "3", "18", "12", "16", images],
        );
        let back = t.path(&format!("{name}.parquet"));
        ok(
            t.dir(),
            // Our own export needs no mapping.
            &ingest(
                "mcap",
                &[],
                &[],
                out.to_str().unwrap(),
                back.to_str().unwrap(),
            ),
        );
        let (_, episodes) = read(&back);
        assert_eq!(episodes.len(), original.len());
        for (a, b) in original.iter().zip(&episodes) {
            assert_eq!(
                a.frames, b.frames,
                "{name}: frames, actions, state, rewards, flags"
            );
            assert_eq!((&a.task, &a.policy), (&b.task, &b.policy), "{name}");
        }
    }

    // LeRobot v3.0: pyarrow reads the columns and metadata; our reader gets the same episodes.
    let out = t.path("export");
    ok(
        t.dir(),
        &[
            "export",
            table.to_str().unwrap(),
            "--format",
            "lerobot",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    python(
        "check_exports.py",
        // 18 frames, 15 of them transitions (each episode's terminal frame is kept apart).
        &["lerobot", out.to_str().unwrap(), "3", "15", "12", "16"],
    );
    let back = t.path("export.parquet");
    ok(
        t.dir(),
        &ingest(
            "lerobot",
            &[],
            &[],
            out.to_str().unwrap(),
            back.to_str().unwrap(),
        ),
    );
    let (_, episodes) = read(&back);
    assert_eq!(episodes, original);
    // `--state` keeps the fields it names, in its order (LeRobot's PushT layout keeps the
    // agent's position); a field the table lacks is refused by name and writes nothing.
    let picked = t.path("picked");
    let picked_arg = picked.to_str().unwrap();
    ok(
        t.dir(),
        &[
            "export",
            table_arg,
            "--format",
            "lerobot",
            "--state",
            "frame,episode",
            "--out",
            picked_arg,
        ],
    );
    let back = t.path("picked.parquet");
    ok(
        t.dir(),
        &ingest("lerobot", &[], &[], picked_arg, back.to_str().unwrap()),
    );
    let (meta, episodes) = read(&back);
    assert_eq!(meta.state_names, ["frame", "episode"]);
    for (a, b) in original.iter().zip(&episodes) {
        for (fa, fb) in a.frames.iter().zip(&b.frames) {
            assert_eq!(fb.state, [fa.state[1], fa.state[0]]);
        }
    }
    fails(
        t.dir(),
        &[
            "export",
            table_arg,
            "--format",
            "lerobot",
            "--state",
            "agent_x",
            "--out",
            t.path("refused").to_str().unwrap(),
        ],
        &["no state field `agent_x`", "\"episode\", \"frame\""],
        &t.path("refused"),
    );
    // An existing ingest or export is never overwritten.
    fails(
        t.dir(),
        &ingest(
            "parquet",
            &[],
            &[],
            table.to_str().unwrap(),
            back.to_str().unwrap(),
        ),
        &["already exists"],
        &t.path("never"),
    );
    fails(
        t.dir(),
        &[
            "export",
            table.to_str().unwrap(),
            "--format",
            "lerobot",
            "--out",
            out.to_str().unwrap(),
        ],
        &["already exists"],
        &t.path("never"),
    );
    // Nor is any other file, in either format (an MCAP export used to replace it).
    let mcap = t.path("kept.mcap");
    std::fs::write(&mcap, b"not ours").unwrap();
    fails(
        t.dir(),
        &[
            "export",
            table.to_str().unwrap(),
            "--format",
            "mcap",
            "--out",
            mcap.to_str().unwrap(),
        ],
        &["already exists"],
        &t.path("never"),
    );
    assert_eq!(std::fs::read(&mcap).unwrap(), b"not ours");
}

#[test]
fn commands_take_the_artifact_status_prints_and_name_a_file_of_another_format() {
    let t = Temp::new();
    std::fs::write(
        t.path("p.yaml"),
        "name: one\nseed: 2\nstages:\n  collect:\n    kind: collect\n    params: {task: reach, \
         image_size: 8, max_steps: 6, behaviours: [{policy: expert, episodes: 2}]}\n",
    )
    .unwrap();
    ok(t.dir(), &["run", "p.yaml", "-q"]);
    let status = flywheel(t.dir(), &["status", "--json"]);
    let status: serde_json::Value = serde_json::from_slice(&status.stdout).unwrap();
    let artifact = status["stages"][0]["artifact"].as_str().unwrap().to_owned();
    // The directory `status` prints (its table is under `data/`), for inspect and export.
    ok(t.dir(), &["inspect", &artifact]);
    let lerobot = t.path("exported");
    let l = lerobot.to_str().unwrap();
    ok(
        t.dir(),
        &["export", &artifact, "--format", "lerobot", "--out", l],
    );
    let mcap = t.path("exported.mcap");
    let m = mcap.to_str().unwrap();
    ok(
        t.dir(),
        &["export", &artifact, "--format", "mcap", "--out", m],
    );
    // Files and directories of other formats are named, with the command that reads them.
    let never = t.path("never");
    let n = never.to_str().unwrap();
    for (named, needles) in [
        (m, &["an MCAP file", "flywheel ingest --format mcap"][..]),
        (
            l,
            &["a LeRobot dataset", "flywheel ingest --format lerobot"],
        ),
    ] {
        fails(t.dir(), &["inspect", named], needles, &never);
        fails(
            t.dir(),
            &["export", named, "--format", "lerobot", "--out", n],
            needles,
            &never,
        );
    }
    let store = t.path("artifacts");
    fails(
        t.dir(),
        &["inspect", store.to_str().unwrap()],
        &["no trajectories.parquet here"],
        &never,
    );
    // A table with no rows is refused at export, not written as an empty dataset.
    let table = t.dir().join(&artifact).join("data/trajectories.parquet");
    let empty = t.path("empty.parquet");
    let out = support::python()
        .args([
            "-c",
            "import sys, pyarrow.parquet as pq; t = pq.read_table(sys.argv[1]); \
             pq.write_table(t.slice(0, 0), sys.argv[2])",
        ])
        .arg(&table)
        .arg(&empty)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    fails(
        t.dir(),
        &[
            "export",
            empty.to_str().unwrap(),
            "--format",
            "lerobot",
            "--out",
            n,
        ],
        &["empty.parquet", "no episodes", "nothing to export"],
        &never,
    );
}

#[test]
fn bad_inputs_fail_clearly_and_write_nothing() {
    let t = Temp::new();
    let bag = t.path("bag.mcap");
    python("make_ros2_bag.py", &[bag.to_str().unwrap(), "raw"]);
    let out = t.path("out.parquet");
    let o = out.to_str().unwrap();
    let b = bag.to_str().unwrap();

    fails(
        t.dir(),
        &ingest("mcap", &["action_topic=/nope"], &[], b, o),
        &["bag.mcap", "`/nope` is not in the file", "/joint_states"],
        &out,
    );
    // A bag our export did not write needs its action topic named.
    fails(
        t.dir(),
        &ingest("mcap", &[], &[], b, o),
        &["bag.mcap", "`action_topic` is required", "/joint_states"],
        &out,
    );
    // A directory that is no bag, and a bag of another storage.
    let empty = t.path("empty_bag");
    std::fs::create_dir(&empty).unwrap();
    let e = empty.to_str().unwrap();
    fails(
        t.dir(),
        &ingest("mcap", &["action_topic=/joint_states"], &[], e, o),
        &["empty_bag", "no MCAP files"],
        &out,
    );
    std::fs::write(
        empty.join("metadata.yaml"),
        "rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n  relative_file_paths: [a.db3]\n",
    )
    .unwrap();
    fails(
        t.dir(),
        &ingest("mcap", &["action_topic=/joint_states"], &[], e, o),
        &["metadata.yaml", "storage `sqlite3`", "ros2 bag convert"],
        &out,
    );
    fails(
        t.dir(),
        &ingest("mcap", &["action_topic=/camera/image"], &[], b, o),
        &[
            "topic `/camera/image` message 0",
            "not a supported vector message",
        ],
        &out,
    );
    fails(
        t.dir(),
        &ingest("mcap", &["action_topc=/joint_states"], &[], b, o),
        &["unknown field `action_topc`"],
        &out,
    );

    let bytes = std::fs::read(&bag).unwrap();
    let cut = t.path("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    fails(
        t.dir(),
        &ingest(
            "mcap",
            &["action_topic=/joint_states"],
            &[],
            cut.to_str().unwrap(),
            o,
        ),
        &["cut.mcap", "truncated"],
        &out,
    );
    let mut flipped = bytes.clone();
    // Inside the (zstd) chunk of messages: the decompression or the chunk CRC fails.
    let middle = flipped.len() * 3 / 10;
    flipped[middle..middle + 64].fill(0xAB);
    let bad = t.path("corrupt.mcap");
    std::fs::write(&bad, &flipped).unwrap();
    fails(
        t.dir(),
        &ingest(
            "mcap",
            &["action_topic=/joint_states"],
            &[],
            bad.to_str().unwrap(),
            o,
        ),
        &["corrupt.mcap"],
        &out,
    );

    let dir = t.path("lerobot");
    python("make_lerobot.py", &[dir.to_str().unwrap(), "v2.1"]);
    let d = dir.to_str().unwrap();
    let episodes = dir.join("meta/episodes.jsonl");
    let text = std::fs::read_to_string(&episodes).unwrap();
    std::fs::write(&episodes, text.replace("\"length\": 6", "\"length\": 9")).unwrap();
    fails(
        t.dir(),
        &ingest("lerobot", &[], &[], d, o),
        &["episode 1", "length 9", "6 rows"],
        &out,
    );
    std::fs::write(&episodes, text).unwrap();
    fails(
        t.dir(),
        &ingest("lerobot", &["action=observation.effort"], &[], d, o),
        &[
            "info.json",
            "feature `observation.effort` is not in `features`",
        ],
        &out,
    );
    let info = dir.join("meta/info.json");
    let original = std::fs::read_to_string(&info).unwrap();
    std::fs::write(&info, original.replace("v2.1", "v9.9")).unwrap();
    fails(
        t.dir(),
        &ingest("lerobot", &[], &[], d, o),
        &["codebase_version `v9.9`"],
        &out,
    );
    std::fs::write(&info, original).unwrap();
    let data = dir.join("data/chunk-000/episode_000001.parquet");
    let data_bytes = std::fs::read(&data).unwrap();
    std::fs::write(&data, &data_bytes[..data_bytes.len() / 2]).unwrap();
    fails(
        t.dir(),
        &ingest("lerobot", &[], &[], d, o),
        &["episode_000001.parquet"],
        &out,
    );
}

#[test]
fn an_ingest_stage_merges_sources_and_feeds_a_world_model() {
    let t = Temp::new();
    python(
        "make_ros2_bag.py",
        &[t.path("bag.mcap").to_str().unwrap(), "compressed"],
    );
    python(
        "make_lerobot.py",
        &[t.path("demos").to_str().unwrap(), "v3.0"],
    );
    let pipeline = t.path("real.yaml");
    std::fs::write(
        &pipeline,
        "name: real\nstore: artifacts\nstages:\n  ingest:\n    kind: ingest\n    inputs: {bag: file:bag.mcap, demos: file:demos}\n    params:\n      image_size: [16, 16]\n      sources:\n        bag: {format: mcap, action_topic: /joint_states, episodes: {gap: 1.0}, success_at_end: true}\n        demos: {format: lerobot, state: \"\"}\n  world_model:\n    kind: train_world_model\n    inputs: {data: ingest.data}\n    params: {steps: 4, batch_size: 4, channels: [8, 16], cond_dim: 16, context_frames: 2, checkpoint_every: 2}\n",
    )
    .unwrap();
    ok(t.dir(), &["run", "real.yaml", "-q"]);
    let status = flywheel(t.dir(), &["status", "--json"]);
    let status: serde_json::Value = serde_json::from_slice(&status.stdout).expect("status JSON");
    let stages = status["stages"].as_array().expect("stages");
    let ingest = stages
        .iter()
        .find(|s| s["name"] == "ingest")
        .expect("ingest stage");
    let data = t
        .dir()
        .join(ingest["artifact"].as_str().unwrap())
        .join("data/trajectories.parquet");
    let (meta, episodes) = read(&data);
    assert_eq!(episodes.len(), 5, "2 bag episodes + 3 LeRobot episodes");
    assert_eq!((meta.image_height, meta.image_width), (16, 16));
    let policies: Vec<&str> = episodes.iter().map(|e| e.policy.as_str()).collect();
    assert_eq!(
        policies,
        vec!["mcap", "mcap", "lerobot", "lerobot", "lerobot"]
    );
    assert!(episodes[0].success, "success_at_end");
    assert!(stages.iter().any(|s| s["name"] == "world_model"));
    // Cached: a second plan recomputes nothing.
    let plan = flywheel(t.dir(), &["plan", "real.yaml", "--json"]);
    let plan: serde_json::Value = serde_json::from_slice(&plan.stdout).expect("plan JSON");
    for entry in plan.as_array().expect("entries") {
        assert_eq!(entry["state"], "cached", "{entry}");
    }
}
