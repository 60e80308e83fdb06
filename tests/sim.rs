//! The ground-truth simulator: determinism, expert quality, the trajectory table round trip and
//! an independent reader (pyarrow).

mod support;

use flywheel::data::trajectory::{
    Episode, Frame, ImageEncoding, TrajectoryReader, TrajectoryWriter,
};
use flywheel::sim::policy::Scripted;
use flywheel::sim::rollout::{EpisodeJob, run_episode, run_episodes};
use flywheel::sim::{Env, EnvConfig, Split, TaskKind, World, episode_seed};
use flywheel::stages::artifacts::dataset_meta;

fn config(task: TaskKind, size: u32) -> EnvConfig {
    EnvConfig {
        task,
        image_size: size,
        max_steps: task.default_max_steps(),
    }
}

#[test]
fn the_same_seed_gives_the_same_episode() {
    for task in TaskKind::ALL {
        let cfg = EnvConfig {
            max_steps: 40,
            ..config(task, 32)
        };
        let policy = Scripted::Noisy { std: 0.3 };
        let a = run_episode(cfg, &policy, 7, 0);
        let b = run_episode(cfg, &policy, 7, 0);
        assert_eq!(a, b, "{task:?}");
        let c = run_episode(cfg, &policy, 8, 0);
        assert_ne!(
            a.frames[0].image, c.frames[0].image,
            "{task:?}: seeds 7 and 8 start alike"
        );
    }
}

#[test]
fn frames_have_the_configured_size_and_show_the_scene() {
    for size in [32, 64, 96] {
        let mut env = Env::new(config(TaskKind::Push, size));
        let obs = env.reset(3);
        assert_eq!(obs.image.len(), (size * size * 3) as usize);
        // Background, goal, block and agent: several distinct colours, anti-aliased edges.
        let mut colours: Vec<[u8; 3]> = obs.image.chunks(3).map(|p| [p[0], p[1], p[2]]).collect();
        colours.sort();
        colours.dedup();
        assert!(colours.len() > 8, "{size}: only {} colours", colours.len());
    }
}

fn validation_episodes(task: TaskKind, policy: &Scripted, episodes: u64) -> Vec<Episode> {
    let jobs: Vec<EpisodeJob> = (0..episodes)
        .map(|i| EpisodeJob {
            policy,
            seed: episode_seed(1, Split::Validation, i),
            index: i as i64,
        })
        .collect();
    run_episodes(config(task, 32), &jobs, &|| {})
}

fn success_rate(task: TaskKind, policy: &Scripted, episodes: u64) -> f64 {
    let eps = validation_episodes(task, policy, episodes);
    eps.iter().filter(|e| e.success).count() as f64 / episodes as f64
}

/// The PushT expert plans its pushes in copies of the world (docs/results/pusht.md has its
/// rate on 200 episodes); here 10, and that it plays the same episode twice alike. The task's
/// rules on the state vector (what refine's state judge applies to the state read from a
/// frame) agree with the simulator, and the progress potential rises over a solved episode.
#[test]
fn the_pusht_expert_solves_most_episodes_and_plays_them_the_same_twice() {
    let task = TaskKind::Pusht;
    let eps = validation_episodes(task, &Scripted::Expert, 10);
    let expert = eps.iter().filter(|e| e.success).count() as f64 / 10.0;
    assert!(expert >= 0.8, "pusht expert: {expert}");
    for e in &eps {
        // Frame t + 1 is what transition t's `success` judged.
        for pair in e.frames.windows(2) {
            assert_eq!(task.solved(&pair[1].state), Some(pair[0].success));
            // Stricter than the rule, never solved where the rule is not.
            if task.solved_within(&pair[1].state, 0.5) == Some(true) {
                assert!(pair[0].success);
            }
        }
        let potential = |f: &Frame| task.progress(&f.state).expect("a PushT state");
        let (first, last) = (&e.frames[0], e.frames.last().expect("frames"));
        if e.success {
            assert!(potential(last) > potential(first), "episode {}", e.index);
            assert!(task.goal_distance(&last.state) < task.goal_distance(&first.state));
        }
    }
    let cfg = config(TaskKind::Pusht, 16);
    let once = run_episode(cfg, &Scripted::Expert, 5, 0);
    assert_eq!(once, run_episode(cfg, &Scripted::Expert, 5, 0));
}

#[test]
fn the_push_expert_succeeds_at_least_90_percent_and_random_rarely() {
    let expert = success_rate(TaskKind::Push, &Scripted::Expert, 200);
    assert!(expert >= 0.9, "push expert: {expert}");
    let random = success_rate(TaskKind::Push, &Scripted::Random, 100);
    assert!(random < 0.2, "push random: {random}");
    let reach = success_rate(TaskKind::Reach, &Scripted::Expert, 100);
    assert!(reach >= 0.99, "reach expert: {reach}");
}

/// The pixel reading of push success (what `evaluate` applies to imagined frames) against the
/// simulator's own success on real frames: the block's centre is found to about a pixel, so
/// only frames within a pixel of the success boundary (0.05, or 0.08 for `push_disc`) may
/// disagree.
#[test]
fn push_success_read_from_the_pixels_agrees_with_the_simulator() {
    for task in [TaskKind::Push, TaskKind::PushDisc] {
        pixel_reading_agrees(task);
    }
}

fn pixel_reading_agrees(task: TaskKind) {
    let cfg = config(task, 32);
    let noisy = Scripted::Noisy { std: 0.3 };
    let jobs: Vec<EpisodeJob> = (0..60)
        .map(|i| EpisodeJob {
            policy: if i % 2 == 0 {
                &Scripted::Expert
            } else {
                &noisy
            },
            seed: episode_seed(1, Split::Validation, i),
            index: i as i64,
        })
        .collect();
    let (mut frames, mut agree, mut solved, mut solved_seen) = (0, 0, 0, 0);
    let mut potential_error = Vec::new();
    for e in run_episodes(cfg, &jobs, &|| {}) {
        let first = &e.frames[0].image;
        // The progress potential read from the pixels follows the true one.
        for f in &e.frames {
            if let (Some(seen), Some(truth)) = (
                task.depicted_progress(first, &f.image, 32),
                task.progress(&f.state),
            ) {
                potential_error.push((seen - truth).abs());
            }
        }
        // Frame t + 1 is what transition t's `success` judged.
        for pair in e.frames.windows(2) {
            let seen = task.depicted_success(first, &pair[1].image, 32);
            let seen =
                seen.unwrap_or_else(|| panic!("episode {}: block or goal not found", e.index));
            frames += 1;
            agree += usize::from(seen == pair[0].success);
            // The rule on the state agrees with the simulator exactly.
            assert_eq!(task.solved(&pair[1].state), Some(pair[0].success));
            solved += usize::from(pair[0].success);
            solved_seen += usize::from(pair[0].success && seen);
        }
    }
    assert!(solved >= 50, "{solved} solved frames");
    assert!(
        agree as f64 >= 0.99 * frames as f64,
        "{task:?}: {agree} of {frames} frames agree"
    );
    assert!(
        solved_seen as f64 >= 0.9 * solved as f64,
        "{task:?}: {solved_seen} of {solved} solved frames seen"
    );
    potential_error.sort_by(f32::total_cmp);
    let median = potential_error[potential_error.len() / 2];
    assert!(
        potential_error.len() > 1000 && median < 0.03,
        "median |depicted - true potential| {median} over {} frames",
        potential_error.len()
    );
}

#[test]
fn a_trajectory_table_round_trips_in_both_image_encodings() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = EnvConfig {
        max_steps: 30,
        ..config(TaskKind::Push, 32)
    };
    let episodes: Vec<_> = (0..5)
        .map(|i| run_episode(cfg, &Scripted::Noisy { std: 0.2 }, 100 + i, i as i64))
        .collect();
    for encoding in [ImageEncoding::Raw, ImageEncoding::Png] {
        let path = dir.path().join(format!("{encoding:?}.parquet"));
        let meta = dataset_meta(&World::Builtin(cfg), encoding).expect("meta");
        let mut w = TrajectoryWriter::create(&path, meta.clone()).unwrap();
        for e in &episodes {
            w.write(e.clone()).unwrap();
        }
        let rows = w.finish().unwrap();
        assert_eq!(
            rows as usize,
            episodes.iter().map(|e| e.frames.len()).sum::<usize>()
        );
        let (read_meta, read) = TrajectoryReader::read_all(&path).unwrap();
        assert_eq!(read_meta, meta);
        assert_eq!(read, episodes, "{encoding:?}");
    }
}

#[test]
fn a_bad_episode_is_refused_and_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = EnvConfig {
        max_steps: 5,
        ..config(TaskKind::Reach, 32)
    };
    let path = dir.path().join("t.parquet");
    let mut w = TrajectoryWriter::create(
        &path,
        dataset_meta(&World::Builtin(cfg), ImageEncoding::Raw).expect("meta"),
    )
    .unwrap();
    let mut e = run_episode(cfg, &Scripted::Expert, 1, 0);
    e.frames[2].state.pop();
    let err = w.write(e).unwrap_err().to_string();
    assert!(
        err.contains("episode 0 frame 2: state has 3 values, the dataset 4"),
        "{err}"
    );
    drop(w);
    assert!(!path.exists());
    let err = TrajectoryReader::open(&dir.path().join("missing.parquet"))
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("missing.parquet"), "{err}");
}

#[test]
fn pyarrow_reads_the_documented_columns() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = EnvConfig {
        max_steps: 20,
        ..config(TaskKind::Pusht, 96)
    };
    for encoding in [ImageEncoding::Raw, ImageEncoding::Png] {
        let path = dir.path().join("t.parquet");
        let mut w = TrajectoryWriter::create(
            &path,
            dataset_meta(&World::Builtin(cfg), encoding).expect("meta"),
        )
        .unwrap();
        let mut rows = 0;
        for i in 0..3 {
            let e = run_episode(cfg, &Scripted::Random, i, i as i64);
            rows += e.frames.len();
            w.write(e).unwrap();
        }
        w.finish().unwrap();
        let script = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/python/check_trajectory.py"
        );
        let out = support::python()
            .args([script, path.to_str().unwrap(), &rows.to_string()])
            .output()
            .expect("python3 runs");
        assert!(
            out.status.success(),
            "pyarrow check failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// The re-implemented PushT against the original: gym-pusht (pymunk) from PyPI, reset to
/// each of our expert episodes' first state, steps through its recorded actions open loop.
/// Before the first contact the two worlds agree to rounding; after it rapier's and
/// Chipmunk's contacts part a little (docs/results/pusht.md has 50 steps of it).
#[test]
fn gym_pusht_replays_our_expert_episodes_as_they_went_here() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(TaskKind::Pusht, 16);
    let jobs: Vec<EpisodeJob> = (0..8)
        .map(|i| EpisodeJob {
            policy: &Scripted::Expert,
            seed: episode_seed(2, Split::Validation, i),
            index: i as i64,
        })
        .collect();
    let episodes = run_episodes(cfg, &jobs, &|| {});
    let path = dir.path().join("pusht.parquet");
    let mut w = TrajectoryWriter::create(
        &path,
        dataset_meta(&World::Builtin(cfg), ImageEncoding::Png).expect("meta"),
    )
    .unwrap();
    for e in episodes {
        w.write(e).unwrap();
    }
    w.finish().unwrap();
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/python/pusht_against_gym.py"
    );
    let out = support::python()
        .args([script, path.to_str().unwrap(), "10"])
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let value = |key: &str| report[key].as_f64().unwrap();
    // A start where the agent overlaps the block is pushed apart differently by the two
    // engines; the others land alike.
    assert!(value("exact_after_first_step") >= 6.0, "{stdout}");
    assert!(
        report["position_mean"][9].as_f64().unwrap() < 1.0,
        "{stdout}"
    );
    assert!(value("succeeded_here") >= 6.0, "{stdout}");
    assert!(value("best_coverage_in_gym_pusht") >= 0.8, "{stdout}");
}

/// `drift` keeps one offset from the expert for a whole episode (whatever the step's
/// generator draws) and draws another for the next episode.
#[test]
fn a_drift_keeps_its_offset_through_an_episode() {
    use flywheel::sim::policy::{ActContext, Policy};
    use rand::SeedableRng;
    let expert = || vec![0.25, -0.5];
    let drift = Scripted::Drift { std: 0.5 };
    let act = |episode: u64, step: u64| {
        let ctx = ActContext {
            expert: &expert,
            low: &[-1.0, -1.0],
            high: &[1.0, 1.0],
            episode,
            history: &[],
        };
        let mut rng = rand_pcg::Pcg64::seed_from_u64(step);
        let obs = Env::new(config(TaskKind::Push, 16)).reset(episode);
        drift.act(&obs, &ctx, &mut rng)
    };
    let first = act(11, 0);
    assert_eq!(first, act(11, 1));
    assert_ne!(first, expert(), "no offset");
    assert_ne!(first, act(12, 0), "episodes 11 and 12 drift alike");
    // Its pushes miss more often than the expert's, and some still land.
    let rate = success_rate(TaskKind::Push, &drift, 60);
    assert!(rate > 0.0 && rate < 0.9, "drift success {rate}");
}

#[test]
fn the_pusher_stays_inside_the_walls_and_in_the_picture() {
    // Full speed into each corner for a whole episode: a kinematic pusher is not stopped by
    // static walls, so without its own limit it would leave the arena (and every frame).
    for task in [TaskKind::Reach, TaskKind::Push, TaskKind::PushDisc] {
        for action in [[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]] {
            let mut env = Env::new(config(task, 32));
            let first = env.reset(3).image;
            let mut last = first.clone();
            for _ in 0..50 {
                let step = env.step(&action);
                let (x, y) = (step.observation.state[0], step.observation.state[1]);
                assert!(
                    (0.04..=0.96).contains(&x) && (0.04..=0.96).contains(&y),
                    "{task:?} under {action:?}: the pusher is at ({x}, {y})"
                );
                last = step.observation.image;
            }
            // The pusher's blue is still drawn in the last frame.
            let blue = last
                .chunks(3)
                .filter(|p| p[2] > 180 && p[0] < 100 && p[1] < 130)
                .count();
            assert!(
                blue > 0,
                "{task:?} under {action:?}: no pusher in the last frame"
            );
        }
    }
}
