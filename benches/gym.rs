//! The Gymnasium bridge's cost: flywheel stepping a Meta-World task through its worker (frames
//! included) against a plain Python loop doing the same work in one process (the same
//! environment, `action_repeat` environment steps, the same fast MuJoCo frame), side by side.
//!
//! `FLYWHEEL_PYTHON=.venv/bin/python3 cargo bench --bench gym` (a Python with
//! `python/requirements/metaworld.txt`); the ratio is what counts, not the absolute rate.

use std::process::Command;
use std::time::Instant;

use flywheel::sim::gym::{GymEnv, GymTask};

const STEPS: usize = 400;
const ROUNDS: usize = 7;

const REFERENCE: &str = r#"
import os, sys, time
os.environ.setdefault("MUJOCO_GL", "egl")
import gymnasium as gym, metaworld, mujoco, numpy as np
size, repeat, steps = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
env = gym.make("Meta-World/goal_observable", env_name="coffee-pull-v3", seed=0)
u = env.unwrapped
u.model.vis.quality.offsamples = 0
r = mujoco.Renderer(u.model, size, size)
def frame():
    r.update_scene(u.data, camera="corner")
    for f in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
        r.scene.flags[f] = 0
    return np.ascontiguousarray(np.flip(r.render(), 0))
rng = np.random.default_rng(0)
env.reset(seed=0); frame()
t = time.perf_counter(); n = 0
while n < steps:
    env.reset(seed=n); frame()
    for _ in range(50):
        a = rng.uniform(-1, 1, 4)
        for _ in range(repeat):
            obs, rew, term, trunc, info = env.step(a)
        img = frame(); n += 1
print(n / (time.perf_counter() - t))
"#;

fn main() {
    let python = std::env::var("FLYWHEEL_PYTHON").unwrap_or_else(|_| "python3".into());
    let task: GymTask = serde_json::from_value(serde_json::json!({
        "gym": "metaworld:Meta-World/goal_observable",
        "kwargs": {"env_name": "coffee-pull-v3", "seed": 0},
        "camera": "corner",
        "flip": "vertical",
        "action_repeat": 2,
    }))
    .expect("task");
    println!(
        "gym bridge: Meta-World coffee-pull-v3, random actions, 50-step episodes, action_repeat 2"
    );
    for size in [64u32, 32] {
        let mut env = match GymEnv::start(&task, size, None) {
            Ok(env) => env,
            Err(e) => {
                println!("  skipped: {e}");
                return;
            }
        };
        let mut ours = Vec::new();
        let mut theirs = Vec::new();
        for round in 0..ROUNDS {
            // Ours: reset + 50 steps per episode, each a request and a frame back.
            let mut x = 0x9E37_79B9_7F4A_7C15u64 ^ round as u64;
            let started = Instant::now();
            let mut n = 0;
            while n < STEPS {
                env.reset(n as u64).expect("reset");
                for _ in 0..50 {
                    let action: Vec<f32> = (0..4)
                        .map(|_| {
                            x ^= x << 13;
                            x ^= x >> 7;
                            x ^= x << 17;
                            (x >> 40) as f32 / (1u64 << 23) as f32 - 1.0
                        })
                        .collect();
                    let step = env.step(&action).expect("step");
                    std::hint::black_box(&step.observation.image);
                    n += 1;
                }
            }
            ours.push(n as f64 / started.elapsed().as_secs_f64());
            let out = Command::new(&python)
                .args(["-c", REFERENCE, &size.to_string(), "2", &STEPS.to_string()])
                .output()
                .expect("python runs");
            let rate: f64 = String::from_utf8_lossy(&out.stdout)
                .trim()
                .parse()
                .unwrap_or(f64::NAN);
            theirs.push(rate);
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(|a, b| a.total_cmp(b));
            v[v.len() / 2]
        };
        let (ours, theirs) = (median(&mut ours), median(&mut theirs));
        println!(
            "  {size}x{size}: bridge {ours:>6.1} steps/s, plain Python loop {theirs:>6.1} steps/s; \
             bridge / loop {:.3}x (overhead {:+.1}%), median of {ROUNDS}",
            ours / theirs,
            100.0 * (theirs / ours - 1.0)
        );
    }
}
