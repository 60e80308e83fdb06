//! Running policies in the simulator: one episode, or many in parallel with rayon. Each
//! episode owns its environment and random generators, seeded from its episode seed, so the
//! result does not depend on the number of threads.

use rand::SeedableRng;
use rand_pcg::Pcg64;
use rayon::prelude::*;

use super::policy::{ActContext, Policy};
use super::{Env, EnvConfig, EnvSpec, Observation};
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
