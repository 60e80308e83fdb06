//! The environment interface the RL algorithms see, and rollout collection over it. The same
//! trait sits in front of the frozen world model (imagination), the ground-truth simulator
//! (online baseline) and toy tasks (tests), so PPO and GRPO cannot tell them apart.

use rand_pcg::Pcg64;

use super::policy::{GaussianPolicy, PolicySpec, sample};
use crate::data::trajectory::{Episode, Frame};
use burn::prelude::Device;

/// A batch of episodes stepped in lockstep. Observations are flattened `[C, H, W]` planes.
pub trait VecEnv {
    fn obs_shape(&self) -> [usize; 3];
    fn action_dim(&self) -> usize;
    /// Starts `starts` episodes, each from a fresh start state repeated `group` times (GRPO's
    /// groups; 1 for PPO), so `starts * group` environments. Returns their observations.
    fn reset(&mut self, starts: usize, group: usize, rng: &mut Pcg64) -> Vec<f32>;
    /// Applies one action per environment. Environments that are already done ignore theirs.
    fn step(&mut self, actions: &[f32], rng: &mut Pcg64) -> Step;
}

/// What one lockstep step returned.
pub struct Step {
    /// The observation after the step; for an environment that ended at it, its last one
    /// (what a truncated episode bootstraps from).
    pub obs: Vec<f32>,
    pub reward: Vec<f32>,
    /// The episode ended at this step: by the task (success) or by its time limit.
    pub done: Vec<bool>,
    /// Of the ended ones, those stopped by the time limit, not by the task: their return goes
    /// on beyond it, so learning bootstraps from the value of the last observation (one rule
    /// for real and imagined episodes).
    pub truncated: Vec<bool>,
    pub success: Vec<bool>,
}

/// A batch of rollouts, time-major: index `t * n + i` is step `t` of environment `i`.
pub struct Rollout {
    pub n: usize,
    pub horizon: usize,
    pub obs_len: usize,
    pub action_dim: usize,
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
    pub rewards: Vec<f32>,
    /// Whether environment `i` was still running when step `t` was taken.
    pub alive: Vec<bool>,
    pub done: Vec<bool>,
    /// V(s_{t+1}) where step `t` of an environment hit its time limit (truncation), else 0.
    pub truncated_values: Vec<f32>,
    pub truncated: Vec<bool>,
    /// V(s_H) for environments still running at the horizon (bootstrapping truncation).
    pub last_values: Vec<f32>,
    /// Whether each environment succeeded at some step.
    pub success: Vec<bool>,
    /// Undiscounted return of each environment.
    pub returns: Vec<f32>,
    /// Steps each environment ran.
    pub lengths: Vec<usize>,
}

impl Rollout {
    pub fn success_rate(&self) -> f64 {
        self.success.iter().filter(|s| **s).count() as f64 / self.n.max(1) as f64
    }

    pub fn mean_return(&self) -> f64 {
        self.returns.iter().map(|&r| f64::from(r)).sum::<f64>() / self.n.max(1) as f64
    }

    pub fn mean_length(&self) -> f64 {
        self.lengths.iter().sum::<usize>() as f64 / self.n.max(1) as f64
    }

    /// Steps actually taken (the samples a policy update learns from).
    pub fn samples(&self) -> usize {
        self.alive.iter().filter(|a| **a).count()
    }
}

/// How many rollouts of what length: `starts` start states, `group` rollouts from each.
#[derive(Clone, Copy, Debug)]
pub struct RolloutShape {
    pub starts: usize,
    pub group: usize,
    pub horizon: usize,
}

/// Runs the policy (sampling its Gaussian) for up to `horizon` steps of the environment from
/// a fresh reset: `horizon / chunk` decisions (rounded up) of a policy with chunks, each a
/// step of the rollout. `on_step` is called after every decision (for progress).
pub fn collect(
    env: &mut dyn VecEnv,
    policy: &GaussianPolicy,
    spec: &PolicySpec,
    shape: RolloutShape,
    rng: &mut Pcg64,
    device: &Device,
    on_step: &mut dyn FnMut(),
) -> Rollout {
    let RolloutShape {
        starts,
        group,
        horizon,
    } = shape;
    let first = env.reset(starts, group, rng);
    let (obs_len, frame_len) = (spec.obs_len(), spec.frame_len());
    let a = spec.action_dim();
    let n = first.len() / frame_len;
    let decisions = horizon.div_ceil(spec.chunk());
    // The policy's input: each environment's latest `spec.frames` observations.
    let mut obs = repeat_frames(&first, spec.frames.max(1), frame_len);
    let mut r = Rollout {
        n,
        horizon: decisions,
        obs_len,
        action_dim: a,
        obs: Vec::with_capacity(decisions * n * obs_len),
        actions: Vec::with_capacity(decisions * n * a),
        log_probs: Vec::with_capacity(decisions * n),
        values: Vec::with_capacity(decisions * n),
        rewards: Vec::with_capacity(decisions * n),
        alive: Vec::with_capacity(decisions * n),
        done: Vec::with_capacity(decisions * n),
        truncated_values: Vec::with_capacity(decisions * n),
        truncated: Vec::with_capacity(decisions * n),
        last_values: vec![0.0; n],
        success: vec![false; n],
        returns: vec![0.0; n],
        lengths: vec![0; n],
    };
    let mut running = vec![true; n];
    for _ in 0..decisions {
        if !running.iter().any(|x| *x) {
            // Pad so every step has n entries; nothing is alive.
            r.obs.extend(std::iter::repeat_n(0.0, n * obs_len));
            r.actions.extend(std::iter::repeat_n(0.0, n * a));
            r.log_probs.extend(std::iter::repeat_n(0.0, n));
            r.values.extend(std::iter::repeat_n(0.0, n));
            r.rewards.extend(std::iter::repeat_n(0.0, n));
            r.alive.extend(std::iter::repeat_n(false, n));
            r.done.extend(std::iter::repeat_n(true, n));
            r.truncated.extend(std::iter::repeat_n(false, n));
            r.truncated_values.extend(std::iter::repeat_n(0.0, n));
            continue;
        }
        let out = policy.act_batch(spec, &obs, device);
        let (actions, log_probs) = sample(&out, rng);
        r.obs.extend_from_slice(&obs);
        // From here `obs` is the input after the step.
        let (step, steps) = step_chunk(env, &actions, spec.chunk(), &mut obs, frame_len, rng);
        let cut: Vec<bool> = (0..n)
            .map(|i| running[i] && step.done[i] && step.truncated[i])
            .collect();
        let cut_values = if cut.iter().any(|c| *c) {
            policy.act_batch(spec, &obs, device).value
        } else {
            vec![0.0; n]
        };
        r.actions.extend_from_slice(&actions);
        r.log_probs.extend_from_slice(&log_probs);
        r.values.extend_from_slice(&out.value);
        for (i, run) in running.iter_mut().enumerate() {
            let alive = *run;
            r.alive.push(alive);
            let reward = if alive { step.reward[i] } else { 0.0 };
            r.rewards.push(reward);
            r.done.push(!alive || step.done[i]);
            r.truncated.push(cut[i]);
            r.truncated_values
                .push(if cut[i] { cut_values[i] } else { 0.0 });
            if alive {
                r.returns[i] += reward;
                r.lengths[i] += steps[i];
                r.success[i] |= step.success[i];
                *run = !step.done[i];
            }
        }
        on_step();
    }
    if running.iter().any(|x| *x) {
        r.last_values = policy.act_batch(spec, &obs, device).value;
        for (v, run) in r.last_values.iter_mut().zip(&running) {
            if !run {
                *v = 0.0;
            }
        }
    }
    r
}

/// Plays each environment's chunk of `chunk` actions (`actions`: a row of `chunk` times the
/// environment's action width per environment) one step after the other, as one step: the
/// rewards summed, ended at the step that ends it (its observation, truncation and success
/// that step's). `stack` (each environment's latest observations, `frame_len` each, as
/// [`push_frames`] keeps them) takes every step's observation while the environment runs.
/// Also returns the steps each environment took. With `chunk` 1 it is one `env.step`.
pub fn step_chunk(
    env: &mut dyn VecEnv,
    actions: &[f32],
    chunk: usize,
    stack: &mut Vec<f32>,
    frame_len: usize,
    rng: &mut Pcg64,
) -> (Step, Vec<usize>) {
    if chunk <= 1 {
        let step = env.step(actions, rng);
        *stack = push_frames(stack, &step.obs, frame_len);
        let steps = vec![1; step.done.len()];
        return (step, steps);
    }
    let a = env.action_dim();
    let n = actions.len() / (chunk * a).max(1);
    let per = stack.len() / n.max(1);
    let mut out = Step {
        obs: vec![0.0; n * frame_len],
        reward: vec![0.0; n],
        done: vec![false; n],
        truncated: vec![false; n],
        success: vec![false; n],
    };
    let mut steps = vec![0; n];
    for j in 0..chunk {
        let these: Vec<f32> = (0..n)
            .flat_map(|i| {
                actions[(i * chunk + j) * a..(i * chunk + j + 1) * a]
                    .iter()
                    .copied()
            })
            .collect();
        let step = env.step(&these, rng);
        for i in 0..n {
            if out.done[i] {
                continue;
            }
            let seen = &step.obs[i * frame_len..(i + 1) * frame_len];
            out.obs[i * frame_len..(i + 1) * frame_len].copy_from_slice(seen);
            let frames = &mut stack[i * per..(i + 1) * per];
            frames.copy_within(frame_len.., 0);
            frames[per - frame_len..].copy_from_slice(seen);
            out.reward[i] += step.reward[i];
            out.success[i] |= step.success[i];
            out.done[i] = step.done[i];
            out.truncated[i] = step.truncated[i];
            steps[i] += 1;
        }
        if out.done.iter().all(|d| *d) {
            break;
        }
    }
    (out, steps)
}

/// Each of a batch's first observations (`len` each) repeated `frames` times: the input of a
/// policy that sees `frames` observations, at the start (nothing came before the first).
pub fn repeat_frames(first: &[f32], frames: usize, len: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(first.len() * frames);
    for obs in first.chunks_exact(len) {
        for _ in 0..frames {
            out.extend_from_slice(obs);
        }
    }
    out
}

/// `stacked` (each environment's latest observations of `len`, oldest first) with each one's
/// observation in `latest` pushed in and its oldest dropped.
pub fn push_frames(stacked: &[f32], latest: &[f32], len: usize) -> Vec<f32> {
    let n = latest.len() / len;
    let per = stacked.len().checked_div(n).unwrap_or(0);
    let mut out = Vec::with_capacity(stacked.len());
    for (old, new) in stacked
        .chunks_exact(per.max(1))
        .zip(latest.chunks_exact(len))
    {
        out.extend_from_slice(&old[len..]);
        out.extend_from_slice(new);
    }
    out
}

/// What one environment of a batch did since its reset, kept so a stage can write the
/// rollouts out as trajectory episodes.
#[derive(Clone, Debug, Default)]
pub struct Recording {
    /// Observations (packed RGB), the start's included: one more than `actions`.
    pub frames: Vec<Vec<u8>>,
    /// The simulator's state beside each frame; empty where there is none (imagination).
    pub states: Vec<Vec<f32>>,
    pub actions: Vec<Vec<f32>>,
    pub rewards: Vec<f32>,
    pub success: Vec<bool>,
}

impl Recording {
    pub fn starting_at(frame: Vec<u8>, state: Option<Vec<f32>>) -> Recording {
        Recording {
            frames: vec![frame],
            states: state.into_iter().collect(),
            ..Recording::default()
        }
    }

    pub fn push(&mut self, action: Vec<f32>, reward: f32, success: bool, frame: Vec<u8>) {
        self.actions.push(action);
        self.rewards.push(reward);
        self.success.push(success);
        self.frames.push(frame);
    }

    /// The rollout as an episode table's rows: transitions, then a terminal row. Frames
    /// without a recorded state get NaN in each of `dims.0` state columns; `dims.1` is the
    /// action width (of the terminal row).
    pub fn to_episode(
        &self,
        index: i64,
        source: (&str, u64),
        policy: &str,
        (state_dims, a): (usize, usize),
    ) -> Episode {
        let (task, seed) = source;
        let frames = self
            .frames
            .iter()
            .enumerate()
            .map(|(t, image)| {
                let terminal = t == self.actions.len();
                Frame {
                    image: image.clone(),
                    state: self
                        .states
                        .get(t)
                        .cloned()
                        .unwrap_or_else(|| vec![f32::NAN; state_dims]),
                    action: self.actions.get(t).cloned().unwrap_or(vec![0.0; a]),
                    reward: self.rewards.get(t).copied().unwrap_or(0.0),
                    done: terminal || t + 1 == self.actions.len(),
                    success: self.success.get(t).copied().unwrap_or(false),
                    terminal,
                }
            })
            .collect();
        Episode {
            index,
            task: task.to_owned(),
            policy: policy.to_owned(),
            seed,
            fps: 0.0,
            success: self.success.iter().any(|s| *s),
            frames,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Environment `i` counts its steps (its observation) and ends after `limit[i]` of them
    /// (its time limit); each step's reward is the action played.
    struct Count {
        t: Vec<usize>,
        limit: Vec<usize>,
    }

    impl VecEnv for Count {
        fn obs_shape(&self) -> [usize; 3] {
            [1, 1, 1]
        }
        fn action_dim(&self) -> usize {
            1
        }
        fn reset(&mut self, _: usize, _: usize, _: &mut Pcg64) -> Vec<f32> {
            self.t = vec![0; self.limit.len()];
            vec![0.0; self.limit.len()]
        }
        fn step(&mut self, actions: &[f32], _: &mut Pcg64) -> Step {
            let n = self.limit.len();
            let mut reward = vec![0.0; n];
            for i in 0..n {
                if self.t[i] < self.limit[i] {
                    self.t[i] += 1;
                    reward[i] = actions[i];
                }
            }
            let done: Vec<bool> = (0..n).map(|i| self.t[i] == self.limit[i]).collect();
            Step {
                obs: self.t.iter().map(|&t| t as f32).collect(),
                reward,
                truncated: done.clone(),
                done,
                success: vec![false; n],
            }
        }
    }

    #[test]
    fn a_chunk_is_played_step_by_step_until_the_episode_ends() {
        let mut env = Count {
            t: vec![],
            limit: vec![2, 5],
        };
        let mut rng = Pcg64::seed_from_u64(0);
        let first = env.reset(2, 1, &mut rng);
        // Two frames per environment in the policy's input.
        let mut stack = repeat_frames(&first, 2, 1);
        let chunks = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let (step, steps) = step_chunk(&mut env, &chunks, 3, &mut stack, 1, &mut rng);
        // The first ends after its second step: the third action is never played.
        assert_eq!(steps, vec![2, 3]);
        assert_eq!(step.reward, vec![1.0 + 2.0, 4.0 + 5.0 + 6.0]);
        assert_eq!(step.done, vec![true, false]);
        assert_eq!(step.truncated, vec![true, false]);
        assert_eq!(step.obs, vec![2.0, 3.0]);
        // Each stack holds the last two observations it saw.
        assert_eq!(stack, vec![1.0, 2.0, 2.0, 3.0]);
        // The next chunk runs the second to its limit; the first, over, takes no more steps.
        let (step, steps) = step_chunk(&mut env, &chunks, 3, &mut stack, 1, &mut rng);
        assert_eq!(steps[1], 2);
        assert_eq!(step.reward[1], 4.0 + 5.0);
        assert_eq!(step.done, vec![true, true]);
        assert_eq!(step.obs[1], 5.0);
        // A chunk of one is one step of the environment.
        let mut env = Count {
            t: vec![],
            limit: vec![2],
        };
        let mut stack = env.reset(1, 1, &mut rng);
        let (step, steps) = step_chunk(&mut env, &[7.0], 1, &mut stack, 1, &mut rng);
        assert_eq!((step.reward, steps, stack), (vec![7.0], vec![1], vec![1.0]));
    }
}
