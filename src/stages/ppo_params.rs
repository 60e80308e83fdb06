//! PPO's hyper-parameters, one `ppo:` block shared by `refine` and `online_ppo`: the
//! equal-budget comparison is only fair if the two differ in where their rollouts come from,
//! not in how they learn from them. Nested, not flattened: serde's `flatten` would switch off
//! `deny_unknown_fields`, and a misspelt key must stay an error at its line.

use std::num::NonZeroUsize;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::rl::ppo::UpdateSettings;

/// PPO's update: returns and advantages (`gamma`, `lambda`), the optimiser, the clipped
/// surrogate and the loss's weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PpoParams {
    /// Discount.
    #[serde(default = "gamma")]
    pub gamma: f32,
    /// GAE's λ.
    #[serde(default = "lambda")]
    pub lambda: f32,
    /// Adam's learning rate.
    #[serde(default = "lr")]
    pub lr: f64,
    /// Passes over each iteration's batch.
    #[serde(default = "epochs")]
    pub epochs: NonZeroUsize,
    /// Steps per minibatch.
    #[serde(default = "minibatch")]
    pub minibatch: NonZeroUsize,
    /// Lower ratio clip: the surrogate is clipped below `1 - clip_low`.
    #[serde(default = "clip")]
    pub clip_low: f32,
    /// Upper ratio clip (`1 + clip_high`); unset: `refine` takes 0.2 for PPO and 0.28 for
    /// GRPO (World-Gymnast's asymmetric clip), `online_ppo` takes `clip_low`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip_high: Option<f32>,
    /// Weight of the value loss (PPO; GRPO has no critic).
    #[serde(default = "value_coef")]
    pub value_coef: f32,
    /// Weight of the entropy bonus.
    #[serde(default)]
    pub entropy_coef: f32,
    /// Weight of KL(policy || starting policy) in the loss: keeps the refined policy's actions
    /// where the world model was trained.
    #[serde(default = "kl_coef")]
    pub kl_coef: f32,
}

impl Default for PpoParams {
    fn default() -> PpoParams {
        PpoParams {
            gamma: gamma(),
            lambda: lambda(),
            lr: lr(),
            epochs: epochs(),
            minibatch: minibatch(),
            clip_low: clip(),
            clip_high: None,
            value_coef: value_coef(),
            entropy_coef: 0.0,
            kl_coef: kl_coef(),
        }
    }
}

impl PpoParams {
    /// Refuses values no update can use, naming the field under `ppo`.
    pub fn check(&self) -> Result<(), crate::pipeline::Invalid> {
        super::positive("ppo.lr", self.lr)
    }

    /// The update these settings make, with the kind's own upper clip when `clip_high` is
    /// unset, its value weight and whether advantages are normalised per batch.
    pub fn update(&self, clip_high: f32, value_coef: f32, normalize: bool) -> UpdateSettings {
        UpdateSettings {
            lr: self.lr,
            epochs: self.epochs.get(),
            minibatch: self.minibatch.get(),
            clip_low: self.clip_low,
            clip_high: self.clip_high.unwrap_or(clip_high),
            value_coef,
            entropy_coef: self.entropy_coef,
            normalize,
            kl_coef: self.kl_coef,
            train_policy: true,
        }
    }
}

fn gamma() -> f32 {
    0.97
}
fn lambda() -> f32 {
    0.95
}
/// Measured with online PPO from push's BC policy (54.5%), 1,600 real episodes, no KL
/// (`examples/refine_ablation.yaml`): 3e-4 with 16 episodes per iteration fell to 36.0%;
/// 1e-4 with 64 per iteration rose to 68.0%.
fn lr() -> f64 {
    1e-4
}
fn epochs() -> NonZeroUsize {
    super::count(4)
}
fn minibatch() -> NonZeroUsize {
    super::count(128)
}
fn clip() -> f32 {
    0.2
}
fn value_coef() -> f32 {
    0.5
}
/// Measured on push (200 held-out episodes, PPO 30 x 64 starts in imagination, lr 3e-4): with
/// the world model as committed, KL 0.1 took BC from 54.5% to 27.0%, 0.3 and 1.0 kept 45.5%
/// (`examples/refine_ablation.yaml`); the policy otherwise learns the world model's errors.
fn kl_coef() -> f32 {
    1.0
}
