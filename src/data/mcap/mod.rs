//! MCAP robot logs, read (ROS 2 bags with CDR messages, Foxglove recordings) and written
//! (Foxglove image channels plus JSON action, reward and episode channels).
//!
//! Reading aligns an image stream and an action stream (and optionally a state stream) to a
//! fixed rate: ticks start at the episode's first camera frame, and each takes the nearest
//! message, or the last one at or before it (`hold`); the camera frames no tick took, or two
//! ticks took, are counted ([`Alignment`]) for the summary `flywheel ingest` prints. Times are MCAP log times. Episodes are one per recording (a file, or a rosbag2
//! directory as `ros2 bag record` leaves it: `metadata.yaml` and its split `*.mcap` files),
//! split at gaps in the image stream, or started by each message on a marker topic.

mod decode;
pub mod foxglove;
pub mod ros2;
mod write;

use decode::{MessageError, decode_image, decode_vector};

use write::ACTION_SCHEMA;
pub use write::{
    ACTION_TOPIC, CAMERA_TOPIC, EPISODE_TOPIC, ImageChannel, REWARD_TOPIC, STATE_TOPIC,
    export_mapping, write,
};

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::dataset::{Alignment, Dataset, Options, Step, episode_from_steps, ingested_meta};
use super::frames::{Rgb, common_size};
use super::trajectory::DataError;

/// Which channels become our columns, and how they are aligned.
#[derive(Clone, Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Mapping {
    /// The camera topic (default: the file's only image topic).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_topic: Option<String>,
    /// The action topic: `sensor_msgs/msg/JointState`, `geometry_msgs/msg/Twist` or
    /// `TwistStamped`, `std_msgs/msg/Float32MultiArray` or `Float64MultiArray`, any other CDR
    /// message whose channel carries its `ros2msg` definition (as `ros2 bag record` writes:
    /// its numbers in definition order, named by path, stamps and strings left out), or a
    /// JSON channel with an `action` array. Required, except for a file `flywheel export --format
    /// mcap` wrote: without it that file is read as it was written ([`export_mapping`]:
    /// its camera, action, state, reward and episode channels, each episode's task and policy).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_topic: Option<String>,
    /// A state topic, of the same kinds as the action topic.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_topic: Option<String>,
    /// Which JointState field is the action / state vector.
    #[serde(default, skip_serializing_if = "JointField::is_position")]
    pub joint_field: JointField,
    /// Rate of the aligned steps in Hz (default: the image topic's mean rate).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate: Option<f32>,
    #[serde(default, skip_serializing_if = "Align::is_nearest")]
    pub align: Align,
    #[serde(default, skip_serializing_if = "Boundaries::is_file")]
    pub episodes: Boundaries,
    /// The task name (default: the file's stem).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<String>,
    /// A JSON topic with `reward` and `success` per step (what `flywheel export --format
    /// mcap` writes as `/reward`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward_topic: Option<String>,
    /// Every episode ends in success (demonstrations: a reward model needs success frames).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub success_at_end: bool,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum JointField {
    #[default]
    Position,
    Velocity,
    Effort,
}

impl JointField {
    fn is_position(&self) -> bool {
        *self == JointField::Position
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Align {
    /// The message nearest in time to each tick.
    #[default]
    Nearest,
    /// The last message at or before each tick (a command holds until the next).
    Hold,
}

impl Align {
    fn is_nearest(&self) -> bool {
        *self == Align::Nearest
    }
}

/// Where episodes start and end.
#[derive(Clone, Debug, Default, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum Boundaries {
    /// The whole file is one episode.
    #[default]
    File,
    /// A new episode starts after a gap of more than this many seconds between frames.
    Gap(f64),
    /// Each message on this topic starts a new episode.
    Topic(String),
}

impl Boundaries {
    fn is_file(&self) -> bool {
        *self == Boundaries::File
    }
}

/// A channel's topic and schema, and a message's time and bytes.
struct Channel {
    topic: String,
    schema: String,
    encoding: String,
    /// The `ros2msg` definition the channel's schema carries, if it does.
    definition: Option<String>,
    /// [`Self::definition`], parsed when a message of a type we have no struct for is read.
    reflected: std::sync::OnceLock<Result<ros2::Reflected, String>>,
}

impl Channel {
    /// The channel's message type read through its own definition.
    fn reflected(&self) -> Option<Result<&ros2::Reflected, MessageError>> {
        let definition = self.definition.as_ref()?;
        let parsed = self.reflected.get_or_init(|| {
            ros2::Reflected::parse(&self.schema, definition).map_err(|e| e.to_string())
        });
        Some(
            parsed
                .as_ref()
                .map_err(|e| MessageError::Definition(e.clone())),
        )
    }
}

struct Message {
    time: u64,
    channel: u16,
    data: Vec<u8>,
}

fn invalid(path: &Path, message: impl Into<String>) -> DataError {
    DataError::Invalid {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

const IMAGE_SCHEMAS: [&str; 4] = [
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CompressedImage",
    "foxglove.RawImage",
    "foxglove.CompressedImage",
];

/// The MCAP files of a recording: `path` itself, or a rosbag2 directory's files in the order
/// its `metadata.yaml` lists them (every `*.mcap` in name order where it has none).
fn recording_files(path: &Path) -> Result<Vec<PathBuf>, DataError> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    #[derive(Deserialize)]
    struct Metadata {
        rosbag2_bagfile_information: BagInfo,
    }
    #[derive(Deserialize)]
    struct BagInfo {
        #[serde(default)]
        storage_identifier: Option<String>,
        #[serde(default)]
        relative_file_paths: Vec<String>,
    }
    let metadata = path.join("metadata.yaml");
    let files = if metadata.is_file() {
        let text = std::fs::read_to_string(&metadata).map_err(DataError::io(&metadata))?;
        let info = serde_saphyr::from_str::<Metadata>(&text)
            .map_err(|e| invalid(&metadata, format!("not a rosbag2 metadata file: {e}")))?
            .rosbag2_bagfile_information;
        if let Some(storage) = info.storage_identifier.filter(|s| s != "mcap") {
            return Err(invalid(
                &metadata,
                format!(
                    "storage `{storage}`: only MCAP bags are read (`ros2 bag convert` makes one)"
                ),
            ));
        }
        info.relative_file_paths
            .iter()
            .map(|f| path.join(f))
            .collect::<Vec<_>>()
    } else {
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(DataError::io(path))?
            .filter_map(|entry| entry.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        files.sort();
        files
    };
    if files.is_empty() {
        return Err(invalid(
            path,
            "a directory with no MCAP files (a rosbag2 bag holds metadata.yaml and *.mcap)",
        ));
    }
    Ok(files)
}

/// A recording's wanted channels by id, and their messages.
type Recorded = (BTreeMap<u16, Channel>, Vec<Message>);

/// [`read_messages`] over every file of a recording ([`recording_files`]): a channel is one
/// topic, schema and encoding wherever it appears, renumbered in the order first seen.
fn read_recording(path: &Path, wanted: impl Fn(&Channel) -> bool) -> Result<Recorded, DataError> {
    let files = recording_files(path)?;
    let mut channels: BTreeMap<u16, Channel> = BTreeMap::new();
    let mut messages = Vec::new();
    for file in &files {
        let bytes = std::fs::read(file).map_err(DataError::io(file))?;
        let (theirs, mut kept) = read_messages(file, &bytes, &wanted)?;
        let mut renumber = BTreeMap::new();
        for (id, channel) in theirs {
            let same = channels.iter().find(|(_, c)| {
                (&c.topic, &c.schema, &c.encoding)
                    == (&channel.topic, &channel.schema, &channel.encoding)
            });
            let ours = match same {
                Some((ours, _)) => *ours,
                None => {
                    let ours = u16::try_from(channels.len())
                        .map_err(|_| invalid(path, "more than 65,536 channels"))?;
                    channels.insert(ours, channel);
                    ours
                }
            };
            renumber.insert(id, ours);
        }
        for m in &mut kept {
            m.channel = renumber[&m.channel];
        }
        messages.append(&mut kept);
    }
    messages.sort_by_key(|m| m.time);
    Ok((channels, messages))
}

/// Every channel, and the messages of the channels `wanted` keeps (copied out of the file's
/// buffer), in log-time order. Other topics (lidar, logs) are read past, not kept.
fn read_messages(
    path: &Path,
    bytes: &[u8],
    wanted: impl Fn(&Channel) -> bool,
) -> Result<Recorded, DataError> {
    let stream = ::mcap::MessageStream::new(bytes)
        .map_err(|e| invalid(path, format!("not a readable MCAP file: {e}")))?;
    let mut channels = BTreeMap::new();
    let mut messages = Vec::new();
    for (n, message) in stream.enumerate() {
        let message = message.map_err(|e| {
            invalid(
                path,
                format!("corrupt or truncated after {n} messages: {e}"),
            )
        })?;
        let channel = &message.channel;
        let known = channels.entry(channel.id).or_insert_with(|| Channel {
            topic: channel.topic.clone(),
            schema: channel
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            encoding: channel.message_encoding.clone(),
            definition: channel
                .schema
                .as_ref()
                .filter(|s| s.encoding == "ros2msg")
                .and_then(|s| std::str::from_utf8(&s.data).ok())
                .map(str::to_owned),
            reflected: std::sync::OnceLock::new(),
        });
        if !wanted(known) {
            continue;
        }
        messages.push(Message {
            time: message.log_time,
            channel: channel.id,
            data: message.data.into_owned(),
        });
    }
    messages.sort_by_key(|m| m.time);
    Ok((channels, messages))
}

/// One topic's messages decoded, in time order, with the names of a vector's values.
struct Stream<T> {
    times: Vec<u64>,
    values: Vec<T>,
    names: Vec<String>,
}

impl<T> Stream<T> {
    /// The value for tick `t` (the first one for ticks before it, which segments exclude).
    fn at(&self, t: u64, align: Align) -> &T {
        &self.values[pick(&self.times, t, align).unwrap_or(0)]
    }
}

/// The index of the message for tick `t` in `times` (sorted), or None before the first.
fn pick(times: &[u64], t: u64, align: Align) -> Option<usize> {
    let after = times.partition_point(|&x| x <= t);
    match align {
        Align::Hold => after.checked_sub(1),
        Align::Nearest => {
            let before = after.checked_sub(1);
            match (before, times.get(after)) {
                (Some(b), Some(&next)) if next - t < t - times[b] => Some(after),
                (Some(b), _) => Some(b),
                (None, Some(_)) => Some(after),
                (None, None) => None,
            }
        }
    }
}

/// The mapping for a file without an `action_topic`, given its `channels`: [`export_mapping`]
/// if our export wrote it (keeping the user's `task`), else an error naming the file's topics.
fn own_export(
    path: &Path,
    mapping: &Mapping,
    channels: &BTreeMap<u16, Channel>,
) -> Result<Mapping, DataError> {
    let ours = channels.values().any(|c| c.schema == ACTION_SCHEMA);
    if !ours {
        let mut topics: Vec<&str> = channels.values().map(|c| c.topic.as_str()).collect();
        topics.sort_unstable();
        topics.dedup();
        return Err(invalid(
            path,
            format!("`action_topic` is required: name the action topic (the file has {topics:?})"),
        ));
    }
    let with_state = channels.values().any(|c| c.topic == STATE_TOPIC);
    Ok(Mapping {
        task: mapping.task.clone(),
        ..export_mapping(with_state)
    })
}

/// The channels and messages of `path` that `mapping` reads, and the mapping as resolved:
/// without an action topic the file can only be our export, whose topics are read in the
/// one pass and checked from the channels.
fn read_mapped(path: &Path, mapping: &Mapping) -> Result<(Recorded, Mapping), DataError> {
    let export = Mapping {
        task: mapping.task.clone(),
        ..export_mapping(true)
    };
    let reading = if mapping.action_topic.is_some() {
        mapping
    } else {
        &export
    };
    let named: Vec<&str> = [
        reading.image_topic.as_deref(),
        reading.action_topic.as_deref(),
        reading.state_topic.as_deref(),
        reading.reward_topic.as_deref(),
        match &reading.episodes {
            Boundaries::Topic(topic) => Some(topic.as_str()),
            _ => None,
        },
    ]
    .into_iter()
    .flatten()
    .collect();
    // Without an image topic named, any image channel may turn out to be the camera.
    let (channels, messages) = read_recording(path, |c| {
        named.contains(&c.topic.as_str())
            || (reading.image_topic.is_none() && IMAGE_SCHEMAS.contains(&c.schema.as_str()))
    })?;
    let mapping = if mapping.action_topic.is_some() {
        mapping.clone()
    } else {
        own_export(path, mapping, &channels)?
    };
    Ok(((channels, messages), mapping))
}

/// Reads an MCAP file into episodes.
pub fn read(path: &Path, mapping: &Mapping, options: &Options) -> Result<Dataset, DataError> {
    let ((channels, messages), mapping) = read_mapped(path, mapping)?;
    let mapping = &mapping;
    let rec = Kept {
        path,
        channels: &channels,
        messages: &messages,
    };
    let action_topic = mapping.action_topic.as_deref().unwrap_or_default();
    let image_topic = rec.image_topic(mapping)?;
    let streams = rec.streams(mapping, &image_topic)?;
    let (starts, names) = rec.segments(mapping, &streams.image_times)?;
    let rate = frame_rate(path, mapping, &streams.image_times)?;
    let period = (1e9 / rate) as u64;

    let task = mapping.task.clone().unwrap_or_else(|| {
        path.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "mcap".into())
    });
    let policy = options.policy_or("mcap");
    let named = |k: usize| -> (String, String) {
        let (t, p) = names.get(k).cloned().unwrap_or_default();
        (
            mapping.task.clone().or(t).unwrap_or_else(|| task.clone()),
            options
                .policy
                .clone()
                .or(p)
                .unwrap_or_else(|| policy.clone()),
        )
    };
    let mut episodes = Vec::new();
    let mut sizes = Vec::new();
    let mut alignment = Alignment {
        period_ns: period,
        ..Alignment::default()
    };
    for (k, &start) in starts.iter().enumerate() {
        let end = starts.get(k + 1).copied().unwrap_or(u64::MAX);
        let times = &streams.image_times;
        let inside =
            &times[times.partition_point(|&t| t < start)..times.partition_point(|&t| t < end)];
        let widest = inside.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0);
        alignment.widest_gap_ns = alignment.widest_gap_ns.max(widest);
        let segment = Segment {
            index: k,
            start,
            end,
            period,
        };
        let Some((steps, size)) = streams.steps(
            &rec,
            &image_topic,
            mapping,
            options,
            &segment,
            &mut alignment,
        )?
        else {
            continue;
        };
        sizes.push(size);
        let (task, policy) = named(k);
        episodes.push(episode_from_steps(
            episodes.len() as i64,
            &task,
            &policy,
            rate as f32,
            steps,
        ));
    }
    let size = one_size(path, &sizes, &image_topic, action_topic)?;
    let state_names = streams.state.map(|s| s.names).unwrap_or_default();
    let meta = ingested_meta(
        &episodes,
        size,
        rate as f32,
        state_names,
        streams.actions.names,
    );
    Ok(Dataset {
        meta,
        episodes,
        alignment: Some(alignment),
    })
}

/// The frame size every episode has (refused when none was read or two differ).
fn one_size(
    path: &Path,
    sizes: &[[u32; 2]],
    image_topic: &str,
    action_topic: &str,
) -> Result<[u32; 2], DataError> {
    let Some(&size) = sizes.first() else {
        return Err(invalid(
            path,
            format!(
                "no episode with at least 2 steps where `{image_topic}` and `{action_topic}` overlap"
            ),
        ));
    };
    if let Some(other) = sizes.iter().find(|s| **s != size) {
        return Err(invalid(
            path,
            format!(
                "frames are {}x{} and {}x{} in different episodes: set `image_size`",
                size[0], size[1], other[0], other[1]
            ),
        ));
    }
    Ok(size)
}

/// The channels and messages [`read`] kept from a recording, with the lookups it makes.
struct Kept<'a> {
    path: &'a Path,
    channels: &'a BTreeMap<u16, Channel>,
    messages: &'a [Message],
}

impl<'a> Kept<'a> {
    /// The image topic's messages (at least two) and the vector streams, decoded up front
    /// (they are small) with their lengths checked.
    fn streams(&self, mapping: &Mapping, image_topic: &str) -> Result<Streams<'a>, DataError> {
        let images = self.on(&self.find(image_topic)?);
        if images.len() < 2 {
            return Err(invalid(
                self.path,
                format!(
                    "topic `{image_topic}` has {} messages; at least 2 are needed",
                    images.len()
                ),
            ));
        }
        let action_topic = mapping.action_topic.as_deref().unwrap_or_default();
        Ok(Streams {
            image_times: images.iter().map(|m| m.time).collect(),
            images,
            actions: self.vectors(action_topic, mapping.joint_field)?,
            state: match &mapping.state_topic {
                Some(topic) => Some(self.vectors(topic, mapping.joint_field)?),
                None => None,
            },
            rewards: match &mapping.reward_topic {
                Some(topic) => Some(self.rewards(topic)?),
                None => None,
            },
        })
    }

    fn topics(&self) -> Vec<&str> {
        let mut t: Vec<&str> = self.channels.values().map(|c| c.topic.as_str()).collect();
        t.dedup();
        t
    }

    /// The channels of `topic`; an error naming the file's topics when it has none.
    fn find(&self, topic: &str) -> Result<Vec<u16>, DataError> {
        let ids: Vec<u16> = self
            .channels
            .iter()
            .filter(|(_, c)| c.topic == topic)
            .map(|(id, _)| *id)
            .collect();
        if ids.is_empty() {
            return Err(invalid(
                self.path,
                format!(
                    "topic `{topic}` is not in the file (it has {:?})",
                    self.topics()
                ),
            ));
        }
        Ok(ids)
    }

    fn on(&self, ids: &[u16]) -> Vec<&'a Message> {
        self.messages
            .iter()
            .filter(|m| ids.contains(&m.channel))
            .collect()
    }

    /// The mapping's camera topic, or the file's one image topic.
    fn image_topic(&self, mapping: &Mapping) -> Result<String, DataError> {
        if let Some(topic) = &mapping.image_topic {
            return Ok(topic.clone());
        }
        let mut images: Vec<&str> = self
            .channels
            .values()
            .filter(|c| IMAGE_SCHEMAS.contains(&c.schema.as_str()))
            .map(|c| c.topic.as_str())
            .collect();
        images.dedup();
        match images.as_slice() {
            [one] => Ok((*one).to_owned()),
            [] => Err(invalid(
                self.path,
                format!("no image topic (topics: {:?})", self.topics()),
            )),
            many => Err(invalid(
                self.path,
                format!("several image topics {many:?}: choose one with `image_topic`"),
            )),
        }
    }

    /// A JSON reward topic: `reward` and `success` of each message.
    fn rewards(&self, topic: &str) -> Result<Stream<(f32, bool)>, DataError> {
        let mut times = Vec::new();
        let mut values = Vec::new();
        for (k, m) in self.on(&self.find(topic)?).into_iter().enumerate() {
            let v: serde_json::Value = serde_json::from_slice(&m.data).map_err(|e| {
                invalid(
                    self.path,
                    format!("topic `{topic}` message {k}: not JSON: {e}"),
                )
            })?;
            times.push(m.time);
            values.push((
                v["reward"].as_f64().unwrap_or(0.0) as f32,
                v["success"].as_bool().unwrap_or(false),
            ));
        }
        Ok(Stream {
            times,
            values,
            names: vec![],
        })
    }

    /// A vector topic decoded, every message as long as the first; values are named by the
    /// messages where they name them, else `topic_i`.
    fn vectors(&self, topic: &str, field: JointField) -> Result<Stream<Vec<f32>>, DataError> {
        let path = self.path;
        let mut times = Vec::new();
        let mut values: Vec<Vec<f32>> = Vec::new();
        let mut names = None;
        for (k, m) in self.on(&self.find(topic)?).into_iter().enumerate() {
            let (v, n) = decode_vector(&self.channels[&m.channel], &m.data, field)
                .map_err(|e| invalid(path, format!("topic `{topic}` message {k}: {e}")))?;
            if let Some(first) = values.first()
                && first.len() != v.len()
            {
                return Err(invalid(
                    path,
                    format!(
                        "topic `{topic}` message {k}: {} values, message 0 had {}",
                        v.len(),
                        first.len()
                    ),
                ));
            }
            names = names.or(n);
            times.push(m.time);
            values.push(v);
        }
        if values.is_empty() {
            return Err(invalid(path, format!("topic `{topic}` has no messages")));
        }
        let dims = values[0].len();
        let names = names.unwrap_or_else(|| {
            let stem = topic.trim_start_matches('/').replace('/', ".");
            (0..dims).map(|i| format!("{stem}_{i}")).collect()
        });
        Ok(Stream {
            times,
            values,
            names,
        })
    }

    /// Where each episode starts (log time) and, from JSON markers (our export's
    /// `/episode`), its task and policy.
    fn segments(
        &self,
        mapping: &Mapping,
        image_times: &[u64],
    ) -> Result<(Vec<u64>, Vec<Named>), DataError> {
        let mut starts = vec![image_times[0]];
        let mut names = Vec::new();
        match &mapping.episodes {
            Boundaries::File => {}
            Boundaries::Gap(seconds) => {
                let gap = (seconds * 1e9) as u64;
                starts.extend(
                    image_times
                        .windows(2)
                        .filter(|w| w[1] - w[0] > gap)
                        .map(|w| w[1]),
                );
            }
            Boundaries::Topic(topic) => {
                let markers = self.on(&self.find(topic)?);
                starts = markers.iter().map(|m| m.time).collect();
                names = markers
                    .iter()
                    .map(|m| {
                        let body: Option<serde_json::Value> = (self.channels[&m.channel].encoding
                            == "json")
                            .then(|| serde_json::from_slice(&m.data).ok())
                            .flatten();
                        let text = |key: &str| {
                            body.as_ref()
                                .and_then(|b| b.get(key))
                                .and_then(|v| v.as_str())
                                .map(str::to_owned)
                        };
                        (text("task"), text("policy"))
                    })
                    .collect();
                if starts.is_empty() {
                    return Err(invalid(self.path, "the episode topic has no messages"));
                }
            }
        }
        Ok((starts, names))
    }
}

/// Frames per second: the mapping's `rate`, or the median camera interval (gaps between
/// episodes do not slow it down).
fn frame_rate(path: &Path, mapping: &Mapping, image_times: &[u64]) -> Result<f64, DataError> {
    match mapping.rate {
        Some(r) if r > 0.0 && r.is_finite() => Ok(f64::from(r)),
        Some(r) => Err(invalid(path, format!("rate {r} is not a positive number"))),
        None => {
            let mut intervals: Vec<u64> = image_times.windows(2).map(|w| w[1] - w[0]).collect();
            intervals.sort_unstable();
            Ok(1e9 / (intervals[intervals.len() / 2].max(1) as f64))
        }
    }
}

/// An episode's task and policy as its marker names them.
type Named = (Option<String>, Option<String>);

/// One episode's steps and their frame size.
type SegmentSteps = (Vec<Step>, [u32; 2]);

/// One episode's stretch of log time, `[start, end)`, sampled every `period` ns.
struct Segment {
    index: usize,
    start: u64,
    end: u64,
    period: u64,
}

/// The camera's messages and the decoded streams sampled at its ticks.
struct Streams<'a> {
    images: Vec<&'a Message>,
    image_times: Vec<u64>,
    actions: Stream<Vec<f32>>,
    state: Option<Stream<Vec<f32>>>,
    rewards: Option<Stream<(f32, bool)>>,
}

impl Streams<'_> {
    /// The steps of one segment and their frame size; `None` where the streams do not
    /// overlap for two ticks.
    fn steps(
        &self,
        rec: &Kept<'_>,
        image_topic: &str,
        mapping: &Mapping,
        options: &Options,
        segment: &Segment,
        alignment: &mut Alignment,
    ) -> Result<Option<SegmentSteps>, DataError> {
        let Segment {
            index: k,
            start,
            end,
            period,
        } = *segment;
        // Ticks run where every stream has begun (and, for `hold`, has a message to hold).
        // The first and last time of a (sorted) stream inside [start, end).
        let in_segment = |times: &[u64]| -> Option<(u64, u64)> {
            let (from, to) = (
                times.partition_point(|&t| t < start),
                times.partition_point(|&t| t < end),
            );
            (from < to).then(|| (times[from], times[to - 1]))
        };
        // The last camera frame may come a period after the last action: the terminal frame,
        // the observation the last action led to (our export writes no action there).
        let actions = in_segment(&self.actions.times).map(|(first, last)| (first, last + period));
        let mut ranges = vec![in_segment(&self.image_times), actions];
        if let Some(state) = &self.state {
            ranges.push(in_segment(&state.times));
        }
        let Some(ranges) = ranges.into_iter().collect::<Option<Vec<_>>>() else {
            return Ok(None);
        };
        let Some(ticks) = grid(&self.image_times, &ranges, period, mapping.align) else {
            return Ok(None);
        };
        let picked: Vec<usize> = ticks
            .iter()
            .map(|&t| pick(&self.image_times, t, mapping.align).unwrap_or(0))
            .collect();
        alignment.add(&picked);
        let path = rec.path;
        let frames: Vec<Rgb> = picked
            .par_iter()
            .map(|&i| {
                let m = self.images[i];
                decode_image(&rec.channels[&m.channel], &m.data)
                    .map(|rgb| rgb.fit(options.image_size))
                    .map_err(|e| invalid(path, format!("topic `{image_topic}` message {i}: {e}")))
            })
            .collect::<Result<_, _>>()?;
        let size = common_size(&frames).map_err(|e| invalid(path, format!("episode {k}: {e}")))?;
        let last_tick = ticks.len() - 1;
        let steps = ticks
            .iter()
            .zip(frames)
            .enumerate()
            .map(|(i, (&t, image))| {
                let action = self.actions.at(t, mapping.align).clone();
                let state = self
                    .state
                    .as_ref()
                    .map(|s| s.at(t, mapping.align).clone())
                    .unwrap_or_default();
                let at_end = mapping.success_at_end && i == last_tick;
                let (reward, success) = match &self.rewards {
                    Some(stream) => *stream.at(t, mapping.align),
                    None => (f32::from(u8::from(at_end)), at_end),
                };
                Step {
                    image,
                    state,
                    action,
                    reward,
                    success: success || at_end,
                }
            })
            .collect();
        Ok(Some((steps, size)))
    }
}

/// The ticks of one episode: every `period` from its first camera frame, while every stream
/// has begun and not yet ended (`ranges`: each stream's first and last time in the episode,
/// the camera's first). Under `nearest` a stream may begin or end up to half a period from a
/// tick, so a camera frame recorded a few milliseconds before the first action still starts
/// the episode; under `hold` the other streams must have begun by the first tick. `None`
/// with fewer than two ticks.
fn grid(camera: &[u64], ranges: &[(u64, u64)], period: u64, align: Align) -> Option<Vec<u64>> {
    let slack = if align.is_nearest() { period / 2 } else { 0 };
    let (first_frame, last_frame) = *ranges.first()?;
    let others_begin = ranges[1..].iter().map(|r| r.0).max().unwrap_or(first_frame);
    let others_end = ranges[1..].iter().map(|r| r.1).min().unwrap_or(last_frame);
    let from = camera.partition_point(|&t| t < first_frame.max(others_begin.saturating_sub(slack)));
    let t0 = *camera.get(from)?;
    let t1 = last_frame.min(others_end.saturating_add(slack));
    let ticks: Vec<u64> = (0..)
        .map(|i| t0 + i * period)
        .take_while(|&t| t <= t1)
        .collect();
    (ticks.len() >= 2).then_some(ticks)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pick_nearest_and_hold() {
        let times = [10, 20, 30];
        assert_eq!(pick(&times, 5, Align::Hold), None);
        assert_eq!(pick(&times, 5, Align::Nearest), Some(0));
        assert_eq!(pick(&times, 24, Align::Nearest), Some(1));
        assert_eq!(pick(&times, 26, Align::Nearest), Some(2));
        assert_eq!(pick(&times, 29, Align::Hold), Some(1));
        assert_eq!(pick(&times, 30, Align::Hold), Some(2));
        assert_eq!(pick(&times, 99, Align::Nearest), Some(2));
    }
}
