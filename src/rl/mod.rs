//! Reinforcement learning of the policy: the Gaussian policy network, the environment trait
//! the algorithms see, PPO and GRPO, and the environments behind the trait (the frozen world
//! model for imagination, the ground-truth simulator for the online baseline, a toy task for
//! tests). Nothing here knows about pipelines or YAML.

pub mod env;
pub mod grpo;
pub mod gym_env;
pub mod imagined;
pub mod planner;
pub mod policy;
pub mod ppo;
pub mod recorded;
pub mod rollouts;
pub mod sim_env;
pub mod stats;
pub mod toy;

use burn::prelude::*;
use rand_pcg::Pcg64;

use env::{Rollout, VecEnv};

/// Why an environment for learning could not be built.
#[derive(Debug, thiserror::Error)]
pub enum RlError {
    #[error("no start states to {0}")]
    NoStarts(&'static str),
    #[error("episode {episode}: task {task:?} is not a built-in simulator task")]
    UnknownTask { episode: i64, task: String },
    #[error(
        "episode {episode} (seed {seed}): replaying its actions does not reproduce frame {frame}"
    )]
    NotReproduced {
        episode: i64,
        seed: u64,
        frame: usize,
    },
    #[error("task `{0}` has no progress potential for a dense reward")]
    NoProgress(&'static str),
    #[error(transparent)]
    Gym(#[from] crate::sim::gym::GymError),
    #[error("episode {episode}: actions of width {found}, the policy acts in {expected}")]
    ActionWidth {
        episode: i64,
        found: usize,
        expected: usize,
    },
}
use ppo::{Learner, Samples, UpdateSettings, UpdateStats};

/// Which policy-gradient algorithm turns rollouts into an update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Algorithm {
    Ppo {
        gamma: f32,
        lambda: f32,
    },
    /// `group` rollouts per start state.
    Grpo {
        group: usize,
    },
}

/// One iteration: collect, compute advantages, update.
#[derive(Clone, Debug)]
pub struct IterationSettings {
    pub algorithm: Algorithm,
    /// Start states per iteration (GRPO runs `group` rollouts from each).
    pub starts: usize,
    pub horizon: usize,
    pub update: UpdateSettings,
}

/// What one iteration measured (before its update).
#[derive(Clone, Copy, Debug, Default)]
pub struct IterationReport {
    pub success_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    pub samples: usize,
    pub update: UpdateStats,
}

/// Runs one iteration. `base` runs the rollouts without gradients; `autodiff` trains. With
/// `real` (PPO only), its recorded steps join the update beside the rollouts' (Dyna).
#[allow(clippy::too_many_arguments)]
pub fn iterate(
    learner: &mut Learner,
    env: &mut dyn VecEnv,
    settings: &IterationSettings,
    real: Option<&recorded::Recorded>,
    rng: &mut Pcg64,
    base: &Device,
    autodiff: &Device,
    on_step: &mut dyn FnMut(),
) -> (Rollout, IterationReport) {
    let group = match settings.algorithm {
        Algorithm::Ppo { .. } => 1,
        Algorithm::Grpo { group } => group,
    };
    let acting = learner.model().clone().valid();
    let rollout = env::collect(
        env,
        &acting,
        &learner.spec,
        env::RolloutShape {
            starts: settings.starts,
            group,
            horizon: settings.horizon,
        },
        rng,
        base,
        on_step,
    );
    let (advantages, returns) = match settings.algorithm {
        Algorithm::Ppo { gamma, lambda } => ppo::gae(&rollout, gamma, lambda),
        Algorithm::Grpo { group } => {
            let adv = grpo::advantages(&rollout, group);
            let ret = vec![0.0; adv.len()];
            (adv, ret)
        }
    };
    let mut samples = Samples::from_rollout(&rollout, &advantages, &returns);
    if let (Some(real), Algorithm::Ppo { gamma, lambda }) = (real, settings.algorithm) {
        samples.extend(real.samples(&acting, &learner.spec, (gamma, lambda), base));
    }
    let update = learner.update(&samples, &settings.update, rng, autodiff);
    let report = IterationReport {
        success_rate: rollout.success_rate(),
        mean_return: rollout.mean_return(),
        mean_length: rollout.mean_length(),
        samples: samples.len(),
        update,
    };
    (rollout, report)
}

/// One PPO update from recorded real episodes alone, no rollouts: refine's real-only
/// ablation and online PPO's reuse of its own episodes. The clipped ratio against the policy
/// that recorded them is the importance ratio, as for `iterate`'s `real`; the report's rates
/// are the episodes' own.
pub fn update_on_recorded(
    learner: &mut Learner,
    real: &recorded::Recorded,
    (gamma, lambda): (f32, f32),
    update: &UpdateSettings,
    rng: &mut Pcg64,
    (base, autodiff): (&Device, &Device),
) -> IterationReport {
    let acting = learner.model().clone().valid();
    let samples = real.samples(&acting, &learner.spec, (gamma, lambda), base);
    let stats = learner.update(&samples, update, rng, autodiff);
    IterationReport {
        success_rate: real.success_rate(),
        mean_return: real.mean_return(),
        mean_length: real.mean_length(),
        samples: samples.len(),
        update: stats,
    }
}
