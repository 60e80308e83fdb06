//! Writing a LeRobot v3.0 dataset: the data, episodes and tasks tables, `info.json` and
//! `stats.json` over exactly the rows LeRobot loads, and the terminal frames apart.

use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, StringArray,
    StructArray,
};
use arrow::datatypes::{DataType, Field};
use rayon::prelude::*;
use serde_json::{Value, json};

use super::{TERMINAL_FRAMES, invalid};
use crate::data::dataset::Dataset;
use crate::data::feature_stats;
use crate::data::scalars::{write_table, write_table_with};
use crate::data::trajectory::{DataError, Episode};

/// Writes a LeRobot v3.0 dataset directory at `out` (which must not exist): one data file
/// with a row per transition (the action taken; `next.done` on an episode's last), images as
/// PNG in `{bytes, path}` structs, the episodes (with each one's `stats/*`, which LeRobot's
/// editing tools aggregate) and tasks tables, `info.json` and `stats.json` over exactly those
/// rows, and the terminal frames apart ([`TERMINAL_FRAMES`]). The directory is built beside
/// `out` and renamed into place.
pub fn write(dataset: &Dataset, out: &Path) -> Result<(), DataError> {
    if out.exists() {
        return Err(invalid(out, "already exists; choose a new directory"));
    }
    let partial = out.with_extension("partial");
    if partial.exists() {
        std::fs::remove_dir_all(&partial).map_err(DataError::io(&partial))?;
    }
    write_into(dataset, &partial)?;
    std::fs::rename(&partial, out).map_err(DataError::io(out))
}

fn write_into(dataset: &Dataset, dir: &Path) -> Result<(), DataError> {
    let data_dir = dir.join("data/chunk-000");
    let episodes_dir = dir.join("meta/episodes/chunk-000");
    let ours = dir.join("meta/flywheel");
    for d in [&data_dir, &episodes_dir, &ours] {
        std::fs::create_dir_all(d).map_err(DataError::io(d))?;
    }
    let rows = |terminal: bool| -> Vec<(&Episode, usize)> {
        dataset
            .episodes
            .iter()
            .flat_map(|e| {
                e.frames
                    .iter()
                    .enumerate()
                    .filter(move |(_, f)| f.terminal == terminal)
                    .map(move |(i, _)| (e, i))
            })
            .collect()
    };
    write_frames(
        dataset,
        dir,
        &data_dir.join("file-000.parquet"),
        &rows(false),
    )?;
    write_frames(dataset, dir, &dir.join(TERMINAL_FRAMES), &rows(true))?;
    write_episodes(dataset, &episodes_dir.join("file-000.parquet"))?;
    write_tasks(&dataset.meta, &dir.join("meta/tasks.parquet"))?;
    write_info_and_stats(dataset, &dir.join("meta"))
}

/// A data file of `rows` (episode, frame): `data/chunk-000/file-000.parquet` with every
/// transition (one data file is fine at our dataset sizes; LeRobot splits at ~100 MB), or
/// [`TERMINAL_FRAMES`] with the terminal frames. Errors name the dataset `dir`.
/// LeRobot's image struct column: each frame as PNG `bytes` and the `path` it would have.
fn image_column(
    dir: &Path,
    rows: &[(&Episode, usize)],
    (width, height): (u32, u32),
) -> Result<StructArray, DataError> {
    let pngs: Vec<Vec<u8>> = rows
        .par_iter()
        .map(|(e, i)| crate::data::trajectory::encode_png(&e.frames[*i].image, width, height))
        .collect::<Result<_, _>>()
        .map_err(|e| invalid(dir, format!("cannot encode a frame: {e}")))?;
    let image_fields = vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ];
    StructArray::try_new(
        image_fields.into(),
        vec![
            Arc::new(BinaryArray::from_iter_values(pngs.iter())) as ArrayRef,
            Arc::new(StringArray::from(
                rows.iter()
                    .map(|(e, i)| format!("frame_{:06}_{i:06}.png", e.index))
                    .collect::<Vec<_>>(),
            )),
        ],
        None,
    )
    .map_err(DataError::arrow(dir))
}

fn write_frames(
    dataset: &Dataset,
    dir: &Path,
    file: &Path,
    rows: &[(&Episode, usize)],
) -> Result<(), DataError> {
    let meta = &dataset.meta;
    let (height, width) = (meta.image_height, meta.image_width);
    let task_index = |task: &str| meta.tasks.iter().position(|t| t == task).unwrap_or(0) as i64;
    let image = image_column(dir, rows, (width, height))?;
    let fixed = |values: Vec<f32>, len: usize| -> Result<ArrayRef, DataError> {
        FixedSizeListArray::try_new_with_length(
            Arc::new(Field::new_list_field(DataType::Float32, true)),
            len as i32,
            Arc::new(Float32Array::from(values)),
            None,
            rows.len(),
        )
        .map(|a| Arc::new(a) as ArrayRef)
        .map_err(DataError::arrow(dir))
    };
    let mut columns: Vec<(&str, ArrayRef)> = vec![("observation.image", Arc::new(image))];
    let (s, a) = (meta.state_names.len(), meta.action_names.len());
    if s > 0 {
        let states = rows
            .iter()
            .flat_map(|(e, i)| e.frames[*i].state.clone())
            .collect();
        columns.push(("observation.state", fixed(states, s)?));
    }
    let actions = rows
        .iter()
        .flat_map(|(e, i)| e.frames[*i].action.clone())
        .collect();
    columns.push(("action", fixed(actions, a)?));
    let timestamps: Vec<f32> = rows.iter().map(|(e, i)| *i as f32 / e.fps).collect();
    columns.extend([
        (
            "timestamp",
            Arc::new(Float32Array::from(timestamps)) as ArrayRef,
        ),
        (
            "frame_index",
            Arc::new(Int64Array::from_iter_values(
                rows.iter().map(|(_, i)| *i as i64),
            )),
        ),
        (
            "episode_index",
            Arc::new(Int64Array::from_iter_values(
                rows.iter().map(|(e, _)| e.index),
            )),
        ),
        (
            "index",
            Arc::new(Int64Array::from_iter_values(0..rows.len() as i64)),
        ),
        (
            "task_index",
            Arc::new(Int64Array::from_iter_values(
                rows.iter().map(|(e, _)| task_index(&e.task)),
            )),
        ),
        (
            "next.reward",
            Arc::new(Float32Array::from_iter_values(
                rows.iter().map(|(e, i)| e.frames[*i].reward),
            )),
        ),
        (
            "next.done",
            Arc::new(BooleanArray::from_iter(
                rows.iter().map(|(e, i)| Some(e.frames[*i].done)),
            )),
        ),
        (
            "next.success",
            Arc::new(BooleanArray::from_iter(
                rows.iter().map(|(e, i)| Some(e.frames[*i].success)),
            )),
        ),
    ]);
    write_table(file, columns, true)
}

/// `meta/episodes/chunk-000/file-000.parquet`: each episode's tasks, length, rows and
/// statistics (`stats/FEATURE/STAT`, as LeRobot's `save_episode` writes them: what its
/// `delete_episodes`, `split_dataset` and `merge_datasets` aggregate into a new `stats.json`).
fn write_episodes(dataset: &Dataset, file: &Path) -> Result<(), DataError> {
    let length = |e: &Episode| e.transitions().count() as i64;
    let mut from = 0i64;
    let mut bounds = Vec::new();
    for e in &dataset.episodes {
        bounds.push((from, from + length(e)));
        from += length(e);
    }
    let n = dataset.episodes.len();
    let zeros = || Arc::new(Int64Array::from(vec![0i64; n])) as ArrayRef;
    let mut tasks = arrow::array::ListBuilder::new(arrow::array::StringBuilder::new());
    for e in &dataset.episodes {
        tasks.values().append_value(&e.task);
        tasks.append(true);
    }
    let columns: Vec<(&str, ArrayRef)> = vec![
        (
            "episode_index",
            Arc::new(Int64Array::from_iter_values(
                dataset.episodes.iter().map(|e| e.index),
            )),
        ),
        ("tasks", Arc::new(tasks.finish())),
        (
            "length",
            Arc::new(Int64Array::from_iter_values(
                dataset.episodes.iter().map(length),
            )),
        ),
        ("data/chunk_index", zeros()),
        ("data/file_index", zeros()),
        (
            "dataset_from_index",
            Arc::new(Int64Array::from_iter_values(bounds.iter().map(|b| b.0))),
        ),
        (
            "dataset_to_index",
            Arc::new(Int64Array::from_iter_values(bounds.iter().map(|b| b.1))),
        ),
        ("meta/episodes/chunk_index", zeros()),
        ("meta/episodes/file_index", zeros()),
    ];
    let stats = feature_stats::episode_columns(dataset);
    let stats = stats
        .iter()
        .map(|(name, column)| (name.as_str(), column.clone()));
    write_table(file, columns.into_iter().chain(stats).collect(), true)
}

/// `meta/tasks.parquet`. LeRobot keeps its tasks as a pandas frame indexed by the task string
/// (`item["task"]` is `tasks.iloc[task_index].name`): the `pandas` metadata makes `task` that
/// index.
fn write_tasks(meta: &crate::data::trajectory::DatasetMeta, file: &Path) -> Result<(), DataError> {
    let pandas = json!({
        "index_columns": ["task"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null},
        ],
        "creator": {"library": "flywheel", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.0",
    });
    write_table_with(
        file,
        vec![
            (
                "task_index",
                Arc::new(Int64Array::from_iter_values(0..meta.tasks.len() as i64)),
            ),
            ("task", Arc::new(StringArray::from(meta.tasks.clone()))),
        ],
        true,
        [("pandas".to_owned(), pandas.to_string())].into(),
    )
}

/// `meta/info.json` and `meta/stats.json` (in `meta_dir`).
fn write_info_and_stats(dataset: &Dataset, meta_dir: &Path) -> Result<(), DataError> {
    let meta = &dataset.meta;
    let (height, width) = (meta.image_height, meta.image_width);
    let (s, a) = (meta.state_names.len(), meta.action_names.len());
    let n = dataset.episodes.len();
    // LeRobot's rows: the transitions (each episode's terminal frame is kept apart).
    let frames = || dataset.episodes.iter().flat_map(|e| e.transitions());
    let scalar = |dtype: &str| json!({"dtype": dtype, "shape": [1], "names": null});
    let mut features = serde_json::Map::new();
    features.insert(
        "observation.image".into(),
        json!({"dtype": "image", "shape": [height, width, 3], "names": ["height", "width", "channels"]}),
    );
    if s > 0 {
        features.insert(
            "observation.state".into(),
            json!({"dtype": "float32", "shape": [s], "names": meta.state_names}),
        );
    }
    features.insert(
        "action".into(),
        json!({"dtype": "float32", "shape": [a], "names": meta.action_names}),
    );
    for (name, dtype) in [
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
        ("next.reward", "float32"),
        ("next.done", "bool"),
        ("next.success", "bool"),
    ] {
        features.insert(name.into(), scalar(dtype));
    }
    let info = json!({
        "codebase_version": "v3.0",
        "robot_type": null,
        "total_episodes": n,
        "total_frames": frames().count(),
        "total_tasks": meta.tasks.len(),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 500,
        "fps": meta.fps,
        "splits": {"train": format!("0:{n}")},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": null,
        "features": features,
    });
    // What LeRobot's normaliser reads (meta/stats.json), over exactly the rows it loads.
    let transitions: Vec<&crate::data::trajectory::Frame> = frames().collect();
    let stats = feature_stats::of_frames(&transitions, a, s);
    for (name, value) in [("info.json", info), ("stats.json", Value::Object(stats))] {
        let path = meta_dir.join(name);
        let text = serde_json::to_string_pretty(&value).expect("JSON values serialise");
        std::fs::write(&path, text).map_err(DataError::io(&path))?;
    }
    Ok(())
}
