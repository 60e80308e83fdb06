//! `train_reward`: a frame success classifier (World4RL's reward model), trained with
//! class-balanced BCE on the success labels of `data` and reported on the held-out episodes of
//! `heldout`: accuracy, precision, recall (at p = 0.5) and ROC AUC.
//!
//! Inputs: `data`, `heldout` (dataset directories or files). Outputs: `model/` (`reward.bpk`,
//! `spec.json`, `metrics.json`).

use burn::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::failed;
use crate::data::inspect::table_path;
use crate::data::trajectory::TrajectoryReader;
use crate::model::metrics::auc;
use crate::model::reward::{self, RewardModel, RewardSpec};
use crate::pipeline::{Ports, Stage, StageContext, StageError};

pub const WEIGHTS: &str = "reward.bpk";
pub const SPEC: &str = "spec.json";
pub const METRICS: &str = "metrics.json";

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TrainRewardParams {
    #[serde(default = "channels")]
    pub channels: usize,
    #[serde(default = "steps")]
    pub steps: usize,
    #[serde(default = "batch")]
    pub batch_size: usize,
    #[serde(default = "lr")]
    pub lr: f64,
}

fn channels() -> usize {
    16
}
fn steps() -> usize {
    2000
}
fn batch() -> usize {
    32
}
fn lr() -> f64 {
    1e-3
}

#[derive(Debug, Serialize, Deserialize)]
pub struct RewardMetrics {
    pub heldout_frames: usize,
    pub heldout_positives: usize,
    pub accuracy: f64,
    pub precision: f64,
    pub recall: f64,
    pub auc: f64,
}

pub struct TrainRewardStage;

/// Loads a trained reward model from its artifact directory.
pub fn load(dir: &std::path::Path, device: &Device) -> Result<(RewardSpec, RewardModel), String> {
    let spec: RewardSpec = crate::data::read_json(&dir.join(SPEC))?;
    let model = RewardModel::new(&spec, device)
        .try_load_file(dir.join(WEIGHTS))
        .map_err(|e| format!("{}: {e:?}", dir.join(WEIGHTS).display()))?;
    Ok((spec, model))
}

/// P(success) for many frames, in batches.
pub fn score(
    model: &RewardModel,
    spec: &RewardSpec,
    frames: &[&[u8]],
    device: &Device,
) -> Vec<f32> {
    frames
        .chunks(256)
        .flat_map(|chunk| model.probability(reward::frames_tensor(chunk, spec.image_size, device)))
        .collect()
}

impl Stage for TrainRewardStage {
    type Params = TrainRewardParams;
    const KIND: &'static str = "train_reward";
    const VERSION: u32 = 1;
    const ABOUT: &'static str = "train the frame success classifier (reward model)";

    fn ports(&self, p: &TrainRewardParams) -> Result<Ports, String> {
        if p.channels == 0 || p.steps == 0 || p.batch_size < 2 {
            return Err("channels and steps must be at least 1, batch_size at least 2".into());
        }
        Ok(Ports {
            inputs: vec!["data".into(), "heldout".into()],
            extra_inputs: false,
            outputs: vec!["model".into()],
        })
    }

    fn run(&self, p: &TrainRewardParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let _exclusive = crate::model::exclusive();
        let (meta, train) =
            TrajectoryReader::read_all(&table_path(ctx.input("data")?)).map_err(failed)?;
        let (_, heldout) =
            TrajectoryReader::read_all(&table_path(ctx.input("heldout")?)).map_err(failed)?;
        let spec = RewardSpec {
            image_size: meta.image_width as usize,
            channels: p.channels,
        };
        let device = crate::model::default_device();
        let data = reward::labelled_frames(&train);
        ctx.log(format!(
            "{} training frames, {} of them successes",
            data.len(),
            data.iter().filter(|d| d.1).count()
        ));
        ctx.progress().set_total(p.steps as u64);
        let progress = ctx.progress();
        let how = reward::RewardTraining {
            steps: p.steps,
            batch_size: p.batch_size,
            lr: p.lr,
            seed: ctx.seed(),
        };
        let model = reward::train(
            &spec,
            &data,
            how,
            &device.clone().autodiff(),
            &mut |_, _| progress.inc(1),
        )
        .map_err(failed)?;
        let model = model.valid();

        let test = reward::labelled_frames(&heldout);
        let frames: Vec<&[u8]> = test.iter().map(|d| d.0).collect();
        let labels: Vec<bool> = test.iter().map(|d| d.1).collect();
        let scores = score(&model, &spec, &frames, &device);
        let predicted: Vec<bool> = scores.iter().map(|&s| s > 0.5).collect();
        let tp = predicted
            .iter()
            .zip(&labels)
            .filter(|(p, l)| **p && **l)
            .count() as f64;
        let fp = predicted
            .iter()
            .zip(&labels)
            .filter(|(p, l)| **p && !**l)
            .count() as f64;
        let fn_ = predicted
            .iter()
            .zip(&labels)
            .filter(|(p, l)| !**p && **l)
            .count() as f64;
        let correct = predicted
            .iter()
            .zip(&labels)
            .filter(|(p, l)| p == l)
            .count() as f64;
        let metrics = RewardMetrics {
            heldout_frames: labels.len(),
            heldout_positives: labels.iter().filter(|l| **l).count(),
            accuracy: correct / labels.len().max(1) as f64,
            precision: tp / (tp + fp).max(1.0),
            recall: tp / (tp + fn_).max(1.0),
            auc: auc(&scores, &labels),
        };
        ctx.log(format!("held-out: {metrics:?}"));

        let dir = ctx.output("model");
        std::fs::create_dir_all(&dir).map_err(|e| StageError::io(dir.display().to_string(), e))?;
        model
            .save_file(dir.join(WEIGHTS))
            .map_err(|e| failed(format!("{e:?}")))?;
        std::fs::write(
            dir.join(SPEC),
            serde_json::to_vec_pretty(&spec).map_err(failed)?,
        )
        .map_err(|e| StageError::io(SPEC, e))?;
        std::fs::write(
            dir.join(METRICS),
            serde_json::to_vec_pretty(&metrics).map_err(failed)?,
        )
        .map_err(|e| StageError::io(METRICS, e))?;
        Ok(())
    }
}
