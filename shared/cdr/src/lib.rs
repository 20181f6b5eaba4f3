//! The compact encoding of recorded and viewed messages: a ROS 2 message
//! definition (schema encoding `ros2msg`) per payload type and CDR
//! (message encoding `cdr`) per message, the pair that Foxglove and
//! Lichtblick decode natively and Python reads with `mcap-ros2-support`.
//!
//! # Why ros2msg + CDR
//!
//! - Every payload of `rig_msgs` is a flat `#[repr(C)]` struct of
//!   little-endian integers, IEEE 754 doubles and explicit, zero padding.
//!   Plain CDR (XCDR1, little-endian) lays out each primitive at an offset
//!   aligned to its size, counted from the end of the 4-byte encapsulation
//!   header. For these structs that is exactly the iceoryx2 payload: a
//!   message is the header followed by the payload's own bytes (tested for
//!   every topic), so a reader that knows the `rig_msgs` layouts needs no
//!   decoder at all.
//! - NaN and the infinities stay what they are: a double is its 8 bytes.
//!   (JSON, the format before, has no NaN and wrote `null`.)
//! - It is small: an 80-byte sensor frame is 84 bytes, against ~330 as
//!   JSON, and compresses better (no digits to print).
//! - Protobuf and flatbuffers would need a generated schema per type and
//!   an encoder per field; CDR is the payload as it is.
//!
//! # The schema
//!
//! [`message_definition`] writes the ROS 2 `.msg` text of a type from its
//! serde serialization (traced with `serde-reflection`): one line per
//! field, `<type> <name>`, in declaration order, fixed arrays as
//! `uint8[7]`, strings as `string`. Schema names follow ROS
//! (`rigstack/msg/SensorFrame`, [`schema_name`]); the iceoryx2 type name
//! with its layout version (`rigstack::SensorFrame/1`) is kept beside it by
//! the writer (channel metadata [`TYPE_NAME_KEY`]), so that a reader can
//! refuse a layout it does not know.

use byteorder::LittleEndian;
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_reflection::{ContainerFormat, Format, Samples, Tracer, TracerConfig};
use thiserror::Error;

/// Schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// Message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "cdr";
/// The CDR encapsulation header of plain little-endian CDR (`CDR_LE`):
/// representation identifier `0x0001`, options 0.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Channel metadata key with the iceoryx2 type name and layout version of
/// the channel's payload (e.g. `rigstack::SensorFrame/1`).
pub const TYPE_NAME_KEY: &str = "rigstack.type_name";

#[derive(Debug, Error)]
pub enum CdrError {
    #[error("tracing the fields of {type_name}: {detail}")]
    Trace { type_name: String, detail: String },
    #[error("{type_name}.{field}: no ROS 2 message type for {format}")]
    Unsupported {
        type_name: String,
        field: String,
        format: String,
    },
    #[error("CDR")]
    Cdr(#[from] cdr_encoding::Error),
    #[error(
        "CDR message of {len} bytes without the little-endian encapsulation header (starts {start:02x?})"
    )]
    Header { len: usize, start: Vec<u8> },
    #[error("CDR message of {type_name}: {extra} bytes after the message")]
    Trailing {
        type_name: &'static str,
        extra: usize,
    },
}

/// The ROS 2 schema name of an iceoryx2 type name:
/// `rigstack::SensorFrame/1` → `rigstack/msg/SensorFrame`. A name without
/// `::` is taken as the type (package `rigstack`); the version after `/` is
/// dropped (it goes to the channel's [`TYPE_NAME_KEY`]).
pub fn schema_name(type_name: &str) -> String {
    let unversioned = type_name.split('/').next().unwrap_or(type_name);
    match unversioned.rsplit_once("::") {
        Some((package, name)) => format!("{}/msg/{name}", package.replace("::", "_")),
        None => format!("rigstack/msg/{unversioned}"),
    }
}

/// The ROS 2 message definition (`.msg` text) of `T`, from the fields its
/// serialization of `sample` writes (a flat struct of primitives, fixed
/// arrays and strings; nested structs are refused).
pub fn message_definition<T: Serialize>(sample: &T) -> Result<String, CdrError> {
    let type_name = std::any::type_name::<T>();
    let trace_error = |detail: String| CdrError::Trace {
        type_name: type_name.to_owned(),
        detail,
    };
    let mut tracer = Tracer::new(TracerConfig::default());
    let mut samples = Samples::new();
    let (format, _) = tracer
        .trace_value(&mut samples, sample)
        .map_err(|e| trace_error(e.to_string()))?;
    let registry = tracer.registry().map_err(|e| trace_error(e.to_string()))?;
    let Format::TypeName(name) = format else {
        return Err(trace_error(format!("not a struct but {format:?}")));
    };
    let Some(ContainerFormat::Struct(fields)) = registry.get(&name) else {
        return Err(trace_error(format!(
            "{name} is no struct with named fields"
        )));
    };
    let mut text = String::new();
    for field in fields {
        let ros_type = ros_type(&field.value).ok_or_else(|| CdrError::Unsupported {
            type_name: name.clone(),
            field: field.name.clone(),
            format: format!("{:?}", field.value),
        })?;
        text.push_str(&format!("{ros_type} {}\n", field.name));
    }
    Ok(text)
}

fn ros_type(format: &Format) -> Option<String> {
    Some(
        match format {
            Format::Bool => "bool",
            Format::I8 => "int8",
            Format::I16 => "int16",
            Format::I32 => "int32",
            Format::I64 => "int64",
            Format::U8 => "uint8",
            Format::U16 => "uint16",
            Format::U32 => "uint32",
            Format::U64 => "uint64",
            Format::F32 => "float32",
            Format::F64 => "float64",
            Format::Str => "string",
            Format::TupleArray { content, size } => {
                return Some(format!("{}[{size}]", ros_type(content)?));
            }
            Format::Seq(content) => return Some(format!("{}[]", ros_type(content)?)),
            _ => return None,
        }
        .to_owned(),
    )
}

/// Writes `value` as one CDR message (header, then the body) into `out`,
/// which is cleared first; reusing `out` saves an allocation per message.
pub fn encode_into<T: Serialize>(value: &T, out: &mut Vec<u8>) -> Result<(), CdrError> {
    out.clear();
    out.extend_from_slice(&CDR_LE_HEADER);
    // Alignment counts from the writer's start: the body, after the header.
    cdr_encoding::to_writer::<T, LittleEndian, _>(&mut *out, value)?;
    Ok(())
}

/// `value` as one CDR message.
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, CdrError> {
    let mut out = Vec::new();
    encode_into(value, &mut out)?;
    Ok(out)
}

/// Reads one CDR message of `T`; refuses another encapsulation than
/// little-endian plain CDR, and bytes left over.
pub fn decode<T: DeserializeOwned>(data: &[u8]) -> Result<T, CdrError> {
    let (value, consumed) = decode_prefix_counted::<T>(data)?;
    let body = &data[CDR_LE_HEADER.len()..];
    // CDR ends a message on any alignment; what follows may only be the
    // padding up to a 4-byte boundary that some writers add.
    let extra = body.len() - consumed;
    if extra >= 4 {
        return Err(CdrError::Trailing {
            type_name: std::any::type_name::<T>(),
            extra,
        });
    }
    Ok(value)
}

/// Reads the leading fields of a CDR message as `T` (e.g. the `tick` and
/// `time_s` every payload starts with), ignoring the rest.
pub fn decode_prefix<T: DeserializeOwned>(data: &[u8]) -> Result<T, CdrError> {
    decode_prefix_counted(data).map(|(value, _)| value)
}

fn decode_prefix_counted<T: DeserializeOwned>(data: &[u8]) -> Result<(T, usize), CdrError> {
    let Some(body) = data
        .strip_prefix(&CDR_LE_HEADER[..2])
        .and_then(|rest| rest.get(2..))
    else {
        return Err(CdrError::Header {
            len: data.len(),
            start: data.iter().take(4).copied().collect(),
        });
    };
    Ok(cdr_encoding::from_bytes::<T, LittleEndian>(body)?)
}

#[cfg(test)]
mod tests;
