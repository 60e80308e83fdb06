//! The ground-truth simulator behind [`VecEnv`], started one of two ways:
//!
//! - fresh episodes on training-split seeds, counted, so the online-RL baseline can be held to
//!   the flywheel's budget of real trajectories;
//! - recorded episodes replayed to the same keyframes imagination starts from, so `refine`
//!   can run its exact protocol with perfect dynamics and reward: the ceiling a better world
//!   model could reach, and a fast place to tune the protocol.
//!
//! Reward is 1 on the step that succeeds, as the reward classifier gives in imagination, plus
//! optionally a dense progress term from the task's state ([`SimVecEnv::with_progress`]).

use rand::Rng;
use rand_pcg::Pcg64;

use super::RlError;
use super::env::{Recording, Step, VecEnv};
use super::imagined::{start_points, time_limit};
use crate::data::trajectory::Episode;
use crate::model::world_model::push_frame;
use crate::sim::{Env, EnvConfig, Split, TaskKind, episode_seed};

/// A recorded episode to replay: its task, seed and actions.
struct Recorded {
    task: TaskKind,
    seed: u64,
    actions: Vec<Vec<f32>>,
}

enum Source {
    Fresh {
        seed: u64,
        first_episode: u64,
    },
    Replayed {
        episodes: Vec<Recorded>,
        /// (episode, step) pairs, as [`start_points`] lists them.
        points: Vec<(usize, usize)>,
    },
}

pub struct SimVecEnv {
    config: EnvConfig,
    source: Source,
    started: u64,
    envs: Vec<Env>,
    done: Vec<bool>,
    /// Weight of the dense progress reward ([`TaskKind::progress`]); 0: success only.
    progress: f32,
    /// Each environment's task and seed, and what it did.
    records: Vec<(TaskKind, u64, Recording)>,
}

impl SimVecEnv {
    /// Episodes use training-split seeds from `first_episode` on (pick it past the seeds the
    /// data was collected with).
    pub fn new(config: EnvConfig, seed: u64, first_episode: u64) -> SimVecEnv {
        SimVecEnv::with_source(
            config,
            Source::Fresh {
                seed,
                first_episode,
            },
        )
    }

    /// Starts at [`start_points`] of `episodes`, reached by replaying each one's recorded
    /// actions from its seed. Every episode is replayed once here and must reproduce its
    /// recorded frames byte for byte: data from another simulator (a LeRobot import, an older
    /// version of a task) cannot stand in for its own ground truth. Episodes run until
    /// success or the task's time limit (counted from the recorded episode's start), or until
    /// the caller's horizon ends them, as in imagination.
    pub fn replaying(
        image_size: u32,
        episodes: &[Episode],
        keyframes: bool,
    ) -> Result<SimVecEnv, RlError> {
        let max_steps = time_limit(episodes).map_or(u32::MAX, |t| t as u32);
        let mut recorded = Vec::with_capacity(episodes.len());
        for e in episodes {
            let task = task_of(e)?;
            let actions: Vec<Vec<f32>> = e.transitions().map(|f| f.action.clone()).collect();
            let mut env = Env::new(replay_config(task, image_size, max_steps));
            let mut image = env.reset(e.seed).image;
            for (t, frame) in e.frames.iter().enumerate() {
                if frame.image != image {
                    return Err(RlError::NotReproduced {
                        episode: e.index,
                        seed: e.seed,
                        frame: t,
                    });
                }
                match actions.get(t) {
                    Some(a) => image = env.step(a).observation.image,
                    None => break,
                }
            }
            recorded.push(Recorded {
                task,
                seed: e.seed,
                actions,
            });
        }
        let points = start_points(episodes, keyframes);
        if points.is_empty() {
            return Err(RlError::NoStarts("replay"));
        }
        let task = recorded.first().map_or(TaskKind::Push, |r| r.task);
        Ok(SimVecEnv::with_source(
            replay_config(task, image_size, max_steps),
            Source::Replayed {
                episodes: recorded,
                points,
            },
        ))
    }

    fn with_source(config: EnvConfig, source: Source) -> SimVecEnv {
        SimVecEnv {
            config,
            source,
            started: 0,
            envs: Vec::new(),
            done: Vec::new(),
            progress: 0.0,
            records: Vec::new(),
        }
    }

    /// Adds `weight * (phi(s') - phi(s))` of the task's progress potential to every step's
    /// reward ([`TaskKind::progress`]). Fails for a task without a potential.
    pub fn with_progress(mut self, weight: f32) -> Result<SimVecEnv, RlError> {
        if weight != 0.0
            && self
                .config
                .task
                .progress(&Env::new(self.config).reset(0).state)
                .is_none()
        {
            return Err(RlError::NoProgress(self.config.task.name()));
        }
        self.progress = weight;
        Ok(self)
    }

    /// Real episodes started so far.
    pub fn episodes(&self) -> u64 {
        self.started
    }

    /// The current batch as trajectory episodes named `policy`, with the simulator's state;
    /// task and seed are those of the episode each one started from.
    pub fn recorded(&self, policy: &str, first_index: i64) -> Vec<Episode> {
        let Some(env) = self.envs.first() else {
            return Vec::new();
        };
        let spec = env.spec();
        let dims = (spec.state_names.len(), spec.action_names.len());
        self.records
            .iter()
            .enumerate()
            .map(|(i, (task, seed, record))| {
                record.to_episode(first_index + i as i64, (task.name(), *seed), policy, dims)
            })
            .collect()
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

/// Whether each episode's recorded actions, replayed open-loop in the simulator from its
/// seed (for at most `max_steps`), succeed there: what the world would have made of the
/// actions an imagined rollout chose. Every episode must start from its seed's first frame
/// (imagination from first frames of built-in episodes does).
pub fn replayed_success(
    image_size: u32,
    episodes: &[Episode],
    max_steps: u32,
) -> Result<Vec<bool>, RlError> {
    episodes
        .iter()
        .map(|e| {
            let task = task_of(e)?;
            let mut env = Env::new(replay_config(task, image_size, max_steps));
            let first = env.reset(e.seed).image;
            if e.frames.first().is_some_and(|f| f.image != first) {
                return Err(RlError::NotReproduced {
                    episode: e.index,
                    seed: e.seed,
                    frame: 0,
                });
            }
            for frame in e.transitions() {
                let step = env.step(&frame.action);
                if step.success {
                    return Ok(true);
                }
                if step.done {
                    break;
                }
            }
            Ok(false)
        })
        .collect()
}

/// The built-in task a recorded episode names.
fn task_of(e: &Episode) -> Result<TaskKind, RlError> {
    serde_json::from_value(serde_json::Value::String(e.task.clone())).map_err(|_| {
        RlError::UnknownTask {
            episode: e.index,
            task: e.task.clone(),
        }
    })
}

/// A replayed episode keeps the recorded episodes' time limit ([`time_limit`]), counted from
/// its first step, as the real episode had it and as imagination counts it.
fn replay_config(task: TaskKind, image_size: u32, max_steps: u32) -> EnvConfig {
    EnvConfig {
        task,
        image_size,
        max_steps,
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

    fn reset(&mut self, starts: usize, group: usize, rng: &mut Pcg64) -> Vec<f32> {
        let group = group.max(1);
        let mut images = Vec::new();
        self.envs.clear();
        self.records.clear();
        for _ in 0..starts {
            // Fresh: a new seed per start. Replayed: the same draw imagination makes.
            let (config, seed, prefix) = match &self.source {
                Source::Fresh {
                    seed,
                    first_episode,
                } => (
                    self.config,
                    episode_seed(*seed, Split::Train, first_episode + self.started),
                    &[][..],
                ),
                Source::Replayed { episodes, points } => {
                    let (e, t) = points[rng.random_range(0..points.len())];
                    let r = &episodes[e];
                    (
                        replay_config(r.task, self.config.image_size, self.config.max_steps),
                        r.seed,
                        &r.actions[..t.min(r.actions.len())],
                    )
                }
            };
            for _ in 0..group {
                let mut env = Env::new(config);
                let mut obs = env.reset(seed);
                for a in prefix {
                    obs = env.step(a).observation;
                }
                let record = Recording::starting_at(obs.image.clone(), Some(obs.state));
                self.records.push((config.task, seed, record));
                images.push(obs.image);
                self.envs.push(env);
            }
            self.started += group as u64;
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
        let mut truncated = vec![false; n];
        for (i, env) in self.envs.iter_mut().enumerate() {
            if self.done[i] {
                let s = self.config.image_size as usize;
                images.push(vec![0; 3 * s * s]);
                continue;
            }
            let action = env.clip(&actions[i * a..(i + 1) * a]);
            let out = env.step(&action);
            let (task, _, record) = &mut self.records[i];
            reward[i] = if out.success { 1.0 } else { 0.0 };
            if self.progress != 0.0 {
                let before = record.states.last().and_then(|s| task.progress(s));
                let after = task.progress(&out.observation.state);
                if let (Some(before), Some(after)) = (before, after) {
                    reward[i] += self.progress * (after - before);
                }
            }
            success[i] = out.success;
            self.done[i] = out.done;
            truncated[i] = out.done && !out.success;
            record.push(
                action,
                reward[i],
                out.success,
                out.observation.image.clone(),
            );
            record.states.push(out.observation.state);
            images.push(out.observation.image);
        }
        Step {
            obs: self.observe(&images),
            reward,
            done: self.done.clone(),
            truncated,
            success,
        }
    }
}
