//! `evaluate`: runs policies in the ground-truth simulator on held-out seeds (the evaluation
//! split, never a training seed; every policy sees the same episodes) and compares them:
//! success rate with its Wilson 95% interval, mean return, mean length. With the frozen world
//! model and reward model wired in, it also plays each learned policy in imagination from the
//! held-out first frames, judged as `judge` says, so the report shows how much the world model
//! and the judge flatter it.
//!
//! Inputs: any number of policy artifacts, named as they should appear in the report; the
//! names `world_model`, `reward` and `starts` are reserved for the optional imagination check
//! (all three or none; `starts` is a trajectory table whose first frames start imagined
//! episodes). Outputs: `summary/` (`summary.json`, `summary.parquet`, `summary.md`,
//! `episodes.rrd` with a few episodes of each policy).

use std::collections::BTreeMap;
use std::num::{NonZeroU32, NonZeroUsize};
use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, RecordBatch, StringArray, UInt64Array};
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::failed;
use super::imagination::{Frozen, JudgeSettings};
use crate::data::trajectory::table_path;
use crate::data::trajectory::{DataError, Episode, TrajectoryReader};
use crate::model::edm::Sampler;
use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};
use crate::rl::env::{VecEnv, repeat_frames, step_chunk};
use crate::rl::imagined::{ImaginedEnv, JudgeName, Models, RewardMode, starts};
use crate::rl::planner::{Planner, PlannerSettings};
use crate::rl::policy;
use crate::rl::stats::{Z95, pearson, spearman, wilson};
use crate::sim::rollout::{EpisodeJob, run_world_episodes};
use crate::sim::{Split, TaskSpec, World, episode_seed};
use crate::viz::report::Chart;

const RESERVED: [&str; 3] = ["world_model", "reward", "starts"];

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EvaluateParams {
    /// A built-in task or a Gymnasium environment (as `collect`'s `task`): success is the
    /// environment's own.
    pub task: TaskSpec,
    #[serde(default = "image_size")]
    pub image_size: u32,
    #[serde(default)]
    pub max_steps: Option<u32>,
    /// Ground-truth episodes per policy.
    #[serde(default = "episodes")]
    pub episodes: NonZeroU32,
    /// Whose seeds: `test` (the default) for figures to report, `validation` for every choice
    /// made while tuning (ablations), so that no reported figure was looked at.
    #[serde(default = "test_split")]
    pub split: Split,
    /// Offset into the split's seeds.
    #[serde(default)]
    pub first_episode: u64,
    /// Imagined episodes per learned policy (when the world model is wired), from the
    /// `starts` table's first frames drawn at random (the same draws for every policy).
    #[serde(default = "imagined")]
    pub imagined_episodes: usize,
    #[serde(default = "one")]
    pub sampler_steps: NonZeroUsize,
    #[serde(default = "threshold")]
    pub threshold: f32,
    /// Ground-truth episodes per policy kept in the Rerun recording.
    #[serde(default = "preview")]
    pub preview_episodes: usize,
    /// Sample the learned policies' actions (their exploration noise, as refine's and
    /// online_ppo's rollouts do) instead of acting with the mean: what the learners optimise.
    /// Scripted policies are unchanged.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub explore: bool,
    /// What judges success in the imagination check and the planner's scores: the reward
    /// model's classifier (`model`), the task's rule on the state its state head reads
    /// (`state`, refine's `judge: state`), or the task's rule read from the pixels (`pixels`).
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub judge: JudgeName,
    /// Also evaluate imaginative planning (MPC in the world model) around one of the learned
    /// policies; needs the world model inputs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub planning: Option<PlanningParams>,
}

/// IMPLEMENT-style planning at evaluation time (see `rl::planner`).
#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlanningParams {
    /// The input name of the learned policy that proposes actions.
    pub policy: String,
    #[serde(default = "candidates")]
    pub candidates: NonZeroUsize,
    #[serde(default = "futures")]
    pub futures: NonZeroUsize,
    #[serde(default = "plan_horizon")]
    pub horizon: NonZeroUsize,
    #[serde(default = "plan_noise")]
    pub noise: f32,
    /// Ground-truth episodes (planning is costly; the first ones of the same held-out seeds).
    #[serde(default = "plan_episodes")]
    pub episodes: NonZeroU32,
}

fn candidates() -> NonZeroUsize {
    super::count(8)
}
fn futures() -> NonZeroUsize {
    super::count(2)
}
fn plan_horizon() -> NonZeroUsize {
    super::count(5)
}
fn plan_noise() -> f32 {
    0.3
}
fn plan_episodes() -> NonZeroU32 {
    NonZeroU32::new(50).expect("not 0")
}

fn image_size() -> u32 {
    32
}
fn test_split() -> Split {
    Split::Test
}
fn episodes() -> NonZeroU32 {
    NonZeroU32::new(200).expect("not 0")
}
/// Enough that each imagined rate's interval is narrow (+-6 points at worst) for the
/// agreement across policies to mean something.
fn imagined() -> usize {
    256
}
fn one() -> NonZeroUsize {
    super::count(1)
}
fn threshold() -> f32 {
    0.5
}
fn preview() -> usize {
    2
}

/// One policy's line of `summary.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PolicySummary {
    pub success_rate: f64,
    pub ci_low: f64,
    pub ci_high: f64,
    pub episodes: usize,
    pub successes: usize,
    pub mean_return: f64,
    pub mean_length: f64,
    /// Success in imagination from the same kind of start, as `judge` judges it; null for
    /// scripted policies or without a world model.
    pub imagined_success_rate: Option<f64>,
    /// Share of the same imagined episodes whose frames *show* success by the task's rule, read
    /// from the pixels ([`crate::sim::TaskKind::depicted_success`]; push only): the gap to
    /// `imagined_success_rate` is success the judge grants that the pictured outcome
    /// does not have.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imagined_depicted_rate: Option<f64>,
    /// Real episodes the policy's training used beyond the demonstrations it started from
    /// (WoVR's count; `policy.json`'s `budget`); null for scripted policies.
    pub real_episodes: Option<u64>,
    /// The behaviour name the policy artifact carries.
    pub policy: String,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct Summary {
    pub task: String,
    pub seed_split: String,
    pub policies: BTreeMap<String, PolicySummary>,
    /// How well success in imagination ranks the learned policies as the world does; null
    /// with fewer than three policies played in imagination.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub judge_agreement: Option<Agreement>,
}

/// The world model as a judge of policies (WorldEval's test): the correlation across
/// policies of imagined success with real success.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Agreement {
    /// Policies with both rates.
    pub policies: usize,
    /// Imagined episodes behind each policy's imagined rate.
    pub imagined_episodes: usize,
    /// Null where one side is the same for every policy.
    pub pearson: Option<f64>,
    pub spearman: Option<f64>,
}

impl Agreement {
    /// Over the policies that have an imagined rate; `None` with fewer than three.
    pub fn of(
        policies: &BTreeMap<String, PolicySummary>,
        imagined_episodes: usize,
    ) -> Option<Self> {
        let (real, imagined): (Vec<f64>, Vec<f64>) = policies
            .values()
            .filter_map(|s| Some((s.success_rate, s.imagined_success_rate?)))
            .unzip();
        (real.len() >= 3).then(|| Agreement {
            policies: real.len(),
            imagined_episodes,
            pearson: pearson(&imagined, &real),
            spearman: spearman(&imagined, &real),
        })
    }
}

/// What `flywheel report` draws from an artifact of this kind.
pub const CHARTS: &[Chart] = &[Chart::Success {
    summary: "summary/summary.json",
    table: "summary/summary.md",
}];

pub struct EvaluateStage;

impl Stage for EvaluateStage {
    type Params = EvaluateParams;
    const KIND: &'static str = "evaluate";
    const VERSION: u32 = 6;
    const ABOUT: &'static str =
        "success rates (Wilson 95%) of policies on held-out simulator seeds";

    /// `task`'s revision: its scripted expert can be a behaviour here, and its rules judge.
    fn revision(&self, p: &EvaluateParams) -> Option<u32> {
        p.task.revision()
    }

    /// A Gymnasium task's packages and their versions.
    fn environment(&self, p: &EvaluateParams) -> Result<Option<serde_json::Value>, String> {
        p.task.environment()
    }

    fn check(&self, p: &EvaluateParams) -> Result<(), Invalid> {
        if p.split == Split::Train {
            return Err(Invalid::at(
                "split",
                "split: `train` holds the seeds the data was collected with; evaluate on \
                 `validation` (choices) or `test` (reported figures)",
            ));
        }
        Ok(())
    }

    fn ports(&self, _: &EvaluateParams) -> Ports {
        Ports {
            inputs: vec![],
            optional: vec![],
            extra_inputs: true,
            outputs: vec!["summary".into()],
        }
    }

    fn run(&self, p: &EvaluateParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let _exclusive = crate::model::exclusive();
        let names: Vec<String> = ctx
            .inputs()
            .keys()
            .filter(|k| !RESERVED.contains(&k.as_str()))
            .cloned()
            .collect();
        if names.is_empty() {
            return Err(failed(
                "no policies to evaluate: wire at least one policy input",
            ));
        }
        let wired: Vec<&str> = RESERVED
            .iter()
            .copied()
            .filter(|r| ctx.inputs().contains_key(*r))
            .collect();
        if !wired.is_empty() && wired.len() != RESERVED.len() {
            return Err(failed(format!(
                "the imagination check needs all of {RESERVED:?}; only {wired:?} are wired"
            )));
        }
        let world = p.task.world(p.image_size, p.max_steps);
        let meta =
            super::artifacts::dataset_meta(&world, crate::data::trajectory::ImageEncoding::Png)?;
        let frozen = if wired.is_empty() {
            None
        } else {
            Some(Imagination::load(ctx, p, &crate::model::default_device())?)
        };
        let mut summary = Summary {
            task: p.task.name(),
            seed_split: p.split.name().into(),
            policies: BTreeMap::new(),
            judge_agreement: None,
        };
        let mut preview: Vec<(String, Vec<Episode>)> = Vec::new();
        let planned = p
            .planning
            .as_ref()
            .map_or(0, |plan| plan.episodes.min(p.episodes).get());
        ctx.progress()
            .set_total(u64::from(p.episodes.get()) * names.len() as u64 + u64::from(planned));
        for name in &names {
            let (line, episodes) = evaluate_policy(ctx, p, &world, frozen.as_ref(), name)?;
            summary.policies.insert(name.clone(), line);
            preview.push((
                format!("policy/{name}"),
                episodes.into_iter().take(p.preview_episodes).collect(),
            ));
        }
        // The learned policies only: the planner's line has no imagined rate.
        summary.judge_agreement = Agreement::of(&summary.policies, p.imagined_episodes);
        if let Some(plan) = &p.planning {
            let Some(frozen) = &frozen else {
                return Err(failed(
                    "planning needs the world_model, reward and starts inputs",
                ));
            };
            let name = format!("planner({})", plan.policy);
            let started = std::time::Instant::now();
            let episodes = run_planner(ctx, p, frozen, plan, &world, &name)?;
            log_cost(ctx, &name, started, &episodes);
            let mut line = summarize(&episodes, None, name.clone());
            line.real_episodes = real_episodes(ctx.input(&plan.policy)?)?;
            ctx.log(format!("{name}: {line:?}"));
            summary.policies.insert(name.clone(), line);
            preview.push((
                format!("policy/{name}"),
                episodes.into_iter().take(p.preview_episodes).collect(),
            ));
        }

        write_summary(ctx, &summary, &meta, &preview)
    }
}

/// One wired policy on the evaluation seeds (and in imagination, when the check is wired and
/// the policy is learned): its summary line and its episodes.
fn evaluate_policy(
    ctx: &StageContext<'_>,
    p: &EvaluateParams,
    world: &World,
    frozen: Option<&Imagination>,
    name: &str,
) -> Result<(PolicySummary, Vec<Episode>), StageError> {
    let path = ctx.input(name)?.to_path_buf();
    let loaded = policy::load_any(&path, !p.explore)?;
    let jobs: Vec<EpisodeJob<'_>> = (0..p.episodes.get())
        .map(|i| EpisodeJob {
            policy: loaded.as_ref(),
            seed: episode_seed(ctx.seed(), p.split, p.first_episode + u64::from(i)),
            index: i64::from(i),
        })
        .collect();
    let progress = ctx.progress();
    let started = std::time::Instant::now();
    let mark = (crate::store::WRITER_ENV, ctx.writer_token());
    let episodes = run_world_episodes(world, &jobs, &|| progress.inc(1), Some(mark))?;
    log_cost(ctx, name, started, &episodes);
    let imagined = match frozen {
        Some(frozen) if policy::is_learned(&path) => {
            Some(imagined_success(ctx, p, frozen, &path, world)?)
        }
        _ => None,
    };
    let mut line = summarize(&episodes, imagined, loaded.name());
    line.real_episodes = real_episodes(&path)?;
    ctx.log(format!("{name}: {line:?}"));
    Ok((line, episodes))
}

/// `summary/`: the summary as JSON, Parquet and Markdown, and the previewed episodes as a
/// Rerun recording.
fn write_summary(
    ctx: &StageContext<'_>,
    summary: &Summary,
    meta: &crate::data::trajectory::DatasetMeta,
    preview: &[(String, Vec<Episode>)],
) -> Result<(), StageError> {
    let dir = ctx.output("summary");
    std::fs::create_dir_all(&dir).map_err(|e| StageError::io(dir.display().to_string(), e))?;
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_vec_pretty(summary)?,
    )
    .map_err(|e| StageError::io("summary.json", e))?;
    write_parquet(&dir.join("summary.parquet"), summary)?;
    std::fs::write(dir.join("summary.md"), markdown(summary))
        .map_err(|e| StageError::io("summary.md", e))?;
    crate::viz::save_episodes(
        &dir.join("episodes.rrd"),
        ctx.stage(),
        meta,
        preview,
        crate::viz::Camera::Real,
    )?;
    Ok(())
}

/// The frozen models of the imagination check and the planner, loaded once per stage run.
struct Imagination {
    frozen: Frozen,
    /// Held-out first frames to start imagined episodes from.
    starts: Vec<crate::rl::imagined::Start>,
    action_low: Vec<f32>,
    action_high: Vec<f32>,
}

impl Imagination {
    fn load(
        ctx: &StageContext<'_>,
        p: &EvaluateParams,
        base: &burn::prelude::Device,
    ) -> Result<Imagination, StageError> {
        let (meta, episodes) = TrajectoryReader::read_all(&table_path(ctx.input("starts")?))?;
        let judge = JudgeSettings {
            judge: p.judge,
            task: p.task.builtin(),
            task_source: &format!("the task is {}", p.task.name()),
            size: meta.image_width as usize,
            // Success is what evaluation counts: no shaping, no penalty.
            progress_reward: 0.0,
            disagreement_penalty: 0.0,
        };
        let frozen = Frozen::load(ctx, &judge, None, base)?;
        Ok(Imagination {
            starts: starts(&frozen.spec, &episodes, false),
            frozen,
            action_low: meta.action_low,
            action_high: meta.action_high,
        })
    }

    fn models(&self, p: &EvaluateParams, reward_mode: RewardMode) -> Models<'_> {
        Models {
            world_model: &self.frozen.world_model,
            spec: &self.frozen.spec,
            judge: self.frozen.judge.judge(0.0, 1.0),
            sampler: Sampler {
                steps: p.sampler_steps.get(),
                ..Sampler::default()
            },
            reward_mode,
            threshold: p.threshold,
            confirm: 1,
            action_low: self.action_low.clone(),
            action_high: self.action_high.clone(),
            time_limit: Some(p.max_steps.unwrap_or(p.task.default_max_steps()) as usize),
            // Success is what evaluation counts; shaping would not change it.
            progress: None,
            halt: None,
        }
    }
}

fn summarize(episodes: &[Episode], imagined: Option<Imagined>, policy: String) -> PolicySummary {
    let n = episodes.len();
    let successes = episodes.iter().filter(|e| e.success).count();
    let (ci_low, ci_high) = wilson(successes, n, Z95);
    let per = |f: &dyn Fn(&Episode) -> f64| episodes.iter().map(f).sum::<f64>() / n.max(1) as f64;
    PolicySummary {
        success_rate: successes as f64 / n.max(1) as f64,
        ci_low,
        ci_high,
        episodes: n,
        successes,
        mean_return: per(&|e| e.transitions().map(|f| f64::from(f.reward)).sum()),
        mean_length: per(&|e| e.transitions().count() as f64),
        imagined_success_rate: imagined.map(|i| i.success_rate),
        imagined_depicted_rate: imagined.and_then(|i| i.depicted_rate),
        real_episodes: None,
        policy,
    }
}

/// The real-episode count a learned policy's artifact carries.
fn real_episodes(path: &std::path::Path) -> Result<Option<u64>, StageError> {
    if !policy::is_learned(path) {
        return Ok(None);
    }
    let file = policy::read_file(path)?;
    Ok(Some(file.budget.real_episodes))
}

/// Logs a policy's wall-clock cost per real step. Kept out of the artifact, whose files
/// depend on the inputs alone, so two runs give the same bytes.
fn log_cost(ctx: &StageContext<'_>, name: &str, started: std::time::Instant, episodes: &[Episode]) {
    let steps: usize = episodes.iter().map(|e| e.transitions().count()).sum();
    ctx.log(format!(
        "{name}: {:.2} ms per real step",
        1000.0 * started.elapsed().as_secs_f64() / steps.max(1) as f64
    ));
}

/// Ground-truth episodes driven by the planner around `plan.policy`, on the first held-out
/// seeds.
fn run_planner(
    ctx: &StageContext<'_>,
    p: &EvaluateParams,
    frozen: &Imagination,
    plan: &PlanningParams,
    world: &World,
    name: &str,
) -> Result<Vec<Episode>, StageError> {
    let config = world.builtin().ok_or_else(|| {
        failed("planning runs in the built-in simulator only, not in a Gymnasium environment")
    })?;
    let base = crate::model::default_device();
    let (file, model) = policy::load(ctx.input(&plan.policy)?, &base).map_err(|e| {
        failed(format!(
            "planning.policy `{}` must be a learned policy: {e}",
            plan.policy
        ))
    })?;
    let models = frozen.models(p, RewardMode::Probability);
    let planner = Planner {
        models: &models,
        policy: &model,
        spec: &file.spec,
        settings: PlannerSettings {
            candidates: plan.candidates.get(),
            futures: plan.futures.get(),
            horizon: plan.horizon.get(),
            noise: plan.noise,
        },
        device: base.clone(),
    };
    let n = plan.episodes.min(p.episodes).get();
    Ok((0..n)
        .map(|i| {
            let seed = episode_seed(ctx.seed(), p.split, p.first_episode + u64::from(i));
            let episode = planner.run_episode(config, seed, i64::from(i), name);
            ctx.progress().inc(1);
            episode
        })
        .collect())
}

/// A learned policy's success in imagination.
#[derive(Clone, Copy)]
struct Imagined {
    /// As `judge` judges it.
    success_rate: f64,
    /// As the imagined frames show it, where the task can be read from pixels.
    depicted_rate: Option<f64>,
}

/// Success of a learned policy (acting with its mean) in imagination, from the first frames
/// of the `starts` table's episodes.
fn imagined_success(
    ctx: &StageContext<'_>,
    p: &EvaluateParams,
    frozen: &Imagination,
    policy_path: &std::path::Path,
    world: &World,
) -> Result<Imagined, StageError> {
    let base = crate::model::default_device();
    let (file, model) = policy::load(policy_path, &base)?;
    let mut env = ImaginedEnv::new(
        frozen.models(p, RewardMode::Success),
        frozen.starts.clone(),
        base.clone(),
    )?;
    let mut rng = Pcg64::seed_from_u64(crate::seed::mix(
        ctx.seed(),
        crate::seed::VALIDATION,
        0x494D,
    ));
    let first = env.reset(p.imagined_episodes, 1, &mut rng);
    let len = file.spec.frame_len();
    let mut obs = repeat_frames(&first, file.spec.frames.max(1), len);
    let mut solved = vec![false; p.imagined_episodes];
    let chunk = file.spec.chunk();
    for _ in 0..(world.max_steps() as usize).div_ceil(chunk) {
        let out = model.act_batch(&file.spec, &obs, &base);
        let (step, _) = step_chunk(&mut env, &out.mean, chunk, &mut obs, len, &mut rng);
        for (s, hit) in solved.iter_mut().zip(&step.success) {
            *s |= *hit;
        }
        if step.done.iter().all(|d| *d) {
            break;
        }
    }
    let share = |n: usize| n as f64 / solved.len().max(1) as f64;
    let size = world.image_size() as usize;
    // A frame whose objects cannot be found (drifted away) shows no success; a task with no
    // pixel reading has no rate.
    let (mut readable, mut shown) = (false, 0);
    for e in env.episodes("imagined", 0, 0) {
        let (Some((first, rest)), Some(task)) = (e.frames.split_first(), p.task.builtin()) else {
            continue;
        };
        let seen =
            task.episode_shows_success(&first.image, rest.iter().map(|f| f.image.as_slice()), size);
        readable |= seen.is_some();
        shown += usize::from(seen == Some(true));
    }
    Ok(Imagined {
        success_rate: share(solved.iter().filter(|s| **s).count()),
        depicted_rate: readable.then(|| share(shown)),
    })
}

fn write_parquet(path: &std::path::Path, summary: &Summary) -> Result<(), DataError> {
    let lines: Vec<(&String, &PolicySummary)> = summary.policies.iter().collect();
    // `None` only in the nullable imagined columns.
    let column = |f: &dyn Fn(&PolicySummary) -> Option<f64>| -> ArrayRef {
        Arc::new(Float64Array::from(
            lines.iter().map(|(_, s)| f(s)).collect::<Vec<_>>(),
        ))
    };
    let schema = Arc::new(Schema::new(vec![
        Field::new("policy", DataType::Utf8, false),
        Field::new("episodes", DataType::UInt64, false),
        Field::new("success_rate", DataType::Float64, false),
        Field::new("ci_low", DataType::Float64, false),
        Field::new("ci_high", DataType::Float64, false),
        Field::new("mean_return", DataType::Float64, false),
        Field::new("mean_length", DataType::Float64, false),
        Field::new("imagined_success_rate", DataType::Float64, true),
        Field::new("imagined_depicted_rate", DataType::Float64, true),
        Field::new("real_episodes", DataType::UInt64, true),
    ]));
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(
            lines.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(),
        )),
        Arc::new(UInt64Array::from(
            lines
                .iter()
                .map(|(_, s)| s.episodes as u64)
                .collect::<Vec<_>>(),
        )),
        column(&|s| Some(s.success_rate)),
        column(&|s| Some(s.ci_low)),
        column(&|s| Some(s.ci_high)),
        column(&|s| Some(s.mean_return)),
        column(&|s| Some(s.mean_length)),
        column(&|s| s.imagined_success_rate),
        column(&|s| s.imagined_depicted_rate),
        Arc::new(UInt64Array::from(
            lines
                .iter()
                .map(|(_, s)| s.real_episodes)
                .collect::<Vec<_>>(),
        )),
    ];
    let batch = RecordBatch::try_new(schema.clone(), columns).map_err(DataError::arrow(path))?;
    let file = std::fs::File::create(path).map_err(DataError::io(path))?;
    let mut writer = ArrowWriter::try_new(file, schema, None).map_err(DataError::parquet(path))?;
    writer.write(&batch).map_err(DataError::parquet(path))?;
    writer.close().map_err(DataError::parquet(path))?;
    Ok(())
}

/// The summary as a Markdown table, for people who are not at a viewer.
pub fn markdown(summary: &Summary) -> String {
    let mut out = format!(
        "# Evaluation on `{}` ({} seeds)\n\n| policy | success | 95% CI (Wilson) | episodes | real episodes used | mean return | mean length | success in imagination | shown in imagination |\n|---|---|---|---|---|---|---|---|---|\n",
        summary.task, summary.seed_split
    );
    for (name, s) in &summary.policies {
        let percent = |r: Option<f64>| r.map_or("-".to_owned(), |r| format!("{:.1}%", 100.0 * r));
        let imagined = percent(s.imagined_success_rate);
        let shown = percent(s.imagined_depicted_rate);
        let real = s.real_episodes.map_or("-".to_owned(), |n| n.to_string());
        out.push_str(&format!(
            "| {name} | {:.1}% | {:.1}-{:.1}% | {} | {real} | {:.2} | {:.1} | {imagined} | {shown} |\n",
            100.0 * s.success_rate,
            100.0 * s.ci_low,
            100.0 * s.ci_high,
            s.episodes,
            s.mean_return,
            s.mean_length,
        ));
    }
    if let Some(a) = &summary.judge_agreement {
        let r = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.2}"));
        out.push_str(&format!(
            "\nImagined against real success across {} policies ({} imagined episodes each): \
             Pearson {}, Spearman {}.\n",
            a.policies,
            a.imagined_episodes,
            r(a.pearson),
            r(a.spearman)
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(real: f64, imagined: Option<f64>) -> PolicySummary {
        PolicySummary {
            success_rate: real,
            ci_low: 0.0,
            ci_high: 1.0,
            episodes: 100,
            successes: (100.0 * real) as usize,
            mean_return: 0.0,
            mean_length: 0.0,
            imagined_success_rate: imagined,
            imagined_depicted_rate: None,
            real_episodes: None,
            policy: "p".into(),
        }
    }

    #[test]
    fn agreement_is_over_the_policies_played_in_imagination() {
        let mut policies: BTreeMap<String, PolicySummary> = [
            ("a", line(0.6, Some(0.7))),
            ("b", line(0.8, Some(0.9))),
            ("expert", line(1.0, None)),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect();
        assert_eq!(
            Agreement::of(&policies, 256),
            None,
            "two policies rank nothing"
        );
        policies.insert("c".into(), line(0.7, Some(0.95)));
        let a = Agreement::of(&policies, 256).expect("three policies");
        assert_eq!((a.policies, a.imagined_episodes), (3, 256));
        // Ranks: real a < c < b, imagined a < b < c: one swap in three.
        assert!((a.spearman.unwrap() - 0.5).abs() < 1e-12, "{a:?}");
        let summary = Summary {
            task: "push".into(),
            seed_split: "test".into(),
            policies,
            judge_agreement: Some(a),
        };
        assert!(
            markdown(&summary).contains("across 3 policies (256 imagined episodes each)"),
            "{}",
            markdown(&summary)
        );
    }
}
