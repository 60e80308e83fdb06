//! Success rates of the scripted behaviour policies on held-out seeds, per task:
//! `cargo run --release --example expert_rates [EPISODES] [TASK]`, with the time per step.

use flywheel::sim::policy::Scripted;
use flywheel::sim::rollout::{EpisodeJob, run_episodes};
use flywheel::sim::{EnvConfig, Split, TaskKind, episode_seed};

fn main() {
    let episodes: u64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(200);
    let only = std::env::args().nth(2);
    for task in TaskKind::ALL {
        if only.as_deref().is_some_and(|name| name != task.name()) {
            continue;
        }
        let cfg = EnvConfig {
            task,
            image_size: 32,
            max_steps: task.default_max_steps(),
        };
        for policy in [
            Scripted::Expert,
            Scripted::Noisy { std: 0.3 },
            Scripted::Random,
            Scripted::Drift { std: 0.5 },
            Scripted::Drift { std: 0.3 },
        ] {
            let jobs: Vec<EpisodeJob> = (0..episodes)
                .map(|i| EpisodeJob {
                    policy: &policy,
                    seed: episode_seed(0, Split::Validation, i),
                    index: i as i64,
                })
                .collect();
            let clock = std::time::Instant::now();
            let eps = run_episodes(cfg, &jobs, &|| {});
            let seconds = clock.elapsed().as_secs_f64();
            let ok = eps.iter().filter(|e| e.success).count();
            let steps: usize = eps.iter().map(|e| e.frames.len() - 1).sum();
            let best: f32 = eps
                .iter()
                .map(|e| e.frames.iter().map(|f| f.reward).fold(0.0, f32::max))
                .sum::<f32>()
                / episodes as f32;
            println!(
                "{:<6} {:<18} {ok:>4}/{episodes} = {:>5.1}%  mean length {:.1}  best reward {best:.2}  {:.2} ms per step",
                task.name(),
                format!("{policy:?}"),
                100.0 * ok as f64 / episodes as f64,
                steps as f64 / episodes as f64,
                1000.0 * seconds / steps.max(1) as f64
            );
        }
    }
}
