//! What stage kinds write: a dataset output (`collect`, `fold`, `ingest`), a learning curve
//! (`refine`, `online_ppo`), a loss curve (`train_world_model`, `pretrain_policy`) and a
//! learner's kept rollouts (`refine`). A kind file uses these and the `Stage` trait, never
//! another kind's file.

use serde::{Deserialize, Serialize};

use crate::data::dataset::Dataset;
use crate::data::trajectory::{DatasetMeta, Episode, ImageEncoding, TrajectoryWriter};
use crate::data::{ingest, mcap};
use crate::pipeline::{StageContext, StageError};
use crate::sim::World;
use crate::viz;

/// The dataset description of an environment.
pub fn dataset_meta(
    world: &World,
    encoding: ImageEncoding,
) -> Result<DatasetMeta, crate::sim::gym::GymError> {
    let spec = world.spec()?;
    Ok(DatasetMeta {
        version: 1,
        image_height: world.image_size(),
        image_width: world.image_size(),
        image_encoding: encoding,
        fps: spec.fps,
        state_names: spec.state_names,
        action_names: spec.action_names,
        action_low: spec.action_low,
        action_high: spec.action_high,
        tasks: vec![spec.task],
    })
}

/// Writes `data/trajectories.parquet` and `preview/episodes.rrd` (of `preview`), logging
/// each behaviour's success.
pub fn write_dataset(
    ctx: &StageContext<'_>,
    meta: &DatasetMeta,
    episodes: Vec<Episode>,
    preview: Vec<Episode>,
) -> Result<(), StageError> {
    let data_dir = ctx.output("data");
    std::fs::create_dir_all(&data_dir)
        .map_err(|e| StageError::io(data_dir.display().to_string(), e))?;
    let mut writer = TrajectoryWriter::create(
        &data_dir.join(crate::data::trajectory::TRAJECTORIES),
        meta.clone(),
    )?;
    let mut by_policy: std::collections::BTreeMap<String, (u32, u32)> = Default::default();
    for e in &episodes {
        let entry = by_policy.entry(e.policy.clone()).or_default();
        entry.0 += 1;
        entry.1 += u32::from(e.success);
    }
    for e in episodes {
        writer.write(e)?;
    }
    let rows = writer.finish()?;
    for (name, (n, ok)) in &by_policy {
        ctx.log(format!("{name}: {ok}/{n} episodes succeeded"));
    }
    ctx.log(format!("{rows} rows written"));

    let preview_dir = ctx.output("preview");
    std::fs::create_dir_all(&preview_dir)
        .map_err(|e| StageError::io(preview_dir.display().to_string(), e))?;
    viz::save_episodes(
        &preview_dir.join("episodes.rrd"),
        ctx.stage(),
        meta,
        &[(String::new(), preview)],
        viz::Camera::Real,
    )?;
    Ok(())
}

/// One row of the learning curve.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CurveRow {
    pub iteration: usize,
    /// Of the iteration's rollouts: imagined ones for `refine`, real ones for `online_ppo`.
    #[serde(with = "crate::store::exact::f64")]
    pub success_rate: f64,
    #[serde(with = "crate::store::exact::f64")]
    pub mean_return: f64,
    #[serde(with = "crate::store::exact::f64")]
    pub mean_length: f64,
    pub samples: usize,
    #[serde(with = "crate::store::exact::f64")]
    pub policy_loss: f64,
    #[serde(with = "crate::store::exact::f64")]
    pub value_loss: f64,
    #[serde(with = "crate::store::exact::f64")]
    pub entropy: f64,
    #[serde(with = "crate::store::exact::f64")]
    pub clip_fraction: f64,
    /// Mean KL(policy || starting policy) over the update.
    #[serde(default, with = "crate::store::exact::f64")]
    pub kl: f64,
    /// `refine`'s `audit`: the share of the iteration's imagined action sequences that
    /// succeed when replayed in the simulator.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replayed_success_rate: Option<f64>,
    /// `refine`'s `halt`: the share of the iteration's imagined rollouts the world-model
    /// ensemble halted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub halted_rate: Option<f64>,
}

/// A training loss per step as `dir/file` (Parquet columns `step`, `loss`) and
/// `dir/training.rrd` (Rerun scalars at `entity`).
pub fn write_loss_curve(
    dir: &std::path::Path,
    stage: &str,
    file: &str,
    entity: &str,
    losses: &[f64],
) -> Result<(), StageError> {
    std::fs::create_dir_all(dir).map_err(|e| StageError::io(dir.display().to_string(), e))?;
    let steps: Vec<f64> = (1..=losses.len()).map(|s| s as f64).collect();
    crate::data::scalars::write_columns(
        &dir.join(file),
        &[("step", steps), ("loss", losses.to_vec())],
    )?;
    crate::viz::save_curve(&dir.join("training.rrd"), stage, entity, losses)?;
    Ok(())
}

/// The learning curve as Parquet columns and Rerun scalars.
pub fn write_curve(
    dir: &std::path::Path,
    stage: &str,
    curve: &[CurveRow],
) -> Result<(), StageError> {
    std::fs::create_dir_all(dir).map_err(|e| StageError::io(dir.display().to_string(), e))?;
    let col = |f: &dyn Fn(&CurveRow) -> f64| curve.iter().map(f).collect::<Vec<f64>>();
    let mut columns = vec![
        ("iteration", col(&|r| r.iteration as f64)),
        ("success_rate", col(&|r| r.success_rate)),
        ("mean_return", col(&|r| r.mean_return)),
        ("mean_length", col(&|r| r.mean_length)),
        ("samples", col(&|r| r.samples as f64)),
        ("policy_loss", col(&|r| r.policy_loss)),
        ("value_loss", col(&|r| r.value_loss)),
        ("entropy", col(&|r| r.entropy)),
        ("clip_fraction", col(&|r| r.clip_fraction)),
        ("kl", col(&|r| r.kl)),
    ];
    if curve.iter().any(|r| r.replayed_success_rate.is_some()) {
        columns.push((
            "replayed_success_rate",
            col(&|r| r.replayed_success_rate.unwrap_or(f64::NAN)),
        ));
    }
    if curve.iter().any(|r| r.halted_rate.is_some()) {
        columns.push(("halted_rate", col(&|r| r.halted_rate.unwrap_or(f64::NAN))));
    }
    crate::data::scalars::write_columns(&dir.join("learning.parquet"), &columns)?;
    let series: Vec<(String, Vec<f64>)> = columns[1..]
        .iter()
        .map(|(name, values)| (format!("rl/{name}"), values.clone()))
        .collect();
    Ok(crate::viz::save_curves(
        &dir.join("learning.rrd"),
        stage,
        &series,
    )?)
}

impl CurveRow {
    /// Iteration `iteration`'s row (1-based) from its report.
    pub fn from_report(iteration: usize, report: &crate::rl::IterationReport) -> CurveRow {
        CurveRow {
            iteration,
            success_rate: report.success_rate,
            mean_return: report.mean_return,
            mean_length: report.mean_length,
            samples: report.samples,
            policy_loss: report.update.policy_loss,
            value_loss: report.update.value_loss,
            entropy: report.update.entropy,
            clip_fraction: report.update.clip_fraction,
            kl: report.update.kl,
            replayed_success_rate: None,
            halted_rate: None,
        }
    }
}

/// The name of iteration `done`'s kept rollouts: their episodes' policy and their files'.
pub fn iteration_name(done: usize) -> String {
    format!("iteration_{done:04}")
}

/// Keeps one iteration's rollouts, named [`iteration_name`], in the checkpoint folder (`NAME.parquet`),
/// for [`write_rollouts`]: a resumed run still writes them.
pub fn keep_rollouts(
    ckpt: &crate::store::Checkpoints,
    meta: &DatasetMeta,
    name: &str,
    episodes: Vec<Episode>,
) -> Result<(), StageError> {
    let table = Dataset {
        meta: meta.clone(),
        episodes,
        alignment: None,
    };
    ckpt.save_with(&format!("{name}.parquet"), |path| {
        ingest::save(table, path).map(drop)
    })??;
    Ok(())
}

/// The `rollouts` output: the rollouts [`keep_rollouts`] kept of iterations 1 to `iterations`
/// as Parquet and MCAP, and the first `preview` of each in one Rerun recording.
pub fn write_rollouts(
    ctx: &StageContext<'_>,
    ckpt: &crate::store::Checkpoints,
    (iterations, preview_count): (usize, usize),
    meta: &DatasetMeta,
) -> Result<(), StageError> {
    let rollouts = ctx.output("rollouts");
    std::fs::create_dir_all(&rollouts)
        .map_err(|e| StageError::io(rollouts.display().to_string(), e))?;
    let mut preview: Vec<(String, Vec<Episode>)> = Vec::new();
    for done in 1..=iterations {
        let name = iteration_name(done);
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
        kept.truncate(preview_count);
        preview.push((format!("iteration/{done}"), kept));
    }
    viz::save_episodes(
        &rollouts.join("rollouts.rrd"),
        ctx.stage(),
        meta,
        &preview,
        viz::Camera::Imagined,
    )?;
    Ok(())
}
