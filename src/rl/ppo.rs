//! PPO (World4RL's refinement): generalised advantage estimation and the clipped surrogate
//! objective with a value loss and an entropy bonus, over minibatch epochs. The clipped update
//! is shared with GRPO, which only computes its advantages differently.

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64;

use super::env::Rollout;
use super::policy::{GaussianPolicy, HostOutput, PolicyOutput, PolicySpec};

const LN_2PI: f32 = 1.837_877_1;

/// Advantages and value targets per step (time-major like the rollout; 0 where not alive).
pub fn gae(r: &Rollout, gamma: f32, lambda: f32) -> (Vec<f32>, Vec<f32>) {
    let n = r.n;
    let mut adv = vec![0.0; r.horizon * n];
    let mut ret = vec![0.0; r.horizon * n];
    for i in 0..n {
        let mut next_adv = 0.0;
        for t in (0..r.horizon).rev() {
            let idx = t * n + i;
            if !r.alive[idx] {
                continue;
            }
            // A time limit is not an end of the task: bootstrap from the last observation.
            let next_value = if r.truncated[idx] {
                r.truncated_values[idx]
            } else if r.done[idx] {
                0.0
            } else if t + 1 < r.horizon {
                r.values[(t + 1) * n + i]
            } else {
                r.last_values[i]
            };
            let carry = if r.done[idx] { 0.0 } else { next_adv };
            let delta = r.rewards[idx] + gamma * next_value - r.values[idx];
            adv[idx] = delta + gamma * lambda * carry;
            ret[idx] = adv[idx] + r.values[idx];
            next_adv = adv[idx];
        }
    }
    (adv, ret)
}

/// The steps an update learns from.
pub struct Samples {
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub log_probs: Vec<f32>,
    pub advantages: Vec<f32>,
    pub returns: Vec<f32>,
}

impl Samples {
    /// The alive steps of a rollout with per-step advantages and value targets.
    pub fn from_rollout(r: &Rollout, advantages: &[f32], returns: &[f32]) -> Samples {
        let mut s = Samples {
            obs: Vec::new(),
            actions: Vec::new(),
            log_probs: Vec::new(),
            advantages: Vec::new(),
            returns: Vec::new(),
        };
        for idx in 0..r.alive.len() {
            if !r.alive[idx] {
                continue;
            }
            s.obs
                .extend_from_slice(&r.obs[idx * r.obs_len..(idx + 1) * r.obs_len]);
            s.actions
                .extend_from_slice(&r.actions[idx * r.action_dim..(idx + 1) * r.action_dim]);
            s.log_probs.push(r.log_probs[idx]);
            s.advantages.push(advantages[idx]);
            s.returns.push(returns[idx]);
        }
        s
    }

    pub fn len(&self) -> usize {
        self.log_probs.len()
    }

    /// Appends `other`'s steps.
    pub fn extend(&mut self, other: Samples) {
        self.obs.extend(other.obs);
        self.actions.extend(other.actions);
        self.log_probs.extend(other.log_probs);
        self.advantages.extend(other.advantages);
        self.returns.extend(other.returns);
    }

    pub fn is_empty(&self) -> bool {
        self.log_probs.is_empty()
    }
}

/// How one policy update runs.
#[derive(Clone, Debug)]
pub struct UpdateSettings {
    pub lr: f64,
    pub epochs: usize,
    pub minibatch: usize,
    /// Ratio clip below and above 1 (PPO: 0.2 / 0.2; GRPO: 0.2 / 0.28).
    pub clip_low: f32,
    pub clip_high: f32,
    /// 0 leaves the value head untouched (GRPO has no critic).
    pub value_coef: f32,
    pub entropy_coef: f32,
    /// Normalise advantages over the batch.
    pub normalize: bool,
    /// Weight of KL(policy || anchor) in the loss, where the learner has an anchor: a penalty
    /// for leaving the policy the refinement started from. In imagination that policy's
    /// actions are where the world model was trained and is right; far from them it is wrong
    /// and the policy learns its errors (World4RL's stated limit).
    pub kl_coef: f32,
    /// False: the update fits the value head only (and keeps the KL term); the surrogate and
    /// the entropy bonus are left out. A critic fitted elsewhere (BC's, on real episodes) can
    /// first learn the returns of the rollouts it will judge.
    pub train_policy: bool,
}

/// What an update did, averaged over its minibatches.
#[derive(Clone, Copy, Debug, Default)]
pub struct UpdateStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    /// Fraction of samples whose ratio was clipped.
    pub clip_fraction: f64,
    /// Mean KL(policy || anchor) per sample, 0 without an anchor.
    pub kl: f64,
}

/// A policy being optimised: the network on an autodiff device and its Adam state.
pub struct Learner {
    /// `None` only while the optimiser owns the model inside `update`.
    model: Option<GaussianPolicy>,
    pub optim: ModuleOptimizer,
    pub spec: PolicySpec,
    /// A frozen copy of the starting policy on the plain (non-autodiff) device, for `kl_coef`.
    anchor: Option<(GaussianPolicy, Device)>,
}

impl Learner {
    pub fn new(spec: PolicySpec, model: GaussianPolicy) -> Learner {
        Learner {
            model: Some(model),
            optim: AdamConfig::new()
                .with_grad_clipping(Some(burn::grad_clipping::GradientClippingConfig::Norm(1.0)))
                .init(),
            spec,
            anchor: None,
        }
    }

    /// Keeps a frozen copy of the current policy, run on `base` (the plain device under the
    /// autodiff one), to measure and penalise the distance from. A copy on the plain device
    /// shares nothing with the trained parameters (a `no_grad` clone of a freshly initialised
    /// module turned off its original's gradients too).
    pub fn anchored(mut self, base: &Device) -> Learner {
        self.anchor = Some((self.model().clone().valid(), base.clone()));
        self
    }

    pub fn model(&self) -> &GaussianPolicy {
        self.model
            .as_ref()
            .expect("the model is back after every update")
    }

    pub fn replace_model(&mut self, model: GaussianPolicy) {
        self.model = Some(model);
    }

    /// Clipped-surrogate epochs over `samples`. `device` is the autodiff device.
    pub fn update(
        &mut self,
        samples: &Samples,
        settings: &UpdateSettings,
        rng: &mut Pcg64,
        device: &Device,
    ) -> UpdateStats {
        let n = samples.len();
        let mut stats = UpdateStats::default();
        if n == 0 {
            return stats;
        }
        let advantages = if settings.normalize {
            normalized(&samples.advantages)
        } else {
            samples.advantages.clone()
        };
        let (obs_len, ad) = (self.spec.obs_len(), self.spec.action_dim());
        let mut batches = 0usize;
        let mut order: Vec<usize> = (0..n).collect();
        for _ in 0..settings.epochs {
            order.shuffle(rng);
            for chunk in order.chunks(settings.minibatch.max(1)) {
                let batch = Minibatch::gather(samples, &advantages, chunk, obs_len, ad);
                self.step(batch, settings, &mut stats, device);
                batches += 1;
            }
        }
        stats.averaged(batches.max(1) as f64)
    }

    /// One gradient step of the clipped surrogate (and value loss, entropy bonus, KL to the
    /// anchor) on a minibatch; its losses are added to `stats`.
    fn step(
        &mut self,
        batch: Minibatch,
        settings: &UpdateSettings,
        stats: &mut UpdateStats,
        device: &Device,
    ) {
        let [c, h, w] = self.spec.input_shape();
        let ad = self.spec.action_dim();
        let Minibatch {
            obs,
            act,
            old,
            adv,
            ret,
        } = batch;
        let m = old.len();
        let fixed = self
            .anchor
            .as_ref()
            .map(|(anchor, base)| anchor.act_batch(&self.spec, &obs, base));
        let obs = Tensor::<4>::from_data(TensorData::new(obs, [m, c, h, w]), device);
        let act_host = if self.spec.components() > 1 {
            act.clone()
        } else {
            Vec::new()
        };
        let act = Tensor::<2>::from_data(TensorData::new(act, [m, ad]), device);
        let old = Tensor::<1>::from_data(TensorData::new(old, [m]), device);
        let adv = Tensor::<1>::from_data(TensorData::new(adv, [m]), device);
        let ret = Tensor::<1>::from_data(TensorData::new(ret, [m]), device);

        let model = self
            .model
            .take()
            .expect("the model is back after every update");
        let out = model.forward(&self.spec, obs);
        let log_prob = out.log_prob(act.clone());
        let ratio = (log_prob.clone() - old).exp();
        let clipped = ratio
            .clone()
            .clamp(1.0 - settings.clip_low, 1.0 + settings.clip_high);
        let surrogate = (ratio.clone() * adv.clone()).min_pair(clipped * adv);
        let policy_loss = -surrogate.mean();
        let value_loss = (out.value.clone() - ret).powi_scalar(2).mean();
        let kl = fixed.map(|fixed| kl_to_anchor(&out, fixed, (&act_host, log_prob), device));
        // (A mixture's: its components', a lower bound of the mixture's own.)
        let entropy = (out.log_std + 0.5 * (1.0 + LN_2PI)).sum();
        let mut loss = value_loss.clone() * settings.value_coef;
        if settings.train_policy {
            loss = loss + policy_loss.clone() - entropy.clone() * settings.entropy_coef;
        }
        if let Some(kl) = &kl {
            stats.kl += f64::from(kl.clone().into_scalar::<f32>());
            if settings.kl_coef > 0.0 {
                loss = loss + kl.clone() * settings.kl_coef;
            }
        }

        let ratios = ratio.into_data().try_to_vec::<f32>().unwrap_or_default();
        stats.clip_fraction += ratios
            .iter()
            .filter(|r| **r < 1.0 - settings.clip_low || **r > 1.0 + settings.clip_high)
            .count() as f64
            / m as f64;
        stats.policy_loss += f64::from(policy_loss.into_scalar::<f32>());
        stats.value_loss += f64::from(value_loss.into_scalar::<f32>());
        stats.entropy += f64::from(entropy.into_scalar::<f32>());

        let grads = GradientsParams::from_grads(loss.backward(), &model);
        self.model = Some(self.optim.step(settings.lr, model, grads));
    }
}

/// The minibatch's mean KL divergence from the policy to its frozen anchor (`fixed`, the
/// anchor's output on the same frames): in closed form between Gaussians; a mixture's has
/// none, so Schulman's k3 estimate at the minibatch's actions (`act`, drawn from a policy
/// near this one, with their `log_prob` under it), as GRPO does.
fn kl_to_anchor(
    out: &PolicyOutput,
    fixed: HostOutput,
    (act, log_prob): (&[f32], Tensor<1>),
    device: &Device,
) -> Tensor<1> {
    let (m, ad) = (log_prob.dims()[0], out.log_std.dims()[0]);
    match &out.mixture {
        None => {
            let mean = TensorData::new(fixed.mean, [m, ad]);
            let log_std = TensorData::new(fixed.log_std, [1, ad]);
            gaussian_kl(
                out.mean.clone(),
                out.log_std.clone().reshape([1, ad]),
                Tensor::<2>::from_data(mean, device),
                Tensor::<2>::from_data(log_std, device),
            )
            .mean()
        }
        Some(_) => {
            let anchor: Vec<f32> = act
                .chunks(ad)
                .enumerate()
                .map(|(row, a)| fixed.log_prob(row, a))
                .collect();
            let anchor = Tensor::<1>::from_data(TensorData::new(anchor, [m]), device);
            let log_ratio = anchor - log_prob;
            (log_ratio.clone().exp() - log_ratio - 1.0).mean()
        }
    }
}

/// Advantages shifted and scaled to mean 0 and standard deviation 1 (one alone is kept).
fn normalized(advantages: &[f32]) -> Vec<f32> {
    let n = advantages.len();
    if n < 2 {
        return advantages.to_vec();
    }
    let mean = advantages.iter().sum::<f32>() / n as f32;
    let var = advantages.iter().map(|a| (a - mean).powi(2)).sum::<f32>() / n as f32;
    let std = var.sqrt() + 1e-8;
    advantages.iter().map(|a| (a - mean) / std).collect()
}

/// One minibatch's samples, gathered in `chunk`'s order.
struct Minibatch {
    obs: Vec<f32>,
    act: Vec<f32>,
    old: Vec<f32>,
    adv: Vec<f32>,
    ret: Vec<f32>,
}

impl Minibatch {
    fn gather(
        samples: &Samples,
        advantages: &[f32],
        chunk: &[usize],
        obs_len: usize,
        ad: usize,
    ) -> Minibatch {
        let m = chunk.len();
        let mut batch = Minibatch {
            obs: Vec::with_capacity(m * obs_len),
            act: Vec::with_capacity(m * ad),
            old: Vec::with_capacity(m),
            adv: Vec::with_capacity(m),
            ret: Vec::with_capacity(m),
        };
        for &k in chunk {
            batch
                .obs
                .extend_from_slice(&samples.obs[k * obs_len..(k + 1) * obs_len]);
            batch
                .act
                .extend_from_slice(&samples.actions[k * ad..(k + 1) * ad]);
            batch.old.push(samples.log_probs[k]);
            batch.adv.push(advantages[k]);
            batch.ret.push(samples.returns[k]);
        }
        batch
    }
}

impl UpdateStats {
    /// The sums over `batches` minibatches as their means.
    fn averaged(self, batches: f64) -> UpdateStats {
        UpdateStats {
            policy_loss: self.policy_loss / batches,
            value_loss: self.value_loss / batches,
            entropy: self.entropy / batches,
            clip_fraction: self.clip_fraction / batches,
            kl: self.kl / batches,
        }
    }
}

/// KL(p || q) of diagonal Gaussians per row: `mean` [B, A], `log_std` [1, A] (broadcast).
fn gaussian_kl(
    p_mean: Tensor<2>,
    p_log_std: Tensor<2>,
    q_mean: Tensor<2>,
    q_log_std: Tensor<2>,
) -> Tensor<1> {
    let b = p_mean.dims()[0];
    let p_var = (p_log_std.clone() * 2.0).exp();
    let q_var = (q_log_std.clone() * 2.0).exp();
    let terms =
        (q_log_std - p_log_std) + ((p_mean - q_mean).powi_scalar(2) + p_var) / (q_var * 2.0) - 0.5;
    terms.sum_dim(1).reshape([b])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kl(p: ([f32; 2], [f32; 2]), q: ([f32; 2], [f32; 2])) -> f32 {
        let device = crate::model::default_device();
        let t = |v: [f32; 2]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [1, 2]), &device);
        gaussian_kl(t(p.0), t(p.1), t(q.0), t(q.1)).into_scalar::<f32>()
    }

    /// Two environments, two steps: one hits its time limit at step 0, one succeeds there.
    fn ended_at_step_0(truncated_value: f32) -> Rollout {
        Rollout {
            n: 2,
            horizon: 2,
            obs_len: 1,
            action_dim: 1,
            obs: vec![0.0; 4],
            actions: vec![0.0; 4],
            log_probs: vec![0.0; 4],
            values: vec![0.5, 0.5, 0.0, 0.0],
            rewards: vec![0.0, 1.0, 0.0, 0.0],
            alive: vec![true, true, false, false],
            done: vec![true, true, true, true],
            truncated_values: vec![truncated_value, 0.0, 0.0, 0.0],
            truncated: vec![true, false, false, false],
            last_values: vec![0.0; 2],
            success: vec![false, true],
            returns: vec![0.0, 1.0],
            lengths: vec![1, 1],
        }
    }

    #[test]
    fn a_time_limit_bootstraps_and_a_success_terminates() {
        let (adv, ret) = gae(&ended_at_step_0(2.0), 0.9, 0.95);
        // Truncated: r + gamma V(last observation) - V; terminated: r - V.
        assert!((adv[0] - (0.9 * 2.0 - 0.5)).abs() < 1e-6, "{adv:?}");
        assert!((ret[0] - 0.9 * 2.0).abs() < 1e-6, "{ret:?}");
        assert!((adv[1] - 0.5).abs() < 1e-6, "{adv:?}");
        // The truncated step's target follows the bootstrap value; nothing leaks past the end.
        let (adv_low, _) = gae(&ended_at_step_0(0.0), 0.9, 0.95);
        assert!(adv_low[0] < adv[0] && adv[2] == 0.0 && adv[3] == 0.0);
    }

    #[test]
    fn gaussian_kl_matches_the_closed_form() {
        // Identical distributions are 0 apart.
        assert!(kl(([0.3, -0.2], [-1.0, 0.5]), ([0.3, -0.2], [-1.0, 0.5])).abs() < 1e-6);
        // Per dimension: ln(sq/sp) + (sp^2 + (mp - mq)^2) / (2 sq^2) - 1/2.
        let (mp, lp, mq, lq) = (
            [0.5f32, -1.0],
            [-1.0f32, 0.0],
            [0.0f32, 0.0],
            [0.0f32, -0.5],
        );
        let expected: f32 = (0..2)
            .map(|d| {
                let (sp, sq) = (lp[d].exp(), lq[d].exp());
                (sq / sp).ln() + (sp * sp + (mp[d] - mq[d]).powi(2)) / (2.0 * sq * sq) - 0.5
            })
            .sum();
        assert!((kl((mp, lp), (mq, lq)) - expected).abs() < 1e-5);
        // Not symmetric: a narrow policy inside a wide anchor is closer than the reverse.
        assert!(
            kl(([0.0; 2], [-1.0; 2]), ([0.0; 2], [0.0; 2]))
                < kl(([0.0; 2], [0.0; 2]), ([0.0; 2], [-1.0; 2]))
        );
    }
}
