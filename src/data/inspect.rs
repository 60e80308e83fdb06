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
    // Polars' eager API: its lazy engine would double the build's critical path
    // (benches/README.md, Build).
    let handle = std::fs::File::open(&file).map_err(DataError::io(&file))?;
    let columns = [
        col::EPISODE_INDEX,
        col::POLICY,
        col::SUCCESS,
        col::TERMINAL,
        col::ACTION,
    ];
    let table = ParquetReader::new(handle)
        .with_columns(Some(columns.map(str::to_owned).to_vec()))
        .finish()
        .map_err(pl_err)?;
    let terminal = table
        .column(col::TERMINAL)
        .and_then(Column::bool)
        .map_err(pl_err)?;
    let transitions = table.filter(&!terminal).map_err(pl_err)?;
    let episodes = transitions
        .group_by_stable([col::POLICY, col::EPISODE_INDEX])
        .and_then(|groups| groups.apply(|episode| per_episode(&episode)))
        .map_err(pl_err)?;
    let per_policy = episodes
        .group_by_stable([col::POLICY])
        .and_then(|groups| groups.apply(|policy| per_policy(&policy)))
        .and_then(|frame| frame.sort([col::POLICY], SortMultipleOptions::default()))
        .map_err(pl_err)?;
    let actions = action_stats(&transitions, &meta.action_names).map_err(pl_err)?;
    let total = |name: &str| -> Result<Scalar, DataError> {
        per_policy
            .column(name)
            .and_then(Column::sum_reduce)
            .map_err(pl_err)
    };
    let (episodes_n, transitions_n) = (total("episodes")?, total("transitions")?);
    let as_u32 = |s: Scalar| s.value().extract::<u32>().unwrap_or(0);
    Ok(Summary {
        episodes: as_u32(episodes_n),
        transitions: as_u32(transitions_n),
        per_policy,
        actions,
    })
}

/// One episode's row: its policy, whether it succeeded, its transitions.
fn per_episode(episode: &DataFrame) -> PolarsResult<DataFrame> {
    let policy = episode.column(col::POLICY)?.str()?.get(0).unwrap_or("");
    let success = episode.column(col::SUCCESS)?.bool()?.any();
    df!(
        col::POLICY => [policy],
        "success" => [success],
        "steps" => [episode.height() as u32],
    )
}

/// One policy's row: its episodes, transitions, success rate and mean episode length.
fn per_policy(episodes: &DataFrame) -> PolarsResult<DataFrame> {
    let policy = episodes.column(col::POLICY)?.str()?.get(0).unwrap_or("");
    let n = episodes.height().max(1) as f64;
    let steps = episodes.column("steps")?.u32()?.sum().unwrap_or(0);
    let succeeded = episodes.column("success")?.bool()?.sum().unwrap_or(0);
    df!(
        col::POLICY => [policy],
        "episodes" => [episodes.height() as u32],
        "transitions" => [steps],
        "success_rate" => [f64::from(succeeded) / n],
        "mean_length" => [f64::from(steps) / n],
    )
}

/// Each action field's mean, standard deviation, min and max over the transitions, as one row
/// (`NAME.mean`, `NAME.std`, ...).
fn action_stats(transitions: &DataFrame, names: &[String]) -> PolarsResult<DataFrame> {
    let values = transitions.column(col::ACTION)?.array()?.get_inner();
    let values = values.cast(&DataType::Float64)?;
    let mut stats = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let field = values.gather_every(names.len(), i)?;
        let min = field.min::<f64>()?;
        let max = field.max::<f64>()?;
        for (what, value) in [
            ("mean", field.mean()),
            ("std", field.std(1)),
            ("min", min),
            ("max", max),
        ] {
            stats.push(Column::new(format!("{name}.{what}").into(), [value]));
        }
    }
    DataFrame::new_infer_height(stats)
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
