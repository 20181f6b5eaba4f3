//! Recordings: every topic of a run in one MCAP file, written by the logger
//! and read back here. The format lives in this module only.
//!
//! # Format
//!
//! - One channel per topic; its topic is the iceoryx2 service name (e.g.
//!   `rigstack/sensor`), its message encoding `json` (serde_json of the
//!   payload), its schema the schemars JSON Schema of the payload (encoding
//!   `jsonschema`) named after the iceoryx2 type name (e.g.
//!   `rigstack::SensorFrame/1`).
//! - Non-finite floats (NaN, inf) are written as JSON `null` (JSON has no
//!   NaN) and read back as NaN; the schema allows `null` for every number.
//! - `log_time` = `publish_time` = the message's own tick time,
//!   `round(time_s * 1e9)` ns (simulated time, not the wall clock), and
//!   `sequence` = its tick (truncated to `u32`). A message without a tick
//!   time (`RunControl`) gets the latest time written so far.
//! - Chunked and zstd-compressed; the writer is flushed (chunk finished)
//!   regularly, so a killed writer leaves every chunk up to its last flush.
//! - At the end, a metadata record [`LOGGER_METADATA`] with the logger's
//!   per-topic message and loss counts ([`LoggerMetadata`]); at the start, a
//!   metadata record [`RUN_METADATA`] describing the run (free-form
//!   key-value pairs).
//!
//! # Reading
//!
//! [`Recording::read`] reads the file linearly and tolerates a torn tail: a
//! file whose writer was killed has no summary or footer, and may end in the
//! middle of a chunk. Reading then stops quietly at the first error and
//! reports [`Recording::torn_tail`].

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use iceoryx2::prelude::ZeroCopySend;
use mcap::records::{MessageHeader, Metadata, Record};
use schemars::JsonSchema;
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;
use thiserror::Error;

use crate::config::RigConfig;
use crate::ipc::{self, TopicSpec};
use crate::messages::{
    ActuatorCommand, BrakeCommand, EmulatorState, Heartbeat, RunControl, SafetyState, SensorFrame,
    SequenceState, status,
};
use crate::sim::{PlantInternals, TickRecord, tick_record};

/// Schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// Message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";
/// Name of the metadata record the logger writes when it closes the file.
pub const LOGGER_METADATA: &str = "rigstack.logger";
/// Name of the metadata record the logger writes when it opens the file.
pub const RUN_METADATA: &str = "rigstack.run";
/// `log_time` units per second.
pub const NANOS_PER_SECOND: f64 = 1e9;

#[derive(Debug, Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("JSON schema of {type_name}: {source}")]
    Schema {
        type_name: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("encoding a `{topic}` message: {source}")]
    Encode {
        topic: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("decoding `{topic}` message (sequence {sequence}): {source}")]
    Decode {
        topic: String,
        sequence: u32,
        #[source]
        source: serde_json::Error,
    },
    #[error("channel `{topic}` has message encoding `{encoding}`, expected `{MESSAGE_ENCODING}`")]
    Encoding { topic: String, encoding: String },
    #[error("message on unknown channel {0}")]
    UnknownChannel(u16),
    #[error("not an MCAP file: {0}")]
    NotMcap(mcap::McapError),
}

/// A payload type that is recorded, and its topic.
pub trait Recorded:
    Serialize + DeserializeOwned + JsonSchema + ZeroCopySend + Copy + core::fmt::Debug + 'static
{
    const TOPIC: TopicSpec;

    /// The message's tick and tick time, if it carries them.
    fn stamp(&self) -> Option<(u64, f64)>;

    /// The iceoryx2 type name, which is also the MCAP schema name.
    fn wire_type_name() -> &'static str {
        // SAFETY: `type_name` is a plain getter of the name the payload
        // declares; the unsafe contract (identical layouts across processes)
        // concerns its implementors, not its callers.
        unsafe { <Self as ZeroCopySend>::type_name() }
    }
}

macro_rules! recorded_with_tick {
    ($($ty:ty => $topic:expr),* $(,)?) => {
        $(impl Recorded for $ty {
            const TOPIC: TopicSpec = $topic;
            fn stamp(&self) -> Option<(u64, f64)> {
                Some((self.tick, self.time_s))
            }
        })*
    };
}

recorded_with_tick! {
    SensorFrame => ipc::SENSOR,
    ActuatorCommand => ipc::ACTUATOR,
    EmulatorState => ipc::EMULATOR,
    BrakeCommand => ipc::BRAKE,
    SequenceState => ipc::SEQUENCE,
    SafetyState => ipc::SAFETY,
    Heartbeat => ipc::HEARTBEAT,
}

impl Recorded for RunControl {
    const TOPIC: TopicSpec = ipc::RUN_CONTROL;
    fn stamp(&self) -> Option<(u64, f64)> {
        None
    }
}

/// `round(time_s * 1e9)` ns; negative and NaN times give 0.
pub fn log_time_ns(time_s: f64) -> u64 {
    // `as` saturates (and maps NaN to 0).
    (time_s * NANOS_PER_SECOND).round() as u64
}

/// The JSON Schema of a recorded payload, as written to the file: the
/// schemars schema with `null` allowed wherever a number is (non-finite
/// floats are written as `null`).
pub fn json_schema<T: Recorded>() -> Result<Vec<u8>, RecordingError> {
    let mut schema = schemars::schema_for!(T).to_value();
    allow_null_numbers(&mut schema);
    if let Value::Object(map) = &mut schema {
        map.insert(
            "$comment".to_owned(),
            Value::String(format!(
                "iceoryx2 payload {} on `{}`; non-finite numbers are written as null",
                T::wire_type_name(),
                T::TOPIC.name
            )),
        );
    }
    serde_json::to_vec(&schema).map_err(|source| RecordingError::Schema {
        type_name: T::wire_type_name(),
        source,
    })
}

fn allow_null_numbers(value: &mut Value) {
    match value {
        Value::Object(map) => {
            if map.get("type").and_then(Value::as_str) == Some("number") {
                map.insert("type".to_owned(), serde_json::json!(["number", "null"]));
            }
            map.values_mut().for_each(allow_null_numbers);
        }
        Value::Array(items) => items.iter_mut().for_each(allow_null_numbers),
        _ => {}
    }
}

/// Message and loss counts of one topic, as the logger saw them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TopicCounts {
    /// Messages written.
    pub messages: u64,
    /// Messages that never reached the logger (tick gaps).
    pub lost: u64,
}

/// What the logger writes in its closing [`LOGGER_METADATA`] record.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LoggerMetadata {
    /// By topic (iceoryx2 service name).
    pub topics: BTreeMap<String, TopicCounts>,
    /// Why the logger closed the file: `run_complete` or `stopped`.
    pub end: String,
}

impl LoggerMetadata {
    pub fn total_lost(&self) -> u64 {
        self.topics.values().map(|c| c.lost).sum()
    }

    pub fn total_messages(&self) -> u64 {
        self.topics.values().map(|c| c.messages).sum()
    }

    /// As MCAP metadata: `<topic>.messages` and `<topic>.lost` per topic,
    /// `end`, `total.messages`, `total.lost`.
    pub fn to_metadata(&self) -> Metadata {
        let mut map = BTreeMap::new();
        for (topic, counts) in &self.topics {
            map.insert(format!("{topic}.messages"), counts.messages.to_string());
            map.insert(format!("{topic}.lost"), counts.lost.to_string());
        }
        map.insert("end".to_owned(), self.end.clone());
        map.insert(
            "total.messages".to_owned(),
            self.total_messages().to_string(),
        );
        map.insert("total.lost".to_owned(), self.total_lost().to_string());
        Metadata {
            name: LOGGER_METADATA.to_owned(),
            metadata: map,
        }
    }

    /// Back from MCAP metadata; keys it does not know are ignored.
    pub fn from_metadata(metadata: &BTreeMap<String, String>) -> Self {
        let mut out = LoggerMetadata {
            end: metadata.get("end").cloned().unwrap_or_default(),
            ..Self::default()
        };
        for (key, value) in metadata {
            let Ok(n) = value.parse::<u64>() else {
                continue;
            };
            if let Some(topic) = key.strip_suffix(".messages").filter(|t| *t != "total") {
                out.topics.entry(topic.to_owned()).or_default().messages = n;
            } else if let Some(topic) = key.strip_suffix(".lost").filter(|t| *t != "total") {
                out.topics.entry(topic.to_owned()).or_default().lost = n;
            }
        }
        out
    }
}

/// Writes a recording. Opens one channel per topic in [`ipc::TOPICS`].
pub struct RecordingWriter<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    channels: BTreeMap<&'static str, u16>,
    last_log_time_ns: u64,
}

impl RecordingWriter<BufWriter<File>> {
    /// Creates (or truncates) `path`.
    pub fn create(path: &Path) -> Result<Self, RecordingError> {
        let file = File::create(path).map_err(|source| RecordingError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::new(BufWriter::new(file))
    }
}

impl<W: Write + Seek> RecordingWriter<W> {
    pub fn new(out: W) -> Result<Self, RecordingError> {
        // Chunked, zstd (the crate defaults), compressed on this thread: the
        // logger shares a small machine with the 1 kHz processes.
        let mcap = mcap::WriteOptions::new()
            .compression_threads(0)
            // Chunks are built in memory and written whole when finished,
            // so the file only ever grows by complete chunks.
            .disable_seeking(true)
            .create(out)?;
        let mut writer = RecordingWriter {
            mcap,
            channels: BTreeMap::new(),
            last_log_time_ns: 0,
        };
        writer.add_channel::<SensorFrame>()?;
        writer.add_channel::<ActuatorCommand>()?;
        writer.add_channel::<EmulatorState>()?;
        writer.add_channel::<BrakeCommand>()?;
        writer.add_channel::<SequenceState>()?;
        writer.add_channel::<SafetyState>()?;
        writer.add_channel::<Heartbeat>()?;
        writer.add_channel::<RunControl>()?;
        Ok(writer)
    }

    fn add_channel<T: Recorded>(&mut self) -> Result<u16, RecordingError> {
        if let Some(&id) = self.channels.get(T::TOPIC.name) {
            return Ok(id);
        }
        let schema = json_schema::<T>()?;
        let schema_id = self
            .mcap
            .add_schema(T::wire_type_name(), SCHEMA_ENCODING, &schema)?;
        let channel_id =
            self.mcap
                .add_channel(schema_id, T::TOPIC.name, MESSAGE_ENCODING, &BTreeMap::new())?;
        self.channels.insert(T::TOPIC.name, channel_id);
        Ok(channel_id)
    }

    /// Appends one message, stamped with its own tick time.
    pub fn write<T: Recorded>(&mut self, message: &T) -> Result<(), RecordingError> {
        let channel_id = self.add_channel::<T>()?;
        let (sequence, log_time) = match message.stamp() {
            Some((tick, time_s)) => (tick as u32, log_time_ns(time_s)),
            None => (0, self.last_log_time_ns),
        };
        self.last_log_time_ns = self.last_log_time_ns.max(log_time);
        let data = serde_json::to_vec(message).map_err(|source| RecordingError::Encode {
            topic: T::TOPIC.name,
            source,
        })?;
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time,
            publish_time: log_time,
        };
        self.mcap.write_to_known_channel(&header, &data)?;
        Ok(())
    }

    /// Writes a metadata record (finishes the current chunk first).
    pub fn write_metadata(&mut self, metadata: &Metadata) -> Result<(), RecordingError> {
        self.mcap.write_metadata(metadata)?;
        Ok(())
    }

    /// Finishes the current chunk and flushes it to the underlying writer,
    /// so that a reader of a torn file gets everything up to here.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        self.mcap.flush()?;
        Ok(())
    }

    /// Writes the summary and footer; returns the underlying writer (flush
    /// it, or call `into_inner` on a `BufWriter`, to see its errors).
    pub fn finish(mut self) -> Result<W, RecordingError> {
        self.mcap.finish()?;
        Ok(self.mcap.into_inner())
    }
}

/// A recording read back.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    pub sensor: Vec<SensorFrame>,
    pub actuator: Vec<ActuatorCommand>,
    pub emulator: Vec<EmulatorState>,
    pub brake: Vec<BrakeCommand>,
    pub sequence: Vec<SequenceState>,
    pub safety: Vec<SafetyState>,
    pub heartbeat: Vec<Heartbeat>,
    pub run_control: Vec<RunControl>,
    /// The logger's closing record, if the file has one.
    pub logger: Option<LoggerMetadata>,
    /// Other metadata records by name (e.g. [`RUN_METADATA`]).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// The file does not end with its footer and end magic (a writer
    /// killed mid-run): what was read is everything up to the cut.
    pub torn_tail: bool,
    /// The error reading stopped at, if it stopped at one.
    pub tail_error: Option<String>,
    /// Messages on topics this version does not know.
    pub unknown_messages: u64,
}

impl Recording {
    /// Reads a recording, tolerating a torn tail.
    pub fn read(path: impl AsRef<Path>) -> Result<Recording, RecordingError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| RecordingError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }

    /// Reads a recording from its bytes, tolerating a torn tail.
    pub fn from_bytes(bytes: &[u8]) -> Result<Recording, RecordingError> {
        let mut out = Recording::default();
        let records = mcap::read::ChunkFlattener::new_with_options(
            bytes,
            mcap::read::Options::IgnoreEndMagic.into(),
        )?;
        let mut topics: BTreeMap<u16, String> = BTreeMap::new();
        let mut seen_header = false;
        let mut seen_footer = false;
        for record in records {
            let record = match record {
                Ok(record) => record,
                // Not even a header: this is no MCAP (a file cut before its
                // first record is just empty).
                Err(e) if !seen_header && !matches!(e, mcap::McapError::UnexpectedEof) => {
                    return Err(RecordingError::NotMcap(e));
                }
                Err(e) => {
                    out.tail_error = Some(e.to_string());
                    break;
                }
            };
            match record {
                Record::Header(_) => seen_header = true,
                Record::Channel(channel) => {
                    if channel.message_encoding != MESSAGE_ENCODING {
                        return Err(RecordingError::Encoding {
                            topic: channel.topic,
                            encoding: channel.message_encoding,
                        });
                    }
                    topics.insert(channel.id, channel.topic);
                }
                Record::Message { header, data } => {
                    let topic = topics
                        .get(&header.channel_id)
                        .ok_or(RecordingError::UnknownChannel(header.channel_id))?;
                    out.push(topic, header.sequence, &data)?;
                }
                Record::Metadata(metadata) => {
                    if metadata.name == LOGGER_METADATA {
                        out.logger = Some(LoggerMetadata::from_metadata(&metadata.metadata));
                    } else {
                        out.metadata.insert(metadata.name, metadata.metadata);
                    }
                }
                Record::Footer(_) => seen_footer = true,
                _ => {}
            }
        }
        out.torn_tail = out.tail_error.is_some() || !seen_footer || !bytes.ends_with(mcap::MAGIC);
        Ok(out)
    }

    fn push(&mut self, topic: &str, sequence: u32, data: &[u8]) -> Result<(), RecordingError> {
        fn decode<T: Recorded>(
            topic: &str,
            sequence: u32,
            data: &[u8],
        ) -> Result<T, RecordingError> {
            let value: Value =
                serde_json::from_slice(data).map_err(|source| RecordingError::Decode {
                    topic: topic.to_owned(),
                    sequence,
                    source,
                })?;
            T::deserialize(NullAsNan(value)).map_err(|source| RecordingError::Decode {
                topic: topic.to_owned(),
                sequence,
                source,
            })
        }
        match topic {
            t if t == ipc::SENSOR.name => self.sensor.push(decode(topic, sequence, data)?),
            t if t == ipc::ACTUATOR.name => self.actuator.push(decode(topic, sequence, data)?),
            t if t == ipc::EMULATOR.name => self.emulator.push(decode(topic, sequence, data)?),
            t if t == ipc::BRAKE.name => self.brake.push(decode(topic, sequence, data)?),
            t if t == ipc::SEQUENCE.name => self.sequence.push(decode(topic, sequence, data)?),
            t if t == ipc::SAFETY.name => self.safety.push(decode(topic, sequence, data)?),
            t if t == ipc::HEARTBEAT.name => self.heartbeat.push(decode(topic, sequence, data)?),
            t if t == ipc::RUN_CONTROL.name => {
                self.run_control.push(decode(topic, sequence, data)?)
            }
            _ => self.unknown_messages += 1,
        }
        Ok(())
    }

    /// One record per tick that has its sensor frame, emulator state,
    /// actuator command and (active-slot) brake command, in sensor-frame
    /// order. The closing `RUN_COMPLETE` frame is not a tick of the run and
    /// is left out; ticks lacking one of the four are left out and counted
    /// by [`Self::incomplete_ticks`]. The plant's internals are not
    /// recorded, so they are NaN ([`PlantInternals::UNKNOWN`]).
    pub fn tick_records(&self, config: &RigConfig) -> Vec<TickRecord> {
        let mut records = Vec::with_capacity(self.sensor.len());
        self.join(|frame, emulator, actuator, brake| {
            records.push(tick_record(
                config,
                frame,
                emulator,
                actuator,
                brake,
                PlantInternals::UNKNOWN,
            ));
        });
        records
    }

    /// Sensor frames (other than the closing `RUN_COMPLETE` one) whose
    /// emulator state, actuator command or brake command is missing.
    pub fn incomplete_ticks(&self) -> usize {
        self.join(|_, _, _, _| {})
    }

    /// Calls `f` for every complete tick; returns the number of incomplete ones.
    fn join(
        &self,
        mut f: impl FnMut(&SensorFrame, &EmulatorState, &ActuatorCommand, &BrakeCommand),
    ) -> usize {
        let emulator: BTreeMap<u64, &EmulatorState> =
            self.emulator.iter().map(|m| (m.tick, m)).collect();
        let actuator: BTreeMap<u64, &ActuatorCommand> =
            self.actuator.iter().map(|m| (m.tick, m)).collect();
        // The active controller's command (slot 0); a shadow's is not applied.
        let brake: BTreeMap<u64, &BrakeCommand> = self
            .brake
            .iter()
            .filter(|m| m.slot == 0)
            .map(|m| (m.tick, m))
            .collect();
        let mut incomplete = 0;
        for frame in self
            .sensor
            .iter()
            .filter(|f| f.status & status::RUN_COMPLETE == 0)
        {
            match (
                emulator.get(&frame.tick),
                actuator.get(&frame.tick),
                brake.get(&frame.tick),
            ) {
                (Some(e), Some(a), Some(b)) => f(frame, e, a, b),
                _ => incomplete += 1,
            }
        }
        incomplete
    }
}

/// Deserializes from a JSON value, reading `null` as NaN where a float is
/// expected (serde_json writes non-finite floats as `null`).
struct NullAsNan(Value);

impl<'de> serde::Deserializer<'de> for NullAsNan {
    type Error = serde_json::Error;

    fn deserialize_any<V: serde::de::Visitor<'de>>(
        self,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Array(items) => visitor.visit_seq(NullAsNanSeq(items.into_iter())),
            Value::Object(map) => visitor.visit_map(NullAsNanMap {
                entries: map.into_iter(),
                value: None,
            }),
            other => other.deserialize_any(visitor),
        }
    }

    fn deserialize_f64<V: serde::de::Visitor<'de>>(
        self,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_f64(f64::NAN),
            other => other.deserialize_f64(visitor),
        }
    }

    fn deserialize_f32<V: serde::de::Visitor<'de>>(
        self,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_f32(f32::NAN),
            other => other.deserialize_f32(visitor),
        }
    }

    fn deserialize_option<V: serde::de::Visitor<'de>>(
        self,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_none(),
            other => visitor.visit_some(NullAsNan(other)),
        }
    }

    fn deserialize_newtype_struct<V: serde::de::Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        visitor.visit_newtype_struct(self)
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 char str string bytes byte_buf unit unit_struct seq
        tuple tuple_struct map struct enum identifier ignored_any
    }
}

struct NullAsNanSeq(std::vec::IntoIter<Value>);

impl<'de> serde::de::SeqAccess<'de> for NullAsNanSeq {
    type Error = serde_json::Error;

    fn next_element_seed<T: serde::de::DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, Self::Error> {
        self.0
            .next()
            .map(|v| seed.deserialize(NullAsNan(v)))
            .transpose()
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.0.len())
    }
}

struct NullAsNanMap {
    entries: serde_json::map::IntoIter,
    value: Option<Value>,
}

impl<'de> serde::de::MapAccess<'de> for NullAsNanMap {
    type Error = serde_json::Error;

    fn next_key_seed<K: serde::de::DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, Self::Error> {
        match self.entries.next() {
            Some((key, value)) => {
                self.value = Some(value);
                seed.deserialize(NullAsNan(Value::String(key))).map(Some)
            }
            None => Ok(None),
        }
    }

    fn next_value_seed<V: serde::de::DeserializeSeed<'de>>(
        &mut self,
        seed: V,
    ) -> Result<V::Value, Self::Error> {
        let value = self
            .value
            .take()
            .ok_or_else(|| serde::de::Error::custom("value without a key"))?;
        seed.deserialize(NullAsNan(value))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    use crate::messages::{process_state, role};

    fn sensor(tick: u64) -> SensorFrame {
        SensorFrame {
            tick,
            time_s: tick as f64 / 1000.0,
            load_cell_force_n: 3000.0 + tick as f64,
            drum_speed_m_per_s: 27.0,
            wheel_speed_rad_per_s: 90.0,
            brake_pressure_bar: 1.5,
            status: status::SIMULATED,
            ..SensorFrame::default()
        }
    }

    fn emulator(tick: u64) -> EmulatorState {
        EmulatorState {
            tick,
            time_s: tick as f64 / 1000.0,
            position_m: 0.01,
            ..EmulatorState::default()
        }
    }

    fn actuator(tick: u64) -> ActuatorCommand {
        ActuatorCommand {
            tick,
            time_s: tick as f64 / 1000.0,
            value: -0.02,
            ..ActuatorCommand::default()
        }
    }

    fn brake(tick: u64) -> BrakeCommand {
        BrakeCommand {
            tick,
            time_s: tick as f64 / 1000.0,
            supply_pressure_bar: 120.0,
            pressure_demand_bar: f64::NAN,
            controller: 2,
            valves: 1,
            phase: 2,
            ..BrakeCommand::default()
        }
    }

    /// A run of `ticks` ticks in the logger's order, flushed every
    /// `flush_every` ticks, then the closing frame and metadata.
    fn write_run(ticks: u64, flush_every: u64, skip_brake_at: Option<u64>) -> Vec<u8> {
        let mut writer = RecordingWriter::new(Cursor::new(Vec::new())).expect("writer");
        writer
            .write_metadata(&Metadata {
                name: RUN_METADATA.to_owned(),
                metadata: BTreeMap::from([("scenario".to_owned(), "abs-stop".to_owned())]),
            })
            .expect("run metadata");
        writer
            .write(&RunControl {
                sequence: 1,
                command: 1,
                ..RunControl::default()
            })
            .expect("write");
        for tick in 0..ticks {
            writer.write(&sensor(tick)).expect("write");
            writer.write(&emulator(tick)).expect("write");
            writer.write(&actuator(tick)).expect("write");
            if skip_brake_at != Some(tick) {
                writer.write(&brake(tick)).expect("write");
            }
            writer
                .write(&SequenceState {
                    tick,
                    phase: 2,
                    ..SequenceState::default()
                })
                .expect("write");
            writer
                .write(&SafetyState {
                    tick,
                    ..SafetyState::default()
                })
                .expect("write");
            writer
                .write(&Heartbeat {
                    tick,
                    role: role::PLANT,
                    state: process_state::RUNNING,
                    ..Heartbeat::default()
                })
                .expect("write");
            if (tick + 1) % flush_every == 0 {
                writer.flush().expect("flush");
            }
        }
        let last = SensorFrame {
            status: status::RUN_COMPLETE | status::SIMULATED,
            ..sensor(ticks)
        };
        writer.write(&last).expect("write");
        let counts = LoggerMetadata {
            topics: BTreeMap::from([(
                ipc::SENSOR.name.to_owned(),
                TopicCounts {
                    messages: ticks + 1,
                    lost: 0,
                },
            )]),
            end: "run_complete".to_owned(),
        };
        writer
            .write_metadata(&counts.to_metadata())
            .expect("metadata");
        writer.finish().expect("finish").into_inner()
    }

    fn rig_config() -> RigConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/rig.toml");
        RigConfig::load(path, &[]).expect("shipped config")
    }

    #[test]
    fn a_finished_recording_reads_back_every_message_and_the_logger_counts() {
        let bytes = write_run(500, 100, None);
        let rec = Recording::from_bytes(&bytes).expect("reads");
        assert!(!rec.torn_tail, "{:?}", rec.tail_error);
        assert_eq!(rec.sensor.len(), 501);
        assert_eq!(
            rec.sensor[..500],
            (0..500).map(sensor).collect::<Vec<_>>()[..]
        );
        assert_eq!(
            rec.sensor[500].status & status::RUN_COMPLETE,
            status::RUN_COMPLETE
        );
        assert_eq!(rec.emulator, (0..500).map(emulator).collect::<Vec<_>>());
        assert_eq!(rec.actuator, (0..500).map(actuator).collect::<Vec<_>>());
        assert_eq!(rec.brake.len(), 500);
        assert_eq!(rec.sequence.len(), 500);
        assert_eq!(rec.safety.len(), 500);
        assert_eq!(rec.heartbeat.len(), 500);
        assert_eq!(
            rec.run_control,
            vec![RunControl {
                sequence: 1,
                command: 1,
                ..RunControl::default()
            }]
        );
        let logger = rec.logger.expect("logger metadata");
        assert_eq!(logger.end, "run_complete");
        assert_eq!(
            logger.topics[ipc::SENSOR.name],
            TopicCounts {
                messages: 501,
                lost: 0
            }
        );
        assert_eq!(rec.metadata[RUN_METADATA]["scenario"], "abs-stop");
    }

    #[test]
    fn non_finite_floats_are_written_as_null_and_read_back_as_nan() {
        let rec = Recording::from_bytes(&write_run(3, 100, None)).expect("reads");
        let b = rec.brake[1];
        assert!(b.pressure_demand_bar.is_nan());
        assert_eq!(
            BrakeCommand {
                pressure_demand_bar: 0.0,
                ..b
            },
            BrakeCommand {
                pressure_demand_bar: 0.0,
                ..brake(1)
            }
        );
        let schema: Value =
            serde_json::from_slice(&json_schema::<BrakeCommand>().expect("schema")).expect("json");
        assert_eq!(
            schema["properties"]["pressure_demand_bar"]["type"],
            serde_json::json!(["number", "null"])
        );
    }

    #[test]
    fn channels_carry_topic_type_name_and_encodings_and_messages_their_tick_time() {
        let bytes = write_run(10, 100, None);
        let mut seen = BTreeMap::new();
        for message in mcap::MessageStream::new(&bytes).expect("stream") {
            let message = message.expect("message");
            let schema = message.channel.schema.as_ref().expect("schema");
            assert_eq!(schema.encoding, SCHEMA_ENCODING);
            assert_eq!(message.channel.message_encoding, MESSAGE_ENCODING);
            assert!(serde_json::from_slice::<Value>(&schema.data).is_ok());
            seen.insert(message.channel.topic.clone(), schema.name.clone());
            if message.channel.topic == ipc::SENSOR.name {
                let frame: SensorFrame = serde_json::from_slice(&message.data).expect("json");
                assert_eq!(message.log_time, log_time_ns(frame.time_s));
                assert_eq!(message.log_time, frame.tick * 1_000_000);
                assert_eq!(message.publish_time, message.log_time);
                assert_eq!(message.sequence, frame.tick as u32);
            }
        }
        assert_eq!(seen["rigstack/sensor"], "rigstack::SensorFrame/1");
        assert_eq!(seen["rigstack/brake"], "rigstack::BrakeCommand/1");
        assert_eq!(seen["rigstack/heartbeat"], "rigstack::Heartbeat/1");
        assert_eq!(seen["rigstack/run_control"], "rigstack::RunControl/1");
        assert_eq!(seen.len(), 8);
    }

    #[test]
    fn a_file_cut_in_the_middle_reads_its_complete_chunks_and_reports_the_torn_tail() {
        let bytes = write_run(1000, 50, None);
        let whole = Recording::from_bytes(&bytes).expect("reads");
        for cut in [
            bytes.len() / 2,
            bytes.len() / 3,
            bytes.len() - 100,
            40,
            8,
            3,
            0,
        ] {
            let torn = Recording::from_bytes(&bytes[..cut]).expect("a torn file still reads");
            assert!(torn.torn_tail, "cut at {cut}");
            if cut <= bytes.len() / 2 {
                assert!(torn.logger.is_none(), "cut at {cut}");
            } else {
                // Cut in the summary: every message is there, the footer is not.
                assert_eq!(torn.sensor.len(), whole.sensor.len());
                assert!(torn.logger.is_some());
            }
            assert!(torn.sensor.len() <= whole.sensor.len());
            // What was read is a prefix of the run, tick by tick.
            assert_eq!(
                torn.sensor[..],
                whole.sensor[..torn.sensor.len()],
                "cut at {cut}"
            );
            assert_eq!(
                torn.actuator[..],
                whole.actuator[..torn.actuator.len()],
                "cut at {cut}"
            );
            if cut == bytes.len() / 2 {
                assert!(
                    torn.sensor.len() >= 400 && torn.sensor.len() < 600,
                    "{} frames",
                    torn.sensor.len()
                );
            }
        }
    }

    #[test]
    fn a_file_that_is_no_mcap_is_an_error() {
        let err = Recording::from_bytes(b"this is not an MCAP file at all").expect_err("not MCAP");
        assert!(matches!(err, RecordingError::NotMcap(_)), "{err}");
        let path =
            std::env::temp_dir().join(format!("rig-recording-missing-{}.mcap", std::process::id()));
        assert!(matches!(
            Recording::read(&path),
            Err(RecordingError::Io { .. })
        ));
    }

    #[test]
    fn recordings_read_from_a_file_path() {
        let path = std::env::temp_dir().join(format!("rig-recording-{}.mcap", std::process::id()));
        let mut writer = RecordingWriter::create(&path).expect("create");
        for tick in 0..20 {
            writer.write(&sensor(tick)).expect("write");
        }
        let mut file = writer.finish().expect("finish");
        file.flush().expect("flush");
        drop(file);
        let rec = Recording::read(&path);
        let _ = std::fs::remove_file(&path);
        let rec = rec.expect("reads");
        assert_eq!(rec.sensor.len(), 20);
        assert!(!rec.torn_tail);
    }

    #[test]
    fn tick_records_join_the_four_topics_by_tick_and_count_incomplete_ticks() {
        let rec = Recording::from_bytes(&write_run(200, 64, Some(17))).expect("reads");
        let config = rig_config();
        let records = rec.tick_records(&config);
        assert_eq!(rec.incomplete_ticks(), 1);
        assert_eq!(
            records.len(),
            199,
            "200 ticks, one without a brake command, closing frame left out"
        );
        assert!(records.iter().all(|r| r.tick != 17 && r.tick < 200));
        let r = &records[20];
        assert_eq!(r.tick, 21);
        assert_eq!(r.load_cell_force_n, 3021.0);
        assert_eq!(r.emulated_position_m, 0.01);
        assert_eq!(r.supply_pressure_bar, 120.0);
        assert!(r.tire_force_n.is_nan());
    }

    #[test]
    fn a_shadow_brake_command_does_not_stand_in_for_the_active_one() {
        let mut rec = Recording::from_bytes(&write_run(5, 100, None)).expect("reads");
        rec.brake[2].slot = 1;
        assert_eq!(rec.incomplete_ticks(), 1);
        assert_eq!(rec.tick_records(&rig_config()).len(), 4);
    }

    #[test]
    fn logger_metadata_round_trips_through_mcap_metadata() {
        let meta = LoggerMetadata {
            topics: BTreeMap::from([
                (
                    "rigstack/sensor".to_owned(),
                    TopicCounts {
                        messages: 10,
                        lost: 2,
                    },
                ),
                (
                    "rigstack/heartbeat".to_owned(),
                    TopicCounts {
                        messages: 7,
                        lost: 0,
                    },
                ),
            ]),
            end: "stopped".to_owned(),
        };
        let record = meta.to_metadata();
        assert_eq!(record.name, LOGGER_METADATA);
        assert_eq!(record.metadata["total.lost"], "2");
        assert_eq!(LoggerMetadata::from_metadata(&record.metadata), meta);
    }
}
