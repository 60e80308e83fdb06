//! `collect`: runs behaviour policies in the ground-truth simulator and writes their episodes
//! as a trajectory table (World4RL's recipe: expert, Gaussian-noisy expert and random
//! episodes). With a `policy` input (a policy artifact), it also runs that policy, which is how
//! the evaluate and fold stages gather rollouts of a refined policy.
//!
//! Inputs: `policy` (optional). Outputs: `data/` (`trajectories.parquet`), `preview/`
//! (`episodes.rrd`, the first episodes in Rerun).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::artifacts::{dataset_meta, write_dataset};
use crate::data::trajectory::ImageEncoding;
use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};
use crate::sim::policy::{Policy, Scripted};
use crate::sim::rollout::{EpisodeJob, run_world_episodes};
use crate::sim::{Split, TaskSpec, World, episode_seed};

/// A group of episodes of one scripted behaviour.
#[derive(Clone, Debug, Deserialize, Serialize, JsonSchema)]
#[serde(tag = "policy", rename_all = "lowercase", deny_unknown_fields)]
pub enum Behaviour {
    Expert {
        episodes: u32,
    },
    /// Expert plus Gaussian noise of `std` x the half-range of each action dimension.
    Noisy {
        episodes: u32,
        std: f32,
    },
    Random {
        episodes: u32,
    },
    /// Expert plus one constant offset per episode of `std` x the half-range of each action
    /// dimension: pushes off the block's centre line that turn, graze or miss it.
    Drift {
        episodes: u32,
        std: f32,
    },
}

impl Behaviour {
    fn split(&self) -> (Scripted, u32) {
        match *self {
            Behaviour::Expert { episodes } => (Scripted::Expert, episodes),
            Behaviour::Noisy { episodes, std } => (Scripted::Noisy { std }, episodes),
            Behaviour::Random { episodes } => (Scripted::Random, episodes),
            Behaviour::Drift { episodes, std } => (Scripted::Drift { std }, episodes),
        }
    }
}

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CollectParams {
    /// A built-in task (`push_disc`) or a Gymnasium environment (`{gym: ID, kwargs: {...},
    /// expert: module:Class, ...}`).
    pub task: TaskSpec,
    /// Frame size in pixels (square).
    #[serde(default = "default_image_size")]
    pub image_size: u32,
    /// Episode length limit (default: 50 for reach/push and Gymnasium tasks, 300 for pusht).
    #[serde(default)]
    pub max_steps: Option<u32>,
    /// Scripted episodes, e.g. `[{policy: expert, episodes: 50}, {policy: noisy, std: 0.3,
    /// episodes: 150}, {policy: random, episodes: 30}]`.
    #[serde(default)]
    pub behaviours: Vec<Behaviour>,
    /// Episodes of the policy wired as input `policy`.
    #[serde(default)]
    pub policy_episodes: u32,
    /// Sample a learned `policy`'s actions instead of acting with its mean.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub explore: bool,
    #[serde(default = "default_encoding")]
    pub image_encoding: ImageEncoding,
    /// Which seed split episodes come from: `train` for data, `validation` for held-out data
    /// that choices are made on (`test` is for reported figures: `evaluate`).
    #[serde(default = "default_split")]
    pub split: Split,
    /// Offset into the split's episode seeds (so two collections can use disjoint seeds).
    #[serde(default)]
    pub first_episode: u64,
    /// How many episodes go into the Rerun preview.
    #[serde(default = "default_preview")]
    pub preview_episodes: usize,
}

fn default_image_size() -> u32 {
    32
}
/// PNG: faster to write and read than raw frames here (see schemas/trajectory.md).
fn default_encoding() -> ImageEncoding {
    ImageEncoding::Png
}
fn default_split() -> Split {
    Split::Train
}
fn default_preview() -> usize {
    4
}

impl CollectParams {
    pub fn world(&self) -> World {
        self.task.world(self.image_size, self.max_steps)
    }
}

pub struct CollectStage;

impl Stage for CollectStage {
    type Params = CollectParams;
    const KIND: &'static str = "collect";
    const VERSION: u32 = 2;
    const ABOUT: &'static str = "run behaviour policies in the simulator; write a trajectory table";

    /// `task`'s revision: its scripted expert can be a behaviour here, and its rules judge.
    fn revision(&self, p: &CollectParams) -> Option<u32> {
        p.task.revision()
    }

    /// A Gymnasium task's packages and their versions.
    fn environment(&self, p: &CollectParams) -> Result<Option<serde_json::Value>, String> {
        p.task.environment()
    }

    fn check(&self, p: &CollectParams) -> Result<(), Invalid> {
        if !(8..=256).contains(&p.image_size) {
            return Err(Invalid::at(
                "image_size",
                format!("image_size {} is outside 8..=256", p.image_size),
            ));
        }
        let total: u64 = p
            .behaviours
            .iter()
            .map(|b| u64::from(b.split().1))
            .sum::<u64>()
            + u64::from(p.policy_episodes);
        if total == 0 {
            return Err("no episodes: give `behaviours` or `policy_episodes`".into());
        }
        if let TaskSpec::Gym(task) = &p.task {
            let scripted = p
                .behaviours
                .iter()
                .any(|b| !matches!(b, Behaviour::Random { .. }));
            if scripted && task.expert.is_none() {
                return Err(format!(
                    "behaviours other than `random` need the task's scripted expert: \
                     give `task.expert: module:Class` for `{}`",
                    task.gym
                )
                .into());
            }
        }
        for (i, b) in p.behaviours.iter().enumerate() {
            let (name, std) = match b {
                Behaviour::Noisy { std, .. } => ("noisy", std),
                Behaviour::Drift { std, .. } => ("drift", std),
                _ => continue,
            };
            if !(std.is_finite() && *std >= 0.0) {
                return Err(Invalid::at(
                    &format!("behaviours.{i}.std"),
                    format!("{name}: std must be a number >= 0, not {std}"),
                ));
            }
        }
        Ok(())
    }

    fn ports(&self, p: &CollectParams) -> Ports {
        Ports {
            inputs: if p.policy_episodes > 0 {
                vec!["policy".into()]
            } else {
                vec![]
            },
            optional: vec![],
            extra_inputs: false,
            outputs: vec!["data".into(), "preview".into()],
        }
    }

    fn run(&self, p: &CollectParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let world = p.world();
        let mut policies: Vec<(Box<dyn Policy>, u32)> = p
            .behaviours
            .iter()
            .map(|b| {
                let (scripted, n) = b.split();
                (Box::new(scripted) as Box<dyn Policy>, n)
            })
            .collect();
        // A learned policy computes with burn: hold the model lock like any model stage.
        let _exclusive = (p.policy_episodes > 0
            && crate::rl::policy::is_learned(ctx.input("policy")?))
        .then(crate::model::exclusive);
        if p.policy_episodes > 0 {
            let loaded = crate::rl::policy::load_any(ctx.input("policy")?, !p.explore)?;
            policies.push((loaded, p.policy_episodes));
        }
        let mut jobs = Vec::new();
        for (policy, n) in &policies {
            for _ in 0..*n {
                let i = jobs.len() as u64;
                jobs.push(EpisodeJob {
                    policy: policy.as_ref(),
                    seed: episode_seed(ctx.seed(), p.split, p.first_episode + i),
                    index: i as i64,
                });
            }
        }
        ctx.progress().set_total(jobs.len() as u64);
        let progress = ctx.progress();
        let mark = (crate::store::WRITER_ENV, ctx.writer_token());
        let episodes = run_world_episodes(&world, &jobs, &|| progress.inc(1), Some(mark))?;
        let meta = dataset_meta(&world, p.image_encoding)?;
        let preview = episodes.iter().take(p.preview_episodes).cloned().collect();
        write_dataset(ctx, &meta, episodes, preview)
    }
}

#[cfg(test)]
mod tests {
    /// A task's revision is in its collections' fingerprints: PushT's (the push planner, then
    /// its rules on the state) and push's (the pusher kept inside the walls) apart.
    #[test]
    fn a_revised_task_joins_the_fingerprint_of_its_task_only() {
        let registry = super::super::builtin();
        let collect = registry.get("collect").unwrap();
        let params = |task: &str| {
            collect
                .prepare(serde_json::json!({"task": task, "behaviours": [{"policy": "expert", "episodes": 1}]}))
                .unwrap()
                .params
        };
        assert_eq!(params("pusht")["revision"], 3);
        assert_eq!(params("push_disc")["revision"], 2);
        assert_eq!(params("reach")["revision"], 2);
        // Not a parameter a pipeline may set.
        let set = collect.prepare(serde_json::json!({"task": "push", "revision": 2}));
        assert!(set.is_err());
    }
}
