//! `ingest`: reads recorded trajectories (LeRobot datasets, ROS 2 / Foxglove MCAP files, our
//! own tables) into one trajectory table, so real robot data enters the flywheel like
//! simulator data. Each source is an input (usually `file:PATH`) with a reading recipe of
//! the same name under `sources`.
//!
//! Inputs: one per `sources` entry. Outputs: `data/` (`trajectories.parquet`), `preview/`
//! (`episodes.rrd`, the first episodes in Rerun).

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::data::dataset::Options;
use crate::data::ingest::{self, Source};
use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct IngestParams {
    /// How to read each input, by input name, e.g. `{bag: {format: mcap, action_topic:
    /// /cmd_vel}, demos: {format: lerobot, image: observation.images.top}}`. Sources are
    /// merged in name order.
    pub sources: BTreeMap<String, Source>,
    /// Resize every frame to `[height, width]` (default: keep the recorded size).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_size: Option<[u32; 2]>,
    /// The `policy` column of the episodes (default: each source's format).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy: Option<String>,
    /// How many episodes go into the Rerun preview.
    #[serde(default = "default_preview")]
    pub preview_episodes: usize,
}

fn default_preview() -> usize {
    4
}

pub struct IngestStage;

impl Stage for IngestStage {
    type Params = IngestParams;
    const KIND: &'static str = "ingest";
    const VERSION: u32 = 1;
    const ABOUT: &'static str =
        "read LeRobot datasets, MCAP bags and trajectory tables into one table";

    fn check(&self, p: &IngestParams) -> Result<(), Invalid> {
        if p.sources.is_empty() {
            return Err(Invalid::at(
                "sources",
                "no `sources`: name at least one input and how to read it",
            ));
        }
        if let Some([h, w]) = p.image_size
            && !(8..=512).contains(&h.min(w))
        {
            return Err(Invalid::at(
                "image_size",
                format!("image_size [{h}, {w}] is outside 8..=512"),
            ));
        }
        Ok(())
    }

    fn ports(&self, p: &IngestParams) -> Ports {
        Ports {
            inputs: p.sources.keys().cloned().collect(),
            optional: vec![],
            extra_inputs: false,
            outputs: vec!["data".into(), "preview".into()],
        }
    }

    fn run(&self, p: &IngestParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let options = Options {
            image_size: p.image_size,
            policy: p.policy.clone(),
        };
        ctx.progress().set_total(p.sources.len() as u64);
        let mut parts = Vec::new();
        for (name, source) in &p.sources {
            let path = ctx.input(name)?.to_path_buf();
            let dataset = ingest::read(source, &path, &options)
                .map_err(|e| StageError::Failed(format!("input `{name}`: {e}")))?;
            ctx.log(format!(
                "{name} ({}): {} episodes, {}x{} frames, {} action dims",
                source.format(),
                dataset.episodes.len(),
                dataset.meta.image_height,
                dataset.meta.image_width,
                dataset.meta.action_names.len()
            ));
            if let Some(warning) = dataset.alignment.and_then(|a| a.gap_warning()) {
                ctx.log(format!("warning: {name}: {warning}"));
            }
            parts.push((name.clone(), dataset));
            ctx.progress().inc(1);
        }
        let merged = ingest::merge(parts)?;
        let preview = merged
            .episodes
            .iter()
            .take(p.preview_episodes)
            .cloned()
            .collect();
        super::artifacts::write_dataset(ctx, &merged.meta, merged.episodes, preview)
    }
}
