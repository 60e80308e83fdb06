//! Imagination: a batch of episodes played inside the frozen world model and scored by the
//! frozen reward model. Start states are real context windows from recorded episodes (WoVR's
//! keyframe-initialised rollouts: starting mid-episode means errors compound over fewer
//! imagined steps). Policy actions go through the world model's own action encoding; no
//! gradient ever flows through either model (they run on the non-autodiff device).

use burn::prelude::*;
use rand::Rng;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

use super::RlError;
use super::env::{Recording, Step, VecEnv};
use crate::data::trajectory::Episode;
use crate::model::edm::Sampler;
use crate::model::reward::{ProgressScale, RewardModel, read_state_ensemble, spread};
use crate::model::world_model::{WorldModel, WorldModelSpec, chw_to_rgb8, push_frame};

/// Which [`Judge`] a stage asks for, by name.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum JudgeName {
    /// The reward model's success classifier ([`Judge::Model`]).
    #[default]
    Model,
    /// The task's rule on the state the reward model's state head reads ([`Judge::State`]).
    State,
    /// The task's rule read from the pixels ([`Judge::Pixels`]).
    Pixels,
}

/// How imagined frames become rewards.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum RewardMode {
    /// 1 on the step the classifier first says "success" (p > threshold), which ends the
    /// episode; a trajectory's return is then "success anywhere in it".
    Success,
    /// Dense progress: the change of the classifier's probability at every step (a potential
    /// difference, so hovering near the goal earns nothing over time and a return sums to the
    /// last probability minus the first), plus the success reward of 1 that ends the episode
    /// as above. Succeeding at once therefore always scores more than never succeeding.
    Probability,
}

/// A real context window to start imagining from.
#[derive(Clone)]
pub struct Start {
    /// `context_frames` CHW frames in [-1, 1], oldest first.
    pub context: Vec<Vec<f32>>,
    pub reference: Vec<f32>,
    /// Where it came from, for the record: the real episode's task and seed, and the step.
    pub task: String,
    pub seed: u64,
    pub t: usize,
}

/// The (episode, step) pairs imagination may start from: every step before the episode first
/// succeeds when `keyframes` (KIR), else only first frames. The simulator replaying the same
/// starts ([`super::sim_env::SimVecEnv::replaying`]) enumerates them in the same order.
pub fn start_points(episodes: &[Episode], keyframes: bool) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for (i, e) in episodes.iter().enumerate() {
        let solved_at = e
            .frames
            .iter()
            .position(|f| f.success)
            .unwrap_or(e.frames.len().saturating_sub(1));
        let last = if keyframes { solved_at } else { 0 };
        out.extend((0..=last.min(e.frames.len().saturating_sub(1))).map(|t| (i, t)));
    }
    out
}

/// The time limit the recorded episodes ran under, as far as they tell: the longest one's
/// length in steps. Imagination and the simulator's replay both truncate there, counted from
/// the recorded episode's first step.
pub fn time_limit(episodes: &[Episode]) -> Option<usize> {
    episodes.iter().map(|e| e.transitions().count()).max()
}

/// Start windows at [`start_points`].
pub fn starts(spec: &WorldModelSpec, episodes: &[Episode], keyframes: bool) -> Vec<Start> {
    let s = spec.image_size;
    let frame = |e: &Episode, t: usize| {
        let mut v = Vec::with_capacity(3 * s * s);
        push_frame(&e.frames[t].image, s, &mut v);
        v
    };
    start_points(episodes, keyframes)
        .into_iter()
        .map(|(i, t)| {
            let e = &episodes[i];
            Start {
                context: (0..spec.context_frames)
                    .map(|k| frame(e, (t + k + 1).saturating_sub(spec.context_frames)))
                    .collect(),
                reference: frame(e, 0),
                task: e.task.clone(),
                seed: e.seed,
                t,
            }
        })
        .collect()
}

/// The frozen models and how to use them.
pub struct Models<'a> {
    pub world_model: &'a WorldModel,
    pub spec: &'a WorldModelSpec,
    /// Who says what an imagined frame is worth.
    pub judge: Judge<'a>,
    pub sampler: Sampler,
    pub reward_mode: RewardMode,
    pub threshold: f32,
    /// Success counts once the judge has seen it in this many consecutive imagined frames
    /// (at least 1). A judge that misreads one frame in fifty says "success" somewhere in
    /// most 50-step failures; asking for two readings in a row takes many such calls away
    /// and costs a policy that really solves the task one more step.
    pub confirm: usize,
    /// Actions are clipped into these bounds before encoding (the robot's limits).
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
    /// The real episodes' time limit in steps: a rollout from step `t` of a recorded episode is
    /// truncated after `time_limit - t` steps, as the real episode would have been.
    pub time_limit: Option<usize>,
    /// A dense progress reward from the reward model's progress head: `weight` times the
    /// change of the predicted potential each step, added to the reward mode's.
    pub progress: Option<ProgressReward>,
    /// MOReL's halt on a world-model ensemble's disagreement ([`Halt`]); needs
    /// [`Judge::State`].
    pub halt: Option<Halt<'a>>,
}

/// MOReL's halt: every imagined step is imagined again by the other members of a world-model
/// ensemble (trained apart, from the same context and action), the state judge reads the
/// goal distance from each member's frame, and where their spread is above `disagreement`
/// the step leads to a state the models do not know: the episode ends there, unsolved, with
/// `-penalty` as that step's reward (no success and no progress for the unknown frame).
#[derive(Clone, Copy)]
pub struct Halt<'a> {
    /// The other members, each with its own spec (their inputs match the driver's).
    pub members: &'a [(WorldModelSpec, WorldModel)],
    /// The standard deviation over all members' read goal distances above which a step halts
    /// (in the task's state units).
    pub disagreement: f32,
    pub penalty: f32,
}

/// What scores imagined frames.
#[derive(Clone, Copy)]
pub enum Judge<'a> {
    /// The learned reward model: its success probability, and its progress head for a
    /// progress reward.
    Model(&'a RewardModel),
    /// The task's own rules read from the pixels ([`crate::sim::TaskKind::depicted_success`],
    /// [`crate::sim::TaskKind::depicted_progress`]): success is 1 or 0, and the potential is
    /// read from the objects' colours. Only the built-in simulator's frames can be read so;
    /// it is the control that tells exploiting the reward model from exploiting the world
    /// model (a policy can still make the world model draw success it did not earn).
    Pixels(crate::sim::TaskKind),
    /// The task's own rules applied to the state the reward model's state head reads from
    /// the frame ([`crate::sim::TaskKind::solved`], [`crate::sim::TaskKind::progress`]): a
    /// learned judge whose success is a rule on positions, not a classifier's score. With
    /// several `members` it reads their mean, and `penalty` times the members' spread of the
    /// distance the rule judges ([`crate::sim::TaskKind::goal_distance`]) is taken from every
    /// step's reward (MOPO's uncertainty penalty: where the models disagree the frame may be
    /// one they do not know; on push their spread measured reading noise instead, and the
    /// penalty hurt: docs/results/visible_success.md).
    State {
        members: &'a [RewardModel],
        scales: &'a [ProgressScale],
        task: crate::sim::TaskKind,
        penalty: f32,
        /// Success needs the read goal distance below this fraction of the task's success
        /// distance (1: the task's own rule; below 1 a stricter judge).
        tolerance: f32,
    },
}

/// A judge's models, loaded once and owned; [`Judges::judge`] lends them as a [`Judge`].
pub enum Judges {
    Model(Box<RewardModel>),
    State(Vec<RewardModel>, Vec<ProgressScale>, crate::sim::TaskKind),
    Pixels(crate::sim::TaskKind),
}

impl Judges {
    /// The judge over these models; `penalty` and `tolerance` as [`Judge::State`]'s (unused
    /// by the others).
    pub fn judge(&self, penalty: f32, tolerance: f32) -> Judge<'_> {
        match self {
            Judges::Model(reward) => Judge::Model(reward),
            Judges::State(members, scales, task) => Judge::State {
                members,
                scales,
                task: *task,
                penalty,
                tolerance,
            },
            Judges::Pixels(task) => Judge::Pixels(*task),
        }
    }
}

/// What the judge says of a batch of frames.
struct Verdict {
    /// 1 or 0 (a rule), or a probability.
    success: Vec<f32>,
    /// The progress potential per frame (with a progress reward); NaN where unreadable.
    progress: Option<Vec<f32>>,
    /// Reward to take away per frame (the state judge's disagreement penalty).
    penalty: Option<Vec<f32>>,
    /// The goal distance read per frame (the state judge); NaN where unreadable.
    distance: Option<Vec<f32>>,
}

#[derive(Clone, Copy, Debug)]
pub struct ProgressReward {
    pub weight: f32,
    pub scale: ProgressScale,
}

struct Slot {
    window: Vec<Vec<f32>>,
    reference: Vec<f32>,
    /// The episode's first frame as RGB u8, where the pixel judge finds the goal.
    first: Vec<u8>,
    done: bool,
    start: usize,
    /// Steps left before the time limit.
    left: usize,
    /// The reward model's probability for the latest frame (the probability reward's
    /// potential).
    last_prob: f32,
    /// The progress head's potential for the latest frame.
    last_progress: f32,
    /// Consecutive frames judged solved, up to the latest.
    streak: usize,
    /// The ensemble halted this rollout ([`Halt`]).
    halted: bool,
    /// Imagined frames (packed RGB u8), actions and rewards, for the record.
    record: Recording,
}

pub struct ImaginedEnv<'a> {
    models: Models<'a>,
    starts: Vec<Start>,
    slots: Vec<Slot>,
    device: Device,
}

impl Models<'_> {
    /// Success probabilities and (with a progress reward) potentials of a batch of frames,
    /// given on the device (`frames`, for the reward model) and on the host (`host`, the same
    /// values, for the pixel judge); a potential is NaN where the pixel judge cannot read the
    /// frame (no reward for it).
    fn judge(&self, frames: Tensor<4>, host: &[f32], firsts: &[&[u8]]) -> Verdict {
        match self.judge {
            Judge::Model(reward) => {
                let (success, progress) = reward.score(frames, self.progress.map(|p| p.scale));
                Verdict {
                    success,
                    progress,
                    penalty: None,
                    distance: None,
                }
            }
            Judge::Pixels(task) => {
                let s = self.spec.image_size;
                let plane = 3 * s * s;
                let rgb: Vec<Vec<u8>> = host.chunks(plane).map(|f| chw_to_rgb8(f, s)).collect();
                let success = rgb
                    .iter()
                    .zip(firsts)
                    .map(|(f, first)| {
                        f32::from(u8::from(task.depicted_success(first, f, s) == Some(true)))
                    })
                    .collect();
                let progress = self.progress.map(|_| {
                    rgb.iter()
                        .zip(firsts)
                        .map(|(f, first)| task.depicted_progress(first, f, s).unwrap_or(f32::NAN))
                        .collect()
                });
                Verdict {
                    success,
                    progress,
                    penalty: None,
                    distance: None,
                }
            }
            Judge::State {
                members,
                scales,
                task,
                penalty,
                tolerance,
            } => {
                let (states, spread) =
                    read_state_ensemble(members, scales, frames, &|s| task.goal_distance(s))
                        .unwrap_or_default();
                let success = states
                    .iter()
                    .map(|s| f32::from(u8::from(task.solved_within(s, tolerance) == Some(true))))
                    .collect();
                let progress = self.progress.map(|_| {
                    states
                        .iter()
                        .map(|s| task.progress(s).unwrap_or(f32::NAN))
                        .collect()
                });
                let distance = states
                    .iter()
                    .map(|s| task.goal_distance(s).unwrap_or(f32::NAN))
                    .collect();
                Verdict {
                    success,
                    progress,
                    penalty: (penalty != 0.0)
                        .then(|| spread.into_iter().map(|u| penalty * u).collect()),
                    distance: Some(distance),
                }
            }
        }
    }
}

/// Counts `called` (this frame judged solved) into the run of consecutive calls and says
/// whether the run has reached `confirm` frames.
fn confirmed(streak: &mut usize, called: bool, confirm: usize) -> bool {
    *streak = if called { *streak + 1 } else { 0 };
    *streak >= confirm.max(1)
}

impl<'a> ImaginedEnv<'a> {
    pub fn new(models: Models<'a>, starts: Vec<Start>, device: Device) -> Result<Self, RlError> {
        if starts.is_empty() {
            return Err(RlError::NoStarts("imagine from"));
        }
        Ok(ImaginedEnv {
            models,
            starts,
            slots: Vec::new(),
            device,
        })
    }

    /// The share of the current batch's rollouts that the ensemble halted; `None` without a
    /// halt.
    pub fn halted_share(&self) -> Option<f64> {
        self.models.halt.as_ref()?;
        let halted = self.slots.iter().filter(|s| s.halted).count();
        Some(halted as f64 / self.slots.len().max(1) as f64)
    }

    /// Per alive slot, the spread of the goal distance read from the driver's frame
    /// (`driver`) and from each ensemble member's imagination of the same step.
    fn disagreement(
        &self,
        halt: &Halt<'_>,
        (context, encoded): (&Tensor<4>, &Tensor<2>),
        firsts: &[&[u8]],
        driver: &[f32],
        rng: &mut Pcg64,
    ) -> Vec<f32> {
        let m = &self.models;
        let readings: Vec<Vec<f32>> = halt
            .members
            .iter()
            .map(|(spec, model)| {
                let frames = model.predict(spec, context.clone(), encoded.clone(), &m.sampler, rng);
                let host = frames
                    .clone()
                    .into_data()
                    .try_to_vec::<f32>()
                    .unwrap_or_default();
                m.judge(frames, &host, firsts)
                    .distance
                    .unwrap_or_else(|| vec![f32::NAN; driver.len()])
            })
            .collect();
        (0..driver.len())
            .map(|j| {
                let mut values = vec![driver[j]];
                values.extend(
                    readings
                        .iter()
                        .map(|r| r.get(j).copied().unwrap_or(f32::NAN)),
                );
                spread(&values)
            })
            .collect()
    }

    fn latest(&self) -> Vec<f32> {
        self.slots
            .iter()
            .flat_map(|s| s.window.last().cloned().unwrap_or_default())
            .collect()
    }

    /// The current batch as trajectory episodes (imagined frames; rewards are the reward
    /// model's; state is NaN), named `policy` in the table; task and seed are those of the real episode the
    /// rollout started from.
    pub fn episodes(&self, policy: &str, first_index: i64, state_dims: usize) -> Vec<Episode> {
        let a = self.models.action_low.len();
        self.slots
            .iter()
            .enumerate()
            .map(|(i, slot)| {
                let start = &self.starts[slot.start];
                slot.record.to_episode(
                    first_index + i as i64,
                    (&start.task, start.seed),
                    policy,
                    (state_dims, a),
                )
            })
            .collect()
    }

    /// The world model's inputs for the slots `alive`: their context windows (and reference
    /// frames), their actions clipped to the bounds (NaN to the middle) and encoded, and the
    /// clipped actions the record keeps.
    fn inputs(&self, alive: &[usize], actions: &[f32]) -> (Tensor<4>, Tensor<2>, Vec<Vec<f32>>) {
        let m = &self.models;
        let spec = m.spec;
        let s = spec.image_size;
        let a = m.action_low.len();
        let b = alive.len();
        let ctx_ch = spec.in_channels() - 3;
        let mut context = Vec::with_capacity(b * ctx_ch * s * s);
        let mut encoded = Vec::with_capacity(b * spec.encoder.width());
        let mut clipped = Vec::with_capacity(b);
        for &i in alive {
            for f in &self.slots[i].window {
                context.extend_from_slice(f);
            }
            if spec.reference_frame {
                context.extend_from_slice(&self.slots[i].reference);
            }
            let action: Vec<f32> = (0..a)
                .map(|d| {
                    let x = actions.get(i * a + d).copied().unwrap_or(0.0);
                    if x.is_nan() {
                        (m.action_low[d] + m.action_high[d]) / 2.0
                    } else {
                        x.clamp(m.action_low[d], m.action_high[d])
                    }
                })
                .collect();
            spec.encoder.encode_into(&action, &mut encoded);
            clipped.push(action);
        }
        let context =
            Tensor::<4>::from_data(TensorData::new(context, [b, ctx_ch, s, s]), &self.device);
        let encoded = Tensor::<2>::from_data(
            TensorData::new(encoded, [b, spec.encoder.width()]),
            &self.device,
        );
        (context, encoded, clipped)
    }
}

impl VecEnv for ImaginedEnv<'_> {
    fn obs_shape(&self) -> [usize; 3] {
        let s = self.models.spec.image_size;
        [3, s, s]
    }

    fn action_dim(&self) -> usize {
        self.models.action_low.len()
    }

    fn reset(&mut self, starts: usize, group: usize, rng: &mut Pcg64) -> Vec<f32> {
        let s = self.models.spec.image_size;
        self.slots.clear();
        for _ in 0..starts {
            let pick = rng.random_range(0..self.starts.len());
            let start = &self.starts[pick];
            let left = self
                .models
                .time_limit
                .map_or(usize::MAX, |limit| limit.saturating_sub(start.t).max(1));
            for _ in 0..group.max(1) {
                let last = start.context.last().cloned().unwrap_or_default();
                self.slots.push(Slot {
                    window: start.context.clone(),
                    reference: start.reference.clone(),
                    first: chw_to_rgb8(&start.reference, s),
                    done: false,
                    start: pick,
                    left,
                    last_prob: 0.0,
                    last_progress: 0.0,
                    streak: 0,
                    halted: false,
                    record: Recording::starting_at(chw_to_rgb8(&last, s), None),
                });
            }
        }
        let latest = self.latest();
        let m = &self.models;
        if (m.reward_mode == RewardMode::Probability || m.progress.is_some())
            && !self.slots.is_empty()
        {
            let b = self.slots.len();
            let frames =
                Tensor::<4>::from_data(TensorData::new(latest.clone(), [b, 3, s, s]), &self.device);
            let firsts: Vec<&[u8]> = self.slots.iter().map(|s| s.first.as_slice()).collect();
            let verdict = m.judge(frames, &latest, &firsts);
            let progress = verdict.progress.unwrap_or_else(|| vec![0.0; b]);
            for ((slot, prob), potential) in
                self.slots.iter_mut().zip(verdict.success).zip(progress)
            {
                slot.last_prob = prob;
                slot.last_progress = potential;
            }
        }
        latest
    }

    fn step(&mut self, actions: &[f32], rng: &mut Pcg64) -> Step {
        let m = &self.models;
        let spec = m.spec;
        let s = spec.image_size;
        let n = self.slots.len();
        let alive: Vec<usize> = (0..n).filter(|&i| !self.slots[i].done).collect();
        let mut reward = vec![0.0; n];
        let mut success = vec![false; n];
        let mut truncated = vec![false; n];
        if !alive.is_empty() {
            let (context, encoded, clipped) = self.inputs(&alive, actions);
            let next =
                m.world_model
                    .predict(spec, context.clone(), encoded.clone(), &m.sampler, rng);
            let firsts: Vec<&[u8]> = alive
                .iter()
                .map(|&i| self.slots[i].first.as_slice())
                .collect();
            let host = next
                .clone()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap_or_default();
            let Verdict {
                success: p,
                progress,
                penalty,
                distance,
            } = m.judge(next, &host, &firsts);
            let halts: Vec<bool> = match (&m.halt, &distance) {
                (Some(halt), Some(driver)) => self
                    .disagreement(halt, (&context, &encoded), &firsts, driver, rng)
                    .into_iter()
                    .map(|u| u > halt.disagreement)
                    .collect(),
                _ => vec![false; alive.len()],
            };
            let next = host;
            let plane = 3 * s * s;
            for (j, &i) in alive.iter().enumerate() {
                let frame = next[j * plane..(j + 1) * plane].to_vec();
                let prob = p.get(j).copied().unwrap_or(0.0);
                let slot = &mut self.slots[i];
                let solved = confirmed(&mut slot.streak, prob > m.threshold, m.confirm);
                let bonus = f32::from(u8::from(solved));
                reward[i] = match m.reward_mode {
                    RewardMode::Success => bonus,
                    RewardMode::Probability => prob - slot.last_prob + bonus,
                };
                slot.last_prob = prob;
                if let (Some(pr), Some(&potential)) =
                    (m.progress, progress.as_ref().and_then(|v| v.get(j)))
                {
                    // An unreadable frame (NaN) earns nothing and leaves the potential; a
                    // potential first read now starts from here.
                    if potential.is_finite() {
                        if slot.last_progress.is_finite() {
                            reward[i] += pr.weight * (potential - slot.last_progress);
                        }
                        slot.last_progress = potential;
                    }
                }
                if let Some(&u) = penalty.as_ref().and_then(|v| v.get(j)) {
                    reward[i] -= u;
                }
                slot.left = slot.left.saturating_sub(1);
                let halted = halts.get(j).copied().unwrap_or(false);
                let solved = solved && !halted;
                if let (true, Some(halt)) = (halted, &m.halt) {
                    reward[i] = -halt.penalty;
                    slot.halted = true;
                }
                success[i] = solved;
                truncated[i] = !solved && !halted && slot.left == 0;
                slot.record.push(
                    clipped[j].clone(),
                    reward[i],
                    solved,
                    chw_to_rgb8(&frame, s),
                );
                slot.window.remove(0);
                slot.window.push(frame);
                slot.done = solved || halted || truncated[i];
            }
        }
        Step {
            obs: self.latest(),
            reward,
            done: self.slots.iter().map(|s| s.done).collect(),
            truncated,
            success,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{confirmed, spread};

    #[test]
    fn the_spread_of_readings_ignores_what_could_not_be_read() {
        assert_eq!(
            spread(&[0.3]),
            0.0,
            "one reading has nothing to disagree with"
        );
        assert_eq!(spread(&[0.3, f32::NAN]), 0.0);
        assert!((spread(&[0.1, 0.3]) - 0.1).abs() < 1e-6);
        assert!((spread(&[0.1, f32::NAN, 0.3]) - 0.1).abs() < 1e-6);
        assert_eq!(spread(&[0.2, 0.2, 0.2]), 0.0);
    }

    #[test]
    fn success_needs_the_confirmed_number_of_calls_in_a_row() {
        let run = |calls: &[bool], confirm: usize| -> Vec<bool> {
            let mut streak = 0;
            calls
                .iter()
                .map(|&c| confirmed(&mut streak, c, confirm))
                .collect()
        };
        let calls = [true, false, true, true, true];
        assert_eq!(run(&calls, 1), calls);
        assert_eq!(run(&calls, 0), calls, "0 reads as 1");
        assert_eq!(run(&calls, 2), [false, false, false, true, true]);
        assert_eq!(run(&calls, 3), [false, false, false, false, true]);
    }
}
