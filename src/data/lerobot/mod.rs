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
    Array, ArrayRef, BinaryArray, BooleanArray, Float32Array, Int64Array, ListArray, RecordBatch,
    StringArray, StructArray,
};
use arrow::datatypes::{DataType, Field};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::data::dataset::{Dataset, Options, Step, episode_from_steps, ingested_meta};
use crate::data::frames::{self, Rgb, common_size};
use crate::data::scalars::read_batches;
use crate::data::trajectory::{DataError, Episode};
use crate::data::video;

mod write;
pub use write::write;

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
