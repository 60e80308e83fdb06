//! A 1-D toy task behind [`VecEnv`], small enough that PPO and GRPO must solve it in seconds:
//! a point starts uniformly in [-1, 1] and moves by `0.25 * action` per step; reaching
//! |x| < 0.1 is success (reward 1, episode over). A random policy rarely gets there within
//! the horizon; a policy that pushes towards 0 always does.

use rand::Rng;
use rand_pcg::Pcg64;

use super::env::{Step, VecEnv};

#[derive(Default)]
pub struct ToyEnv {
    x: Vec<f32>,
    done: Vec<bool>,
}

pub const STEP: f32 = 0.25;
pub const GOAL: f32 = 0.1;

impl VecEnv for ToyEnv {
    fn obs_shape(&self) -> [usize; 3] {
        [1, 1, 1]
    }

    fn action_dim(&self) -> usize {
        1
    }

    fn reset(&mut self, starts: usize, group: usize, rng: &mut Pcg64) -> Vec<f32> {
        self.x.clear();
        for _ in 0..starts {
            // Start away from the goal, so success takes a deliberate push.
            let x = rng.random_range(0.3f32..1.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            self.x.extend(std::iter::repeat_n(x, group.max(1)));
        }
        self.done = vec![false; self.x.len()];
        self.x.clone()
    }

    fn step(&mut self, actions: &[f32], _: &mut Pcg64) -> Step {
        let n = self.x.len();
        let mut reward = vec![0.0; n];
        let mut success = vec![false; n];
        for i in 0..n {
            if self.done[i] {
                continue;
            }
            let a = actions.get(i).copied().unwrap_or(0.0).clamp(-1.0, 1.0);
            self.x[i] = (self.x[i] + STEP * a).clamp(-1.5, 1.5);
            if self.x[i].abs() < GOAL {
                reward[i] = 1.0;
                success[i] = true;
                self.done[i] = true;
            }
        }
        Step {
            obs: self.x.clone(),
            reward,
            done: self.done.clone(),
            truncated: vec![false; n],
            success,
        }
    }
}
