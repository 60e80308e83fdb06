//! The ground-truth simulator behind [`VecEnv`], for the online-RL baseline: every reset
//! starts real episodes on fresh training-split seeds and counts them, so a baseline can be
//! held to the flywheel's budget of real trajectories. Reward is 1 on the step that succeeds,
//! as the reward classifier gives in imagination.

use rand_pcg::Pcg64;

use super::env::{Step, VecEnv};
use crate::model::world_model::push_frame;
use crate::sim::{Env, EnvConfig, Split, episode_seed};

pub struct SimVecEnv {
    config: EnvConfig,
    seed: u64,
    first_episode: u64,
    started: u64,
    envs: Vec<Env>,
    done: Vec<bool>,
}

impl SimVecEnv {
    /// Episodes use training-split seeds from `first_episode` on (pick it past the seeds the
    /// data was collected with).
    pub fn new(config: EnvConfig, seed: u64, first_episode: u64) -> SimVecEnv {
        SimVecEnv {
            config,
            seed,
            first_episode,
            started: 0,
            envs: Vec::new(),
            done: Vec::new(),
        }
    }

    /// Real episodes started so far.
    pub fn episodes(&self) -> u64 {
        self.started
    }

    fn observe(&self, images: &[Vec<u8>]) -> Vec<f32> {
        let s = self.config.image_size as usize;
        let mut out = Vec::with_capacity(images.len() * 3 * s * s);
        for image in images {
            push_frame(image, s, &mut out);
        }
        out
    }
}

impl VecEnv for SimVecEnv {
    fn obs_shape(&self) -> [usize; 3] {
        let s = self.config.image_size as usize;
        [3, s, s]
    }

    fn action_dim(&self) -> usize {
        Env::new(self.config).spec().action_low.len()
    }

    fn reset(&mut self, starts: usize, group: usize, _: &mut Pcg64) -> Vec<f32> {
        let mut images = Vec::new();
        self.envs.clear();
        for _ in 0..starts {
            let seed = episode_seed(self.seed, Split::Train, self.first_episode + self.started);
            for _ in 0..group.max(1) {
                let mut env = Env::new(self.config);
                images.push(env.reset(seed).image);
                self.envs.push(env);
            }
            self.started += group.max(1) as u64;
        }
        self.done = vec![false; self.envs.len()];
        self.observe(&images)
    }

    fn step(&mut self, actions: &[f32], _: &mut Pcg64) -> Step {
        let n = self.envs.len();
        let a = actions.len() / n.max(1);
        let mut images = Vec::with_capacity(n);
        let mut reward = vec![0.0; n];
        let mut success = vec![false; n];
        for (i, env) in self.envs.iter_mut().enumerate() {
            if self.done[i] {
                let s = self.config.image_size as usize;
                images.push(vec![0; 3 * s * s]);
                continue;
            }
            let out = env.step(&actions[i * a..(i + 1) * a]);
            reward[i] = if out.success { 1.0 } else { 0.0 };
            success[i] = out.success;
            self.done[i] = out.done;
            images.push(out.observation.image);
        }
        Step {
            obs: self.observe(&images),
            reward,
            done: self.done.clone(),
            success,
        }
    }
}
