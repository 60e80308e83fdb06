//! `online_ppo`: the equal-budget baseline (WoVR's protocol). PPO from the same starting
//! policy, but in the ground-truth simulator, allowed exactly as many real episodes as the
//! policy it is compared with used beyond the demonstrations both start from: wire that
//! policy as `budget` (its `policy.json` carries the count), or give `episodes`. A trajectory
//! table as `budget` allows its episodes that are not the starting policy's demonstrations.
//!
//! With `progress_reward`, `ppo.kl_coef` and `reuse` set as `refine`'s are, it learns the
//! way refine does (the same dense reward, the same KL weight to its starting policy, each
//! real episode in as many updates as a folded one joins there): the matched baseline, whose
//! rollouts differ from refine's only in where they come from.
//!
//! Inputs: `policy` (the starting policy), `budget` (a policy or a trajectory table; unless
//! `episodes` is set). Outputs: `policy/`, `curves/` (`learning.parquet`, `learning.rrd`).

use std::num::NonZeroUsize;

use burn::prelude::*;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::artifacts::{CurveRow, write_curve};
use super::failed;
use super::ppo_params::PpoParams;
use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};
use crate::rl::env::{RolloutShape, collect};
use crate::rl::gym_env::GymVecEnv;
use crate::rl::policy;
use crate::rl::ppo::Learner;
use crate::rl::recorded::Recorded;
use crate::rl::rollouts::Rollouts;
use crate::rl::sim_env::SimVecEnv;
use crate::rl::{Algorithm, IterationSettings, iterate, update_on_recorded};
use crate::sim::{TaskSpec, World};
use crate::viz::report::Chart;

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct OnlinePpoParams {
    /// A built-in task or a Gymnasium environment (as `collect`'s `task`).
    pub task: TaskSpec,
    #[serde(default = "image_size")]
    pub image_size: u32,
    #[serde(default)]
    pub max_steps: Option<u32>,
    /// Real episodes allowed; unset: the episode count of input `budget`.
    #[serde(default)]
    pub episodes: Option<std::num::NonZeroU64>,
    /// Episodes per PPO iteration.
    #[serde(default = "starts")]
    pub starts: NonZeroUsize,
    /// PPO's update, as `refine`'s (an unset `clip_high` is `clip_low` here).
    #[serde(default)]
    pub ppo: PpoParams,
    /// Training-split seeds start here (past the data's and fold's).
    #[serde(default = "seed_offset")]
    pub seed_offset: u64,
    /// Weight of the dense progress reward (the change of the task's progress potential each
    /// step), as `refine`'s `progress_reward`; built-in tasks only. 0: success only.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub progress_reward: f32,
    /// PPO updates per batch of real episodes, each on that batch alone with the clipped
    /// ratio to the policy that played it (refine's `real_rollouts` reuse: a folded episode
    /// joins each of the round's `iterations` updates); built-in tasks only. 1: one update
    /// per batch, on-policy.
    #[serde(default = "super::one", skip_serializing_if = "super::is_one")]
    pub reuse: NonZeroUsize,
}

fn image_size() -> u32 {
    32
}
/// Small batches made the update too noisy to improve BC at all (see `ppo_params::lr`).
fn starts() -> NonZeroUsize {
    super::count(64)
}
fn seed_offset() -> u64 {
    2_000_000
}

/// What `flywheel report` draws from an artifact of this kind.
pub const CHARTS: &[Chart] = &[Chart::Curve {
    figure: "online_success",
    title: "online PPO: success of the iteration's real rollouts",
    file: "curves/learning.parquet",
    x: "iteration",
    y: "success_rate",
    y_range: Some((0.0, 1.0)),
    log_panels: false,
}];

pub struct OnlinePpoStage;

impl Stage for OnlinePpoStage {
    type Params = OnlinePpoParams;
    const KIND: &'static str = "online_ppo";
    const VERSION: u32 = 5;
    const ABOUT: &'static str =
        "baseline: PPO in the ground-truth simulator on the flywheel's real-episode budget";

    /// `task`'s revision: its episodes are played here.
    fn revision(&self, p: &OnlinePpoParams) -> Option<u32> {
        p.task.revision()
    }

    /// A Gymnasium task's packages and their versions.
    fn environment(&self, p: &OnlinePpoParams) -> Result<Option<serde_json::Value>, String> {
        p.task.environment()
    }

    fn check(&self, p: &OnlinePpoParams) -> Result<(), Invalid> {
        p.ppo.check()?;
        if !p.progress_reward.is_finite() {
            return Err(Invalid::at(
                "progress_reward",
                "progress_reward must be a finite number",
            ));
        }
        if (p.reuse.get() > 1 || p.progress_reward != 0.0) && p.task.builtin().is_none() {
            return Err(format!(
                "reuse and progress_reward score real episodes by a built-in task's rules; {} \
                 is a Gymnasium environment",
                p.task.name()
            )
            .into());
        }
        Ok(())
    }

    fn ports(&self, p: &OnlinePpoParams) -> Ports {
        Ports {
            inputs: if p.episodes.is_some() {
                vec!["policy".into()]
            } else {
                vec!["policy".into(), "budget".into()]
            },
            optional: vec![],
            extra_inputs: false,
            outputs: vec!["policy".into(), "curves".into()],
        }
    }

    fn run(&self, p: &OnlinePpoParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let _exclusive = crate::model::exclusive();
        let base = crate::model::default_device();
        let autodiff = base.clone().autodiff();
        let (file, model) = policy::load(ctx.input("policy")?, &autodiff)?;
        let budget = real_budget(p, ctx, &file)?;
        let world = p.task.world(p.image_size, p.max_steps);
        let max_steps = world.max_steps();
        let mut learner = Learner::new(file.spec.clone(), model).anchored(&base);
        let mut env = real_rollouts(p, ctx, &world)?;
        let mut curve = Vec::new();
        ctx.log(format!("budget: {budget} real episodes"));
        ctx.progress().set_total(budget);
        while env.real_episodes() < budget {
            let starts = (p.starts.get() as u64).min(budget - env.real_episodes()) as usize;
            let settings = IterationSettings {
                algorithm: Algorithm::Ppo {
                    gamma: p.ppo.gamma,
                    lambda: p.ppo.lambda,
                },
                starts,
                horizon: max_steps as usize,
                update: p.ppo.update(p.ppo.clip_low, p.ppo.value_coef, true),
            };
            let it = curve.len();
            let mut rng = Pcg64::seed_from_u64(crate::seed::mix(
                ctx.seed(),
                crate::seed::TRAIN,
                it as u64 ^ 0x4F50_0000_0000,
            ));
            let report = match env.as_vec_env() {
                Some(vec_env) if p.reuse.get() == 1 => {
                    iterate(
                        &mut learner,
                        vec_env,
                        &settings,
                        None,
                        &mut rng,
                        &base,
                        &autodiff,
                        &mut || {},
                    )
                    .1
                }
                _ => reused(
                    &mut learner,
                    &mut env,
                    p,
                    &settings,
                    &mut rng,
                    (&base, &autodiff),
                )?,
            };
            if let Some(failure) = env.failure() {
                return Err(failure.into());
            }
            let row = CurveRow::from_report(it + 1, &report);
            ctx.log(format!("{row:?}"));
            curve.push(row);
            ctx.progress().set_position(env.real_episodes());
        }
        let spent = policy::Budget {
            demonstrations: file.budget.demonstrations.clone(),
            real_episodes: file.budget.real_episodes + env.real_episodes(),
        };
        policy::save(
            &ctx.output("policy"),
            ctx.stage(),
            &file.spec,
            &learner.model().clone().valid(),
            spent,
        )?;
        write_curve(&ctx.output("curves"), ctx.stage(), &curve)
    }
}

/// How many real episodes the baseline may spend: `episodes`, or what the `budget` input
/// spent (a policy artifact's count, or a table's episodes beyond the demonstrations).
fn real_budget(
    p: &OnlinePpoParams,
    ctx: &StageContext<'_>,
    file: &policy::PolicyFile,
) -> Result<u64, StageError> {
    let budget = match p.episodes {
        Some(n) => n.get(),
        None => {
            let input = ctx.input("budget")?;
            if input.join(crate::sim::policy::POLICY_FILE).is_file() {
                policy::read_file(input)?.budget.real_episodes
            } else {
                let table = crate::data::trajectory::table_path(input);
                crate::data::trajectory::TrajectoryReader::episode_policies(&table)?
                    .iter()
                    .filter(|policy| !file.budget.demonstrations.contains(policy))
                    .count() as u64
            }
        }
    };
    if budget == 0 {
        return Err(failed(
            "the budget is 0 real episodes: nothing to learn from (give `episodes`)",
        ));
    }
    Ok(budget)
}

/// The real episodes' environment: the built-in simulator on fresh seeds, or the Gymnasium
/// environment's workers.
fn real_rollouts(
    p: &OnlinePpoParams,
    ctx: &StageContext<'_>,
    world: &World,
) -> Result<Rollouts<'static>, StageError> {
    Ok(match world {
        World::Builtin(config) => Rollouts::Simulated(
            SimVecEnv::new(*config, ctx.seed(), p.seed_offset)
                .with_progress(p.progress_reward)
                .map_err(|e| failed(e.to_string()))?,
        ),
        World::Gym {
            task, image_size, ..
        } => Rollouts::Gym(GymVecEnv::new(
            task,
            *image_size,
            world.max_steps(),
            (ctx.seed(), p.seed_offset),
            rayon::current_num_threads(),
            Some((crate::store::WRITER_ENV, ctx.writer_token())),
        )?),
    })
}

/// One batch of real episodes played by the learner's policy, then `reuse` updates on it;
/// the report is the batch's with the last update's losses.
fn reused(
    learner: &mut Learner,
    env: &mut Rollouts<'_>,
    p: &OnlinePpoParams,
    settings: &IterationSettings,
    rng: &mut Pcg64,
    (base, autodiff): (&Device, &Device),
) -> Result<crate::rl::IterationReport, StageError> {
    let (Rollouts::Simulated(sim), Some(task), Algorithm::Ppo { gamma, lambda }) =
        (env, p.task.builtin(), settings.algorithm)
    else {
        return Err(failed("reuse needs a built-in task and PPO"));
    };
    let acting = learner.model().clone().valid();
    let shape = RolloutShape {
        starts: settings.starts,
        group: 1,
        horizon: settings.horizon,
    };
    collect(sim, &acting, &learner.spec, shape, rng, base, &mut || {});
    let batch = Recorded::new(
        &sim.recorded("online", 0),
        Some((task, p.progress_reward)),
        &acting,
        &learner.spec,
        base,
    )
    .map_err(|e| failed(e.to_string()))?;
    let mut report = crate::rl::IterationReport::default();
    for _ in 0..p.reuse.get() {
        report = update_on_recorded(
            learner,
            &batch,
            (gamma, lambda),
            &settings.update,
            rng,
            (base, autodiff),
        );
    }
    Ok(report)
}
