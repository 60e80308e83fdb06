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

use super::artifacts::{CurveRow, iteration_name, keep_rollouts, write_curve, write_rollouts};
use super::failed;
use super::imagination::{Frozen, HaltParams, JudgeSettings};
use super::ppo_params::PpoParams;
use crate::data::trajectory::{DatasetMeta, Episode, TrajectoryReader, table_path};
use crate::model::edm::Sampler;
use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};
use crate::rl::gym_env::GymVecEnv;
use crate::rl::imagined::{Halt, ImaginedEnv, JudgeName, Models, RewardMode, starts, time_limit};
use crate::rl::policy::{self, GaussianPolicy, PolicySpec};
use crate::rl::ppo::Learner;
use crate::rl::recorded::Recorded;
use crate::rl::rollouts::Rollouts;
use crate::rl::sim_env::SimVecEnv;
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
    /// beside the imagined rollouts, scored as the world scored them (the recorded success: a
    /// built-in task's or a Gymnasium environment's own; with a built-in task also
    /// `progress_reward` on the recorded state), with the starting policy's probability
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
    /// What imagination's judge, audit, halt and a Gymnasium `task` need of the rest.
    fn check_imagination(&self) -> Result<(), Invalid> {
        let p = self;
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
                "judge_tolerance is a positive fraction of the task's success distance, for \
                 judge: state",
            ));
        }
        if p.disagreement_penalty != 0.0
            && (p.judge != JudgeName::State || !p.disagreement_penalty.is_finite())
        {
            return Err(Invalid::at(
                "disagreement_penalty",
                "disagreement_penalty is a finite weight on the state judge's members (judge: \
                 state)",
            ));
        }
        if let Some(halt) = &p.halt {
            halt.check(p.judge == JudgeName::State && p.dynamics == Dynamics::WorldModel)?;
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

    /// The refined policy's real budget: the starting policy's, or the data's episodes
    /// `beyond` its demonstrations where more, and with the simulator standing in for the
    /// world model every rollout too (counted from the settings, so a resumed run counts the
    /// same).
    fn spent(&self, start: &policy::Budget, beyond: u64) -> policy::Budget {
        let group = match self.algorithm {
            AlgorithmName::Ppo => 1,
            AlgorithmName::Grpo => self.group,
        };
        let simulated = match self.dynamics {
            Dynamics::Simulator => (self.iterations.get() * self.starts.get() * group) as u64,
            Dynamics::WorldModel | Dynamics::RealOnly => 0,
        };
        policy::Budget {
            demonstrations: start.demonstrations.clone(),
            real_episodes: start.real_episodes.max(beyond) + simulated,
        }
    }

    pub fn settings(&self) -> IterationSettings {
        let ppo = &self.ppo;
        let (algorithm, update) = match self.algorithm {
            AlgorithmName::Ppo => (
                Algorithm::Ppo {
                    gamma: ppo.gamma,
                    lambda: ppo.lambda,
                },
                ppo.update(0.2, ppo.value_coef, true),
            ),
            // GRPO's advantages are already normalised within each group.
            AlgorithmName::Grpo => (
                Algorithm::Grpo { group: self.group },
                ppo.update(0.28, 0.0, false),
            ),
        };
        IterationSettings {
            algorithm,
            starts: self.starts.get(),
            horizon: self.horizon.get(),
            update,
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

/// The simulator standing in for the world model, from `episodes`' recorded starts.
fn simulated(
    p: &RefineParams,
    image_width: u32,
    episodes: &[Episode],
    (data, writer): (&std::path::Path, &str),
) -> Result<Rollouts<'static>, StageError> {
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
        let ppo = p.algorithm == AlgorithmName::Ppo;
        if p.dynamics == Dynamics::RealOnly
            && (!ppo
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
        if p.real_rollouts && (!ppo || p.dynamics != Dynamics::WorldModel) {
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
        if !ppo && p.group < 2 {
            return Err(Invalid::at(
                "group",
                "GRPO needs a group of at least 2 rollouts per start",
            ));
        }
        if p.critic_warmup > 0 && !ppo {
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
        p.check_imagination()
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
        let starts = read_starts(p, ctx, &file)?;
        let frozen = match p.dynamics {
            Dynamics::WorldModel => Some(load_frozen(p, ctx, &starts, &base)?),
            Dynamics::Simulator | Dynamics::RealOnly => None,
        };
        let (data, meta, episodes) = (&starts.data, &starts.meta, &starts.episodes);
        let env = match (&frozen, p.dynamics) {
            (Some(frozen), _) => imagined(frozen, p, meta, episodes, &base)?,
            (None, Dynamics::RealOnly) => Rollouts::None,
            (None, _) => simulated(p, meta.image_width, episodes, (data, ctx.writer_token()))?,
        };
        let real = recorded(p, ctx, &starts.own, &file, &model, &base, data)?;
        let mut learner = Learner::new(file.spec.clone(), model).anchored(&base);
        let ckpt = ctx.checkpoints().clone();
        let mut progress = Progress::default();
        if let Some(state) = ckpt.load_state()? {
            progress = resume(&state, &mut learner, &file.spec, &autodiff)?;
            ctx.log(format!("resuming from iteration {}", progress.iteration));
        }
        // One progress step per decision (a policy with chunks decides once per chunk).
        let steps_per_iteration = p.horizon.get().div_ceil(file.spec.chunk()) as u64;
        let mut refinement = Refinement {
            p,
            learner,
            env,
            real,
            settings: p.settings(),
            starts: &starts,
            devices: (&base, &autodiff),
            // The audit replays under the same time limit imagination keeps.
            audit_limit: time_limit(episodes).map_or(u32::MAX, |t| t as u32),
            steps_per_iteration,
        };
        let total = p.iterations.get();
        ctx.progress().set_total(total as u64 * steps_per_iteration);
        ctx.progress()
            .set_position(progress.iteration as u64 * steps_per_iteration);
        while progress.iteration < total {
            let row = refinement.iteration(progress.iteration, ctx)?;
            progress.curve.push(row);
            progress.iteration += 1;
            let done = progress.iteration;
            ctx.progress()
                .set_position(done as u64 * steps_per_iteration);
            let kept = done % p.keep_rollouts_every.get() == 0 || done == total;
            if kept && !matches!(refinement.env, Rollouts::None) {
                let name = iteration_name(done);
                let episodes = refinement.env.recorded(&name, meta.state_names.len());
                keep_rollouts(&ckpt, meta, &name, episodes)?;
            }
            if done % p.checkpoint_every.get() == 0 && done < total {
                save_checkpoint(&ckpt, &progress, &refinement.learner)?;
            }
        }
        let refined = refinement.learner.model().clone().valid();
        let budget = p.spent(&file.budget, starts.beyond_demonstrations);
        policy::save(
            &ctx.output("policy"),
            ctx.stage(),
            &file.spec,
            &refined,
            budget,
        )?;
        write_curve(&ctx.output("curves"), ctx.stage(), &progress.curve)?;
        write_rollouts(ctx, &ckpt, (total, p.preview_rollouts), meta)
    }
}

/// The starting policy's real episodes (`real_rollouts`) as steps for its updates, scored by
/// their recorded success (and a built-in task's progress rule); `None` when there are none.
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
        if p.dynamics == Dynamics::RealOnly {
            return Err(failed(format!(
                "{}: dynamics: real_only learns from real episodes of `{}` (a fold of it); \
                 the data has none",
                data.display(),
                file.name
            )));
        }
        if p.real_rollouts {
            ctx.log(format!(
                "no real episodes of `{}` in the data: imagined rollouts only",
                file.name
            ));
        }
        return Ok(None);
    };
    // A Gymnasium environment's episodes carry its own success flags; a progress reward needs
    // a built-in task's potential on their recorded state.
    let shaping = match TaskKind::named(&first.task) {
        Some(task) => Some((task, p.progress_reward)),
        None if p.progress_reward == 0.0 => None,
        None => {
            return Err(failed(format!(
                "{}: progress_reward scores real steps by a built-in task's progress rule; \
                 `{}` is not one (progress_reward: 0 learns from its recorded success alone)",
                data.display(),
                first.task
            )));
        }
    };
    let behaviour = model.clone().valid();
    let real = Recorded::new(own, shaping, &behaviour, &file.spec, base)
        .map_err(|e| failed(format!("{}: {e}", data.display())))?;
    ctx.log(format!(
        "{} real episodes of `{}` ({:.1}% succeeded) join every update",
        real.episodes(),
        file.name,
        100.0 * real.success_rate()
    ));
    Ok(Some(real))
}

/// A refinement under way: the learner, where its rollouts run, the real episodes every update
/// reuses.
struct Refinement<'a> {
    p: &'a RefineParams,
    learner: Learner,
    env: Rollouts<'a>,
    real: Option<Recorded>,
    settings: IterationSettings,
    starts: &'a Starts,
    /// The base device and its autodiff twin.
    devices: (&'a Device, &'a Device),
    audit_limit: u32,
    steps_per_iteration: u64,
}

impl Refinement<'_> {
    /// Iteration `it` (from 0): rollouts and an update, or an update on the real episodes
    /// alone (`dynamics: real_only`), and its row of the learning curve.
    fn iteration(&mut self, it: usize, ctx: &StageContext<'_>) -> Result<CurveRow, StageError> {
        let (p, (base, autodiff)) = (self.p, self.devices);
        let mut rng = Pcg64::seed_from_u64(crate::seed::mix(
            ctx.seed(),
            crate::seed::TRAIN,
            it as u64 ^ 0x5245_0000_0000,
        ));
        let progress_bar = ctx.progress();
        let mut settings = self.settings.clone();
        settings.update.train_policy = it >= p.critic_warmup;
        let report = match (self.env.as_vec_env(), &self.real, settings.algorithm) {
            (None, Some(real), Algorithm::Ppo { gamma, lambda }) => {
                let report = update_on_recorded(
                    &mut self.learner,
                    real,
                    (gamma, lambda),
                    &settings.update,
                    &mut rng,
                    (base, autodiff),
                );
                progress_bar.inc(self.steps_per_iteration);
                report
            }
            (Some(vec_env), ..) => {
                iterate(
                    &mut self.learner,
                    vec_env,
                    &settings,
                    self.real.as_ref(),
                    &mut rng,
                    base,
                    autodiff,
                    &mut || progress_bar.inc(1),
                )
                .1
            }
            _ => return Err(failed("dynamics: real_only needs algorithm: ppo")),
        };
        if let Some(failure) = self.env.failure() {
            return Err(failure.into());
        }
        let mut row = CurveRow::from_report(it + 1, &report);
        row.halted_rate = self.env.halted_share();
        if p.audit {
            let rate = self
                .env
                .replayed_rate(self.starts.meta.image_width, self.audit_limit)
                .map_err(|e| failed(format!("audit: {}: {e}", self.starts.data.display())))?;
            row.replayed_success_rate = Some(rate);
        }
        ctx.log(format!("{row:?}"));
        if !row.policy_loss.is_finite() {
            return Err(failed(format!(
                "the policy loss diverged at iteration {}",
                it + 1
            )));
        }
        Ok(row)
    }
}

/// The world model and its judge (`dynamics: world_model`), with the halt's members.
fn load_frozen(
    p: &RefineParams,
    ctx: &StageContext<'_>,
    starts: &Starts,
    base: &Device,
) -> Result<Frozen, StageError> {
    let task = starts.episodes.first().map(|e| e.task.as_str());
    let judge = JudgeSettings {
        judge: p.judge,
        task: task.and_then(TaskKind::named),
        task_source: &format!("{} holds {task:?}", starts.data.display()),
        size: starts.meta.image_width as usize,
        progress_reward: p.progress_reward,
        disagreement_penalty: p.disagreement_penalty,
    };
    Frozen::load(ctx, &judge, p.halt.as_ref(), base)
}

/// The imagined environment over the data's starts.
fn imagined<'a>(
    frozen: &'a Frozen,
    p: &RefineParams,
    meta: &DatasetMeta,
    episodes: &[Episode],
    base: &Device,
) -> Result<Rollouts<'a>, StageError> {
    let judge = frozen
        .judge
        .judge(p.disagreement_penalty, p.judge_tolerance);
    let models = Models {
        world_model: &frozen.world_model,
        spec: &frozen.spec,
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
        progress: frozen.progress,
        halt: frozen.halt.as_ref().map(|(members, disagreement)| Halt {
            members,
            disagreement: *disagreement,
            penalty: p.halt.as_ref().map_or(0.0, |h| h.penalty),
        }),
    };
    let starts = starts(&frozen.spec, episodes, p.keyframes);
    Ok(Rollouts::Imagined(ImaginedEnv::new(
        models,
        starts,
        base.clone(),
    )?))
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
