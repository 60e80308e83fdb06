//! Writing MCAP: the channels an export writes (Foxglove images, JSON action, state, reward
//! and episode messages) and the mapping that reads them back.

use std::collections::BTreeMap;
use std::path::Path;

use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::json;

use super::foxglove;
use super::{Align, Boundaries, JointField, Mapping, invalid};
use crate::data::dataset::Dataset;
use crate::data::trajectory::DataError;

/// How exported frames are stored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ImageChannel {
    /// `foxglove.RawImage`, rgb8.
    #[default]
    Raw,
    /// `foxglove.CompressedImage`, PNG.
    Compressed,
}

/// Channels of an export.
pub const CAMERA_TOPIC: &str = "/camera";
pub const ACTION_TOPIC: &str = "/action";
/// The schema of our export's action channel, by which [`read`] knows the file.
pub(super) const ACTION_SCHEMA: &str = "flywheel.Action";
pub const REWARD_TOPIC: &str = "/reward";
pub const STATE_TOPIC: &str = "/state";
pub const EPISODE_TOPIC: &str = "/episode";

/// Writes trajectories as MCAP: `/camera` (Foxglove image, protobuf), `/action` (JSON
/// `action` + `names`; none at an episode's terminal frame, after its last action), `/state` (JSON `state` + `names`, when the data has state), `/reward` (JSON `reward`, `success`, `done`) and `/episode` (JSON,
/// one message at each episode's start), on one timeline with a second between episodes, so
/// `ingest` with `episodes: {topic: /episode}` reads it back. Written to `<out>.partial`,
/// then renamed.
pub fn write(dataset: &Dataset, out: &Path, images: ImageChannel) -> Result<(), DataError> {
    let partial = out.with_extension("mcap.partial");
    let fail = |e: ::mcap::McapError| invalid(out, format!("MCAP: {e}"));
    let file = std::fs::File::create(&partial).map_err(DataError::io(&partial))?;
    let mut writer = ::mcap::WriteOptions::new()
        .profile("")
        .library("flywheel")
        .create(std::io::BufWriter::new(file))
        .map_err(fail)?;
    let compressed = images == ImageChannel::Compressed;
    let meta = &dataset.meta;
    let channels =
        Channels::add(&mut writer, compressed, !meta.state_names.is_empty()).map_err(fail)?;
    let (width, height) = (meta.image_width, meta.image_height);
    let period = (1e9 / f64::from(meta.fps.max(1e-3))) as u64;
    let mut time = 0u64;
    let mut sequence = 0u32;
    for episode in &dataset.episodes {
        let encoded: Vec<Vec<u8>> = episode
            .frames
            .par_iter()
            .map(|f| {
                if compressed {
                    crate::data::trajectory::encode_png(&f.image, width, height)
                } else {
                    Ok(f.image.clone())
                }
            })
            .collect::<Result<_, _>>()
            .map_err(|e| invalid(out, format!("cannot encode a frame: {e}")))?;
        let mut put = |writer: &mut ::mcap::Writer<_>, channel_id: u16, time: u64, data: &[u8]| {
            sequence += 1;
            writer.write_to_known_channel(
                &::mcap::records::MessageHeader {
                    channel_id,
                    sequence,
                    log_time: time,
                    publish_time: time,
                },
                data,
            )
        };
        let header = json!({
            "episode": episode.index, "task": episode.task, "policy": episode.policy,
            "success": episode.success, "steps": episode.transitions().count()});
        put(
            &mut writer,
            channels.episode,
            time,
            header.to_string().as_bytes(),
        )
        .map_err(fail)?;
        for (step, (frame, data)) in episode.frames.iter().zip(encoded).enumerate() {
            let t = time + step as u64 * period;
            let image = image_message(compressed, data, width, height, t);
            put(&mut writer, channels.camera, t, &image).map_err(fail)?;
            // The terminal frame (the observation after the last action) has no action.
            if !frame.terminal {
                let a = json!({"episode": episode.index, "step": step, "action": frame.action, "names": meta.action_names});
                put(&mut writer, channels.action, t, a.to_string().as_bytes()).map_err(fail)?;
            }
            if let Some(channel) = channels.state {
                let body = json!({"episode": episode.index, "step": step, "state": frame.state, "names": meta.state_names});
                put(&mut writer, channel, t, body.to_string().as_bytes()).map_err(fail)?;
            }
            let r = json!({"episode": episode.index, "step": step, "reward": frame.reward,
                "success": frame.success, "done": frame.done});
            put(&mut writer, channels.reward, t, r.to_string().as_bytes()).map_err(fail)?;
        }
        time += episode.frames.len() as u64 * period + 1_000_000_000;
    }
    writer.finish().map_err(fail)?;
    drop(writer);
    std::fs::rename(&partial, out).map_err(DataError::io(out))
}

/// The channels [`write`] writes, with their schemas.
struct Channels {
    camera: u16,
    action: u16,
    reward: u16,
    /// Only when the data has state.
    state: Option<u16>,
    episode: u16,
}

impl Channels {
    fn add<W: std::io::Write + std::io::Seek>(
        writer: &mut ::mcap::Writer<W>,
        compressed: bool,
        with_state: bool,
    ) -> Result<Channels, ::mcap::McapError> {
        let image_schema = if compressed {
            "foxglove.CompressedImage"
        } else {
            "foxglove.RawImage"
        };
        let camera_schema =
            writer.add_schema(image_schema, "protobuf", &foxglove::schema(compressed))?;
        let no_metadata = BTreeMap::new();
        let camera = writer.add_channel(camera_schema, CAMERA_TOPIC, "protobuf", &no_metadata)?;
        let mut json_channel = |name: &str, topic: &str, schema: serde_json::Value| {
            let id = writer.add_schema(name, "jsonschema", schema.to_string().as_bytes())?;
            writer.add_channel(id, topic, "json", &no_metadata)
        };
        let number = json!({"type": "number"});
        let integer = json!({"type": "integer"});
        // `action` or `state` per step, with the names of its values.
        let vector_schema = |key: &str| {
            json!({"type": "object", "properties": {
                "episode": integer, "step": integer,
                key: {"type": "array", "items": number},
                "names": {"type": "array", "items": {"type": "string"}}}})
        };
        let action = json_channel(ACTION_SCHEMA, ACTION_TOPIC, vector_schema("action"))?;
        let reward = json_channel(
            "flywheel.Reward",
            REWARD_TOPIC,
            json!({"type": "object", "properties": {
                "episode": integer, "step": integer, "reward": number,
                "success": {"type": "boolean"}, "done": {"type": "boolean"}}}),
        )?;
        let state = if with_state {
            Some(json_channel(
                "flywheel.State",
                STATE_TOPIC,
                vector_schema("state"),
            )?)
        } else {
            None
        };
        let episode = json_channel(
            "flywheel.Episode",
            EPISODE_TOPIC,
            json!({"type": "object", "properties": {
                "episode": integer, "task": {"type": "string"}, "policy": {"type": "string"},
                "success": {"type": "boolean"}, "steps": integer}}),
        )?;
        Ok(Channels {
            camera,
            action,
            reward,
            state,
            episode,
        })
    }
}

/// One `/camera` message: a Foxglove `CompressedImage` of PNG bytes or a `RawImage` of rgb8
/// pixels, stamped `nanos`.
fn image_message(compressed: bool, data: Vec<u8>, width: u32, height: u32, nanos: u64) -> Vec<u8> {
    let stamp = Some(foxglove::Timestamp::from_nanos(nanos));
    if compressed {
        prost::Message::encode_to_vec(&foxglove::CompressedImage {
            timestamp: stamp,
            frame_id: "camera".into(),
            data,
            format: "png".into(),
        })
    } else {
        prost::Message::encode_to_vec(&foxglove::RawImage {
            timestamp: stamp,
            frame_id: "camera".into(),
            width,
            height,
            encoding: "rgb8".into(),
            step: width * 3,
            data,
        })
    }
}

/// Reads what [`write`] wrote: the mapping for an exported file (`with_state` when it has a
/// `/state` channel).
pub fn export_mapping(with_state: bool) -> Mapping {
    Mapping {
        image_topic: Some(CAMERA_TOPIC.into()),
        action_topic: Some(ACTION_TOPIC.into()),
        state_topic: with_state.then(|| STATE_TOPIC.into()),
        joint_field: JointField::Position,
        rate: None,
        align: Align::Nearest,
        episodes: Boundaries::Topic(EPISODE_TOPIC.into()),
        task: None,
        reward_topic: Some(REWARD_TOPIC.into()),
        success_at_end: false,
    }
}
