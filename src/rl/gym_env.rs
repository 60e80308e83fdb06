//! A Gymnasium environment behind [`VecEnv`], started one of two ways, as
//! [`super::sim_env::SimVecEnv`] is on a built-in task:
//!
//! - fresh episodes on training-split seeds, counted, for the online-RL baseline;
//! - recorded episodes' starts (their seeds, each checked to give its recorded first frame),
//!   so `refine` can run its protocol with the environment as dynamics: the oracle.
//!
//! The `n` environments of a batch are slots of a few worker processes (environment `i` is
//! slot `i / W` of worker `i % W`); each step asks every worker for all of its slots' steps
//! before reading any reply, so the workers step side by side. Reward is 1 on the step that
//! succeeds (`info["success"]`), as the reward classifier gives in imagination.
//!
//! [`VecEnv`]'s methods cannot fail, so a worker's failure ends every episode of the batch
//! and is kept: [`GymVecEnv::failure`] says why, and the caller stops there.

use rand::Rng;
use rand_pcg::Pcg64;

use super::RlError;
use super::env::{Recording, Step, VecEnv};
use super::imagined::{start_points, time_limit};
use crate::data::trajectory::Episode;
use crate::model::world_model::push_frame;
use crate::sim::gym::{GymEnv, GymError, GymSpec, GymStep, GymTask};
use crate::sim::{Split, clip, episode_seed};

enum Source {
    Fresh {
        seed: u64,
        first_episode: u64,
    },
    /// The seeds of recorded episodes, one drawn per start.
    Replayed {
        seeds: Vec<u64>,
    },
}

pub struct GymVecEnv {
    workers: Vec<GymEnv>,
    spec: GymSpec,
    task: String,
    image_size: u32,
    max_steps: u32,
    source: Source,
    started: u64,
    steps: Vec<u32>,
    done: Vec<bool>,
    /// Each environment's seed and what it did.
    records: Vec<(u64, Recording)>,
    failure: Option<GymError>,
}

impl GymVecEnv {
    /// `workers` processes of `task` drawing `image_size` frames; episodes of at most
    /// `max_steps` on training-split seeds of `seed` from `first_episode` on. `mark` is an
    /// environment variable the workers carry (the stage's writer token).
    pub fn new(
        task: &GymTask,
        image_size: u32,
        max_steps: u32,
        (seed, first_episode): (u64, u64),
        workers: usize,
        mark: Option<(&str, &str)>,
    ) -> Result<GymVecEnv, GymError> {
        GymVecEnv::with_source(
            task,
            (image_size, max_steps),
            Source::Fresh {
                seed,
                first_episode,
            },
            workers,
            mark,
        )
    }

    /// Starts from `episodes`' first frames: each start resets to a recorded episode's seed.
    /// Every episode is reset once here and must give its recorded first frame byte for byte
    /// (data from another environment, or another version of it, cannot stand in). Episodes
    /// run until success, the environment's end or the recorded episodes' time limit.
    pub fn replaying(
        task: &GymTask,
        image_size: u32,
        episodes: &[Episode],
        workers: usize,
        mark: Option<(&str, &str)>,
    ) -> Result<GymVecEnv, RlError> {
        let max_steps = time_limit(episodes).map_or(u32::MAX, |t| t as u32);
        let points = start_points(episodes, false);
        if points.is_empty() {
            return Err(RlError::NoStarts("replay"));
        }
        let seeds = points.iter().map(|&(e, _)| episodes[e].seed).collect();
        let mut env = GymVecEnv::with_source(
            task,
            (image_size, max_steps),
            Source::Replayed { seeds },
            workers,
            mark,
        )?;
        for e in episodes {
            let first = env.workers[0].reset(e.seed)?;
            if e.frames
                .first()
                .is_some_and(|f| f.image != first.observation.image)
            {
                return Err(RlError::NotReproduced {
                    episode: e.index,
                    seed: e.seed,
                    frame: 0,
                });
            }
        }
        Ok(env)
    }

    fn with_source(
        task: &GymTask,
        (image_size, max_steps): (u32, u32),
        source: Source,
        workers: usize,
        mark: Option<(&str, &str)>,
    ) -> Result<GymVecEnv, GymError> {
        let workers = (0..workers.max(1))
            .map(|_| GymEnv::start(task, image_size, mark))
            .collect::<Result<Vec<_>, _>>()?;
        let spec = workers[0].spec().clone();
        Ok(GymVecEnv {
            workers,
            spec,
            task: task.name(),
            image_size,
            max_steps,
            source,
            started: 0,
            steps: Vec::new(),
            done: Vec::new(),
            records: Vec::new(),
            failure: None,
        })
    }

    /// The current batch as trajectory episodes named `policy`, with the environment's state;
    /// the seed is the one each episode started from.
    pub fn recorded(&self, policy: &str, first_index: i64) -> Vec<Episode> {
        let dims = (self.spec.state_dim, self.spec.action_low.len());
        self.records
            .iter()
            .enumerate()
            .map(|(i, (seed, record))| {
                record.to_episode(first_index + i as i64, (&self.task, *seed), policy, dims)
            })
            .collect()
    }

    /// Real episodes started so far.
    pub fn episodes(&self) -> u64 {
        self.started
    }

    /// Why the environments stopped, if a worker failed.
    pub fn failure(&mut self) -> Option<GymError> {
        self.failure.take()
    }

    /// Asks each worker for its environments' requests (`ask(i)` sends environment `i`'s, or
    /// returns false to skip it), then reads the replies in the order asked.
    fn exchange(
        &mut self,
        n: usize,
        ask: &mut dyn FnMut(&mut GymEnv, u32, usize) -> Result<bool, GymError>,
    ) -> Vec<Option<GymStep>> {
        let mut out: Vec<Option<GymStep>> = (0..n).map(|_| None).collect();
        if self.failure.is_some() {
            return out;
        }
        let w = self.workers.len();
        let mut asked = vec![false; n];
        let result = (|| -> Result<(), GymError> {
            for (i, asked) in asked.iter_mut().enumerate() {
                *asked = ask(&mut self.workers[i % w], (i / w) as u32, i)?;
            }
            for (i, (out, asked)) in out.iter_mut().zip(&asked).enumerate() {
                if *asked {
                    *out = Some(self.workers[i % w].receive()?);
                }
            }
            Ok(())
        })();
        if let Err(e) = result {
            self.failure = Some(e);
        }
        out
    }

    fn observe(&self, steps: &[Option<GymStep>]) -> Vec<f32> {
        let s = self.image_size as usize;
        let mut out = Vec::with_capacity(steps.len() * 3 * s * s);
        for step in steps {
            match step {
                Some(step) => push_frame(&step.observation.image, s, &mut out),
                None => out.resize(out.len() + 3 * s * s, 0.0),
            }
        }
        out
    }
}

impl VecEnv for GymVecEnv {
    fn obs_shape(&self) -> [usize; 3] {
        let s = self.image_size as usize;
        [3, s, s]
    }

    fn action_dim(&self) -> usize {
        self.spec.action_low.len()
    }

    fn reset(&mut self, starts: usize, group: usize, rng: &mut Pcg64) -> Vec<f32> {
        let group = group.max(1);
        let n = starts * group;
        // A group's copies share their start's seed, so they start from the same state.
        let seeds: Vec<u64> = (0..starts)
            .flat_map(|k| {
                let seed = match &self.source {
                    Source::Fresh {
                        seed,
                        first_episode,
                    } => episode_seed(
                        *seed,
                        Split::Train,
                        first_episode + self.started + (k * group) as u64,
                    ),
                    Source::Replayed { seeds } => seeds[rng.random_range(0..seeds.len())],
                };
                std::iter::repeat_n(seed, group)
            })
            .collect();
        self.started += n as u64;
        let steps = self.exchange(n, &mut |env, slot, i| {
            env.send_reset(slot, seeds[i]).map(|()| true)
        });
        self.steps = vec![0; n];
        self.done = steps.iter().map(Option::is_none).collect();
        self.records = steps
            .iter()
            .zip(&seeds)
            .map(|(step, &seed)| {
                let start = step.as_ref().map(|s| &s.observation);
                let record = Recording::starting_at(
                    start.map(|o| o.image.clone()).unwrap_or_default(),
                    start.map(|o| o.state.clone()),
                );
                (seed, record)
            })
            .collect();
        self.observe(&steps)
    }

    fn step(&mut self, actions: &[f32], _: &mut Pcg64) -> Step {
        let n = self.done.len();
        let a = actions.len() / n.max(1);
        let (low, high) = (self.spec.action_low.clone(), self.spec.action_high.clone());
        let done = self.done.clone();
        let clipped: Vec<Vec<f32>> = (0..n)
            .map(|i| clip(&low, &high, &actions[i * a..(i + 1) * a]))
            .collect();
        let steps = self.exchange(n, &mut |env, slot, i| {
            if done[i] {
                return Ok(false);
            }
            env.send_step(slot, &clipped[i]).map(|()| true)
        });
        let failed = self.failure.is_some();
        let mut reward = vec![0.0; n];
        let mut success = vec![false; n];
        let mut truncated = vec![false; n];
        for (i, step) in steps.iter().enumerate() {
            if self.done[i] {
                continue;
            }
            self.steps[i] += 1;
            let Some(step) = step else {
                // A failed worker ends every episode; the caller reads the failure.
                self.done[i] = true;
                truncated[i] = true;
                continue;
            };
            let ended = step.success || step.terminated || step.truncated;
            let limit = self.steps[i] >= self.max_steps;
            reward[i] = if step.success { 1.0 } else { 0.0 };
            success[i] = step.success;
            self.done[i] = ended || limit || failed;
            truncated[i] = self.done[i] && !step.success && !step.terminated;
            let record = &mut self.records[i].1;
            record.push(
                clipped[i].clone(),
                reward[i],
                step.success,
                step.observation.image.clone(),
            );
            record.states.push(step.observation.state.clone());
        }
        Step {
            obs: self.observe(&steps),
            reward,
            done: self.done.clone(),
            truncated,
            success,
        }
    }
}
