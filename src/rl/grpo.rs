//! GRPO (World-Gymnast): K rollouts from each start state, one trajectory-level reward per
//! rollout, and the advantage (r_k - mean) / (std + eps) within the group applied to every step
//! of rollout k. No value function; the update is PPO's clipped surrogate with an asymmetric
//! clip.

use super::env::Rollout;

pub const EPS: f32 = 1e-6;

/// Per-step advantages (time-major like the rollout) from group-normalised returns. The
/// rollout's environments are grouped as `reset(starts, group)` made them: environment
/// `s * group + k` is rollout k of start s.
pub fn advantages(r: &Rollout, group: usize) -> Vec<f32> {
    let group = group.max(1);
    let mut per_env = vec![0.0f32; r.n];
    for (g, returns) in r.returns.chunks(group).enumerate() {
        let k = returns.len() as f32;
        let mean = returns.iter().sum::<f32>() / k;
        let std = (returns.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / k).sqrt();
        for (j, x) in returns.iter().enumerate() {
            per_env[g * group + j] = (x - mean) / (std + EPS);
        }
    }
    let mut adv = vec![0.0; r.horizon * r.n];
    for t in 0..r.horizon {
        for i in 0..r.n {
            if r.alive[t * r.n + i] {
                adv[t * r.n + i] = per_env[i];
            }
        }
    }
    adv
}
