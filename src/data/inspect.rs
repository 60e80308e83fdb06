//! `flywheel inspect`: a summary of a trajectory table with polars (episodes, frames, success
//! per behaviour policy, action statistics). polars' names (`DataType`, `Schema`, ...) clash
//! with arrow's, so polars stays inside this module.

use std::path::Path;

use polars::prelude::*;

use super::locate::find_table;
use super::trajectory::{DataError, TrajectoryReader, col};

pub struct Summary {
    pub episodes: u32,
    pub transitions: u32,
    pub per_policy: DataFrame,
    pub actions: DataFrame,
}

pub fn summarize(path: &Path) -> Result<Summary, DataError> {
    let file = find_table(path)?;
    // Opening with our reader first gives a clear error for a file that is not a dataset.
    let reader = TrajectoryReader::open(&file)?;
    let meta = reader.meta().clone();
    drop(reader);
    let pl_err = |e: PolarsError| DataError::Invalid {
        path: file.clone(),
        message: e.to_string(),
    };
    let name = file.to_string_lossy().into_owned();
    let lf = LazyFrame::scan_parquet(PlRefPath::from(name.as_str()), ScanArgsParquet::default())
        .map_err(pl_err)?
        .select([
            col(col::EPISODE_INDEX),
            col(col::POLICY),
            col(col::SUCCESS),
            col(col::TERMINAL),
            col(col::ACTION),
        ])
        .filter(col(col::TERMINAL).not());
    let episodes = lf
        .clone()
        .group_by([col(col::POLICY), col(col::EPISODE_INDEX)])
        .agg([
            col(col::SUCCESS).any(false).alias("success"),
            len().alias("steps"),
        ]);
    let per_policy = episodes
        .clone()
        .group_by([col(col::POLICY)])
        .agg([
            len().alias("episodes"),
            col("steps").sum().alias("transitions"),
            col("success")
                .cast(DataType::Float64)
                .mean()
                .alias("success_rate"),
            col("steps")
                .cast(DataType::Float64)
                .mean()
                .alias("mean_length"),
        ])
        .sort([col::POLICY], SortMultipleOptions::default())
        .collect()
        .map_err(pl_err)?;
    let mut stats = Vec::new();
    for (i, name) in meta.action_names.iter().enumerate() {
        let a = col(col::ACTION).arr().get(lit(i as i64), false);
        stats.push(a.clone().mean().alias(format!("{name}.mean")));
        stats.push(a.clone().std(1).alias(format!("{name}.std")));
        stats.push(a.clone().min().alias(format!("{name}.min")));
        stats.push(a.max().alias(format!("{name}.max")));
    }
    let actions = lf.select(stats).collect().map_err(pl_err)?;
    let episodes_n = per_policy
        .column("episodes")
        .map_err(pl_err)?
        .sum_reduce()
        .map_err(pl_err)?;
    let transitions_n = per_policy
        .column("transitions")
        .map_err(pl_err)?
        .sum_reduce()
        .map_err(pl_err)?;
    let as_u32 = |s: Scalar| s.value().extract::<u32>().unwrap_or(0);
    Ok(Summary {
        episodes: as_u32(episodes_n),
        transitions: as_u32(transitions_n),
        per_policy,
        actions,
    })
}

impl Summary {
    /// The summary as JSON: `{"episodes", "transitions", "policies": [{"policy", "episodes",
    /// "transitions", "success_rate", "mean_length"}], "actions": {"NAME.mean": ..., ...}}`.
    pub fn to_json(&self) -> serde_json::Value {
        let mut actions = rows(&self.actions);
        serde_json::json!({
            "episodes": self.episodes,
            "transitions": self.transitions,
            "policies": rows(&self.per_policy),
            "actions": if actions.is_empty() { serde_json::Value::Null } else { actions.swap_remove(0) },
        })
    }
}

/// A frame's rows as JSON objects: strings as strings, numbers as numbers, the rest null.
fn rows(frame: &DataFrame) -> Vec<serde_json::Value> {
    (0..frame.height())
        .map(|i| {
            let row = frame
                .columns()
                .iter()
                .map(|c| {
                    let value = match c.get(i) {
                        Ok(AnyValue::String(s)) => serde_json::Value::from(s),
                        Ok(AnyValue::StringOwned(s)) => serde_json::Value::from(s.as_str()),
                        Ok(v) if v.dtype().is_integer() => v
                            .extract::<i64>()
                            .map_or(serde_json::Value::Null, serde_json::Value::from),
                        Ok(v) => v
                            .extract::<f64>()
                            .filter(|x| x.is_finite())
                            .map_or(serde_json::Value::Null, serde_json::Value::from),
                        Err(_) => serde_json::Value::Null,
                    };
                    (c.name().to_string(), value)
                })
                .collect();
            serde_json::Value::Object(row)
        })
        .collect()
}
