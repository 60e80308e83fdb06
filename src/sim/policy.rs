//! Behaviour policies of the ground-truth simulator: the scripted expert, a Gaussian-noisy
//! expert and uniform random (World4RL's data recipe), behind the [`Policy`] trait that learned
//! policies implement too. A policy artifact is a directory with a `policy.json`; scripted
//! policies are fully described by it (`rl::policy::load_any` loads scripted and learned ones).

use rand::Rng;
use rand_distr::{Distribution, Normal};
use rand_pcg::Pcg64;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::Observation;

/// What the simulator offers a policy besides the observation.
pub struct ActContext<'a> {
    /// The scripted expert's action here, computed on demand (only scripted policies ask).
    pub expert: &'a dyn Fn() -> Vec<f32>,
    pub low: &'a [f32],
    pub high: &'a [f32],
}

pub trait Policy: Send + Sync {
    /// Recorded in the trajectory table's `policy` column.
    fn name(&self) -> String;
    fn act(&self, obs: &Observation, ctx: &ActContext<'_>, rng: &mut Pcg64) -> Vec<f32>;
}

/// A scripted behaviour, as written in a pipeline or a `policy.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum Scripted {
    /// The task's scripted expert.
    Expert,
    /// The expert plus Gaussian noise of `std` times the half-range of each action dimension.
    Noisy { std: f32 },
    /// Uniform over the action bounds.
    Random,
}

impl Policy for Scripted {
    fn name(&self) -> String {
        match self {
            Scripted::Expert => "expert".into(),
            Scripted::Noisy { std } => format!("noisy_expert_{std}"),
            Scripted::Random => "random".into(),
        }
    }

    fn act(&self, _: &Observation, ctx: &ActContext<'_>, rng: &mut Pcg64) -> Vec<f32> {
        match self {
            Scripted::Expert => (ctx.expert)(),
            Scripted::Noisy { std } => (ctx.expert)()
                .into_iter()
                .zip(ctx.low.iter().zip(ctx.high))
                .map(|(a, (&lo, &hi))| {
                    let half = (hi - lo) / 2.0;
                    let noise = Normal::new(0.0, (std * half).max(0.0))
                        .map(|n| n.sample(rng))
                        .unwrap_or(0.0);
                    a + noise
                })
                .collect(),
            Scripted::Random => ctx
                .low
                .iter()
                .zip(ctx.high)
                .map(|(&lo, &hi)| {
                    if hi > lo {
                        rng.random_range(lo..hi)
                    } else {
                        lo
                    }
                })
                .collect(),
        }
    }
}

pub const POLICY_FILE: &str = "policy.json";
