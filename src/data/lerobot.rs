//! LeRobot datasets, read (v2.0, v2.1, v3.0) and written (v3.0, images in Parquet).
//!
//! The layouts, as LeRobot documents them:
//! - v2.x: `meta/info.json`, `meta/episodes.jsonl`, `meta/tasks.jsonl`,
//!   `data/chunk-XXX/episode_XXXXXX.parquet` (one episode per file),
//!   `videos/chunk-XXX/KEY/episode_XXXXXX.mp4` for video features.
//! - v3.0: `meta/info.json`, `meta/episodes/chunk-XXX/file-XXX.parquet`, `meta/tasks.parquet`,
//!   `data/chunk-XXX/file-XXX.parquet` (many episodes per file),
//!   `videos/KEY/chunk-XXX/file-XXX.mp4` with per-episode time ranges in the episodes table.
//!
//! A row is one frame: its observation features, the `action` taken, `next.reward`,
//! `next.done`, `next.success` where recorded. Image features are structs `{bytes, path}` of
//! PNG/JPEG bytes; video features are decoded with ffmpeg.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Int64Array,
    ListArray, RecordBatch, StringArray, StructArray,
};
use arrow::datatypes::{DataType, Field};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::dataset::{Dataset, Options, Step, episode_from_steps, ingested_meta};
use super::feature_stats;
use super::frames::{self, Rgb, common_size};
use super::scalars::{read_batches, write_table, write_table_with};
use super::trajectory::{DataError, Episode};
use super::video;

/// Which LeRobot features become our columns.
#[derive(Clone, Debug, Default, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Mapping {
    /// The feature holding the camera frame, e.g. `observation.images.top` (default: the
    /// dataset's only image or video feature).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<String>,
    /// The state feature (default: `observation.state` when the dataset has it; `""` for none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<String>,
    /// The action feature (default: `action`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action: Option<String>,
    /// Every episode ends in success: for demonstrations recorded without `next.success`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub success_at_end: bool,
}

fn invalid(path: &Path, message: impl Into<String>) -> DataError {
    DataError::Invalid {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// `meta/info.json`, the parts we use.
struct Info {
    version: String,
    fps: f32,
    features: serde_json::Map<String, Value>,
    chunks_size: i64,
    video_path: Option<String>,
}

fn read_info(root: &Path) -> Result<Info, DataError> {
    let path = root.join("meta/info.json");
    if !path.exists() {
        return Err(invalid(
            root,
            "not a LeRobot dataset: meta/info.json is missing",
        ));
    }
    let text = std::fs::read_to_string(&path).map_err(DataError::io(&path))?;
    let info: Value = serde_json::from_str(&text)
        .map_err(|e| invalid(&path, format!("line {}: {e}", e.line())))?;
    let version = info["codebase_version"]
        .as_str()
        .ok_or_else(|| invalid(&path, "field `codebase_version` is missing"))?
        .to_owned();
    if !["v2.0", "v2.1", "v3.0"].contains(&version.as_str()) {
        return Err(invalid(
            &path,
            format!("codebase_version `{version}` is not supported (v2.0, v2.1, v3.0)"),
        ));
    }
    let fps = info["fps"]
        .as_f64()
        .ok_or_else(|| invalid(&path, "field `fps` is missing or not a number"))?
        as f32;
    let features = info["features"]
        .as_object()
        .ok_or_else(|| invalid(&path, "field `features` is missing or not an object"))?
        .clone();
    Ok(Info {
        version,
        fps,
        features,
        chunks_size: info["chunks_size"].as_i64().unwrap_or(1000),
        video_path: info["video_path"].as_str().map(str::to_owned),
    })
}

/// A feature's value names: `names` may be a list, an object holding one list (`{"motors":
/// [...]}`), or absent (then `key_0`, `key_1`, ...).
fn feature_names(info: &Info, key: &str, info_path: &Path) -> Result<Vec<String>, DataError> {
    let feature = info.features.get(key).ok_or_else(|| {
        let known: Vec<&String> = info.features.keys().collect();
        invalid(
            info_path,
            format!("feature `{key}` is not in `features` (it has {known:?})"),
        )
    })?;
    let len = feature["shape"]
        .as_array()
        .and_then(|s| s.first())
        .and_then(Value::as_u64)
        .ok_or_else(|| invalid(info_path, format!("features.{key}.shape is missing")))?
        as usize;
    let listed = match &feature["names"] {
        Value::Array(names) => Some(names.clone()),
        Value::Object(groups) if groups.len() == 1 => {
            groups.values().next().and_then(Value::as_array).cloned()
        }
        _ => None,
    };
    let names: Vec<String> = match listed {
        Some(names) => names
            .iter()
            .map(|n| {
                n.as_str()
                    .map(str::to_owned)
                    .unwrap_or_else(|| n.to_string())
            })
            .collect(),
        None => (0..len).map(|i| format!("{key}_{i}")).collect(),
    };
    if names.len() != len {
        return Err(invalid(
            info_path,
            format!("features.{key}: {} names for shape [{len}]", names.len()),
        ));
    }
    Ok(names)
}

/// Task names by `task_index`.
fn read_tasks(root: &Path, info: &Info) -> Result<BTreeMap<i64, String>, DataError> {
    let mut tasks = BTreeMap::new();
    if info.version.starts_with("v2") {
        let path = root.join("meta/tasks.jsonl");
        if !path.exists() {
            return Ok(tasks);
        }
        for (line, row) in jsonl(&path)? {
            let index = row["task_index"].as_i64();
            let task = row["task"].as_str();
            match (index, task) {
                (Some(i), Some(t)) => {
                    tasks.insert(i, t.to_owned());
                }
                _ => {
                    return Err(invalid(
                        &path,
                        format!("line {line}: needs `task_index` and `task`"),
                    ));
                }
            }
        }
    } else {
        let path = root.join("meta/tasks.parquet");
        if !path.exists() {
            return Ok(tasks);
        }
        for batch in read_batches(&path)? {
            let index = int_column(&batch, "task_index", &path)?;
            // pandas writes the task strings as its index column.
            let name = ["task", "__index_level_0__"]
                .into_iter()
                .find(|n| batch.column_by_name(n).is_some())
                .ok_or_else(|| invalid(&path, "no `task` column"))?;
            let text = string_column(&batch, name, &path)?;
            for (i, t) in index.iter().zip(text) {
                tasks.insert(*i, t);
            }
        }
    }
    Ok(tasks)
}

fn jsonl(path: &Path) -> Result<Vec<(usize, Value)>, DataError> {
    let text = std::fs::read_to_string(path).map_err(DataError::io(path))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .map(|v| (i + 1, v))
                .map_err(|e| invalid(path, format!("line {}: {e}", i + 1)))
        })
        .collect()
}

/// Episode lengths and, for v3.0 video features, where each episode's clip lies.
#[derive(Default)]
struct EpisodeMeta {
    length: Option<i64>,
    video: Option<(PathBuf, f64)>,
}

fn read_episode_meta(
    root: &Path,
    info: &Info,
    video_key: Option<&str>,
) -> Result<BTreeMap<i64, EpisodeMeta>, DataError> {
    let mut episodes: BTreeMap<i64, EpisodeMeta> = BTreeMap::new();
    if info.version.starts_with("v2") {
        let path = root.join("meta/episodes.jsonl");
        if !path.exists() {
            return Ok(episodes);
        }
        for (line, row) in jsonl(&path)? {
            let index = row["episode_index"].as_i64().ok_or_else(|| {
                invalid(&path, format!("line {line}: `episode_index` is missing"))
            })?;
            let entry = episodes.entry(index).or_default();
            entry.length = row["length"].as_i64();
            if let (Some(key), Some(template)) = (video_key, &info.video_path) {
                let chunk = index / info.chunks_size.max(1);
                let file = template
                    .replace("{episode_chunk:03d}", &format!("{chunk:03}"))
                    .replace("{video_key}", key)
                    .replace("{episode_index:06d}", &format!("{index:06}"));
                entry.video = Some((root.join(file), 0.0));
            }
        }
    } else {
        let dir = root.join("meta/episodes");
        let template = info
            .video_path
            .as_deref()
            .unwrap_or("videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4");
        for path in parquet_files(&dir)? {
            for batch in read_batches(&path)? {
                let index = int_column(&batch, "episode_index", &path)?;
                let length = int_column(&batch, "length", &path)?;
                let clips = match video_key {
                    Some(key) => Some((
                        int_column(&batch, &format!("videos/{key}/chunk_index"), &path)?,
                        int_column(&batch, &format!("videos/{key}/file_index"), &path)?,
                        float_column(&batch, &format!("videos/{key}/from_timestamp"), &path)?,
                    )),
                    None => None,
                };
                for (row, (&i, &n)) in index.iter().zip(&length).enumerate() {
                    let entry = episodes.entry(i).or_default();
                    entry.length = Some(n);
                    if let (Some((chunks, files, from)), Some(key)) = (&clips, video_key) {
                        let file = template
                            .replace("{video_key}", key)
                            .replace("{chunk_index:03d}", &format!("{:03}", chunks[row]))
                            .replace("{file_index:03d}", &format!("{:03}", files[row]));
                        entry.video = Some((root.join(file), f64::from(from[row])));
                    }
                }
            }
        }
    }
    Ok(episodes)
}

/// Every `.parquet` file under `dir`, sorted, so reading order (and episode order) is stable.
fn parquet_files(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        if !d.is_dir() {
            continue;
        }
        for entry in std::fs::read_dir(&d).map_err(DataError::io(&d))? {
            let path = entry.map_err(DataError::io(&d))?.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "parquet") {
                files.push(path);
            }
        }
    }
    files.sort();
    Ok(files)
}

fn column<'a>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a ArrayRef, DataError> {
    batch
        .column_by_name(name)
        .ok_or_else(|| invalid(path, format!("column `{name}` is missing")))
}

fn cast(array: &ArrayRef, to: &DataType, name: &str, path: &Path) -> Result<ArrayRef, DataError> {
    arrow::compute::cast(array, to).map_err(|e| {
        invalid(
            path,
            format!("column `{name}` ({}) is not {to}: {e}", array.data_type()),
        )
    })
}

fn no_nulls(array: &dyn Array, name: &str, path: &Path) -> Result<(), DataError> {
    match (0..array.len()).find(|&i| array.is_null(i)) {
        Some(row) => Err(invalid(path, format!("column `{name}` row {row} is null"))),
        None => Ok(()),
    }
}

fn int_column(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<i64>, DataError> {
    let array = cast(column(batch, name, path)?, &DataType::Int64, name, path)?;
    no_nulls(&array, name, path)?;
    let ints = array
        .as_any()
        .downcast_ref::<Int64Array>()
        .expect("cast to Int64");
    Ok(ints.values().to_vec())
}

fn float_column(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<f32>, DataError> {
    let array = cast(column(batch, name, path)?, &DataType::Float32, name, path)?;
    no_nulls(&array, name, path)?;
    let floats = array.as_any().downcast_ref::<Float32Array>().expect("cast");
    Ok(floats.values().to_vec())
}

fn bool_column(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<bool>, DataError> {
    let array = cast(column(batch, name, path)?, &DataType::Boolean, name, path)?;
    no_nulls(&array, name, path)?;
    let bools = array.as_any().downcast_ref::<BooleanArray>().expect("cast");
    Ok(bools.iter().map(|b| b.unwrap_or(false)).collect())
}

fn string_column(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<String>, DataError> {
    let array = cast(column(batch, name, path)?, &DataType::Utf8, name, path)?;
    no_nulls(&array, name, path)?;
    let strings = array.as_any().downcast_ref::<StringArray>().expect("cast");
    Ok(strings
        .iter()
        .map(|s| s.unwrap_or_default().to_owned())
        .collect())
}

/// A list-of-numbers column (list, large list or fixed-size list of any float or integer)
/// as rows of f32, each of `len` values.
fn vector_column(
    batch: &RecordBatch,
    name: &str,
    len: usize,
    path: &Path,
) -> Result<Vec<Vec<f32>>, DataError> {
    let list_type = DataType::List(Arc::new(Field::new_list_field(DataType::Float32, true)));
    let array = cast(column(batch, name, path)?, &list_type, name, path)?;
    no_nulls(&array, name, path)?;
    let list = array
        .as_any()
        .downcast_ref::<ListArray>()
        .expect("cast to List");
    let mut rows = Vec::with_capacity(list.len());
    for row in 0..list.len() {
        let values = list.value(row);
        let values = values
            .as_any()
            .downcast_ref::<Float32Array>()
            .expect("cast to List<Float32>");
        if values.len() != len || values.null_count() > 0 {
            return Err(invalid(
                path,
                format!(
                    "column `{name}` row {row}: {} values{}, info.json's shape says {len}",
                    values.len(),
                    if values.null_count() > 0 {
                        " with nulls"
                    } else {
                        ""
                    }
                ),
            ));
        }
        rows.push(values.values().to_vec());
    }
    Ok(rows)
}

/// The encoded image bytes of an image feature: HF `Image` structs `{bytes, path}` or plain
/// binary.
fn image_column(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<Vec<u8>>, DataError> {
    let array = column(batch, name, path)?;
    let bytes = match array.as_any().downcast_ref::<StructArray>() {
        Some(image) => image
            .column_by_name("bytes")
            .ok_or_else(|| invalid(path, format!("column `{name}` has no `bytes` field")))?
            .clone(),
        None => array.clone(),
    };
    let binary = cast(&bytes, &DataType::Binary, name, path)?;
    let binary = binary.as_any().downcast_ref::<BinaryArray>().expect("cast");
    (0..binary.len())
        .map(|row| {
            if binary.is_null(row) {
                Err(invalid(
                    path,
                    format!("column `{name}` row {row}: no image bytes (images stored only by path are not supported)"),
                ))
            } else {
                Ok(binary.value(row).to_vec())
            }
        })
        .collect()
}

/// A row before its frame is decoded.
struct Row {
    frame_index: i64,
    task_index: i64,
    image: Option<Vec<u8>>,
    state: Vec<f32>,
    action: Vec<f32>,
    reward: Option<f32>,
    success: Option<bool>,
    /// For errors: the file and row it came from.
    origin: (usize, usize),
}

/// The camera feature: its key, whether it is a video, and the frame size (`[height,
/// width]`: `options.image_size`, else a video's shape; `[0, 0]` for images, which carry
/// their own).
struct Camera {
    key: String,
    is_video: bool,
    size: [u32; 2],
}

fn camera(
    info: &Info,
    info_path: &Path,
    mapping: &Mapping,
    options: &Options,
) -> Result<Camera, DataError> {
    let image_key = match &mapping.image {
        Some(key) => key.clone(),
        None => {
            let images: Vec<&String> = info
                .features
                .iter()
                .filter(|(_, f)| matches!(f["dtype"].as_str(), Some("image" | "video")))
                .map(|(k, _)| k)
                .collect();
            match images.as_slice() {
                [one] => (*one).clone(),
                [] => return Err(invalid(info_path, "no image or video feature")),
                many => {
                    return Err(invalid(
                        info_path,
                        format!("several image features {many:?}: choose one with `image`"),
                    ));
                }
            }
        }
    };
    let image_feature = info.features.get(&image_key).ok_or_else(|| {
        invalid(
            info_path,
            format!("image feature `{image_key}` is not in `features`"),
        )
    })?;
    let is_video = match image_feature["dtype"].as_str() {
        Some("image") => false,
        Some("video") => true,
        other => {
            return Err(invalid(
                info_path,
                format!("features.{image_key}.dtype is {other:?}, not image or video"),
            ));
        }
    };
    if is_video && video::ffmpeg().is_none() {
        return Err(invalid(
            info_path,
            format!(
                "features.{image_key} is a video feature: {}",
                video::MISSING
            ),
        ));
    }
    // LeRobot gives a video feature's shape as [height, width, channels].
    let size = match options.image_size {
        Some(size) => size,
        None => match image_feature["shape"].as_array().map(Vec::as_slice) {
            Some([h, w, _]) => [
                h.as_u64().unwrap_or(0) as u32,
                w.as_u64().unwrap_or(0) as u32,
            ],
            _ if !is_video => [0, 0],
            _ => {
                return Err(invalid(
                    info_path,
                    format!("features.{image_key}.shape is not [height, width, channels]"),
                ));
            }
        },
    };
    Ok(Camera {
        key: image_key,
        is_video,
        size,
    })
}

/// The columns [`read`] takes from each data file.
struct Columns<'a> {
    camera: &'a Camera,
    state: Option<(&'a str, usize)>,
    action: (&'a str, usize),
}

/// Every data file's rows, grouped by episode (unsorted within one).
fn read_rows(
    files: &[PathBuf],
    columns: &Columns<'_>,
) -> Result<BTreeMap<i64, Vec<Row>>, DataError> {
    let (image_key, is_video) = (&columns.camera.key, columns.camera.is_video);
    let mut rows: BTreeMap<i64, Vec<Row>> = BTreeMap::new();
    for (file_no, path) in files.iter().enumerate() {
        let mut offset = 0;
        for batch in read_batches(path)? {
            let n = batch.num_rows();
            let episode = int_column(&batch, "episode_index", path)?;
            let frame = int_column(&batch, "frame_index", path)?;
            let task = match batch.column_by_name("task_index") {
                Some(_) => int_column(&batch, "task_index", path)?,
                None => vec![0; n],
            };
            let images = if is_video {
                None
            } else {
                Some(image_column(&batch, image_key, path)?)
            };
            let states = match columns.state {
                Some((key, dims)) => vector_column(&batch, key, dims, path)?,
                None => vec![vec![]; n],
            };
            let actions = vector_column(&batch, columns.action.0, columns.action.1, path)?;
            let optional_float = |name: &str| {
                batch
                    .column_by_name(name)
                    .map(|_| float_column(&batch, name, path))
                    .transpose()
            };
            let optional_bool = |name: &str| {
                batch
                    .column_by_name(name)
                    .map(|_| bool_column(&batch, name, path))
                    .transpose()
            };
            let reward = optional_float("next.reward")?;
            let success = optional_bool("next.success")?;
            let mut images = images.map(Vec::into_iter);
            for (r, (state, action)) in states.into_iter().zip(actions).enumerate() {
                rows.entry(episode[r]).or_default().push(Row {
                    frame_index: frame[r],
                    task_index: task[r],
                    image: images.as_mut().and_then(Iterator::next),
                    state,
                    action,
                    reward: reward.as_ref().map(|v| v[r]),
                    success: success.as_ref().map(|v| v[r]),
                    origin: (file_no, offset + r),
                });
            }
            offset += n;
        }
    }

    Ok(rows)
}

/// The terminal frames our export keeps apart ([`TERMINAL_FRAMES`]), by episode, with the
/// data files and that file as the rows' origins. Only when they fit the data exactly: one per
/// episode, each right after its episode's last row. A dataset LeRobot's tools rewrote (other
/// episodes, renumbered) has none that fit, and its last rows are taken for terminal frames.
fn terminal_frames(
    root: &Path,
    camera: &Camera,
    columns: &Columns<'_>,
    rows: &BTreeMap<i64, Vec<Row>>,
    mut files: Vec<PathBuf>,
) -> Result<(BTreeMap<i64, Row>, Vec<PathBuf>), DataError> {
    let path = root.join(TERMINAL_FRAMES);
    if !path.is_file() || camera.is_video || camera.key != "observation.image" {
        return Ok((BTreeMap::new(), files));
    }
    let file_no = files.len();
    let mut terminals = BTreeMap::new();
    for (episode, mut found) in read_rows(std::slice::from_ref(&path), columns)? {
        let fits = found.len() == 1
            && rows
                .get(&episode)
                .is_some_and(|r| found[0].frame_index == r.len() as i64);
        if !fits {
            return Ok((BTreeMap::new(), files));
        }
        let mut row = found.remove(0);
        row.origin.0 = file_no;
        terminals.insert(episode, row);
    }
    if terminals.len() != rows.len() {
        return Ok((BTreeMap::new(), files));
    }
    files.push(path);
    Ok((terminals, files))
}

/// What every episode of one dataset is assembled with.
struct Assembly<'a> {
    root: &'a Path,
    files: &'a [PathBuf],
    camera: &'a Camera,
    image_size: Option<[u32; 2]>,
    episode_meta: &'a BTreeMap<i64, EpisodeMeta>,
    tasks: &'a BTreeMap<i64, String>,
    default_task: String,
    policy: String,
    fps: f32,
    success_at_end: bool,
}

/// One episode from its rows: frame indices and length checked, frames decoded (from the
/// rows' images or the episode's stretch of its video) at one size.
fn assemble(
    a: &Assembly<'_>,
    position: usize,
    episode_index: i64,
    mut rows: Vec<Row>,
    terminal: Option<Row>,
) -> Result<(Episode, [u32; 2]), DataError> {
    rows.sort_by_key(|r| r.frame_index);
    let origin = |r: &Row| format!("{} row {}", a.files[r.origin.0].display(), r.origin.1);
    let image_key = &a.camera.key;
    for (expected, row) in rows.iter().enumerate() {
        if row.frame_index != expected as i64 {
            return Err(invalid(
                a.root,
                format!(
                    "episode {episode_index}: frame_index {} where {expected} was expected ({})",
                    row.frame_index,
                    origin(row)
                ),
            ));
        }
    }
    let meta = a.episode_meta.get(&episode_index);
    if let Some(length) = meta.and_then(|m| m.length)
        && length != rows.len() as i64
    {
        return Err(invalid(
            a.root,
            format!(
                "episode {episode_index}: the episodes metadata says length {length}, \
                 data/ has {} rows",
                rows.len()
            ),
        ));
    }
    // Our export's terminal frame, after the last transition (else the last row is taken
    // for the terminal frame, its action unused).
    rows.extend(terminal);
    if rows.len() < 2 {
        return Err(invalid(
            a.root,
            format!(
                "episode {episode_index}: {} frame(s); at least 2 are needed",
                rows.len()
            ),
        ));
    }
    let images: Vec<Rgb> = if a.camera.is_video {
        let Some((file, from)) = meta.and_then(|m| m.video.clone()) else {
            return Err(invalid(
                a.root,
                format!(
                    "episode {episode_index}: no video file for `{image_key}` (info.json `video_path`, episodes metadata)"
                ),
            ));
        };
        video::decode_frames(&file, from, rows.len(), a.camera.size)?
    } else {
        rows.par_iter_mut()
            .map(|r| {
                let bytes = r.image.take().unwrap_or_default();
                frames::decode(&bytes)
                    .map(|rgb| rgb.fit(a.image_size))
                    .map_err(|e| invalid(a.root, format!("{} `{image_key}`: {e}", origin(r))))
            })
            .collect::<Result<_, _>>()?
    };
    let size = common_size(&images)
        .map_err(|e| invalid(a.root, format!("episode {episode_index}: {e}")))?;
    let last = rows.len() - 1;
    let task_index = rows[0].task_index;
    let task = a
        .tasks
        .get(&task_index)
        .cloned()
        .unwrap_or_else(|| a.default_task.clone());
    let steps = rows
        .into_iter()
        .zip(images)
        .enumerate()
        .map(|(i, (row, image))| {
            let success = row.success.unwrap_or(a.success_at_end && i == last);
            Step {
                image,
                state: row.state,
                action: row.action,
                reward: row.reward.unwrap_or(f32::from(u8::from(success))),
                success,
            }
        })
        .collect();
    Ok((
        episode_from_steps(position as i64, &task, &a.policy, a.fps, steps),
        size,
    ))
}

/// Reads a LeRobot dataset directory into our table's episodes.
pub fn read(root: &Path, mapping: &Mapping, options: &Options) -> Result<Dataset, DataError> {
    let info = read_info(root)?;
    let info_path = root.join("meta/info.json");
    let camera = camera(&info, &info_path, mapping, options)?;
    let state_key = match mapping.state.as_deref() {
        Some("") => None,
        Some(key) => Some(key.to_owned()),
        None => info
            .features
            .contains_key("observation.state")
            .then(|| "observation.state".to_owned()),
    };
    let action_key = mapping.action.clone().unwrap_or_else(|| "action".into());
    let state_names = match &state_key {
        Some(key) => feature_names(&info, key, &info_path)?,
        None => vec![],
    };
    let action_names = feature_names(&info, &action_key, &info_path)?;
    let tasks = read_tasks(root, &info)?;
    let episode_meta =
        read_episode_meta(root, &info, camera.is_video.then_some(camera.key.as_str()))?;
    let files = parquet_files(&root.join("data"))?;
    if files.is_empty() {
        return Err(invalid(root, "no Parquet files under data/"));
    }

    let columns = Columns {
        camera: &camera,
        state: state_key.as_deref().map(|key| (key, state_names.len())),
        action: (&action_key, action_names.len()),
    };
    let rows = read_rows(&files, &columns)?;
    let (mut terminals, files) = terminal_frames(root, &camera, &columns, &rows, files)?;
    let assembly = Assembly {
        root,
        files: &files,
        camera: &camera,
        image_size: options.image_size,
        episode_meta: &episode_meta,
        tasks: &tasks,
        default_task: root
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "lerobot".into()),
        policy: options.policy_or("lerobot"),
        fps: info.fps,
        success_at_end: mapping.success_at_end,
    };
    let episodes: Vec<(Episode, [u32; 2])> = rows
        .into_iter()
        .enumerate()
        .map(|(position, (episode_index, rows))| {
            let terminal = terminals.remove(&episode_index);
            assemble(&assembly, position, episode_index, rows, terminal)
        })
        .collect::<Result<_, DataError>>()?;
    let (episodes, sizes): (Vec<Episode>, Vec<[u32; 2]>) = episodes.into_iter().unzip();
    let Some(&size) = sizes.first() else {
        return Err(invalid(root, "the Parquet files under data/ have no rows"));
    };
    if let Some(other) = sizes.iter().find(|s| **s != size) {
        return Err(invalid(
            root,
            format!(
                "frames are {}x{} in one episode and {}x{} in another: set `image_size`",
                size[0], size[1], other[0], other[1]
            ),
        ));
    }
    let meta = ingested_meta(&episodes, size, info.fps, state_names, action_names);
    Ok(Dataset {
        meta,
        episodes,
        alignment: None,
    })
}

/// Where an export keeps each episode's terminal frame (the observation after its last
/// action), which has no action and so is no row of LeRobot's: a file LeRobot does not read,
/// and [`read`] puts back, so the export reads back as the same episodes.
pub const TERMINAL_FRAMES: &str = "meta/flywheel/terminal_frames.parquet";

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
fn write_frames(
    dataset: &Dataset,
    dir: &Path,
    file: &Path,
    rows: &[(&Episode, usize)],
) -> Result<(), DataError> {
    let meta = &dataset.meta;
    let (height, width) = (meta.image_height, meta.image_width);
    let task_index = |task: &str| meta.tasks.iter().position(|t| t == task).unwrap_or(0) as i64;
    let pngs: Vec<Vec<u8>> = rows
        .par_iter()
        .map(|(e, i)| super::trajectory::encode_png(&e.frames[*i].image, width, height))
        .collect::<Result<_, _>>()
        .map_err(|e| invalid(dir, format!("cannot encode a frame: {e}")))?;
    let image_fields = vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ];
    let image = StructArray::try_new(
        image_fields.clone().into(),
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
    .map_err(DataError::arrow(dir))?;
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
fn write_tasks(meta: &super::trajectory::DatasetMeta, file: &Path) -> Result<(), DataError> {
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
    let transitions: Vec<&super::trajectory::Frame> = frames().collect();
    let stats = feature_stats::of_frames(&transitions, a, s);
    for (name, value) in [("info.json", info), ("stats.json", Value::Object(stats))] {
        let path = meta_dir.join(name);
        let text = serde_json::to_string_pretty(&value).expect("JSON values serialise");
        std::fs::write(&path, text).map_err(DataError::io(&path))?;
    }
    Ok(())
}
