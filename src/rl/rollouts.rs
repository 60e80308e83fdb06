//! Where a learner's rollouts run, as one type: the frozen world model (imagination), the
//! built-in simulator, a Gymnasium environment's workers, or nowhere (updates on recorded
//! episodes alone). `refine` and `online_ppo` hold one and ask it the same questions.

use super::RlError;
use super::env::VecEnv;
use super::gym_env::GymVecEnv;
use super::imagined::ImaginedEnv;
use super::sim_env::{SimVecEnv, replayed_success};
use crate::data::trajectory::Episode;
use crate::sim::gym::GymError;

pub enum Rollouts<'a> {
    Imagined(ImaginedEnv<'a>),
    Simulated(SimVecEnv),
    Gym(GymVecEnv),
    /// No rollouts: the updates learn from recorded episodes alone.
    None,
}

impl Rollouts<'_> {
    /// The environment to collect from; `None` for [`Rollouts::None`].
    pub fn as_vec_env(&mut self) -> Option<&mut dyn VecEnv> {
        match self {
            Rollouts::Imagined(env) => Some(env),
            Rollouts::Simulated(env) => Some(env),
            Rollouts::Gym(env) => Some(env),
            Rollouts::None => None,
        }
    }

    /// The last batch of rollouts as trajectory episodes named `policy` (empty without
    /// rollouts); imagined ones carry `state_dims` zeros of state.
    pub fn recorded(&self, policy: &str, state_dims: usize) -> Vec<Episode> {
        match self {
            Rollouts::Imagined(env) => env.episodes(policy, 0, state_dims),
            Rollouts::Simulated(env) => env.recorded(policy, 0),
            Rollouts::Gym(env) => env.recorded(policy, 0),
            Rollouts::None => Vec::new(),
        }
    }

    /// Real episodes started so far (0 in imagination or without rollouts).
    pub fn real_episodes(&self) -> u64 {
        match self {
            Rollouts::Simulated(env) => env.episodes(),
            Rollouts::Gym(env) => env.episodes(),
            Rollouts::Imagined(_) | Rollouts::None => 0,
        }
    }

    /// The share of the last batch of imagined rollouts the ensemble halted, when it halts.
    pub fn halted_share(&self) -> Option<f64> {
        match self {
            Rollouts::Imagined(env) => env.halted_share(),
            Rollouts::Simulated(_) | Rollouts::Gym(_) | Rollouts::None => None,
        }
    }

    /// The share of the last batch's action sequences that succeed when replayed open loop
    /// in the built-in simulator from the same starts (imagined rollouts from first frames).
    pub fn replayed_rate(&self, image_width: u32, limit: u32) -> Result<f64, RlError> {
        let replayed = replayed_success(image_width, &self.recorded("audit", 0), limit)?;
        let hits = replayed.iter().filter(|s| **s).count();
        Ok(hits as f64 / replayed.len().max(1) as f64)
    }

    /// Why the Gymnasium environment stopped, if its worker failed.
    pub fn failure(&mut self) -> Option<GymError> {
        match self {
            Rollouts::Gym(env) => env.failure(),
            _ => None,
        }
    }
}
