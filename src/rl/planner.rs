//! Imaginative planning (IMPLEMENT-style model-predictive control) at evaluation time: at every
//! real step, sample `candidates` action sequences around the policy (its mean plus Gaussian
//! noise; candidate 0 is the policy itself), imagine each `futures` times in the frozen world
//! model from the real context window, score them by the reward model's summed success
//! probability, and execute the first action of the best. Costs `horizon` world-model calls
//! of batch `candidates * futures` per real step, where the policy costs one small forward.

use rand::SeedableRng;
use rand_pcg::Pcg64;

use super::env::VecEnv;
use super::imagined::{ImaginedEnv, Models, Start};
use super::policy::{GaussianPolicy, PolicySpec};
use crate::data::trajectory::Episode;
use crate::model::edm::normal;
use crate::model::world_model::push_frame;
use crate::sim::EnvConfig;
use crate::sim::rollout::run_episode_with;

/// How hard the planner searches.
#[derive(Clone, Copy, Debug)]
pub struct PlannerSettings {
    pub candidates: usize,
    pub futures: usize,
    pub horizon: usize,
    /// Noise around the policy's mean, as a fraction of each action's half-range.
    pub noise: f32,
}

pub struct Planner<'a> {
    /// Reward mode is ignored: candidates are scored by summed probability.
    pub models: &'a Models<'a>,
    pub policy: &'a GaussianPolicy,
    pub spec: &'a PolicySpec,
    pub settings: PlannerSettings,
    pub device: burn::prelude::Device,
}

impl Planner<'_> {
    /// The best first action from the real context window `context` (oldest first).
    fn plan(&self, context: &[Vec<f32>], reference: &[f32], rng: &mut Pcg64) -> Vec<f32> {
        let PlannerSettings {
            candidates,
            futures,
            horizon,
            noise,
        } = self.settings;
        let models = Models {
            reward_mode: super::imagined::RewardMode::Probability,
            action_low: self.models.action_low.clone(),
            action_high: self.models.action_high.clone(),
            ..*self.models
        };
        let start = Start {
            context: context.to_vec(),
            reference: reference.to_vec(),
            task: String::new(),
            seed: 0,
            t: 0,
        };
        // A policy with chunks proposes the first step of each: the planner replans every step.
        let a = self.spec.step_dim();
        let half: Vec<f32> = (0..a)
            .map(|d| (models.action_high[d] - models.action_low[d]) / 2.0)
            .collect();
        let Ok(mut env) = ImaginedEnv::new(models, vec![start], self.device.clone()) else {
            return vec![0.0; a];
        };
        let n = candidates * futures;
        env.reset(1, n, rng);
        // The policy's input: its latest frames from the real window (the last is the start).
        let len = self.spec.frame_len();
        let latest: Vec<f32> = (0..self.spec.frames.max(1))
            .rev()
            .flat_map(|back| {
                let k = context.len().saturating_sub(1 + back);
                context.get(k).into_iter().flatten().copied()
            })
            .collect();
        let mut obs: Vec<f32> = std::iter::repeat_n(latest, n).flatten().collect();
        let mut scores = vec![0.0f32; candidates];
        let mut first: Vec<Vec<f32>> = Vec::new();
        for k in 0..horizon {
            let out = self.policy.act_batch(self.spec, &obs, &self.device);
            let eps = normal(rng, candidates * a);
            let width = self.spec.action_dim();
            let mut actions: Vec<f32> = out
                .mean
                .chunks(width)
                .flat_map(|row| row[..a].iter().copied())
                .collect();
            for i in 0..n {
                let m = i / futures;
                if m == 0 {
                    continue;
                }
                for d in 0..a {
                    actions[i * a + d] += noise * half[d] * eps[m * a + d];
                }
            }
            if k == 0 {
                first = (0..candidates)
                    .map(|m| actions[m * futures * a..(m * futures + 1) * a].to_vec())
                    .collect();
            }
            let step = env.step(&actions, rng);
            for i in 0..n {
                scores[i / futures] += step.reward[i] / futures as f32;
            }
            if step.done.iter().all(|d| *d) {
                break;
            }
            obs = super::env::push_frames(&obs, &step.obs, len);
        }
        let best = scores
            .iter()
            .enumerate()
            .max_by(|x, y| x.1.total_cmp(y.1))
            .map_or(0, |(m, _)| m);
        first.get(best).cloned().unwrap_or_else(|| vec![0.0; a])
    }

    /// One ground-truth episode driven by the planner, recorded like any other. The planner
    /// keeps the real context window itself (a stateless `Policy` cannot).
    pub fn run_episode(&self, config: EnvConfig, seed: u64, index: i64, name: &str) -> Episode {
        let s = self.models.spec.image_size;
        let frame = |image: &[u8]| {
            let mut v = Vec::with_capacity(3 * s * s);
            push_frame(image, s, &mut v);
            v
        };
        let mut rng = Pcg64::seed_from_u64(seed ^ 0x504C_414E_0000_0001);
        let mut window: Vec<Vec<f32>> = Vec::new();
        let mut reference = Vec::new();
        run_episode_with(config, seed, index, name, &mut |_, _, obs, _| {
            let latest = frame(&obs.image);
            if window.is_empty() {
                reference = latest.clone();
                window = vec![latest; self.models.spec.context_frames];
            } else {
                window.remove(0);
                window.push(latest);
            }
            self.plan(&window, &reference, &mut rng)
        })
    }
}
