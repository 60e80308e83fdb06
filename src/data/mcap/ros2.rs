//! The ROS 2 messages we read from bags, decoded from CDR with serde (`re_cdr`), and their
//! `.msg` definitions (so our own writer, used by the benchmark, produces bags ROS 2 tools
//! read).

use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Deserialize, Serialize)]
pub struct Image<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    #[serde(borrow, with = "serde_bytes")]
    pub data: &'a [u8],
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Deserialize, Serialize)]
pub struct CompressedImage<'a> {
    pub header: Header,
    pub format: String,
    #[serde(borrow, with = "serde_bytes")]
    pub data: &'a [u8],
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Default, Deserialize, Serialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Default, Deserialize, Serialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Debug, Default, Deserialize, Serialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistStamped`.
#[derive(Debug, Default, Deserialize, Serialize)]
pub struct TwistStamped {
    pub header: Header,
    pub twist: Twist,
}

/// `std_msgs/msg/MultiArrayDimension`.
#[derive(Debug, Default, Deserialize, Serialize)]
pub struct MultiArrayDimension {
    pub label: String,
    pub size: u32,
    pub stride: u32,
}

/// `std_msgs/msg/MultiArrayLayout`.
#[derive(Debug, Default, Deserialize, Serialize)]
pub struct MultiArrayLayout {
    pub dim: Vec<MultiArrayDimension>,
    pub data_offset: u32,
}

/// `std_msgs/msg/Float32MultiArray` (and, with `T = f64`, `Float64MultiArray`).
#[derive(Debug, Default, Deserialize, Serialize)]
pub struct MultiArray<T> {
    pub layout: MultiArrayLayout,
    pub data: Vec<T>,
}

/// Why a CDR message could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    #[error("{0} bytes: too short for a CDR header")]
    Short(usize),
    #[error("CDR representation {0:02x} {1:02x} is not plain CDR (00 00 or 00 01)")]
    Representation(u8, u8),
    #[error("CDR: {0}")]
    Payload(#[from] re_cdr::Error),
}

/// Decodes a CDR message: a 4-byte encapsulation header (`00 00` big-endian, `00 01`
/// little-endian plain CDR) then the payload, aligned from the payload's start.
pub fn decode<'a, T: Deserialize<'a>>(bytes: &'a [u8]) -> Result<T, CdrError> {
    let Some(([a, b, _, _], payload)) = bytes.split_first_chunk::<4>() else {
        return Err(CdrError::Short(bytes.len()));
    };
    let (value, _) = match [*a, *b] {
        [0x00, 0x01] => re_cdr::from_bytes::<T, re_cdr::LittleEndian>(payload)?,
        [0x00, 0x00] => re_cdr::from_bytes::<T, re_cdr::BigEndian>(payload)?,
        _ => return Err(CdrError::Representation(*a, *b)),
    };
    Ok(value)
}

/// Encodes a message as little-endian plain CDR with its header.
pub fn encode<T: Serialize>(message: &T) -> Result<Vec<u8>, CdrError> {
    let payload = re_cdr::to_vec::<T, re_cdr::LittleEndian>(message)?;
    let mut out = vec![0x00, 0x01, 0x00, 0x00];
    out.extend(payload);
    Ok(out)
}

const SEPARATOR: &str =
    "================================================================================";

fn with_dependencies(main: &str, dependencies: &[(&str, &str)]) -> String {
    let mut text = main.trim_end().to_owned();
    for (name, body) in dependencies {
        text.push_str(&format!("\n{SEPARATOR}\nMSG: {name}\n{}", body.trim_end()));
    }
    text
}

const TIME: (&str, &str) = ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec");
const HEADER: (&str, &str) = (
    "std_msgs/Header",
    "builtin_interfaces/Time stamp\nstring frame_id",
);

/// The `ros2msg` schema text of `sensor_msgs/msg/Image`.
pub fn image_msgdef() -> String {
    with_dependencies(
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data",
        &[HEADER, TIME],
    )
}

/// The `ros2msg` schema text of `sensor_msgs/msg/JointState`.
pub fn joint_state_msgdef() -> String {
    with_dependencies(
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort",
        &[HEADER, TIME],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_round_trip_with_header_and_alignment() {
        let state = JointState {
            header: Header {
                stamp: Time { sec: 3, nanosec: 7 },
                frame_id: "base".into(),
            },
            name: vec!["j0".into(), "j1".into()],
            position: vec![0.5, -1.25],
            velocity: vec![],
            effort: vec![],
        };
        let bytes = encode(&state).unwrap();
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        let back: JointState = decode(&bytes).unwrap();
        assert_eq!(back.name, state.name);
        assert_eq!(back.position, state.position);
        assert_eq!(back.header.stamp.nanosec, 7);
        assert!(decode::<JointState>(&bytes[..bytes.len() - 3]).is_err());
        assert!(decode::<JointState>(&[0, 7, 0, 0, 1]).is_err());
    }
}
