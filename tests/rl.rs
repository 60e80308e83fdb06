//! PPO and GRPO behind the same `VecEnv` trait the world model sits behind, on a 1-D toy task
//! (reach |x| < 0.1 from |x| in [0.3, 1) in at most 12 steps of 0.25 * action; reward 1 on
//! success). Both must take the policy to a mean return (= success rate) of at least 0.9.

use burn::prelude::*;
use flywheel::rl::env::VecEnv;
use flywheel::rl::policy::{GaussianPolicy, PolicySpec};
use flywheel::rl::ppo::{Learner, UpdateSettings};
use flywheel::rl::toy::ToyEnv;
use flywheel::rl::{Algorithm, IterationSettings, iterate};
use rand::SeedableRng;
use rand_pcg::Pcg64;

const HORIZON: usize = 12;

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

fn train(algorithm: Algorithm, starts: usize, iterations: usize) -> (f64, f64, f64) {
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
    let mut learner = Learner::new(spec.clone(), GaussianPolicy::new(&spec, &autodiff));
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
            normalize: !grpo,
        },
    };
    let mut rng = Pcg64::seed_from_u64(11);
    let before = greedy_success(&learner, &base, &mut rng);
    let mut env = ToyEnv::default();
    let mut last_return = 0.0;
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
    }
    (
        before,
        greedy_success(&learner, &base, &mut rng),
        last_return,
    )
}

#[test]
fn ppo_solves_the_toy_task() {
    let (before, after, sampled) = train(
        Algorithm::Ppo {
            gamma: 0.95,
            lambda: 0.95,
        },
        64,
        40,
    );
    eprintln!("PPO: greedy success {before:.3} -> {after:.3}; last sampled return {sampled:.3}");
    assert!(after >= 0.9, "PPO reached only {after}");
}

#[test]
fn grpo_solves_the_toy_task() {
    let (before, after, sampled) = train(Algorithm::Grpo { group: 8 }, 8, 40);
    eprintln!("GRPO: greedy success {before:.3} -> {after:.3}; last sampled return {sampled:.3}");
    assert!(after >= 0.9, "GRPO reached only {after}");
}
