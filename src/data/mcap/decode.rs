//! Decoding one message of a kept channel: a vector (ROS 2 CDR `JointState`, `Float*Array`,
//! any message by its `ros2msg` definition, or JSON) or an image (ROS 2 `Image` /
//! `CompressedImage`, Foxglove `RawImage` / `CompressedImage`).

use super::{Channel, IMAGE_SCHEMAS, JointField, foxglove, ros2};
use crate::data::frames::{self, FrameError, Rgb};

/// Why one message could not be decoded (the caller adds the file, topic and message).
#[derive(Debug, thiserror::Error)]
pub(super) enum MessageError {
    #[error(transparent)]
    Cdr(#[from] ros2::CdrError),
    #[error(transparent)]
    Foxglove(#[from] foxglove::FoxgloveError),
    #[error(transparent)]
    Frame(#[from] FrameError),
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("{0}")]
    Definition(String),
    #[error("JSON message has no `action`, `state` or `data` array")]
    NoArray,
    #[error("a non-number in the array")]
    NotANumber,
    #[error("schema `{schema}` ({encoding}) is not a supported {kind} message ({supported})")]
    Schema {
        schema: String,
        encoding: String,
        kind: &'static str,
        supported: String,
    },
}

/// A decoded vector message: its values and, when the message names them, the names.
pub(super) fn decode_vector(
    channel: &Channel,
    data: &[u8],
    field: JointField,
) -> Result<(Vec<f32>, Option<Vec<String>>), MessageError> {
    let narrow = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    match (channel.schema.as_str(), channel.encoding.as_str()) {
        ("sensor_msgs/msg/JointState", "cdr") => {
            let m: ros2::JointState = ros2::decode(data)?;
            let values = match field {
                JointField::Position => m.position,
                JointField::Velocity => m.velocity,
                JointField::Effort => m.effort,
            };
            let names = (m.name.len() == values.len()).then_some(m.name);
            Ok((narrow(&values), names))
        }
        ("geometry_msgs/msg/Twist" | "geometry_msgs/msg/TwistStamped", "cdr") => {
            let t = if channel.schema.ends_with("Stamped") {
                ros2::decode::<ros2::TwistStamped>(data)?.twist
            } else {
                ros2::decode::<ros2::Twist>(data)?
            };
            let names = [
                "linear.x",
                "linear.y",
                "linear.z",
                "angular.x",
                "angular.y",
                "angular.z",
            ];
            Ok((
                narrow(&[
                    t.linear.x,
                    t.linear.y,
                    t.linear.z,
                    t.angular.x,
                    t.angular.y,
                    t.angular.z,
                ]),
                Some(names.map(str::to_owned).to_vec()),
            ))
        }
        ("std_msgs/msg/Float32MultiArray", "cdr") => {
            Ok((ros2::decode::<ros2::MultiArray<f32>>(data)?.data, None))
        }
        ("std_msgs/msg/Float64MultiArray", "cdr") => Ok((
            narrow(&ros2::decode::<ros2::MultiArray<f64>>(data)?.data),
            None,
        )),
        (_, "json") => {
            let value: serde_json::Value = serde_json::from_slice(data)?;
            let values = ["action", "state", "data"]
                .iter()
                .find_map(|key| value[key].as_array())
                .ok_or(MessageError::NoArray)?;
            let values = values
                .iter()
                // JSON has no NaN: writers (ours among them) put null for it.
                .map(|v| match v {
                    serde_json::Value::Null => Ok(f32::NAN),
                    v => v.as_f64().map(|x| x as f32).ok_or(MessageError::NotANumber),
                })
                .collect::<Result<Vec<f32>, _>>()?;
            let names = value["names"].as_array().map(|names| {
                names
                    .iter()
                    .map(|n| n.as_str().unwrap_or_default().to_owned())
                    .collect()
            });
            Ok((values, names))
        }
        // A camera is not a vector, though its definition would read as numbers.
        (_, "cdr")
            if !IMAGE_SCHEMAS.contains(&channel.schema.as_str())
                && let Some(reflected) = channel.reflected() =>
        {
            let (values, names) = reflected?.numbers(data)?;
            Ok((narrow(&values), Some(names)))
        }
        (schema, encoding) => Err(MessageError::Schema {
            schema: schema.to_owned(),
            encoding: encoding.to_owned(),
            kind: "vector",
            supported: "JointState, Twist, TwistStamped, Float32MultiArray, Float64MultiArray or \
                        any message whose channel carries its ros2msg definition, in CDR; or \
                        JSON with `action`"
                .to_owned(),
        }),
    }
}

pub(super) fn decode_image(channel: &Channel, data: &[u8]) -> Result<Rgb, MessageError> {
    Ok(match (channel.schema.as_str(), channel.encoding.as_str()) {
        ("sensor_msgs/msg/Image", "cdr") => {
            let m: ros2::Image = ros2::decode(data)?;
            frames::from_raw(&m.encoding, m.width, m.height, m.step, m.data)?
        }
        ("sensor_msgs/msg/CompressedImage", "cdr") => {
            frames::decode(ros2::decode::<ros2::CompressedImage>(data)?.data)?
        }
        (schema @ ("foxglove.RawImage" | "foxglove.CompressedImage"), encoding) => {
            match foxglove::decode(schema, encoding, data)? {
                foxglove::Decoded::Raw(m) => {
                    frames::from_raw(&m.encoding, m.width, m.height, m.step, &m.data)?
                }
                foxglove::Decoded::Compressed(m) => frames::decode(&m.data)?,
            }
        }
        (schema, encoding) => {
            return Err(MessageError::Schema {
                schema: schema.to_owned(),
                encoding: encoding.to_owned(),
                kind: "image",
                supported: IMAGE_SCHEMAS.join(", "),
            });
        }
    })
}
