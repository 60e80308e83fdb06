//! Real episodes beside imagined ones in a policy update (Dyna; MBPO mixes real steps into
//! every update). A recorded episode of the policy being refined (a `fold` of it, its actions
//! sampled from its Gaussian) is turned into the steps PPO learns from: each step's frame,
//! the recorded action, the world's reward (the task's success and the change of its
//! progress potential on the recorded state, as the simulator scores a step), and the
//! behaviour policy's log-probability of that action as PPO's old one, so the clipped ratio
//! is an importance ratio (exact where the sampled action was inside the bounds: the
//! simulator records the clipped one) and the steps fade out of the update as the policy
//! leaves the one that recorded them. Values are the learner's at each iteration, so
//! advantages follow its critic. A policy with chunks learns from one step per chunk: the
//! frame it decided at, the chunk's recorded actions and their rewards summed.

use burn::prelude::*;

use super::RlError;
use super::env::Rollout;
use super::policy::{GaussianPolicy, PolicySpec};
use super::ppo::{Samples, gae};
use crate::data::trajectory::{Episode, Frame};
use crate::sim::TaskKind;

/// A recorded step's reward: 1 if it succeeded, plus the shaping's weight times the change of
/// its task's progress potential from the step's state to the next one.
fn step_reward(
    step: &Frame,
    next: &[f32],
    shaping: Option<(TaskKind, f32)>,
) -> Result<f32, RlError> {
    let shaped = match shaping {
        None => 0.0,
        Some((task, weight)) => match (task.progress(&step.state), task.progress(next)) {
            (Some(before), Some(after)) if before.is_finite() && after.is_finite() => {
                weight * (after - before)
            }
            _ if weight == 0.0 => 0.0,
            _ => return Err(RlError::NoProgress(task.name())),
        },
    };
    Ok(f32::from(u8::from(step.success)) + shaped)
}

/// Recorded episodes, time-major like a [`Rollout`] (index `t * n + i`: step `t` of episode
/// `i`), with what does not change while the policy learns.
pub struct Recorded {
    n: usize,
    horizon: usize,
    obs_len: usize,
    action_dim: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    behaviour_log_probs: Vec<f32>,
    rewards: Vec<f32>,
    alive: Vec<bool>,
    done: Vec<bool>,
    truncated: Vec<bool>,
    /// Each episode's last observation (what a step cut by the time limit bootstraps from).
    last_obs: Vec<f32>,
    success: Vec<bool>,
}

impl Recorded {
    /// `episodes` as learning steps: rewards as the world gave them (1 on the step that
    /// succeeds, which ends the episode: the recorded success flag, the simulator's or a
    /// Gymnasium environment's own), plus, with `shaping: Some((task, weight))`, `weight` times
    /// the change of a built-in `task`'s progress potential on the recorded states, as the
    /// simulator scores a step; the actions' log-probabilities under `behaviour`
    /// (the policy that recorded them). An episode that ends without success hit its time
    /// limit: truncated, not terminated.
    pub fn new(
        episodes: &[Episode],
        shaping: Option<(TaskKind, f32)>,
        behaviour: &GaussianPolicy,
        spec: &PolicySpec,
        device: &Device,
    ) -> Result<Recorded, RlError> {
        let obs_len = spec.obs_len();
        let (chunk, a, width) = (spec.chunk(), spec.step_dim(), spec.action_dim());
        let n = episodes.len();
        let horizon = episodes
            .iter()
            .map(|e| e.transitions().count().div_ceil(chunk))
            .max()
            .unwrap_or(0);
        if n == 0 || horizon == 0 {
            return Err(RlError::NoStarts("learn from as real rollouts"));
        }
        let mut r = Recorded {
            n,
            horizon,
            obs_len,
            action_dim: width,
            obs: vec![0.0; horizon * n * obs_len],
            actions: vec![0.0; horizon * n * width],
            behaviour_log_probs: vec![0.0; horizon * n],
            rewards: vec![0.0; horizon * n],
            alive: vec![false; horizon * n],
            done: vec![true; horizon * n],
            truncated: vec![false; horizon * n],
            last_obs: Vec::with_capacity(n * obs_len),
            success: vec![false; n],
        };
        for (i, e) in episodes.iter().enumerate() {
            let steps: Vec<_> = e.transitions().collect();
            let Some(last) = e.frames.get(steps.len()).or(e.frames.last()) else {
                // No frame at all: never alive, nothing to bootstrap from.
                r.last_obs.extend(std::iter::repeat_n(0.0, obs_len));
                continue;
            };
            let image = |t: usize| e.frames.get(t).unwrap_or(last).image.as_slice();
            spec.push_input(steps.len(), image, &mut r.last_obs);
            let reward = |t: usize| {
                let next = &e.frames.get(t + 1).unwrap_or(last).state;
                step_reward(steps[t], next, shaping)
            };
            // The steps the world played: to the first success, which ends the episode.
            let played = steps
                .iter()
                .position(|f| f.success)
                .map_or(steps.len(), |s| s + 1);
            // One decision per chunk of steps; the last chunk's unplayed steps repeat its
            // last played action.
            for (d, t0) in (0..played).step_by(chunk).enumerate() {
                let idx = d * n + i;
                let mut frame = Vec::with_capacity(obs_len);
                spec.push_input(t0, image, &mut frame);
                r.obs[idx * obs_len..(idx + 1) * obs_len].copy_from_slice(&frame);
                for j in 0..chunk {
                    let f = steps[(t0 + j).min(played - 1)];
                    if f.action.len() != a {
                        return Err(RlError::ActionWidth {
                            episode: e.index,
                            found: f.action.len(),
                            expected: a,
                        });
                    }
                    let at = idx * width + j * a;
                    r.actions[at..at + a].copy_from_slice(&f.action);
                }
                let end = (t0 + chunk).min(played);
                for t in t0..end {
                    r.rewards[idx] += reward(t)?;
                }
                r.alive[idx] = true;
                let ended = end == played;
                let solved = steps[end - 1].success;
                r.done[idx] = ended;
                r.truncated[idx] = ended && !solved;
                r.success[i] |= solved;
            }
        }
        // The behaviour policy's log-probabilities, in one batch.
        let alive: Vec<usize> = (0..horizon * n).filter(|&k| r.alive[k]).collect();
        let out = behaviour.act_batch(spec, &r.gather_obs(&alive), device);
        for (j, &k) in alive.iter().enumerate() {
            r.behaviour_log_probs[k] = out.log_prob(j, &r.actions[k * width..(k + 1) * width]);
        }
        Ok(r)
    }

    /// Episodes held.
    pub fn episodes(&self) -> usize {
        self.n
    }

    /// The share of the episodes that succeeded.
    pub fn success_rate(&self) -> f64 {
        self.success.iter().filter(|s| **s).count() as f64 / self.n.max(1) as f64
    }

    /// The mean over episodes of the summed rewards of their played steps.
    pub fn mean_return(&self) -> f64 {
        let total: f64 = (0..self.rewards.len())
            .filter(|&k| self.alive[k])
            .map(|k| f64::from(self.rewards[k]))
            .sum();
        total / self.n.max(1) as f64
    }

    /// The mean number of decisions an episode played.
    pub fn mean_length(&self) -> f64 {
        self.alive.iter().filter(|a| **a).count() as f64 / self.n.max(1) as f64
    }

    fn gather_obs(&self, steps: &[usize]) -> Vec<f32> {
        let l = self.obs_len;
        steps
            .iter()
            .flat_map(|&k| self.obs[k * l..(k + 1) * l].iter().copied())
            .collect()
    }

    /// The steps an update learns from, with advantages and value targets from `policy`'s
    /// critic as it is now (generalised advantage estimation, as for imagined rollouts).
    pub fn samples(
        &self,
        policy: &GaussianPolicy,
        spec: &PolicySpec,
        (gamma, lambda): (f32, f32),
        device: &Device,
    ) -> Samples {
        let total = self.horizon * self.n;
        let alive: Vec<usize> = (0..total).filter(|&k| self.alive[k]).collect();
        let mut values = vec![0.0; total];
        let out = policy.act_batch(spec, &self.gather_obs(&alive), device);
        for (j, &k) in alive.iter().enumerate() {
            values[k] = out.value[j];
        }
        let last_values = policy.act_batch(spec, &self.last_obs, device).value;
        let truncated_values = (0..total)
            .map(|k| {
                if self.truncated[k] {
                    last_values[k % self.n]
                } else {
                    0.0
                }
            })
            .collect();
        let rollout = Rollout {
            n: self.n,
            horizon: self.horizon,
            obs_len: self.obs_len,
            action_dim: self.action_dim,
            obs: self.obs.clone(),
            actions: self.actions.clone(),
            log_probs: self.behaviour_log_probs.clone(),
            values,
            rewards: self.rewards.clone(),
            alive: self.alive.clone(),
            done: self.done.clone(),
            truncated_values,
            truncated: self.truncated.clone(),
            last_values: vec![0.0; self.n],
            success: self.success.clone(),
            returns: vec![0.0; self.n],
            lengths: vec![0; self.n],
        };
        let (advantages, returns) = gae(&rollout, gamma, lambda);
        Samples::from_rollout(&rollout, &advantages, &returns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::trajectory::Frame;

    fn frame(state: Vec<f32>, success: bool) -> Frame {
        Frame {
            image: vec![128; 3 * 8 * 8],
            state,
            action: vec![0.1, -0.2],
            reward: 0.0,
            done: false,
            success,
            terminal: false,
        }
    }

    fn episode(index: i64, steps: usize, success_at: Option<usize>) -> Episode {
        // Block moving toward the goal by 1 each step: potential rises.
        let state = |t: usize| vec![0.0, 0.0, 10.0 - t as f32, 0.0, 1.0, 0.0, 0.0];
        let mut frames: Vec<Frame> = (0..steps)
            .map(|t| frame(state(t), success_at == Some(t)))
            .collect();
        let mut last = frame(state(steps), false);
        last.terminal = true;
        frames.push(last);
        Episode {
            index,
            task: "push_disc".into(),
            policy: "refine@1".into(),
            seed: 0,
            fps: 10.0,
            success: success_at.is_some(),
            frames,
        }
    }

    /// `episodes` as push_disc's steps with its progress reward at weight 5.
    fn shaped_push(episodes: &[Episode], policy: &GaussianPolicy, spec: &PolicySpec) -> Recorded {
        let device = crate::model::default_device();
        let shaping = Some((TaskKind::PushDisc, 5.0));
        Recorded::new(episodes, shaping, policy, spec, &device).expect("built")
    }

    fn spec(chunk: usize) -> PolicySpec {
        PolicySpec {
            obs_shape: [3, 8, 8],
            frames: 1,
            components: 1,
            chunk,
            channels: 4,
            hidden: 8,
            action_low: vec![-1.0; 2],
            action_high: vec![1.0; 2],
            init_log_std: -0.5,
        }
    }

    /// The change of push_disc's progress potential over an episode's first step.
    fn first_step_shaping(e: &Episode) -> f32 {
        let potential = |t: usize| TaskKind::PushDisc.progress(&e.frames[t].state).unwrap();
        potential(1) - potential(0)
    }

    #[test]
    fn recorded_episodes_end_as_the_world_ended_them_and_score_as_it_scores() {
        let device = crate::model::default_device();
        let spec = spec(1);
        let policy = GaussianPolicy::new(&spec, &device);
        // Episode 0 succeeds at step 2 (its later rows are not learned from); episode 1 runs
        // out of time after 4 steps.
        let episodes = [episode(0, 4, Some(2)), episode(1, 4, None)];
        let r = shaped_push(&episodes, &policy, &spec);
        assert_eq!(r.episodes(), 2);
        assert_eq!(r.success_rate(), 0.5);
        let alive: Vec<bool> = (0..4).flat_map(|t| [t <= 2, true]).collect();
        assert_eq!(r.alive, alive);
        // Success terminates; the time limit truncates.
        assert!(r.done[2 * 2] && !r.truncated[2 * 2]);
        assert!(r.done[3 * 2 + 1] && r.truncated[3 * 2 + 1]);
        assert!(!r.done[2 + 1]);
        // Every step's shaping is the potential's change; the success step adds 1.
        let step = first_step_shaping(&episodes[0]);
        assert!(step > 0.0);
        assert!((r.rewards[0] - 5.0 * step).abs() < 1e-5, "{:?}", r.rewards);
        assert!((r.rewards[2 * 2] - (1.0 + 5.0 * step)).abs() < 1e-5);
        // The behaviour policy's own log-probabilities: the first ratio is 1.
        let out = policy.act_batch(&spec, &r.obs[..r.obs_len], &device);
        let expected = crate::rl::policy::log_prob(&[0.1, -0.2], &out.mean, &out.log_std);
        assert!((r.behaviour_log_probs[0] - expected).abs() < 1e-5);
        let samples = r.samples(&policy, &spec, (0.99, 0.95), &device);
        assert_eq!(samples.len(), 3 + 4);
        assert!(samples.advantages.iter().all(|a| a.is_finite()));
    }

    /// A Gymnasium environment's episodes have no built-in progress rule: without shaping a
    /// step's reward is its recorded success alone.
    #[test]
    fn without_shaping_the_recorded_success_is_the_reward() {
        let device = crate::model::default_device();
        let spec = spec(1);
        let policy = GaussianPolicy::new(&spec, &device);
        let episodes = [episode(0, 4, Some(2)), episode(1, 4, None)];
        let r = Recorded::new(&episodes, None, &policy, &spec, &device).expect("built");
        let success: Vec<f32> = (0..4)
            .flat_map(|t| [if t == 2 { 1.0 } else { 0.0 }, 0.0])
            .collect();
        assert_eq!(r.rewards, success);
        assert_eq!(r.success_rate(), 0.5);
    }

    #[test]
    fn a_policy_with_chunks_learns_from_one_step_per_chunk_of_a_recorded_episode() {
        let device = crate::model::default_device();
        let spec = spec(2);
        let policy = GaussianPolicy::new(&spec, &device);
        // Episode 0 succeeds at its third step: decisions at steps 0 and 2, the second's
        // chunk cut short by the success. Episode 1 runs out of time after 5 steps: decisions
        // at 0, 2 and 4.
        let episodes = [episode(0, 4, Some(2)), episode(1, 5, None)];
        let r = shaped_push(&episodes, &policy, &spec);
        assert_eq!(r.horizon, 3);
        assert_eq!(r.alive, vec![true, true, true, true, false, true]);
        assert!(r.done[2] && !r.truncated[2] && !r.done[3]);
        assert!(r.done[5] && r.truncated[5]);
        // A chunk's reward is its steps' summed; the cut chunk's unplayed step repeats the
        // last played action.
        let step = first_step_shaping(&episodes[0]);
        assert!(
            (r.rewards[0] - 2.0 * 5.0 * step).abs() < 1e-5,
            "{:?}",
            r.rewards
        );
        assert!(
            (r.rewards[2] - (1.0 + 5.0 * step)).abs() < 1e-5,
            "{:?}",
            r.rewards
        );
        assert_eq!(r.actions[2 * 4..3 * 4], [0.1, -0.2, 0.1, -0.2]);
        let samples = r.samples(&policy, &spec, (0.99, 0.95), &device);
        assert_eq!(samples.len(), 2 + 3);
    }
}
