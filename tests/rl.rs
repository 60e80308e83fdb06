//! PPO and GRPO behind the same `VecEnv` trait the world model sits behind, on a 1-D toy task
//! (reach |x| < 0.1 from |x| in [0.3, 1) in at most 12 steps of 0.25 * action; reward 1 on
//! success). Both must take the policy to a mean return (= success rate) of at least 0.9, and
//! the KL penalty must keep PPO near its starting policy.

use burn::prelude::*;
use flywheel::model::world_model::push_frame;
use flywheel::rl::env::{VecEnv, step_chunk};
use flywheel::rl::imagined::start_points;
use flywheel::rl::policy::{GaussianPolicy, PolicySpec};
use flywheel::rl::ppo::{Learner, UpdateSettings};
use flywheel::rl::sim_env::{SimVecEnv, replayed_success};
use flywheel::rl::toy::ToyEnv;
use flywheel::rl::{Algorithm, IterationSettings, RlError, iterate};
use flywheel::sim::policy::Scripted;
use flywheel::sim::rollout::run_episode;
use flywheel::sim::{EnvConfig, TaskKind};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

const HORIZON: usize = 12;
const PPO: Algorithm = Algorithm::Ppo {
    gamma: 0.95,
    lambda: 0.95,
};

/// Success of the policy's mean action over 256 fresh starts.
fn greedy_success(learner: &Learner, device: &Device, rng: &mut Pcg64) -> f64 {
    let model = learner.model().clone().valid();
    let mut env = ToyEnv::default();
    let mut obs = env.reset(256, 1, rng);
    let mut solved = [false; 256];
    let chunk = learner.spec.chunk();
    for _ in 0..HORIZON.div_ceil(chunk) {
        let out = model.act_batch(&learner.spec, &obs, device);
        let (step, _) = step_chunk(&mut env, &out.mean, chunk, &mut obs, 1, rng);
        for (s, hit) in solved.iter_mut().zip(&step.success) {
            *s |= *hit;
        }
    }
    solved.iter().filter(|s| **s).count() as f64 / 256.0
}

struct Trained {
    before: f64,
    after: f64,
    last_return: f64,
    /// KL(policy || starting policy) of the last update.
    kl: f64,
    value_losses: Vec<f64>,
    log_std: Vec<f32>,
}

fn train(algorithm: Algorithm, starts: usize, iterations: usize, kl_coef: f32) -> Trained {
    train_with(algorithm, starts, iterations, kl_coef, true, 1, 1)
}

fn train_with(
    algorithm: Algorithm,
    starts: usize,
    iterations: usize,
    kl_coef: f32,
    train_policy: bool,
    components: usize,
    chunk: usize,
) -> Trained {
    // burn's device generator is process-wide: the two tests, run in parallel, would otherwise
    // interleave their draws and initialise differently from run to run.
    let _exclusive = flywheel::model::exclusive();
    let base = flywheel::model::default_device();
    let autodiff = base.clone().autodiff();
    autodiff.seed(3);
    let spec = PolicySpec {
        obs_shape: [1, 1, 1],
        frames: 1,
        components,
        chunk,
        channels: 0,
        hidden: 32,
        action_low: vec![-1.0],
        action_high: vec![1.0],
        init_log_std: -0.5,
    };
    let mut learner =
        Learner::new(spec.clone(), GaussianPolicy::new(&spec, &autodiff)).anchored(&base);
    let grpo = matches!(algorithm, Algorithm::Grpo { .. });
    let settings = IterationSettings {
        algorithm,
        starts,
        horizon: HORIZON,
        update: UpdateSettings {
            lr: 3e-3,
            epochs: 4,
            minibatch: 256,
            clip_low: 0.2,
            clip_high: if grpo { 0.28 } else { 0.2 },
            value_coef: if grpo { 0.0 } else { 0.5 },
            entropy_coef: 0.0,
            kl_coef,
            normalize: !grpo,
            train_policy,
        },
    };
    let mut rng = Pcg64::seed_from_u64(11);
    let before = greedy_success(&learner, &base, &mut rng);
    let mut env = ToyEnv::default();
    let mut last_return = 0.0;
    let mut kl = 0.0;
    let mut value_losses = vec![];
    for _ in 0..iterations {
        let (_, report) = iterate(
            &mut learner,
            &mut env,
            &settings,
            None,
            &mut rng,
            &base,
            &autodiff,
            &mut || {},
        );
        assert!(report.update.policy_loss.is_finite());
        last_return = report.mean_return;
        kl = report.update.kl;
        value_losses.push(report.update.value_loss);
    }
    Trained {
        before,
        after: greedy_success(&learner, &base, &mut rng),
        last_return,
        kl,
        value_losses,
        log_std: learner
            .model()
            .clone()
            .valid()
            .act_batch(&learner.spec, &[0.5], &base)
            .log_std,
    }
}

#[test]
fn ppo_solves_the_toy_task() {
    let Trained {
        before,
        after,
        last_return: sampled,
        ..
    } = train(PPO, 64, 40, 0.0);
    eprintln!("PPO: greedy success {before:.3} -> {after:.3}; last sampled return {sampled:.3}");
    assert!(after >= 0.9, "PPO reached only {after}");
}

#[test]
fn grpo_solves_the_toy_task() {
    let Trained {
        before,
        after,
        last_return: sampled,
        ..
    } = train(Algorithm::Grpo { group: 8 }, 8, 40, 0.0);
    eprintln!("GRPO: greedy success {before:.3} -> {after:.3}; last sampled return {sampled:.3}");
    assert!(after >= 0.9, "GRPO reached only {after}");
}

#[test]
fn ppo_solves_the_toy_task_with_action_chunks() {
    // Three steps per decision: the policy commits to a chunk before it sees where it led.
    let Trained { before, after, .. } = train_with(PPO, 64, 40, 0.0, true, 1, 3);
    eprintln!("PPO, chunks of three: greedy success {before:.3} -> {after:.3}");
    assert!(after >= 0.9, "PPO with chunks reached only {after}");
}

#[test]
fn ppo_solves_the_toy_task_with_a_mixture_policy() {
    let Trained { before, after, .. } = train_with(PPO, 64, 40, 0.0, true, 2, 1);
    eprintln!("PPO, two components: greedy success {before:.3} -> {after:.3}");
    assert!(after >= 0.9, "PPO with a mixture reached only {after}");
}

/// After 10 iterations the KL penalty (closed form for one Gaussian, an estimate for a
/// mixture) keeps the policy within a quarter of the free run's KL to where it started.
fn assert_the_kl_penalty_holds(components: usize) {
    let free = train_with(PPO, 64, 10, 0.0, true, components, 1);
    let held = train_with(PPO, 64, 10, 20.0, true, components, 1);
    eprintln!(
        "{components} component(s), KL to the start after 10 iterations: free {:.4}, held {:.4}",
        free.kl, held.kl
    );
    assert!(
        free.kl > 0.0 && held.kl < free.kl / 4.0,
        "free {}, held {}",
        free.kl,
        held.kl
    );
}

#[test]
fn the_kl_estimate_holds_a_mixture_policy_near_where_it_started() {
    assert_the_kl_penalty_holds(2);
}

#[test]
fn the_kl_penalty_holds_the_policy_near_where_it_started() {
    assert_the_kl_penalty_holds(1);
}

#[test]
fn a_critic_warmup_fits_the_value_head_and_leaves_the_exploration_alone() {
    let warmup = train_with(PPO, 64, 10, 0.0, false, 1, 1);
    let start = train(PPO, 64, 0, 0.0);
    let (first, last) = (warmup.value_losses[0], warmup.value_losses[9]);
    eprintln!("critic-only updates: value loss {first:.4} -> {last:.4}");
    assert!(last < 0.75 * first, "value loss {first} -> {last}");
    // Only the surrogate and the entropy bonus move the log-std, and both are left out.
    assert_eq!(warmup.log_std, start.log_std);
}

fn noisy_push_episodes(n: u64) -> Vec<flywheel::data::trajectory::Episode> {
    let cfg = EnvConfig {
        task: TaskKind::Push,
        image_size: 16,
        max_steps: 12,
    };
    (0..n)
        .map(|i| run_episode(cfg, &Scripted::Noisy { std: 0.3 }, 40 + i, i as i64))
        .collect()
}

#[test]
fn the_simulator_replays_recorded_episodes_to_the_starts_imagination_draws() {
    let episodes = noisy_push_episodes(3);
    let mut env = SimVecEnv::replaying(16, &episodes, true).unwrap();
    let obs = env.reset(6, 1, &mut Pcg64::seed_from_u64(7));
    // The draws imagination makes from the same generator over the same start list.
    let points = start_points(&episodes, true);
    let mut rng = Pcg64::seed_from_u64(7);
    let drawn: Vec<(usize, usize)> = (0..6)
        .map(|_| points[rng.random_range(0..points.len())])
        .collect();
    let mut expected = Vec::new();
    for &(e, t) in &drawn {
        push_frame(&episodes[e].frames[t].image, 16, &mut expected);
    }
    assert_eq!(obs, expected, "starts {drawn:?}");
    // Stepping with the recorded actions follows the recorded episodes.
    let actions: Vec<f32> = drawn
        .iter()
        .flat_map(|&(e, t)| episodes[e].frames[t].action.clone())
        .collect();
    let step = env.step(&actions, &mut rng);
    let plane = 3 * 16 * 16;
    let mut compared = 0;
    for (i, &(e, t)) in drawn.iter().enumerate() {
        // A start on an unsolved episode's last row has no recorded next frame.
        if let Some(frame) = episodes[e].frames.get(t + 1) {
            let mut next = Vec::new();
            push_frame(&frame.image, 16, &mut next);
            assert_eq!(step.obs[i * plane..(i + 1) * plane], next[..], "start {i}");
            compared += 1;
        }
    }
    assert!(compared >= 4, "only {compared} starts had a next frame");
    let kept = env.recorded("replayed", 0);
    assert_eq!(kept.len(), 6);
    assert_eq!(kept[0].seed, episodes[drawn[0].0].seed);
    assert_eq!(
        kept[0].frames[0].state,
        episodes[drawn[0].0].frames[drawn[0].1].state
    );
}

#[test]
fn a_replayed_start_keeps_the_recorded_time_limit_as_a_truncation() {
    // Random episodes rarely succeed, so they run to the collection's limit of 12 steps.
    let cfg = EnvConfig {
        task: TaskKind::Push,
        image_size: 16,
        max_steps: 12,
    };
    let episodes: Vec<_> = (0..2)
        .map(|i| run_episode(cfg, &Scripted::Random, 70 + i, i as i64))
        .collect();
    assert!(
        episodes
            .iter()
            .all(|e| !e.success && e.transitions().count() == 12)
    );
    assert_eq!(flywheel::rl::imagined::time_limit(&episodes), Some(12));
    let mut env = SimVecEnv::replaying(16, &episodes, true).unwrap();
    let mut rng = Pcg64::seed_from_u64(3);
    env.reset(1, 1, &mut rng);
    let start = env.recorded("r", 0)[0].frames[0].state.clone();
    let t = episodes
        .iter()
        .find_map(|e| e.frames.iter().position(|f| f.state == start))
        .unwrap();
    // 12 - t steps run; the last ends the episode as a truncation (bootstrapped), not a success.
    for k in 0..12 - t {
        let step = env.step(&[0.0, 0.0], &mut rng);
        let last = k + 1 == 12 - t;
        assert_eq!(step.done[0], last, "step {k} of a start at {t}");
        assert_eq!(step.truncated[0], last, "step {k} of a start at {t}");
        assert!(!step.success[0]);
    }
}

#[test]
fn the_dense_progress_reward_is_a_potential_difference() {
    let episodes = noisy_push_episodes(2);
    let mut env = SimVecEnv::replaying(16, &episodes, false)
        .unwrap()
        .with_progress(2.0)
        .unwrap();
    let mut rng = Pcg64::seed_from_u64(5);
    env.reset(2, 1, &mut rng);
    let mut returns = [0.0f32; 2];
    for _ in 0..6 {
        let step = env.step(&[0.4, -0.2, -0.3, 0.5], &mut rng);
        for (r, step_reward) in returns.iter_mut().zip(&step.reward) {
            *r += step_reward;
        }
    }
    // The return telescopes to weight * (phi(last) - phi(first)) (+ 1 had it succeeded).
    for (i, kept) in env.recorded("p", 0).iter().enumerate() {
        let phi = |t: usize| TaskKind::Push.progress(&kept.frames[t].state).unwrap();
        let last = kept.frames.len() - 1;
        let expected = 2.0 * (phi(last) - phi(0)) + f32::from(u8::from(kept.success));
        assert!(
            (returns[i] - expected).abs() < 1e-4,
            "{i}: {} vs {expected}",
            returns[i]
        );
        assert!(returns[i] != 0.0);
    }
    // A task without a potential refuses a dense reward.
    let reach = EnvConfig {
        task: TaskKind::Reach,
        image_size: 16,
        max_steps: 5,
    };
    let e = vec![run_episode(reach, &Scripted::Random, 1, 0)];
    assert!(
        SimVecEnv::replaying(16, &e, false)
            .unwrap()
            .with_progress(1.0)
            .is_err()
    );
}

#[test]
fn replaying_refuses_an_episode_its_actions_do_not_reproduce() {
    let mut episodes = noisy_push_episodes(2);
    // A recording that does not match the simulator (another renderer, a lossy codec).
    episodes[1].frames[3].image[0] ^= 0xFF;
    let Err(error) = SimVecEnv::replaying(16, &episodes, true) else {
        panic!("a tampered episode replayed");
    };
    assert!(
        matches!(
            error,
            RlError::NotReproduced {
                episode: 1,
                frame: 3,
                ..
            }
        ),
        "{error}"
    );
    episodes[0].task = "cartpole".into();
    let Err(error) = SimVecEnv::replaying(16, &episodes, true) else {
        panic!("an unknown task replayed");
    };
    assert!(error.to_string().contains("cartpole"), "{error}");
}

#[test]
fn replayed_actions_earn_what_they_earned_and_a_changed_start_is_refused() {
    let cfg = EnvConfig {
        task: TaskKind::Push,
        image_size: 16,
        max_steps: 40,
    };
    let episodes: Vec<_> = (0..6)
        .map(|i| run_episode(cfg, &Scripted::Expert, 70 + i, i as i64))
        .chain((0..6).map(|i| run_episode(cfg, &Scripted::Random, 90 + i, 6 + i as i64)))
        .collect();
    let recorded: Vec<bool> = episodes.iter().map(|e| e.success).collect();
    assert!(recorded.iter().any(|s| *s) && recorded.iter().any(|s| !*s));
    assert_eq!(replayed_success(16, &episodes, 40).unwrap(), recorded);
    // Success must come within the limit the caller gives.
    let early = replayed_success(16, &episodes, 1).unwrap();
    assert!(early.iter().all(|s| !*s), "{early:?}");
    // Standing still from an expert's start succeeds nowhere.
    let mut still = episodes[0].clone();
    for f in &mut still.frames {
        f.action.iter_mut().for_each(|a| *a = 0.0);
    }
    assert_eq!(replayed_success(16, &[still], 40).unwrap(), [false]);
    let mut moved = episodes[0].clone();
    moved.seed += 1000;
    let err = replayed_success(16, &[moved], 40).unwrap_err().to_string();
    assert!(err.contains("does not reproduce frame 0"), "{err}");
}
