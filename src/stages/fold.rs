//! `fold`: closes the loop (WoVR's policy-aligned co-evolution). Runs a policy in the
//! ground-truth simulator and appends its episodes to the dataset, so the next round's world
//! model is fine-tuned on what the refined policy actually does.
//!
//! Inputs: `data` (the dataset so far), `policy`. Outputs: `data/` (the old episodes, then the
//! new ones), `preview/` (the new episodes in Rerun).
//!
//! Seeds: training-split episodes from `seed_offset + (episodes already in data)`, so rounds
//! never replay each other's or the original collection's seeds.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::failed;
use crate::data::trajectory::TrajectoryReader;
use crate::data::trajectory::table_path;
use crate::pipeline::{Ports, Stage, StageContext, StageError};
use crate::sim::rollout::{EpisodeJob, run_world_episodes};
use crate::sim::{Split, TaskSpec, episode_seed};

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FoldParams {
    /// A built-in task or a Gymnasium environment (as `collect`'s `task`).
    pub task: TaskSpec,
    #[serde(default = "image_size")]
    pub image_size: u32,
    #[serde(default)]
    pub max_steps: Option<u32>,
    /// New real episodes of the policy.
    pub episodes: std::num::NonZeroU32,
    /// Sample the policy's actions (diverse data) instead of acting with its mean.
    #[serde(default = "yes")]
    pub explore: bool,
    #[serde(default = "seed_offset")]
    pub seed_offset: u64,
    #[serde(default = "preview")]
    pub preview_episodes: usize,
}

fn image_size() -> u32 {
    32
}
fn yes() -> bool {
    true
}
fn seed_offset() -> u64 {
    1_000_000
}
fn preview() -> usize {
    4
}

pub struct FoldStage;

impl Stage for FoldStage {
    type Params = FoldParams;
    const KIND: &'static str = "fold";
    const VERSION: u32 = 2;
    const ABOUT: &'static str = "collect a policy's real episodes and append them to the dataset";

    /// `task`'s revision: its scripted expert can be a behaviour here, and its rules judge.
    fn revision(&self, p: &FoldParams) -> Option<u32> {
        p.task.revision()
    }

    /// A Gymnasium task's packages and their versions.
    fn environment(&self, p: &FoldParams) -> Result<Option<serde_json::Value>, String> {
        p.task.environment()
    }

    fn ports(&self, _: &FoldParams) -> Ports {
        Ports {
            inputs: vec!["data".into(), "policy".into()],
            optional: vec![],
            extra_inputs: false,
            outputs: vec!["data".into(), "preview".into()],
        }
    }

    fn run(&self, p: &FoldParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let world = p.task.world(p.image_size, p.max_steps);
        let data = table_path(ctx.input("data")?);
        let (meta, mut episodes) = TrajectoryReader::read_all(&data)?;
        let expected = super::artifacts::dataset_meta(&world, meta.image_encoding)?;
        if meta.image_width != expected.image_width
            || meta.action_names != expected.action_names
            || meta.state_names != expected.state_names
        {
            return Err(failed(format!(
                "{}: the dataset ({} px, actions {:?}) does not match task {} at {} px",
                data.display(),
                meta.image_width,
                meta.action_names,
                p.task.name(),
                p.image_size
            )));
        }
        let _exclusive =
            crate::rl::policy::is_learned(ctx.input("policy")?).then(crate::model::exclusive);
        let policy = crate::rl::policy::load_any(ctx.input("policy")?, !p.explore)?;
        let first_index = episodes.iter().map(|e| e.index + 1).max().unwrap_or(0);
        let first_seed = p.seed_offset + episodes.len() as u64;
        let jobs: Vec<EpisodeJob<'_>> = (0..u64::from(p.episodes.get()))
            .map(|i| EpisodeJob {
                policy: policy.as_ref(),
                seed: episode_seed(ctx.seed(), Split::Train, first_seed + i),
                index: first_index + i as i64,
            })
            .collect();
        ctx.progress().set_total(jobs.len() as u64);
        let progress = ctx.progress();
        let mark = (crate::store::WRITER_ENV, ctx.writer_token());
        let new = run_world_episodes(&world, &jobs, &|| progress.inc(1), Some(mark))?;
        let solved = new.iter().filter(|e| e.success).count();
        ctx.log(format!(
            "{}: {solved}/{} new episodes succeeded; dataset grows from {} to {} episodes",
            policy.name(),
            new.len(),
            episodes.len(),
            episodes.len() + new.len()
        ));
        let preview = new.iter().take(p.preview_episodes).cloned().collect();
        episodes.extend(new);
        super::artifacts::write_dataset(ctx, &meta, episodes, preview)
    }
}
