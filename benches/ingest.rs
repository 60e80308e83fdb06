//! Ingest throughput (frames/s) for a ROS 2 bag and a LeRobot dataset, next to reference
//! readers of the same files in Python (mcap-ros2-support; pyarrow + PIL), when they are
//! installed (`pip install -r tests/python/requirements.txt`). `cargo bench --bench ingest`.
//!
//! The bag (written here with our CDR encoder and the mcap crate): 64x64 rgb8
//! `sensor_msgs/msg/Image` at 30 Hz and `sensor_msgs/msg/JointState` at 100 Hz, zstd chunks.
//! The LeRobot dataset: the same frames as PNG in a v3.0 layout (written by our exporter).

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

use flywheel::data::dataset::Options;
use flywheel::data::ingest::{self, Source};
use flywheel::data::lerobot;
use flywheel::data::mcap::{self as bag, ros2};

const FRAMES: usize = 3000;
const SIZE: u32 = 64;

fn pixels(k: usize) -> Vec<u8> {
    (0..SIZE * SIZE * 3)
        .map(|i| ((i as usize * 7 + k * 13) % 251) as u8)
        .collect()
}

fn header(ns: u64) -> ros2::Header {
    ros2::Header {
        stamp: ros2::Time {
            sec: (ns / 1_000_000_000) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        },
        frame_id: "camera".into(),
    }
}

fn write_bag(path: &Path) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut writer = mcap::WriteOptions::new()
        .profile("ros2")
        .create(file)
        .unwrap();
    let none = BTreeMap::new();
    let image_schema = writer
        .add_schema(
            "sensor_msgs/msg/Image",
            "ros2msg",
            ros2::image_msgdef().as_bytes(),
        )
        .unwrap();
    let joint_schema = writer
        .add_schema(
            "sensor_msgs/msg/JointState",
            "ros2msg",
            ros2::joint_state_msgdef().as_bytes(),
        )
        .unwrap();
    let camera = writer
        .add_channel(image_schema, "/camera/image", "cdr", &none)
        .unwrap();
    let joints = writer
        .add_channel(joint_schema, "/joint_states", "cdr", &none)
        .unwrap();
    let mut messages: Vec<(u64, u16, Vec<u8>)> = Vec::new();
    for k in 0..FRAMES {
        let ns = k as u64 * 1_000_000_000 / 30;
        let data = pixels(k);
        let image = ros2::Image {
            header: header(ns),
            height: SIZE,
            width: SIZE,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: SIZE * 3,
            data: &data,
        };
        messages.push((ns, camera, ros2::encode(&image).unwrap()));
    }
    for k in 0..FRAMES * 10 / 3 {
        let ns = k as u64 * 10_000_000;
        let t = ns as f64 / 1e9;
        let state = ros2::JointState {
            header: header(ns),
            name: vec!["j0".into(), "j1".into()],
            position: vec![t.sin(), t.cos()],
            ..Default::default()
        };
        messages.push((ns, joints, ros2::encode(&state).unwrap()));
    }
    messages.sort_by_key(|m| m.0);
    for (sequence, (ns, channel_id, data)) in messages.into_iter().enumerate() {
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: sequence as u32,
            log_time: ns,
            publish_time: ns,
        };
        writer.write_to_known_channel(&header, &data).unwrap();
    }
    writer.finish().unwrap();
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let bag_path = dir.path().join("bench.mcap");
    write_bag(&bag_path);
    let bag_source = Source::Mcap(bag::Mapping {
        image_topic: Some("/camera/image".into()),
        action_topic: Some("/joint_states".into()),
        state_topic: None,
        joint_field: bag::JointField::Position,
        rate: None,
        align: bag::Align::Nearest,
        episodes: bag::Boundaries::File,
        task: None,
        reward_topic: None,
        success_at_end: false,
    });
    let options = Options::default();
    println!(
        "ingest, {} rayon threads, {FRAMES} frames of {SIZE}x{SIZE}",
        rayon::current_num_threads()
    );
    let start = Instant::now();
    let dataset = ingest::read(&bag_source, &bag_path, &options).unwrap();
    let bag_seconds = start.elapsed().as_secs_f64();
    let frames = dataset.episodes[0].frames.len();
    assert_eq!(frames, FRAMES);
    let bag_rate = frames as f64 / bag_seconds;

    // What `flywheel ingest` adds: writing the trajectory table (PNG frames, zstd).
    let start = Instant::now();
    ingest::save(dataset.clone(), &dir.path().join("table.parquet")).unwrap();
    let save_seconds = start.elapsed().as_secs_f64();

    let lerobot_dir = dir.path().join("lerobot");
    lerobot::write(&dataset, &lerobot_dir).unwrap();
    let start = Instant::now();
    let read_back =
        ingest::read(&Source::Lerobot(Default::default()), &lerobot_dir, &options).unwrap();
    let lerobot_rate = read_back.episodes[0].frames.len() as f64 / start.elapsed().as_secs_f64();
    println!("  ROS 2 bag (rgb8 Image, CDR)    {bag_rate:>8.0} frames/s read");
    println!(
        "  ROS 2 bag -> trajectory table  {:>8.0} frames/s read + written",
        frames as f64 / (bag_seconds + save_seconds)
    );
    println!("  LeRobot v3.0 (PNG in Parquet)  {lerobot_rate:>8.0} frames/s read");

    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/reference_ingest.py");
    let reference = Command::new("python3")
        .arg(script)
        .arg(&bag_path)
        .arg(&lerobot_dir)
        .output();
    match reference {
        Ok(out) if out.status.success() => {
            let text = String::from_utf8_lossy(&out.stdout);
            for line in text.lines() {
                let parts: Vec<&str> = line.split_whitespace().collect();
                if let [name, frames, seconds] = parts.as_slice() {
                    let rate = frames.parse::<f64>().unwrap_or(0.0)
                        / seconds.parse::<f64>().unwrap_or(1.0);
                    let ours = if *name == "bag" {
                        bag_rate
                    } else {
                        lerobot_rate
                    };
                    println!(
                        "  reference {name:<8} (python) {rate:>8.0} frames/s; flywheel / reference {:.2}x",
                        ours / rate
                    );
                }
            }
        }
        Ok(out) => println!(
            "  reference readers failed (pip install -r tests/python/requirements.txt): {}",
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or_default()
        ),
        Err(e) => println!("  reference readers skipped: python3 not runnable ({e})"),
    }
}
