//! Behaviour policies of the ground-truth simulator: the scripted expert, a Gaussian-noisy
//! expert and uniform random (World4RL's data recipe), behind the [`Policy`] trait that learned
//! policies implement too. A policy artifact is a directory with a `policy.json`; scripted
//! policies are fully described by it (`rl::policy::load_any` loads scripted and learned ones).

use rand::{Rng, SeedableRng};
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
    /// The episode's reset seed: what a behaviour that keeps one choice for a whole episode
    /// draws it from (a stateless policy has nowhere else to keep it).
    pub episode: u64,
    /// The episode's earlier observations' frames (packed RGB), oldest first: what a policy
    /// that sees more than the latest frame reads.
    pub history: &'a [Vec<u8>],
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
    /// The expert plus one constant offset per episode, Gaussian of `std` times the half-range
    /// of each action dimension: a bias its steering cannot take out, so it pushes off the
    /// block's centre line, turns it, grazes or misses it. Contact the expert and its
    /// per-step noise rarely show, for a world model to learn.
    Drift { std: f32 },
}

impl Policy for Scripted {
    fn name(&self) -> String {
        match self {
            Scripted::Expert => "expert".into(),
            Scripted::Noisy { std } => format!("noisy_expert_{std}"),
            Scripted::Random => "random".into(),
            Scripted::Drift { std } => format!("drift_expert_{std}"),
        }
    }

    fn act(&self, _: &Observation, ctx: &ActContext<'_>, rng: &mut Pcg64) -> Vec<f32> {
        match self {
            Scripted::Expert => (ctx.expert)(),
            Scripted::Noisy { std } => {
                let noise = gaussian(ctx, *std, rng);
                add((ctx.expert)(), &noise)
            }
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
            Scripted::Drift { std } => {
                let mut episode = Pcg64::seed_from_u64(ctx.episode ^ DRIFT_STREAM);
                let offset = gaussian(ctx, *std, &mut episode);
                add((ctx.expert)(), &offset)
            }
        }
    }
}

/// Separates a drift's per-episode draw from the episode's own generator.
const DRIFT_STREAM: u64 = 0xD81F_7000_0000_0001;

/// One Gaussian draw per action dimension, of `std` times its half-range.
fn gaussian(ctx: &ActContext<'_>, std: f32, rng: &mut Pcg64) -> Vec<f32> {
    ctx.low
        .iter()
        .zip(ctx.high)
        .map(|(&lo, &hi)| {
            let half = (hi - lo) / 2.0;
            Normal::new(0.0, (std * half).max(0.0))
                .map(|n| n.sample(rng))
                .unwrap_or(0.0)
        })
        .collect()
}

fn add(action: Vec<f32>, offset: &[f32]) -> Vec<f32> {
    action.into_iter().zip(offset).map(|(a, o)| a + o).collect()
}

pub const POLICY_FILE: &str = "policy.json";
