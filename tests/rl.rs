//! PPO and GRPO behind the same `VecEnv` trait the world model sits behind, on a 1-D toy task
//! (reach |x| < 0.1 from |x| in [0.3, 1) in at most 12 steps of 0.25 * action; reward 1 on
//! success). Both must take the policy to a mean return (= success rate) of at least 0.9, and
//! the KL penalty must keep PPO near its starting policy.

use burn::prelude::*;
use flywheel::rl::env::VecEnv;
use flywheel::rl::policy::{GaussianPolicy, PolicySpec};
use flywheel::rl::ppo::{Learner, UpdateSettings};
use flywheel::rl::toy::ToyEnv;
use flywheel::rl::{Algorithm, IterationSettings, iterate};
use rand::SeedableRng;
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
    for _ in 0..HORIZON {
        let out = model.act_batch(&learner.spec, &obs, device);
        let step = env.step(&out.mean, rng);
        for (s, hit) in solved.iter_mut().zip(&step.success) {
            *s |= *hit;
        }
        obs = step.obs;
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
    train_with(algorithm, starts, iterations, kl_coef, true)
}

fn train_with(
    algorithm: Algorithm,
    starts: usize,
    iterations: usize,
    kl_coef: f32,
    train_policy: bool,
) -> Trained {
    // burn's device generator is process-wide: the two tests, run in parallel, would otherwise
    // interleave their draws and initialise differently from run to run.
    let _exclusive = flywheel::model::exclusive();
    let base = flywheel::model::default_device();
    let autodiff = base.clone().autodiff();
    autodiff.seed(3);
    let spec = PolicySpec {
        obs_shape: [1, 1, 1],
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
fn the_kl_penalty_holds_the_policy_near_where_it_started() {
    let free = train(PPO, 64, 10, 0.0);
    let held = train(PPO, 64, 10, 20.0);
    eprintln!(
        "KL to the start after 10 iterations: free {:.4}, held {:.4}",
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
fn a_critic_warmup_fits_the_value_head_and_leaves_the_exploration_alone() {
    let warmup = train_with(PPO, 64, 10, 0.0, false);
    let start = train(PPO, 64, 0, 0.0);
    let (first, last) = (warmup.value_losses[0], warmup.value_losses[9]);
    eprintln!("critic-only updates: value loss {first:.4} -> {last:.4}");
    assert!(last < 0.75 * first, "value loss {first} -> {last}");
    // Only the surrogate and the entropy bonus move the log-std, and both are left out.
    assert_eq!(warmup.log_std, start.log_std);
}
