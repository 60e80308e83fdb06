//! Running policies in the simulator: one episode, or many in parallel with rayon. Each
//! episode owns its environment and random generators, seeded from its episode seed, so the
//! result does not depend on the number of threads.

use rand::SeedableRng;
use rand_pcg::Pcg64;
use rayon::prelude::*;

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use super::gym::{GymEnv, GymError, GymTask};
use super::policy::{ActContext, Policy};
use super::{Env, EnvConfig, EnvSpec, Observation, World, clip};
use crate::data::trajectory::{Episode, Frame};

/// One episode to run.
pub struct EpisodeJob<'a> {
    pub policy: &'a dyn Policy,
    pub seed: u64,
    pub index: i64,
}

/// Runs one episode to success or the step limit. The table gets one row per observation: the
/// transitions, then a terminal row holding the last observation (see `schemas/trajectory.md`).
pub fn run_episode(config: EnvConfig, policy: &dyn Policy, seed: u64, index: i64) -> Episode {
    let mut history: Vec<Vec<u8>> = Vec::new();
    run_episode_with(
        config,
        seed,
        index,
        &policy.name(),
        &mut |env, spec, obs, rng| {
            let expert = || env.expert_action();
            let ctx = ActContext {
                expert: &expert,
                low: &spec.action_low,
                high: &spec.action_high,
                episode: seed,
                history: &history,
            };
            let action = policy.act(obs, &ctx, rng);
            history.push(obs.image.clone());
            action
        },
    )
}

/// [`run_episode`] for deciders that are not a stateless [`Policy`] (a planner keeping its own
/// frame history): `act` sees the environment, its spec, the observation and the episode's
/// generator.
pub fn run_episode_with(
    config: EnvConfig,
    seed: u64,
    index: i64,
    name: &str,
    act: &mut dyn FnMut(&Env, &EnvSpec, &Observation, &mut Pcg64) -> Vec<f32>,
) -> Episode {
    let mut env = Env::new(config);
    let spec = env.spec();
    let mut rng = Pcg64::seed_from_u64(seed ^ 0xD1CE_5EED_0000_0001);
    let mut obs = env.reset(seed);
    let mut frames = Vec::with_capacity(config.max_steps as usize + 1);
    let mut success_seen = false;
    loop {
        let action = env.clip(&act(&env, &spec, &obs, &mut rng));
        let out = env.step(&action);
        success_seen |= out.success;
        frames.push(Frame {
            image: obs.image,
            state: obs.state,
            action,
            reward: out.reward,
            done: out.done,
            success: out.success,
            terminal: false,
        });
        obs = out.observation;
        if out.done {
            break;
        }
    }
    frames.push(Frame {
        image: obs.image,
        state: obs.state,
        action: vec![0.0; spec.action_names.len()],
        reward: 0.0,
        done: true,
        success: env.success(),
        terminal: true,
    });
    Episode {
        index,
        task: config.task.name().to_owned(),
        policy: name.to_owned(),
        seed,
        fps: spec.fps,
        success: success_seen,
        frames,
    }
}

/// Runs episodes in parallel; the result keeps the order of `jobs`. `on_done` is called once
/// per finished episode (for progress).
pub fn run_episodes(
    config: EnvConfig,
    jobs: &[EpisodeJob<'_>],
    on_done: &(dyn Fn() + Sync),
) -> Vec<Episode> {
    jobs.par_iter()
        .map(|job| {
            let episode = run_episode(config, job.policy, job.seed, job.index);
            on_done();
            episode
        })
        .collect()
}

/// [`run_episodes`] wherever `world`'s episodes run: the built-in simulator in parallel with
/// rayon, or a Gymnasium environment in as many workers as rayon has threads (at most one per
/// episode), each taking the next job when it finishes one; the result keeps the order of
/// `jobs` and does not depend on which worker ran which episode. `mark` is an environment
/// variable the workers carry (the stage's writer token).
pub fn run_world_episodes(
    world: &World,
    jobs: &[EpisodeJob<'_>],
    on_done: &(dyn Fn() + Sync),
    mark: Option<(&str, &str)>,
) -> Result<Vec<Episode>, GymError> {
    let (task, image_size, max_steps) = match world {
        World::Builtin(config) => return Ok(run_episodes(*config, jobs, on_done)),
        World::Gym {
            task,
            image_size,
            max_steps,
        } => (task, *image_size, *max_steps),
    };
    let workers = rayon::current_num_threads().min(jobs.len()).max(1);
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let done: Mutex<Vec<Option<Episode>>> = Mutex::new(vec![None; jobs.len()]);
    let failures: Vec<GymError> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                s.spawn(|| -> Result<(), GymError> {
                    let mut env = GymEnv::start(task, image_size, mark)
                        .inspect_err(|_| stop.store(true, Ordering::Relaxed))?;
                    while !stop.load(Ordering::Relaxed) {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(job) = jobs.get(i) else { break };
                        let episode = run_gym_episode(&mut env, task, max_steps, job)
                            .inspect_err(|_| stop.store(true, Ordering::Relaxed))?;
                        if let Ok(mut done) = done.lock() {
                            done[i] = Some(episode);
                        }
                        on_done();
                    }
                    Ok(())
                })
            })
            .collect();
        handles
            .into_iter()
            .filter_map(|h| match h.join() {
                Ok(result) => result.err(),
                Err(panic) => std::panic::resume_unwind(panic),
            })
            .collect()
    });
    if let Some(first) = failures.into_iter().next() {
        return Err(first);
    }
    let done = done.into_inner().unwrap_or_else(|e| e.into_inner());
    Ok(done.into_iter().flatten().collect())
}

/// One episode of `job` in a Gymnasium worker, to success (unless the task runs on after it,
/// `stop_on_success: false`), the environment's end or `max_steps`, in the table's layout
/// (transitions, then a terminal row).
fn run_gym_episode(
    env: &mut GymEnv,
    task: &GymTask,
    max_steps: u32,
    job: &EpisodeJob<'_>,
) -> Result<Episode, GymError> {
    let spec = env.spec().clone();
    let (low, high) = (&spec.action_low, &spec.action_high);
    let mut rng = Pcg64::seed_from_u64(job.seed ^ 0xD1CE_5EED_0000_0001);
    let mut obs = env.reset(job.seed)?;
    let mut history: Vec<Vec<u8>> = Vec::new();
    let mut frames = Vec::with_capacity(max_steps as usize + 1);
    let mut success_seen = false;
    let mut steps = 0;
    loop {
        let expert = || obs.expert.clone();
        let ctx = ActContext {
            expert: &expert,
            low,
            high,
            episode: job.seed,
            history: &history,
        };
        let action = clip(low, high, &job.policy.act(&obs.observation, &ctx, &mut rng));
        history.push(obs.observation.image.clone());
        let out = env.step(&action)?;
        steps += 1;
        success_seen |= out.success;
        let done = (out.success && task.stop_on_success)
            || out.terminated
            || out.truncated
            || steps >= max_steps;
        frames.push(Frame {
            image: obs.observation.image,
            state: obs.observation.state,
            action,
            reward: out.reward,
            done,
            success: out.success,
            terminal: false,
        });
        obs = out;
        if done {
            break;
        }
    }
    frames.push(Frame {
        image: obs.observation.image,
        state: obs.observation.state,
        action: vec![0.0; low.len()],
        reward: 0.0,
        done: true,
        success: obs.success,
        terminal: true,
    });
    Ok(Episode {
        index: job.index,
        task: task.name(),
        policy: job.policy.name(),
        seed: job.seed,
        fps: spec.fps,
        success: success_seen,
        frames,
    })
}
