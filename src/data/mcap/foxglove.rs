//! Foxglove's image schemas (`foxglove.RawImage`, `foxglove.CompressedImage`): decoded from
//! protobuf or JSON, and written as protobuf with the file descriptors Foxglove, rerun and
//! Python's `mcap-protobuf-support` decode with. Field numbers follow foxglove/schemas.

use base64::Engine;
use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};
use serde::Deserialize;

/// `google.protobuf.Timestamp`.
#[derive(Clone, PartialEq, Message)]
pub struct Timestamp {
    #[prost(int64, tag = "1")]
    pub seconds: i64,
    #[prost(int32, tag = "2")]
    pub nanos: i32,
}

impl Timestamp {
    pub fn from_nanos(ns: u64) -> Timestamp {
        Timestamp {
            seconds: (ns / 1_000_000_000) as i64,
            nanos: (ns % 1_000_000_000) as i32,
        }
    }
}

/// `foxglove.RawImage`.
#[derive(Clone, PartialEq, Message)]
pub struct RawImage {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "7")]
    pub frame_id: String,
    #[prost(fixed32, tag = "2")]
    pub width: u32,
    #[prost(fixed32, tag = "3")]
    pub height: u32,
    #[prost(string, tag = "4")]
    pub encoding: String,
    #[prost(fixed32, tag = "5")]
    pub step: u32,
    #[prost(bytes = "vec", tag = "6")]
    pub data: Vec<u8>,
}

/// `foxglove.CompressedImage`.
#[derive(Clone, PartialEq, Message)]
pub struct CompressedImage {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "4")]
    pub frame_id: String,
    #[prost(bytes = "vec", tag = "2")]
    pub data: Vec<u8>,
    #[prost(string, tag = "3")]
    pub format: String,
}

/// The JSON form of either image (Foxglove's JSON schemas carry bytes as base64).
#[derive(Deserialize)]
struct JsonImage {
    #[serde(default)]
    width: u32,
    #[serde(default)]
    height: u32,
    #[serde(default)]
    encoding: String,
    #[serde(default)]
    step: u32,
    data: String,
}

/// A Foxglove image of either kind, decoded from `encoding` (`protobuf` or `json`).
pub enum Decoded {
    Raw(RawImage),
    Compressed(CompressedImage),
}

/// Why a Foxglove image message could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum FoxgloveError {
    #[error("protobuf: {0}")]
    Protobuf(#[from] prost::DecodeError),
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("JSON field `data`: not base64: {0}")]
    Base64(#[from] base64::DecodeError),
    #[error("message encoding `{encoding}` is not supported for {schema} (protobuf, json)")]
    Encoding { schema: String, encoding: String },
}

pub fn decode(schema: &str, encoding: &str, bytes: &[u8]) -> Result<Decoded, FoxgloveError> {
    let compressed = schema == "foxglove.CompressedImage";
    match encoding {
        "protobuf" if compressed => Ok(Decoded::Compressed(CompressedImage::decode(bytes)?)),
        "protobuf" => Ok(Decoded::Raw(RawImage::decode(bytes)?)),
        "json" => {
            let image: JsonImage = serde_json::from_slice(bytes)?;
            let data = base64::engine::general_purpose::STANDARD.decode(image.data.as_bytes())?;
            Ok(if compressed {
                Decoded::Compressed(CompressedImage {
                    timestamp: None,
                    frame_id: String::new(),
                    data,
                    format: String::new(),
                })
            } else {
                Decoded::Raw(RawImage {
                    timestamp: None,
                    frame_id: String::new(),
                    width: image.width,
                    height: image.height,
                    encoding: image.encoding,
                    step: image.step,
                    data,
                })
            })
        }
        other => Err(FoxgloveError::Encoding {
            schema: schema.to_owned(),
            encoding: other.to_owned(),
        }),
    }
}

fn field(name: &str, number: i32, kind: Type, type_name: Option<&str>) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.into()),
        number: Some(number),
        label: Some(Label::Optional as i32),
        r#type: Some(kind as i32),
        type_name: type_name.map(str::to_owned),
        json_name: Some(name.into()),
        ..Default::default()
    }
}

fn timestamp_file() -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some("google/protobuf/timestamp.proto".into()),
        package: Some("google.protobuf".into()),
        message_type: vec![DescriptorProto {
            name: Some("Timestamp".into()),
            field: vec![
                field("seconds", 1, Type::Int64, None),
                field("nanos", 2, Type::Int32, None),
            ],
            ..Default::default()
        }],
        syntax: Some("proto3".into()),
        ..Default::default()
    }
}

/// The `protobuf` schema data (a serialised `FileDescriptorSet`) of `foxglove.RawImage` or,
/// with `compressed`, `foxglove.CompressedImage`.
pub fn schema(compressed: bool) -> Vec<u8> {
    let stamp = Some(".google.protobuf.Timestamp");
    let (name, fields) = if compressed {
        (
            "CompressedImage",
            vec![
                field("timestamp", 1, Type::Message, stamp),
                field("frame_id", 4, Type::String, None),
                field("data", 2, Type::Bytes, None),
                field("format", 3, Type::String, None),
            ],
        )
    } else {
        (
            "RawImage",
            vec![
                field("timestamp", 1, Type::Message, stamp),
                field("frame_id", 7, Type::String, None),
                field("width", 2, Type::Fixed32, None),
                field("height", 3, Type::Fixed32, None),
                field("encoding", 4, Type::String, None),
                field("step", 5, Type::Fixed32, None),
                field("data", 6, Type::Bytes, None),
            ],
        )
    };
    let file = FileDescriptorProto {
        name: Some(format!("foxglove/{name}.proto")),
        package: Some("foxglove".into()),
        dependency: vec!["google/protobuf/timestamp.proto".into()],
        message_type: vec![DescriptorProto {
            name: Some(name.into()),
            field: fields,
            ..Default::default()
        }],
        syntax: Some("proto3".into()),
        ..Default::default()
    };
    FileDescriptorSet {
        file: vec![timestamp_file(), file],
    }
    .encode_to_vec()
}
