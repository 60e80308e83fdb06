//! The ROS 2 messages we read from bags, decoded from CDR with serde (`re_cdr`), and their
//! `.msg` definitions (so our own writer, used by the benchmark, produces bags ROS 2 tools
//! read); any other message type is read through the `ros2msg` definition its channel
//! carries ([`Reflected`], with rerun's `re_ros_msg`).

use std::collections::{BTreeMap, HashMap};

use re_ros_msg::MessageSchema;
use re_ros_msg::deserialize::primitive_array::PrimitiveArray;
use re_ros_msg::deserialize::{TypeResolver, Value, decode_message};
use re_ros_msg::message_spec::{ComplexType, MessageSpecification, Type, message_package};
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
    #[error("its ros2msg definition of `{name}` does not parse: {message}")]
    Definition { name: String, message: String },
    #[error("the decoded message lacks field `{0}` of its definition")]
    Field(String),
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

/// A message type known only from the `ros2msg` definition its channel carries (the main
/// type's fields, then each type it uses after a `MSG: pkg/Type` line): decoded by walking
/// that definition, its numbers read in definition order.
pub struct Reflected {
    schema: MessageSchema,
    /// The used types by `pkg/Type` (and `pkg/msg/Type`, as some writers name them).
    types: HashMap<String, usize>,
}

impl Reflected {
    pub fn parse(name: &str, definition: &str) -> Result<Reflected, CdrError> {
        let schema = MessageSchema::parse(name, definition).map_err(|e| CdrError::Definition {
            name: name.to_owned(),
            message: format!("{e:#}"),
        })?;
        let mut types = HashMap::new();
        for (i, dependency) in schema.dependencies.iter().enumerate() {
            types.insert(dependency.name.clone(), i);
            types.insert(dependency.name.replacen("/msg/", "/", 1), i);
        }
        Ok(Reflected { schema, types })
    }

    /// The message's numbers in definition order, each with its path (`gripper`,
    /// `target[2]`, `offset.x`): booleans as 0 or 1; strings, and stamps (fields of type
    /// `std_msgs/Header` or `builtin_interfaces/*`, which say when, not what) left out.
    pub fn numbers(&self, bytes: &[u8]) -> Result<(Vec<f64>, Vec<String>), CdrError> {
        let Some(([a, b, _, _], payload)) = bytes.split_first_chunk::<4>() else {
            return Err(CdrError::Short(bytes.len()));
        };
        let spec = &self.schema.spec;
        let value = match [*a, *b] {
            [0x00, 0x01] => decode_message(
                &mut re_cdr::CdrReader::<re_cdr::LittleEndian>::new(payload),
                spec,
                self,
            )?,
            [0x00, 0x00] => decode_message(
                &mut re_cdr::CdrReader::<re_cdr::BigEndian>::new(payload),
                spec,
                self,
            )?,
            _ => return Err(CdrError::Representation(*a, *b)),
        };
        let mut out = (Vec::new(), Vec::new());
        if let Value::Message(fields) = &value {
            flatten(self, spec, fields, "", &mut out)?;
        }
        Ok(out)
    }
}

/// The used types by name, looked up as `re_ros_msg`'s `MapResolver` does (a relative name in
/// its scope's package), without building that map again for every message.
impl TypeResolver for Reflected {
    fn resolve(
        &self,
        scope: &MessageSpecification,
        ty: &ComplexType,
    ) -> Option<&MessageSpecification> {
        let name = match ty {
            ComplexType::Absolute { package, name } => format!("{package}/{name}"),
            ComplexType::Relative { name } => match message_package(&scope.name) {
                Some(package) => format!("{package}/{name}"),
                None => name.clone(),
            },
        };
        self.types.get(&name).map(|&i| &self.schema.dependencies[i])
    }
}

/// Appends the numbers of a decoded message of type `spec` to `out`, fields in `spec`'s order.
fn flatten(
    resolver: &Reflected,
    spec: &MessageSpecification,
    fields: &BTreeMap<String, Value>,
    prefix: &str,
    out: &mut (Vec<f64>, Vec<String>),
) -> Result<(), CdrError> {
    for field in &spec.fields {
        let name = format!("{prefix}{}", field.name);
        let value = fields
            .get(&field.name)
            .ok_or_else(|| CdrError::Field(name.clone()))?;
        flatten_value(resolver, spec, &field.ty, value, &name, out)?;
    }
    Ok(())
}

fn flatten_value(
    resolver: &Reflected,
    scope: &MessageSpecification,
    ty: &Type,
    value: &Value,
    name: &str,
    out: &mut (Vec<f64>, Vec<String>),
) -> Result<(), CdrError> {
    let mut push = |x: f64, name: String| {
        out.0.push(x);
        out.1.push(name);
    };
    match (ty, value) {
        (Type::Complex(complex), value) => {
            let Some(used) = resolver.resolve(scope, complex) else {
                return Ok(());
            };
            let used_name = used.name.replacen("/msg/", "/", 1);
            if used_name == "std_msgs/Header" || used_name.starts_with("builtin_interfaces/") {
                return Ok(());
            }
            match value {
                Value::Message(fields) => {
                    flatten(resolver, used, fields, &format!("{name}."), out)?
                }
                scalar => {
                    if let Some(x) = number(scalar) {
                        push(x, name.to_owned());
                    }
                }
            }
        }
        (_, Value::PrimitiveArray(array) | Value::PrimitiveSeq(array)) => {
            for (i, x) in numbers(array).into_iter().enumerate() {
                push(x, format!("{name}[{i}]"));
            }
        }
        (Type::Array { ty: element, .. }, Value::Array(items) | Value::Sequence(items)) => {
            for (i, item) in items.iter().enumerate() {
                flatten_value(resolver, scope, element, item, &format!("{name}[{i}]"), out)?;
            }
        }
        (_, scalar) => {
            if let Some(x) = number(scalar) {
                push(x, name.to_owned());
            }
        }
    }
    Ok(())
}

/// A scalar's value as a number (strings and compound values have none).
fn number(value: &Value) -> Option<f64> {
    Some(match *value {
        Value::Bool(v) => f64::from(u8::from(v)),
        Value::I8(v) => v.into(),
        Value::U8(v) => v.into(),
        Value::I16(v) => v.into(),
        Value::U16(v) => v.into(),
        Value::I32(v) => v.into(),
        Value::U32(v) => v.into(),
        Value::I64(v) => v as f64,
        Value::U64(v) => v as f64,
        Value::F32(v) => v.into(),
        Value::F64(v) => v,
        _ => return None,
    })
}

/// A primitive array's values as numbers (a string array has none).
fn numbers(array: &PrimitiveArray) -> Vec<f64> {
    fn all<T: Copy>(v: &[T], f: impl Fn(T) -> f64) -> Vec<f64> {
        v.iter().map(|&x| f(x)).collect()
    }
    match array {
        PrimitiveArray::Bool(v) => all(v, |x| f64::from(u8::from(x))),
        PrimitiveArray::I8(v) => all(v, f64::from),
        PrimitiveArray::U8(v) => all(v, f64::from),
        PrimitiveArray::I16(v) => all(v, f64::from),
        PrimitiveArray::U16(v) => all(v, f64::from),
        PrimitiveArray::I32(v) => all(v, f64::from),
        PrimitiveArray::U32(v) => all(v, f64::from),
        PrimitiveArray::I64(v) => all(v, |x| x as f64),
        PrimitiveArray::U64(v) => all(v, |x| x as f64),
        PrimitiveArray::F32(v) => all(v, f64::from),
        PrimitiveArray::F64(v) => v.clone(),
        PrimitiveArray::String(_) => Vec::new(),
    }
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

    /// A joint state with a header, names and `velocity`.
    fn joint_state(velocity: Vec<f64>) -> JointState {
        JointState {
            header: Header {
                stamp: Time { sec: 3, nanosec: 7 },
                frame_id: "base".into(),
            },
            name: vec!["j0".into(), "j1".into()],
            position: vec![0.5, -1.25],
            velocity,
            effort: vec![],
        }
    }

    #[test]
    fn cdr_round_trip_with_header_and_alignment() {
        let state = joint_state(vec![]);
        let bytes = encode(&state).unwrap();
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        let back: JointState = decode(&bytes).unwrap();
        assert_eq!(back.name, state.name);
        assert_eq!(back.position, state.position);
        assert_eq!(back.header.stamp.nanosec, 7);
        assert!(decode::<JointState>(&bytes[..bytes.len() - 3]).is_err());
        assert!(decode::<JointState>(&[0, 7, 0, 0, 1]).is_err());
    }

    #[test]
    fn a_message_read_through_its_definition_gives_its_numbers_in_order() {
        let bytes = encode(&joint_state(vec![2.0])).unwrap();
        let reflected =
            Reflected::parse("sensor_msgs/msg/JointState", &joint_state_msgdef()).unwrap();
        let (values, names) = reflected.numbers(&bytes).unwrap();
        // The header's stamp and the names (strings) are left out.
        assert_eq!(values, vec![0.5, -1.25, 2.0]);
        assert_eq!(names, vec!["position[0]", "position[1]", "velocity[0]"]);
        assert!(reflected.numbers(&bytes[..bytes.len() - 9]).is_err());
        let bad = Reflected::parse("my/msg/Bad", "float64 x\nnot a field line at all").err();
        assert!(matches!(bad, Some(CdrError::Definition { .. })), "{bad:?}");
    }
}
