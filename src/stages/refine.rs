//! `refine`: improves a policy in imagination (World4RL's stage 2, World-Gymnast's GRPO). The
//! world model and reward model are frozen; episodes start from real context windows of `data`
//! (keyframe-initialised, WoVR) and run `horizon` imagined steps; PPO or GRPO turns them into
//! updates. Every iteration's batch comes from a generator seeded by (seed, iteration), and the
//! policy, optimiser and curves are checkpointed, so a killed run resumes exactly.
//!
//! With `dynamics: simulator` the same protocol runs in the ground-truth simulator instead
//! (an oracle for ablations: what perfect dynamics and reward would give it).
//!
//! Inputs: `policy` (a `pretrain_policy` or earlier `refine` policy), `world_model`, `reward`
//! (optional with the simulator), `data` (start states). Outputs: `policy/`, `curves/`
//! (`learning.parquet`, `learning.rrd`), `rollouts/` (`iteration_NNNN.parquet` trajectory
//! tables of the kept iterations' rollouts, the same as `iteration_NNNN.mcap` for Foxglove,
//! and `rollouts.rrd` with a few of each).

use std::num::NonZeroUsize;

use burn::prelude::*;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::artifacts::{CurveRow, write_curve};
use super::failed;
use super::ppo_params::PpoParams;
use crate::data::dataset::Dataset;
use crate::data::ingest;
use crate::data::mcap;
use crate::data::trajectory::{DatasetMeta, Episode, TrajectoryReader, table_path};
use crate::model::edm::Sampler;
use crate::model::reward::{ProgressScale, RewardModel};
use crate::model::world_model::{WorldModel, WorldModelSpec};
use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};
use crate::rl::env::VecEnv;
use crate::rl::gym_env::GymVecEnv;
use crate::rl::imagined::{
    Halt, ImaginedEnv, Judge, JudgeName, Models, ProgressReward, RewardMode, starts, time_limit,
};
use crate::rl::policy::{self, GaussianPolicy, PolicySpec};
use crate::rl::ppo::{Learner, UpdateSettings};
use crate::rl::recorded::Recorded;
use crate::rl::sim_env::{SimVecEnv, replayed_success};
use crate::rl::{Algorithm, IterationSettings, iterate, update_on_recorded};
use crate::sim::TaskKind;
use crate::sim::gym::GymTask;
use crate::viz::report::Chart;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum AlgorithmName {
    Ppo,
    Grpo,
}

/// What the rollouts run in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Dynamics {
    /// The frozen world model, scored by the frozen reward model: the method.
    #[default]
    WorldModel,
    /// The ground-truth simulator, replaying `data`'s episodes to the same starts, scored by
    /// true success: an oracle for ablations (what a perfect world model and reward model
    /// would give the same protocol). It spends simulator episodes, which a robot does not
    /// have, and needs data the built-in simulator recorded, or a Gymnasium environment's
    /// named by `task`.
    Simulator,
    /// No rollouts at all: every update learns from the starting policy's real episodes in
    /// `data` alone (a `fold` of it), scored as `real_rollouts` scores them. The ablation that
    /// takes imagination out of the rounds and leaves their reuse of real episodes: with the
    /// same folds, iterations and KL, the rounds' gain over it is the world model's.
    /// `world_model` and `reward` are optional and unused.
    RealOnly,
}

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RefineParams {
    #[serde(default = "ppo")]
    pub algorithm: AlgorithmName,
    /// `simulator` makes `world_model` and `reward` optional and unused.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub dynamics: Dynamics,
    /// With `dynamics: simulator` on data recorded in a Gymnasium environment: that
    /// environment (as `collect`'s `task: {gym: ...}`), reset to the recorded episodes' seeds
    /// (`keyframes: false`) and judged by its own success. A built-in task is read from the
    /// data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<GymTask>,
    #[serde(default = "iterations")]
    pub iterations: NonZeroUsize,
    /// Start states per iteration; GRPO runs `group` rollouts from each.
    #[serde(default = "starts_default")]
    pub starts: NonZeroUsize,
    #[serde(default = "group")]
    pub group: usize,
    /// Imagined steps per rollout.
    #[serde(default = "horizon")]
    pub horizon: NonZeroUsize,
    /// PPO's update (GRPO uses its clip, learning rate, epochs, entropy and KL weights).
    #[serde(default)]
    pub ppo: PpoParams,
    /// The first this many iterations (PPO only) fit the value head to imagined returns and
    /// leave the policy's surrogate out: BC's value head was fitted to real episodes, and it
    /// bootstraps every rollout still running at the horizon. On push it changed nothing
    /// (its imagined value loss was already small; README ablation).
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub critic_warmup: usize,
    /// Denoising steps per imagined frame.
    #[serde(default = "one")]
    pub sampler_steps: NonZeroUsize,
    #[serde(default = "reward_mode")]
    pub reward: RewardMode,
    /// What scores imagined frames: the reward model's classifier and progress head
    /// (`model`); the task's own rules applied to the state the reward model's state head reads
    /// from the frame (`state`, train_reward's `state: true`: success and progress are rules on
    /// positions, not scores a policy can push up directly); or the built-in task's rules read
    /// from the frames' colours (`pixels`: push only, no `reward` input needed). `pixels` is a
    /// control: a policy can no longer fool a learned reward, only make the world model draw
    /// what it did not earn.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub judge: JudgeName,
    /// With `judge: state` and a reward model of several members (train_reward's
    /// `members`): this weight times the members' spread of the distance the task's success
    /// rule judges is taken from each imagined step's reward, so the policy keeps to frames
    /// the models agree on (MOPO; on push it hurt, docs/results/visible_success.md). 0: none.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub disagreement_penalty: f32,
    /// With `judge: state`: an imagined frame is a success when the goal distance read from
    /// it is below this fraction of the task's success distance (1: the task's own rule).
    /// A stricter judge in imagination leaves the policy something to learn where the
    /// world model makes success easier than the world does (real success is still the
    /// simulator's rule); on push it is a sharper target for the same world-model errors
    /// and fell below BC on one of two seeds (docs/results/no_anchor.md).
    #[serde(default = "one_f32", skip_serializing_if = "is_one_f32")]
    pub judge_tolerance: f32,
    /// Weight of a dense progress reward added to the success reward: the change of the
    /// task's progress potential each step (potential-based shaping). In imagination the
    /// potential is the reward model's progress head's reading of the imagined frame
    /// (train_reward's `progress: true`); with `dynamics: simulator` the task's true state
    /// (`TaskKind::progress`). 0: success only.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub progress_reward: f32,
    /// Reward-model probability above which an imagined frame counts as success.
    #[serde(default = "threshold")]
    pub threshold: f32,
    /// In imagination, success counts once the judge has called this many consecutive
    /// frames solved (1: the first such frame, as in the simulator). Each frame's misreading
    /// is a chance to call a failure a success; a second reading in a row removes many of
    /// those chances (on push +1.5 points, within noise: docs/results/no_anchor.md).
    #[serde(default = "super::one", skip_serializing_if = "super::is_one")]
    pub confirm_frames: NonZeroUsize,
    /// Start from any step before a recorded episode succeeds (KIR), not only first frames.
    #[serde(default = "yes")]
    pub keyframes: bool,
    /// Where `data` holds real episodes of the policy being refined (a `fold` of it: their
    /// `policy` column is its name), its failed ones are repeated in the pool of starts until
    /// they make about this share of it: refinement practises where the policy fails in the
    /// world. In [0, 1); 0: every episode alike.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub failed_starts: f32,
    /// Dyna (PPO, in imagination): where `data` holds real episodes of the policy being
    /// refined (a `fold` of it, which samples its actions), they join every iteration's update
    /// beside the imagined rollouts, scored as the simulator scores a step (the task's success
    /// and `progress_reward` on their recorded state), with the starting policy's probability
    /// of each action as PPO's old one: the update also learns from what the policy did in the
    /// world, and those steps fade out as it moves away from the policy that took them. No new
    /// real episode is spent (the fold's are counted already). Without such episodes (round 1)
    /// refinement runs on imagination alone.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub real_rollouts: bool,
    /// Start only from `data`'s episodes of these behaviours (its `policy` column, e.g. a
    /// `fold` of the policy being refined, named after that stage); empty: every episode.
    /// WoVR's keyframes come from the base policy's own rollouts: the states it will visit.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub start_policies: Vec<String>,
    /// In imagination from first frames of built-in simulator episodes: replay each
    /// iteration's imagined action sequences open-loop in the simulator from the same starts,
    /// and put the share that succeeds there in the curve (`replayed_success_rate`) beside
    /// the imagined `success_rate`. The gap is what the world model and judge grant that the
    /// world would not. A measurement only: nothing of it reaches the learner, and no policy
    /// acts in the simulator (a real robot has no such replay).
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub audit: bool,
    /// MOReL's halt on a world-model ensemble (`judge: state`): every imagined step is
    /// imagined again by the ensemble's other members, inputs `world_model_2` to
    /// `world_model_N` (world models trained apart on the same data), and an episode whose
    /// step the members read too differently ends there, unsolved, with a penalty: the policy
    /// cannot collect success the models do not agree on. The curve's `halted_rate` is the
    /// share of each iteration's rollouts halted. Measured on push:
    /// docs/results/ensemble_halt.md.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub halt: Option<HaltParams>,
    #[serde(default = "checkpoint_every")]
    pub checkpoint_every: NonZeroUsize,
    /// Keep the imagined rollouts of every this many iterations (and of the last).
    #[serde(default = "keep_every")]
    pub keep_rollouts_every: NonZeroUsize,
    /// Rollouts per kept iteration shown in Rerun.
    #[serde(default = "preview")]
    pub preview_rollouts: usize,
}

/// refine's `halt`.
#[derive(Clone, Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HaltParams {
    /// World models in the ensemble, `world_model` included (at least 2).
    pub members: usize,
    /// A step halts where the standard deviation of the goal distance read from the
    /// members' frames exceeds this fraction of the task's success distance.
    pub disagreement: f32,
    /// Taken as the halting step's reward (MOReL's kappa).
    #[serde(default = "one_f32")]
    pub penalty: f32,
}

impl HaltParams {
    /// The extra input ports, `world_model_2` to `world_model_N`.
    fn inputs(&self) -> Vec<String> {
        (2..=self.members)
            .map(|k| format!("world_model_{k}"))
            .collect()
    }

    fn check(&self, p: &RefineParams) -> Result<(), String> {
        if self.members < 2 {
            return Err(format!(
                "halt.members counts the world models, `world_model` included: at least 2, not {}",
                self.members
            ));
        }
        if !(self.disagreement.is_finite() && self.disagreement > 0.0) {
            return Err(format!(
                "halt.disagreement is a positive fraction of the task's success distance, not {}",
                self.disagreement
            ));
        }
        if !(self.penalty.is_finite() && self.penalty >= 0.0) {
            return Err(format!(
                "halt.penalty is a finite reward taken away, at least 0, not {}",
                self.penalty
            ));
        }
        if p.judge != JudgeName::State || p.dynamics != Dynamics::WorldModel {
            return Err(
                "halt compares the goal distance the state judge reads from each world model's \
                 frame: it needs judge: state and the world model's dynamics"
                    .into(),
            );
        }
        Ok(())
    }
}

fn one_f32() -> f32 {
    1.0
}
fn is_one_f32(x: &f32) -> bool {
    *x == 1.0
}
fn ppo() -> AlgorithmName {
    AlgorithmName::Ppo
}
fn iterations() -> NonZeroUsize {
    super::count(30)
}
fn starts_default() -> NonZeroUsize {
    super::count(32)
}
fn group() -> usize {
    8
}
fn horizon() -> NonZeroUsize {
    super::count(20)
}
fn one() -> NonZeroUsize {
    super::count(1)
}

/// The judge of imagined frames `p.judge` names, with its progress reward: the reward model
/// (checked against the frame size) for `model` and `state`, the built-in task (`task`, the
/// data's) for `state` and `pixels`.
fn load_judge(
    p: &RefineParams,
    ctx: &StageContext<'_>,
    task: Option<&str>,
    data: &std::path::Path,
    size: usize,
    base: &Device,
) -> Result<(Loaded, Option<ProgressReward>), StageError> {
    let named = task.and_then(TaskKind::named);
    let reward = match p.judge {
        JudgeName::Model | JudgeName::State => {
            // The classifier's judge is the first member alone: the others are not read.
            let dir = ctx.input("reward")?;
            let (spec, members) = if p.judge == JudgeName::Model {
                let (spec, model) = crate::model::reward::load(dir, base)?;
                (spec, vec![model])
            } else {
                crate::model::reward::load_members(dir, base)?
            };
            if spec.image_size != size {
                return Err(failed(format!(
                    "image sizes differ: reward model {}, data {size}",
                    spec.image_size
                )));
            }
            Some((spec, members))
        }
        JudgeName::Pixels => None,
    };
    Ok(match (p.judge, reward) {
        (JudgeName::Model, Some((spec, mut members))) => {
            let model = members.swap_remove(0);
            let progress = match (p.progress_reward, spec.progress) {
                (0.0, _) => None,
                (weight, Some(scale)) => Some(ProgressReward { weight, scale }),
                (_, None) => {
                    return Err(failed(format!(
                        "progress_reward needs a reward model with a progress \
                         head (train_reward's `progress: true`); {} has none",
                        ctx.input("reward")?.display()
                    )));
                }
            };
            (Loaded::Model(Box::new(model)), progress)
        }
        (JudgeName::State, Some((spec, members))) => {
            let reward_dir = ctx.input("reward")?.to_path_buf();
            if p.disagreement_penalty != 0.0 && members.len() < 2 {
                return Err(failed(format!(
                    "disagreement_penalty needs a reward model of two or more members \
                     (train_reward's `members`); {} has one",
                    reward_dir.display()
                )));
            }
            let scales = super::state_head(spec.state, &reward_dir)?;
            let task = named
                .filter(|t| {
                    let state = vec![0.0; scales.len()];
                    t.solved(&state).is_some() && t.progress(&state).is_some()
                })
                .ok_or_else(|| {
                    failed(format!(
                        "judge: state needs a built-in task with a success rule on \
                         its state (push, push_disc, pusht) and a state head as long as \
                         its state; {} holds {:?} and the head reads {} values",
                        data.display(),
                        task,
                        scales.len()
                    ))
                })?;
            (
                Loaded::State(members, scales, task),
                raw_units(p.progress_reward),
            )
        }
        _ => {
            let task = named
                .filter(|t| matches!(t, TaskKind::Push | TaskKind::PushDisc))
                .ok_or_else(|| {
                    failed(format!(
                        "judge: pixels reads only the built-in push tasks' frames; \
                         {} holds {:?}",
                        data.display(),
                        task
                    ))
                })?;
            (Loaded::Pixels(task), raw_units(p.progress_reward))
        }
    })
}

/// The judge `run` loads for `JudgeName`.
enum Loaded {
    Model(Box<RewardModel>),
    State(Vec<RewardModel>, Vec<ProgressScale>, TaskKind),
    Pixels(TaskKind),
}

/// A progress reward whose potential the judge computes in the task's own units.
fn raw_units(weight: f32) -> Option<ProgressReward> {
    (weight != 0.0).then_some(ProgressReward {
        weight,
        scale: ProgressScale::UNIT,
    })
}

fn reward_mode() -> RewardMode {
    RewardMode::Success
}
fn threshold() -> f32 {
    0.5
}
fn yes() -> bool {
    true
}
fn checkpoint_every() -> NonZeroUsize {
    super::count(5)
}
fn keep_every() -> NonZeroUsize {
    super::count(10)
}
fn preview() -> usize {
    4
}

impl RefineParams {
    /// With the simulator standing in for the world model every rollout was a real episode
    /// too: how many (counted from the settings, so a resumed run counts the same).
    fn simulated_episodes(&self) -> u64 {
        match self.dynamics {
            Dynamics::Simulator => {
                let group = match self.algorithm {
                    AlgorithmName::Ppo => 1,
                    AlgorithmName::Grpo => self.group,
                };
                (self.iterations.get() * self.starts.get() * group) as u64
            }
            Dynamics::WorldModel | Dynamics::RealOnly => 0,
        }
    }

    pub fn settings(&self) -> IterationSettings {
        let (algorithm, clip_high, value_coef) = match self.algorithm {
            AlgorithmName::Ppo => (
                Algorithm::Ppo {
                    gamma: self.ppo.gamma,
                    lambda: self.ppo.lambda,
                },
                self.ppo.clip_high.unwrap_or(0.2),
                self.ppo.value_coef,
            ),
            AlgorithmName::Grpo => (
                Algorithm::Grpo { group: self.group },
                self.ppo.clip_high.unwrap_or(0.28),
                0.0,
            ),
        };
        IterationSettings {
            algorithm,
            starts: self.starts.get(),
            horizon: self.horizon.get(),
            update: UpdateSettings {
                lr: self.ppo.lr,
                epochs: self.ppo.epochs.get(),
                minibatch: self.ppo.minibatch.get(),
                clip_low: self.ppo.clip_low,
                clip_high,
                value_coef,
                entropy_coef: self.ppo.entropy_coef,
                // GRPO's advantages are already normalised within each group.
                normalize: self.algorithm == AlgorithmName::Ppo,
                kl_coef: self.ppo.kl_coef,
                train_policy: true,
            },
        }
    }
}

#[derive(Default, Serialize, Deserialize)]
struct Progress {
    iteration: usize,
    curve: Vec<CurveRow>,
}

/// What `flywheel report` draws from an artifact of this kind.
pub const CHARTS: &[Chart] = &[Chart::Curve {
    figure: "refine_success",
    title: "refinement: success of the iteration's rollouts in imagination",
    file: "curves/learning.parquet",
    x: "iteration",
    y: "success_rate",
    y_range: Some((0.0, 1.0)),
    log_panels: false,
}];

/// What refinement reads from the `data` input.
struct Starts {
    data: std::path::PathBuf,
    meta: DatasetMeta,
    /// The episodes refinement starts from (`start_policies`, `failed_starts`).
    episodes: Vec<Episode>,
    /// How many of all its episodes are real ones beyond the demonstrations the starting
    /// policy was cloned from (the world and reward models learned from the same
    /// collection, or from less of it).
    beyond_demonstrations: u64,
    /// With `real_rollouts` or `dynamics: real_only`: the starting policy's own episodes,
    /// once each.
    own: Vec<Episode>,
}

/// The `data` input's table and what refinement takes from it; refused when its frames are
/// not the size the policy sees.
fn read_starts(
    p: &RefineParams,
    ctx: &StageContext<'_>,
    file: &policy::PolicyFile,
) -> Result<Starts, StageError> {
    let data = table_path(ctx.input("data")?);
    let (meta, mut episodes) = TrajectoryReader::read_all(&data)?;
    let beyond_demonstrations = episodes
        .iter()
        .filter(|e| !file.budget.demonstrations.contains(&e.policy))
        .count() as u64;
    let own = if p.real_rollouts || p.dynamics == Dynamics::RealOnly {
        episodes
            .iter()
            .filter(|e| e.policy == file.name)
            .cloned()
            .collect()
    } else {
        Vec::new()
    };
    keep_start_policies(&p.start_policies, &mut episodes, &data)?;
    if p.failed_starts > 0.0 {
        let (failed, repeats) = weight_failed(&mut episodes, &file.name, p.failed_starts);
        ctx.log(format!(
            "{failed} failed episodes of `{}` start {repeats}x as often",
            file.name
        ));
    }
    let size = meta.image_width as usize;
    if file.spec.obs_shape != [3, size, size] {
        return Err(failed(format!(
            "image sizes differ: policy {:?}, data {size}",
            file.spec.obs_shape
        )));
    }
    Ok(Starts {
        data,
        meta,
        episodes,
        beyond_demonstrations,
        own,
    })
}

pub struct RefineStage;

/// Where the rollouts run, with what each keeps for the record.
enum Rollouts<'a> {
    Imagined(ImaginedEnv<'a>),
    Simulated(SimVecEnv),
    Gym(GymVecEnv),
    /// `dynamics: real_only`: none.
    None,
}

impl Rollouts<'_> {
    /// The simulator standing in for the world model, from `episodes`' recorded starts.
    fn simulated(
        p: &RefineParams,
        image_width: u32,
        episodes: &[Episode],
        (data, writer): (&std::path::Path, &str),
    ) -> Result<Self, StageError> {
        if let Some(task) = &p.task {
            let mark = Some((crate::store::WRITER_ENV, writer));
            let workers = rayon::current_num_threads();
            return GymVecEnv::replaying(task, image_width, episodes, workers, mark)
                .map(Rollouts::Gym)
                .map_err(|e| failed(format!("{}: {e}", data.display())));
        }
        SimVecEnv::replaying(image_width, episodes, p.keyframes)
            .and_then(|env| env.with_progress(p.progress_reward))
            .map(Rollouts::Simulated)
            .map_err(|e| failed(format!("{}: {e}", data.display())))
    }

    /// The share of the last iteration's imagined rollouts the ensemble halted (`halt`).
    fn halted_share(&self) -> Option<f64> {
        match self {
            Rollouts::Imagined(env) => env.halted_share(),
            Rollouts::Simulated(_) | Rollouts::Gym(_) | Rollouts::None => None,
        }
    }

    /// The share of the last iteration's imagined action sequences that succeed when replayed
    /// open loop in the simulator from the same starts (`audit`).
    fn replayed_rate(
        &self,
        image_width: u32,
        limit: u32,
        data: &std::path::Path,
    ) -> Result<f64, StageError> {
        let imagined = self.episodes("audit", 0);
        let replayed = replayed_success(image_width, &imagined, limit)
            .map_err(|e| failed(format!("audit: {}: {e}", data.display())))?;
        let hits = replayed.iter().filter(|s| **s).count();
        Ok(hits as f64 / replayed.len().max(1) as f64)
    }

    fn as_vec_env(&mut self) -> Option<&mut dyn VecEnv> {
        match self {
            Rollouts::Imagined(env) => Some(env),
            Rollouts::Simulated(env) => Some(env),
            Rollouts::Gym(env) => Some(env),
            Rollouts::None => None,
        }
    }

    fn episodes(&self, name: &str, state_dims: usize) -> Vec<Episode> {
        match self {
            Rollouts::Imagined(env) => env.episodes(name, 0, state_dims),
            Rollouts::Simulated(env) => env.recorded(name, 0),
            Rollouts::Gym(env) => env.recorded(name, 0),
            Rollouts::None => Vec::new(),
        }
    }

    /// Why the Gymnasium environment stopped, if its worker failed.
    fn failure(&mut self) -> Option<crate::sim::gym::GymError> {
        match self {
            Rollouts::Gym(env) => env.failure(),
            _ => None,
        }
    }
}

impl Stage for RefineStage {
    type Params = RefineParams;
    const KIND: &'static str = "refine";
    const VERSION: u32 = 7;
    const ABOUT: &'static str = "refine a policy with PPO or GRPO inside the frozen world model";

    /// The Gymnasium task's packages and their versions, where one runs the rollouts.
    fn environment(&self, p: &RefineParams) -> Result<Option<serde_json::Value>, String> {
        p.task.as_ref().map(GymTask::environment).transpose()
    }

    fn check(&self, p: &RefineParams) -> Result<(), Invalid> {
        p.ppo.check()?;
        if !p.progress_reward.is_finite() {
            return Err(Invalid::at(
                "progress_reward",
                "progress_reward must be a finite number",
            ));
        }
        if !(0.0..1.0).contains(&p.failed_starts) {
            return Err(Invalid::at(
                "failed_starts",
                format!(
                    "failed_starts is a share in [0, 1), not {}",
                    p.failed_starts
                ),
            ));
        }
        if p.dynamics == Dynamics::RealOnly
            && (p.algorithm != AlgorithmName::Ppo
                || p.judge != JudgeName::Model
                || p.audit
                || p.halt.is_some()
                || p.critic_warmup > 0
                || p.task.is_some())
        {
            return Err(
                "dynamics: real_only learns with PPO from real episodes the world scored: \
                 algorithm: ppo, and no judge, audit, halt, critic_warmup or task"
                    .into(),
            );
        }
        if p.real_rollouts
            && (p.algorithm != AlgorithmName::Ppo || p.dynamics != Dynamics::WorldModel)
        {
            return Err(
                "real_rollouts mixes real episodes into PPO in imagination: it needs \
                 algorithm: ppo and the world model's dynamics"
                    .into(),
            );
        }
        if p.real_rollouts && p.judge == JudgeName::Model && p.progress_reward != 0.0 {
            return Err(
                "real_rollouts scores real steps by the task's own progress rule; judge: model \
                 scores imagined ones in its progress head's units: use judge: state or pixels"
                    .into(),
            );
        }
        if p.algorithm == AlgorithmName::Grpo && p.group < 2 {
            return Err(Invalid::at(
                "group",
                "GRPO needs a group of at least 2 rollouts per start",
            ));
        }
        if p.critic_warmup > 0 && p.algorithm == AlgorithmName::Grpo {
            return Err("critic_warmup fits PPO's critic; GRPO has none".into());
        }
        if p.critic_warmup >= p.iterations.get() && p.critic_warmup > 0 {
            return Err(Invalid::at(
                "critic_warmup",
                format!(
                    "critic_warmup ({}) leaves none of the {} iterations to train the policy",
                    p.critic_warmup, p.iterations
                ),
            ));
        }
        if p.audit && (p.dynamics == Dynamics::Simulator || p.keyframes) {
            return Err(
                "audit replays imagined rollouts from first frames in the simulator: it needs \
                 the world model's dynamics and keyframes: false"
                    .into(),
            );
        }
        if p.dynamics == Dynamics::Simulator && p.judge != JudgeName::Model {
            return Err(
                "judge: pixels and state score imagined frames; with dynamics: simulator the \
                 simulator's own success and state are used"
                    .into(),
            );
        }
        if p.judge_tolerance != 1.0
            && (p.judge != JudgeName::State
                || !p.judge_tolerance.is_finite()
                || p.judge_tolerance <= 0.0)
        {
            return Err(Invalid::at(
                "judge_tolerance",
                "judge_tolerance is a positive fraction of the task's success distance, \
                        for judge: state",
            ));
        }
        if p.disagreement_penalty != 0.0
            && (p.judge != JudgeName::State || !p.disagreement_penalty.is_finite())
        {
            return Err(Invalid::at(
                "disagreement_penalty",
                "disagreement_penalty is a finite weight on the state judge's members \
                 (judge: state)",
            ));
        }
        if let Some(halt) = &p.halt {
            halt.check(p)?;
        }
        if p.task.is_some()
            && (p.dynamics != Dynamics::Simulator || p.keyframes || p.progress_reward != 0.0)
        {
            return Err(
                "task names the Gymnasium environment that runs the rollouts with dynamics: \
                 simulator, from the recorded episodes' first frames (keyframes: false), \
                 judged by its success alone (progress_reward: 0)"
                    .into(),
            );
        }
        Ok(())
    }

    fn ports(&self, p: &RefineParams) -> Ports {
        let models: Vec<String> = vec!["world_model".into(), "reward".into()];
        let (mut inputs, optional) = match (p.dynamics, p.judge) {
            (Dynamics::WorldModel, JudgeName::Model | JudgeName::State) => (models, vec![]),
            (Dynamics::WorldModel, JudgeName::Pixels) => {
                (vec!["world_model".into()], vec!["reward".into()])
            }
            (Dynamics::Simulator | Dynamics::RealOnly, _) => (vec![], models),
        };
        inputs.extend(["policy".into(), "data".into()]);
        inputs.extend(p.halt.iter().flat_map(HaltParams::inputs));
        Ports {
            inputs,
            optional,
            extra_inputs: false,
            outputs: vec!["policy".into(), "curves".into(), "rollouts".into()],
        }
    }

    fn run(&self, p: &RefineParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let _exclusive = crate::model::exclusive();
        let base = crate::model::default_device();
        let autodiff = base.clone().autodiff();
        let (file, model) = policy::load(ctx.input("policy")?, &autodiff)?;
        let Starts {
            data,
            meta,
            episodes,
            beyond_demonstrations,
            own,
        } = read_starts(p, ctx, &file)?;
        let size = meta.image_width as usize;
        let frozen = match p.dynamics {
            Dynamics::WorldModel => Some(Frozen::load(p, ctx, &episodes, &data, size, &base)?),
            Dynamics::Simulator | Dynamics::RealOnly => None,
        };
        let mut env = match (&frozen, p.dynamics) {
            (Some(frozen), _) => frozen.env(p, &meta, &episodes, &base)?,
            (None, Dynamics::RealOnly) => Rollouts::None,
            (None, _) => {
                Rollouts::simulated(p, meta.image_width, &episodes, (&data, ctx.writer_token()))?
            }
        };
        let settings = p.settings();
        let real = recorded(p, ctx, &own, &file, &model, &base, &data)?;
        if p.dynamics == Dynamics::RealOnly && real.is_none() {
            return Err(failed(format!(
                "{}: dynamics: real_only learns from real episodes of `{}` (a fold of it); \
                 the data has none",
                data.display(),
                file.name
            )));
        }
        let mut learner = Learner::new(file.spec.clone(), model).anchored(&base);
        let ckpt = ctx.checkpoints().clone();
        let mut progress = Progress::default();
        if let Some(state) = ckpt.load_state()? {
            progress = resume(&state, &mut learner, &file.spec, &autodiff)?;
            ctx.log(format!("resuming from iteration {}", progress.iteration));
        }
        let table_meta = meta.clone();

        // The audit replays under the same time limit imagination keeps.
        let audit_limit = time_limit(&episodes).map_or(u32::MAX, |t| t as u32);
        // One progress step per decision (a policy with chunks decides once per chunk).
        let steps_per_iteration = p.horizon.get().div_ceil(file.spec.chunk()) as u64;
        ctx.progress()
            .set_total(p.iterations.get() as u64 * steps_per_iteration);
        ctx.progress()
            .set_position(progress.iteration as u64 * steps_per_iteration);
        while progress.iteration < p.iterations.get() {
            let it = progress.iteration;
            let mut rng = Pcg64::seed_from_u64(crate::seed::mix(
                ctx.seed(),
                crate::seed::TRAIN,
                it as u64 ^ 0x5245_0000_0000,
            ));
            let progress_bar = ctx.progress();
            let mut settings = settings.clone();
            settings.update.train_policy = it >= p.critic_warmup;
            let report = match (env.as_vec_env(), &real, settings.algorithm) {
                (None, Some(real), Algorithm::Ppo { gamma, lambda }) => {
                    let report = update_on_recorded(
                        &mut learner,
                        real,
                        (gamma, lambda),
                        &settings.update,
                        &mut rng,
                        (&base, &autodiff),
                    );
                    progress_bar.inc(steps_per_iteration);
                    report
                }
                (Some(vec_env), ..) => {
                    iterate(
                        &mut learner,
                        vec_env,
                        &settings,
                        real.as_ref(),
                        &mut rng,
                        &base,
                        &autodiff,
                        &mut || progress_bar.inc(1),
                    )
                    .1
                }
                _ => return Err(failed("dynamics: real_only needs algorithm: ppo")),
            };
            if let Some(failure) = env.failure() {
                return Err(failure.into());
            }
            let mut row = CurveRow::from_report(it + 1, &report);
            row.halted_rate = env.halted_share();
            if p.audit {
                row.replayed_success_rate =
                    Some(env.replayed_rate(table_meta.image_width, audit_limit, &data)?);
            }
            ctx.log(format!("{row:?}"));
            if !row.policy_loss.is_finite() {
                return Err(failed(format!(
                    "the policy loss diverged at iteration {}",
                    it + 1
                )));
            }
            progress.curve.push(row);
            progress.iteration += 1;
            ctx.progress()
                .set_position(progress.iteration as u64 * steps_per_iteration);
            let done = progress.iteration;
            let kept = done % p.keep_rollouts_every.get() == 0 || done == p.iterations.get();
            if kept && !matches!(env, Rollouts::None) {
                keep_rollouts(&env, &ckpt, &table_meta, done)?;
            }
            if done % p.checkpoint_every.get() == 0 && done < p.iterations.get() {
                save_checkpoint(&ckpt, &progress, &learner)?;
            }
        }

        let budget = policy::Budget {
            demonstrations: file.budget.demonstrations.clone(),
            real_episodes: file.budget.real_episodes.max(beyond_demonstrations)
                + p.simulated_episodes(),
        };
        policy::save(
            &ctx.output("policy"),
            ctx.stage(),
            &file.spec,
            &learner.model().clone().valid(),
            budget,
        )?;
        write_curve(&ctx.output("curves"), ctx.stage(), &progress.curve)?;

        write_rollouts(p, ctx, &ckpt, &table_meta)
    }
}

/// The starting policy's real episodes (`real_rollouts`) as steps for its updates, scored by
/// their task's rules; `None` when there are none.
fn recorded(
    p: &RefineParams,
    ctx: &StageContext<'_>,
    own: &[Episode],
    file: &policy::PolicyFile,
    model: &GaussianPolicy,
    base: &Device,
    data: &std::path::Path,
) -> Result<Option<Recorded>, StageError> {
    let Some(first) = own.first() else {
        if p.real_rollouts {
            ctx.log(format!(
                "no real episodes of `{}` in the data: imagined rollouts only",
                file.name
            ));
        }
        return Ok(None);
    };
    let task = TaskKind::named(&first.task).ok_or_else(|| {
        failed(format!(
            "{}: real_rollouts scores episodes by a built-in task's rules; `{}` is not one",
            data.display(),
            first.task
        ))
    })?;
    let behaviour = model.clone().valid();
    let real = Recorded::new(own, task, p.progress_reward, &behaviour, &file.spec, base)
        .map_err(|e| failed(format!("{}: {e}", data.display())))?;
    ctx.log(format!(
        "{} real episodes of `{}` ({:.1}% succeeded) join every update",
        real.episodes(),
        file.name,
        100.0 * real.success_rate()
    ));
    Ok(Some(real))
}

/// What imagination runs on, loaded once: the world model and the judge of its frames.
struct Frozen {
    spec: WorldModelSpec,
    world_model: WorldModel,
    judge: Loaded,
    progress: Option<ProgressReward>,
    /// The halt's other ensemble members and its threshold in the task's units.
    halt: Option<(Vec<(WorldModelSpec, WorldModel)>, f32)>,
}

impl Frozen {
    fn load(
        p: &RefineParams,
        ctx: &StageContext<'_>,
        episodes: &[Episode],
        data: &std::path::Path,
        size: usize,
        base: &Device,
    ) -> Result<Frozen, StageError> {
        let (spec, world_model) = crate::model::world_model::load(ctx.input("world_model")?, base)?;
        if spec.image_size != size {
            return Err(failed(format!(
                "image sizes differ: world model {}, data {size}",
                spec.image_size
            )));
        }
        let task = episodes.first().map(|e| e.task.as_str());
        let (judge, progress) = load_judge(p, ctx, task, data, size, base)?;
        let halt = match (&p.halt, &judge) {
            (Some(halt), Loaded::State(_, _, task)) => {
                Some(load_halt(halt, ctx, &spec, *task, base)?)
            }
            _ => None,
        };
        Ok(Frozen {
            spec,
            world_model,
            judge,
            progress,
            halt,
        })
    }

    /// The imagined environment over the data's starts.
    fn env<'a>(
        &'a self,
        p: &RefineParams,
        meta: &DatasetMeta,
        episodes: &[Episode],
        base: &Device,
    ) -> Result<Rollouts<'a>, StageError> {
        let judge = match &self.judge {
            Loaded::Model(reward) => Judge::Model(reward),
            Loaded::State(members, scales, task) => Judge::State {
                members,
                scales,
                task: *task,
                penalty: p.disagreement_penalty,
                tolerance: p.judge_tolerance,
            },
            Loaded::Pixels(task) => Judge::Pixels(*task),
        };
        let models = Models {
            world_model: &self.world_model,
            spec: &self.spec,
            judge,
            sampler: Sampler {
                steps: p.sampler_steps.get(),
                ..Sampler::default()
            },
            reward_mode: p.reward,
            threshold: p.threshold,
            confirm: p.confirm_frames.get(),
            action_low: meta.action_low.clone(),
            action_high: meta.action_high.clone(),
            time_limit: time_limit(episodes),
            progress: self.progress,
            halt: self.halt.as_ref().map(|(members, disagreement)| Halt {
                members,
                disagreement: *disagreement,
                penalty: p.halt.as_ref().map_or(0.0, |h| h.penalty),
            }),
        };
        let starts = starts(&self.spec, episodes, p.keyframes);
        Ok(Rollouts::Imagined(ImaginedEnv::new(
            models,
            starts,
            base.clone(),
        )?))
    }
}

/// The halt's ensemble members (inputs `world_model_2`...), which must read the same inputs
/// as `driver`, and its threshold in the task's distance units.
fn load_halt(
    halt: &HaltParams,
    ctx: &StageContext<'_>,
    driver: &WorldModelSpec,
    task: TaskKind,
    base: &Device,
) -> Result<(Vec<(WorldModelSpec, WorldModel)>, f32), StageError> {
    let Some(success) = task.success_distance() else {
        return Err(failed(format!(
            "halt reads a goal distance; the task `{task:?}` has no such success rule"
        )));
    };
    let members = halt
        .inputs()
        .iter()
        .map(|port| {
            let dir = ctx.input(port)?;
            let (spec, model) = crate::model::world_model::load(dir, base)?;
            let same = spec.image_size == driver.image_size
                && spec.context_frames == driver.context_frames
                && spec.reference_frame == driver.reference_frame
                && spec.encoder == driver.encoder;
            if !same {
                return Err(failed(format!(
                    "{}: `{port}` reads other inputs than `world_model` (image size, context \
                     frames, reference frame or action encoding differ)",
                    dir.display()
                )));
            }
            Ok((spec, model))
        })
        .collect::<Result<Vec<_>, StageError>>()?;
    Ok((members, halt.disagreement * success))
}

/// Keeps iteration `done`'s rollouts in the checkpoint folder (`iteration_NNNN.parquet`), for
/// the artifact's `rollouts/`.
fn keep_rollouts(
    env: &Rollouts<'_>,
    ckpt: &crate::store::Checkpoints,
    meta: &DatasetMeta,
    done: usize,
) -> Result<(), StageError> {
    let name = format!("iteration_{done:04}");
    let table = Dataset {
        meta: meta.clone(),
        episodes: env.episodes(&name, meta.state_names.len()),
        alignment: None,
    };
    ckpt.save_with(&format!("{name}.parquet"), |path| {
        ingest::save(table, path).map(drop)
    })??;
    Ok(())
}

/// Keeps only the episodes of `names` (all when empty); an unknown name is an error naming
/// the policies `data` holds.
fn keep_start_policies(
    names: &[String],
    episodes: &mut Vec<Episode>,
    data: &std::path::Path,
) -> Result<(), StageError> {
    if names.is_empty() {
        return Ok(());
    }
    let mut found: Vec<&str> = episodes.iter().map(|e| e.policy.as_str()).collect();
    found.sort_unstable();
    found.dedup();
    let missing: Vec<&String> = names
        .iter()
        .filter(|name| !found.contains(&name.as_str()))
        .collect();
    if !missing.is_empty() {
        return Err(failed(format!(
            "{}: start_policies {missing:?} have no episodes (it holds {found:?})",
            data.display()
        )));
    }
    episodes.retain(|e| names.contains(&e.policy));
    Ok(())
}

/// Repeats the failed episodes of `policy` among `episodes` until they make about `share` of
/// them (each at least once, as it was); returns how many there are and how many times each
/// is there. The others keep their order, the repeats come after them.
fn weight_failed(episodes: &mut Vec<Episode>, policy: &str, share: f32) -> (usize, usize) {
    let (failed, others): (Vec<Episode>, Vec<Episode>) = std::mem::take(episodes)
        .into_iter()
        .partition(|e| e.policy == policy && !e.success);
    let repeats = super::repeats_for_share(share, failed.len(), others.len());
    let count = failed.len();
    *episodes = others;
    for _ in 0..repeats {
        episodes.extend(failed.iter().cloned());
    }
    (count, repeats)
}

/// The policy, optimiser and curve of a checkpoint: where a killed run goes on from.
fn resume(
    state: &crate::store::SavedState,
    learner: &mut Learner,
    spec: &PolicySpec,
    autodiff: &Device,
) -> Result<Progress, StageError> {
    let progress = serde_json::from_value(state.progress.clone())?;
    let model = GaussianPolicy::new(spec, autodiff)
        .try_load_file(state.file("policy.bpk")?)
        .map_err(|e| failed(format!("{e:?}")))?;
    learner.replace_model(model);
    learner.optim = learner
        .optim
        .clone()
        .load(state.file("optim.bpk")?)
        .map_err(|e| failed(format!("{e:?}")))?;
    Ok(progress)
}

fn save_checkpoint(
    ckpt: &crate::store::Checkpoints,
    progress: &Progress,
    learner: &Learner,
) -> Result<(), StageError> {
    let model = learner.model().clone();
    let optim = &learner.optim;
    ckpt.save_state(
        progress.iteration as u64,
        &serde_json::to_value(progress)?,
        vec![
            (
                "policy.bpk",
                Box::new(move |path| model.save_file(path).map_err(|e| format!("{e:?}"))),
            ),
            (
                "optim.bpk",
                Box::new(move |path| optim.save(path).map_err(|e| format!("{e:?}"))),
            ),
        ],
    )?;
    Ok(())
}

/// The `rollouts` output: every kept iteration's rollouts as Parquet and MCAP, and the first
/// `preview_rollouts` of each in one Rerun recording.
fn write_rollouts(
    p: &RefineParams,
    ctx: &StageContext<'_>,
    ckpt: &crate::store::Checkpoints,
    table_meta: &crate::data::trajectory::DatasetMeta,
) -> Result<(), StageError> {
    let rollouts = ctx.output("rollouts");
    std::fs::create_dir_all(&rollouts)
        .map_err(|e| StageError::io(rollouts.display().to_string(), e))?;
    let mut preview: Vec<(String, Vec<Episode>)> = Vec::new();
    for done in 1..=p.iterations.get() {
        let name = format!("iteration_{done:04}");
        let Some(path) = ckpt.path(&format!("{name}.parquet")) else {
            continue;
        };
        let target = rollouts.join(format!("{name}.parquet"));
        std::fs::copy(&path, &target)
            .map_err(|e| StageError::io(target.display().to_string(), e))?;
        let kept = ingest::load(&target)?;
        // The same rollouts for Foxglove and the `mcap` tools.
        mcap::write(
            &kept,
            &rollouts.join(format!("{name}.mcap")),
            mcap::ImageChannel::Raw,
        )?;
        let mut kept = kept.episodes;
        kept.truncate(p.preview_rollouts);
        preview.push((format!("iteration/{done}"), kept));
    }
    crate::viz::save_episodes(
        &rollouts.join("rollouts.rrd"),
        ctx.stage(),
        table_meta,
        &preview,
        crate::viz::Camera::Imagined,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(index: i64, policy: &str, success: bool) -> Episode {
        Episode {
            index,
            task: "push_disc".into(),
            policy: policy.into(),
            seed: index as u64,
            fps: 10.0,
            success,
            frames: Vec::new(),
        }
    }

    #[test]
    fn failed_episodes_of_the_refined_policy_make_the_share_of_starts_asked_for() {
        let mut episodes: Vec<Episode> = (0..8)
            .map(|i| episode(i, "expert", true))
            .chain([episode(8, "refine@1", false), episode(9, "refine@1", true)])
            .chain([episode(10, "random", false)])
            .collect();
        // 10 others and 1 failure of refine@1: 10 repeats make it half.
        assert_eq!(weight_failed(&mut episodes, "refine@1", 0.5), (1, 10));
        assert_eq!(episodes.len(), 20);
        assert_eq!(episodes.iter().filter(|e| e.index == 8).count(), 10);
        let others: Vec<i64> = episodes[..10].iter().map(|e| e.index).collect();
        assert_eq!(others, [0, 1, 2, 3, 4, 5, 6, 7, 9, 10]);
        // A policy with no episodes in the data leaves them as they were.
        let before: Vec<i64> = episodes.iter().map(|e| e.index).collect();
        assert_eq!(weight_failed(&mut episodes, "bc", 0.5), (0, 1));
        assert_eq!(episodes.iter().map(|e| e.index).collect::<Vec<_>>(), before);
    }
}
