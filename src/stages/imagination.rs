//! What imagination runs on, as `refine` and `evaluate` load it: the frozen world model (input
//! `world_model`), the judge of its frames (`judge: model | state | pixels`, from input
//! `reward`) with refine's progress reward in the units that judge reads, and a halt's other
//! ensemble members. A shared helper, not a kind.

use burn::prelude::Device;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{failed, state_head};
use crate::model::reward::{self, ProgressScale};
use crate::model::world_model::{self, WorldModel, WorldModelSpec};
use crate::pipeline::{Invalid, StageContext, StageError};
use crate::rl::imagined::{JudgeName, Judges, ProgressReward};
use crate::sim::TaskKind;

/// What a stage asks of its judge.
pub(crate) struct JudgeSettings<'a> {
    pub judge: JudgeName,
    /// The built-in task the frames show, whose rules `state` and `pixels` read.
    pub task: Option<TaskKind>,
    /// Where that task was named, for errors (`"DATA holds \"push\""`).
    pub task_source: &'a str,
    /// The frames' size, which the reward model must read.
    pub size: usize,
    /// refine's `progress_reward` (0: none).
    pub progress_reward: f32,
    /// refine's `disagreement_penalty` (the state judge's; it needs two members or more).
    pub disagreement_penalty: f32,
}

/// The judge `s.judge` names and its progress reward: the reward model (input `reward`,
/// checked against the frame size) for `model` and `state`, the built-in task for `state`
/// and `pixels`. The classifier's judge is the first member alone: the others are not read.
pub(crate) fn load_judge(
    ctx: &StageContext<'_>,
    s: &JudgeSettings<'_>,
    base: &Device,
) -> Result<(Judges, Option<ProgressReward>), StageError> {
    let raw_units = (s.progress_reward != 0.0).then_some(ProgressReward {
        weight: s.progress_reward,
        scale: ProgressScale::UNIT,
    });
    if s.judge == JudgeName::Pixels {
        let task = s
            .task
            .filter(|t| matches!(t, TaskKind::Push | TaskKind::PushDisc))
            .ok_or_else(|| {
                failed(format!(
                    "judge: pixels reads only the built-in push tasks' frames; {}",
                    s.task_source
                ))
            })?;
        return Ok((Judges::Pixels(task), raw_units));
    }
    let dir = ctx.input("reward")?;
    let (spec, mut members) = if s.judge == JudgeName::Model {
        let (spec, model) = reward::load(dir, base)?;
        (spec, vec![model])
    } else {
        reward::load_members(dir, base)?
    };
    if spec.image_size != s.size {
        return Err(failed(format!(
            "image sizes differ: reward model {}, frames {}",
            spec.image_size, s.size
        )));
    }
    if s.judge == JudgeName::Model {
        let progress = match (s.progress_reward, spec.progress) {
            (0.0, _) => None,
            (weight, Some(scale)) => Some(ProgressReward { weight, scale }),
            (_, None) => {
                return Err(failed(format!(
                    "progress_reward needs a reward model with a progress head \
                     (train_reward's `progress: true`); {} has none",
                    dir.display()
                )));
            }
        };
        return Ok((Judges::Model(Box::new(members.swap_remove(0))), progress));
    }
    if s.disagreement_penalty != 0.0 && members.len() < 2 {
        return Err(failed(format!(
            "disagreement_penalty needs a reward model of two or more members \
             (train_reward's `members`); {} has one",
            dir.display()
        )));
    }
    let scales = state_head(spec.state, dir)?;
    let task = s
        .task
        .filter(|t| {
            let state = vec![0.0; scales.len()];
            t.solved(&state).is_some() && t.progress(&state).is_some()
        })
        .ok_or_else(|| {
            failed(format!(
                "judge: state needs a built-in task with a success rule on its state (push, \
                 push_disc, pusht) and a state head as long as its state; {} and the head \
                 reads {} values",
                s.task_source,
                scales.len()
            ))
        })?;
    Ok((Judges::State(members, scales, task), raw_units))
}

/// The world model, its judge and a halt's members, loaded once.
pub(crate) struct Frozen {
    pub spec: WorldModelSpec,
    pub world_model: WorldModel,
    pub judge: Judges,
    pub progress: Option<ProgressReward>,
    /// The halt's other ensemble members and its threshold in the task's units.
    pub halt: Option<(Vec<(WorldModelSpec, WorldModel)>, f32)>,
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
    #[serde(default = "one")]
    pub penalty: f32,
}

impl HaltParams {
    /// The extra input ports, `world_model_2` to `world_model_N`.
    pub fn inputs(&self) -> Vec<String> {
        (2..=self.members)
            .map(|k| format!("world_model_{k}"))
            .collect()
    }

    /// Refuses a halt that cannot apply, naming its key; `state_judge_in_imagination`: the
    /// stage judges imagined frames by the state judge.
    pub fn check(&self, state_judge_in_imagination: bool) -> Result<(), Invalid> {
        if self.members < 2 {
            return Err(Invalid::at(
                "halt.members",
                format!(
                    "halt.members counts the world models, `world_model` included: at least \
                     2, not {}",
                    self.members
                ),
            ));
        }
        if !(self.disagreement.is_finite() && self.disagreement > 0.0) {
            return Err(Invalid::at(
                "halt.disagreement",
                format!(
                    "halt.disagreement is a positive fraction of the task's success distance, \
                     not {}",
                    self.disagreement
                ),
            ));
        }
        if !(self.penalty.is_finite() && self.penalty >= 0.0) {
            return Err(Invalid::at(
                "halt.penalty",
                format!(
                    "halt.penalty is a finite reward taken away, at least 0, not {}",
                    self.penalty
                ),
            ));
        }
        if !state_judge_in_imagination {
            return Err(Invalid::at(
                "halt",
                "halt compares the goal distance the state judge reads from each world model's \
                 frame: it needs judge: state and the world model's dynamics",
            ));
        }
        Ok(())
    }
}

fn one() -> f32 {
    1.0
}

impl Frozen {
    /// The world model (refused unless it reads `judge.size` frames), the judge, and the
    /// halt's members where one is asked for (it needs the state judge's task).
    pub(crate) fn load(
        ctx: &StageContext<'_>,
        judge: &JudgeSettings<'_>,
        halt: Option<&HaltParams>,
        base: &Device,
    ) -> Result<Frozen, StageError> {
        let (spec, world_model) = world_model::load(ctx.input("world_model")?, base)?;
        if spec.image_size != judge.size {
            return Err(failed(format!(
                "image sizes differ: world model {}, data {}",
                spec.image_size, judge.size
            )));
        }
        let (judge, progress) = load_judge(ctx, judge, base)?;
        let halt = match (halt, &judge) {
            (Some(halt), Judges::State(_, _, task)) => {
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
}

/// The halt's ensemble members, which must read the same inputs as `driver`, and its
/// threshold in the task's distance units.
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
            let (spec, model) = world_model::load(dir, base)?;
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
