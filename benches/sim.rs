//! Simulator and trajectory-table throughput, each next to a reference run in the same process:
//! rendered env steps/s at 32x32 and 64x64 (reference: the same steps without rendering),
//! and Parquet write MB/s for raw frames and PNG frames (reference: raw).
//!
//! `cargo bench --bench sim`. Target: >= 20k rendered steps/s at 32x32 on 2 cores.

use std::time::Instant;

use flywheel::data::trajectory::{ImageEncoding, TrajectoryReader, TrajectoryWriter};
use flywheel::sim::policy::Scripted;
use flywheel::sim::rollout::{EpisodeJob, run_episodes};
use flywheel::sim::{Env, EnvConfig, TaskKind, World};
use flywheel::stages::artifacts::dataset_meta;
use rayon::prelude::*;

/// Steps per second over `envs` environments stepped in parallel with random actions.
fn steps_per_second(task: TaskKind, size: u32, render: bool, envs: usize, steps: usize) -> f64 {
    let cfg = EnvConfig {
        task,
        image_size: if render { size } else { 1 },
        max_steps: u32::MAX,
    };
    let start = Instant::now();
    (0..envs).into_par_iter().for_each(|i| {
        let mut env = Env::new(cfg);
        env.reset(i as u64);
        let mut a = 0.3f32;
        for t in 0..steps {
            a = (a * 3.7 * (1.0 - a)).clamp(0.01, 0.99); // cheap deterministic "random" actions
            let action = if task == TaskKind::Pusht {
                vec![a * 512.0, (1.0 - a) * 512.0]
            } else {
                vec![2.0 * a - 1.0, 1.0 - 2.0 * a]
            };
            std::hint::black_box(env.step(&action));
            if t % 50 == 49 {
                env.reset((i * 1000 + t) as u64);
            }
        }
    });
    (envs * steps) as f64 / start.elapsed().as_secs_f64()
}

fn main() {
    let threads = rayon::current_num_threads();
    println!("simulator, {threads} rayon threads, random actions, resets every 50 steps");
    for (task, size, steps) in [
        (TaskKind::Push, 32, 4000),
        (TaskKind::Push, 64, 2000),
        (TaskKind::Reach, 32, 4000),
        (TaskKind::Pusht, 96, 500),
    ] {
        let rendered = steps_per_second(task, size, true, 16, steps);
        let physics = steps_per_second(task, size, false, 16, steps);
        println!(
            "  {:<6} {size:>3}x{size:<3} {rendered:>9.0} steps/s rendered, {physics:>9.0} physics only ({:.2}x)",
            task.name(),
            physics / rendered
        );
    }

    let cfg = EnvConfig {
        task: TaskKind::Push,
        image_size: 32,
        max_steps: 50,
    };
    let policy = Scripted::Noisy { std: 0.3 };
    let jobs: Vec<EpisodeJob> = (0..200)
        .map(|i| EpisodeJob {
            policy: &policy,
            seed: i,
            index: i as i64,
        })
        .collect();
    let episodes = run_episodes(cfg, &jobs, &|| {});
    let rows: usize = episodes.iter().map(|e| e.frames.len()).sum();
    let raw_mb = (rows * 32 * 32 * 3) as f64 / 1e6;
    println!(
        "trajectory table, push 32x32, {} episodes, {rows} rows ({raw_mb:.1} MB of raw frames)",
        episodes.len()
    );
    let dir = tempfile::tempdir().expect("temp dir");
    let mut reference = 0.0;
    for encoding in [ImageEncoding::Raw, ImageEncoding::Png] {
        let path = dir.path().join(format!("{encoding:?}.parquet"));
        let start = Instant::now();
        let mut w = TrajectoryWriter::create(
            &path,
            dataset_meta(&World::Builtin(cfg), encoding).expect("meta"),
        )
        .expect("writer");
        for e in &episodes {
            w.write(e.clone()).expect("write");
        }
        w.finish().expect("finish");
        let write = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let n = TrajectoryReader::open(&path).expect("open").count();
        let read = start.elapsed().as_secs_f64();
        assert_eq!(n, episodes.len());
        let size = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0) as f64 / 1e6;
        if encoding == ImageEncoding::Raw {
            reference = write;
        }
        println!(
            "  {:<4} write {:>7.1} MB/s of frames ({:.2}x raw's time), read {:>7.1} MB/s, file {size:.2} MB",
            format!("{encoding:?}").to_lowercase(),
            raw_mb / write,
            write / reference,
            raw_mb / read,
        );
    }
}
