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
//!   time (`RunControl`, `BrakeSelect`) gets the latest time written so far
//!   and its own sequence number.
//! - Chunked and zstd-compressed; the writer is flushed (chunk finished)
//!   regularly, so a killed writer leaves every chunk up to its last flush.
//! - At the end, a metadata record [`LOGGER_METADATA`] with the logger's
//!   per-topic message and loss counts ([`LoggerMetadata`]); at the start, a
//!   metadata record [`RUN_METADATA`] describing the run (free-form
//!   key-value pairs).
//! - Gap records: a channel [`GAP_TOPIC`] (jsonschema + json like the
//!   others, schema [`GAP_SCHEMA_NAME`]) of [`RecordingGap`]s, one per run of
//!   ticks of one of the [`TICK_TOPICS`] that the file does not have: written
//!   by the logger for samples that never reached it (after the first it
//!   saw on the topic), and by [`merge_segments`] for the ticks lost while
//!   the logger was down between two parts, for torn parts and for any
//!   other tick no part has, so that no loss is silent. In a merged
//!   recording every tick from 0 to a tick topic's last that has no message
//!   on it is in a gap record of that topic (the brake and sequence topics
//!   count a tick as present when any slot published it);
//!   `tools/check_mcap.py` checks this.
//!
//! # Segments
//!
//! A logger that dies mid-run is restarted on a new part,
//! `<out_dir>/recording.part<NN>.mcap` ([`part_path`]); a killed one leaves
//! its part torn. [`merge_segments`] reads the parts linearly and writes one
//! well-formed recording with every message of every part, the gap records
//! between them, each part's metadata records under `<name>.part<NN>` and a
//! merged [`LOGGER_METADATA`] record with totals.
//!
//! # Reading
//!
//! [`Recording::read`] reads the file linearly and tolerates a torn tail: a
//! file whose writer was killed has no summary or footer, and may end in the
//! middle of a chunk. Reading then stops quietly at the first error and
//! reports [`Recording::torn_tail`].
//!
//! # Controller slots
//!
//! Two braking controllers may publish on the brake topic, one per slot; the
//! watchdog's `SafetyState::brake_slot` says which one applies at each tick.
//! [`Recording::tick_records`] joins each tick with that slot's command,
//! [`Recording::controller_swaps`] lists the changes of the applied slot and
//! [`Recording::shadow_comparison`] compares the two slots where both ran.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

pub use mcap::records::Metadata;
use mcap::records::{MessageHeader, Record};
use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use thiserror::Error;

use rig_config::RigConfig;
use rig_model::record::{PlantInternals, TickRecord, tick_record};
use rig_msgs::topics;
use rig_msgs::topics::TopicSpec;
use rig_msgs::{
    ActuatorCommand, BrakeCommand, BrakeSelect, EmulatorState, Heartbeat, RunControl, SafetyState,
    SensorFrame, SequenceState, controller_from_code, slot, slot_event, status,
};
use rig_msgs::{ControllerKind, ZeroCopySend};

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
/// Channel of the gap records ([`RecordingGap`]).
pub const GAP_TOPIC: &str = "rigstack/recording_gap";
/// Schema name of the gap records.
pub const GAP_SCHEMA_NAME: &str = "rigstack::RecordingGap/1";
/// The `topic` of a gap record about a whole part rather than one topic: a
/// torn part whose loss shows as no tick range (its range is empty).
pub const GAP_ALL_TOPICS: &str = "*";
/// The topics with one message per tick (on the brake and sequence topics:
/// per tick, from any slot), whose missing ticks get gap records.
pub const TICK_TOPICS: [&str; 6] = [
    topics::SENSOR.name,
    topics::ACTUATOR.name,
    topics::EMULATOR.name,
    topics::BRAKE.name,
    topics::SEQUENCE.name,
    topics::SAFETY.name,
];

/// The `reason` of a gap record.
pub mod gap_reason {
    /// The ticks after a killed logger's last complete chunk, up to the next
    /// part (or, for a final torn part, the ticks it had begun).
    pub const TORN: &str = "logger killed; part torn";
    /// The ticks between a part its logger closed and the next part.
    pub const RESTARTED: &str = "logger restarted";
    /// Samples that never reached the logger (lost in its subscriber
    /// buffer, or never published).
    pub const NOT_RECEIVED: &str = "not received by the logger";
}

/// Controller name of [`ControllerSwap`] and [`ShadowComparison`] for
/// [`slot::NONE`]: no controller, brake released.
pub const RELEASED_CONTROLLER: &str = "released";
/// Controller name for a slot with no command to tell its kind.
pub const UNKNOWN_CONTROLLER: &str = "unknown";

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
    #[error("channel `{topic}` refers to schema {schema_id}, which the file has not defined")]
    UnknownSchema { topic: String, schema_id: u16 },
    #[error("{0}: the merged recording cannot be one of its parts")]
    MergeIntoPart(PathBuf),
}

/// A payload type that is recorded, and its topic.
pub trait Recorded:
    Serialize + DeserializeOwned + JsonSchema + ZeroCopySend + Copy + core::fmt::Debug + 'static
{
    const TOPIC: TopicSpec;

    /// The message's tick and tick time, if it carries them.
    fn stamp(&self) -> Option<(u64, f64)>;

    /// The MCAP `sequence`: the tick (truncated), or the message's own
    /// sequence number where it has one instead.
    fn mcap_sequence(&self) -> u32 {
        self.stamp().map_or(0, |(tick, _)| tick as u32)
    }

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
    SensorFrame => topics::SENSOR,
    ActuatorCommand => topics::ACTUATOR,
    EmulatorState => topics::EMULATOR,
    BrakeCommand => topics::BRAKE,
    SequenceState => topics::SEQUENCE,
    SafetyState => topics::SAFETY,
    Heartbeat => topics::HEARTBEAT,
}

impl Recorded for RunControl {
    const TOPIC: TopicSpec = topics::RUN_CONTROL;
    fn stamp(&self) -> Option<(u64, f64)> {
        None
    }
    fn mcap_sequence(&self) -> u32 {
        self.sequence as u32
    }
}

/// Stamped with the latest time written: `from_tick` is the future tick the
/// selection takes effect at, not the time it was made.
impl Recorded for BrakeSelect {
    const TOPIC: TopicSpec = topics::BRAKE_SELECT;
    fn stamp(&self) -> Option<(u64, f64)> {
        None
    }
    fn mcap_sequence(&self) -> u32 {
        self.sequence as u32
    }
}

/// A run of ticks that a recording does not have on one topic, and why.
/// Written on the [`GAP_TOPIC`] channel. The range is inclusive;
/// `missing_ticks` is its length. A record on [`GAP_ALL_TOPICS`] with
/// `missing_ticks` 0 (and `first_missing_tick = last_missing_tick + 1`)
/// only says that a part was torn.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RecordingGap {
    /// The iceoryx2 service name of the topic (e.g. `rigstack/sensor`).
    pub topic: String,
    pub first_missing_tick: u64,
    pub last_missing_tick: u64,
    pub missing_ticks: u64,
    /// One of [`gap_reason`].
    pub reason: String,
}

impl RecordingGap {
    /// The gap `first..=last` on `topic` (`missing_ticks` from the range).
    pub fn new(topic: &str, first: u64, last: u64, reason: &str) -> Self {
        RecordingGap {
            topic: topic.to_owned(),
            first_missing_tick: first,
            last_missing_tick: last,
            missing_ticks: (last + 1).saturating_sub(first),
            reason: reason.to_owned(),
        }
    }

    /// Whether `tick` is in the range.
    pub fn covers(&self, tick: u64) -> bool {
        self.missing_ticks > 0 && (self.first_missing_tick..=self.last_missing_tick).contains(&tick)
    }
}

/// The JSON Schema of the gap records, as written to the file.
pub fn gap_json_schema() -> Result<Vec<u8>, RecordingError> {
    let mut schema = schemars::schema_for!(RecordingGap).to_value();
    if let Value::Object(map) = &mut schema {
        map.insert(
            "$comment".to_owned(),
            Value::String(format!(
                "rigstack recording gap on `{GAP_TOPIC}`: ticks of `topic` the recording lacks"
            )),
        );
    }
    serde_json::to_vec(&schema).map_err(|source| RecordingError::Schema {
        type_name: GAP_SCHEMA_NAME,
        source,
    })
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

/// Writes a recording. Opens one channel per topic in [`topics::TOPICS`].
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
        writer.add_channel::<BrakeSelect>()?;
        writer.add_gap_channel()?;
        Ok(writer)
    }

    fn add_gap_channel(&mut self) -> Result<u16, RecordingError> {
        if let Some(&id) = self.channels.get(GAP_TOPIC) {
            return Ok(id);
        }
        let schema_id =
            self.mcap
                .add_schema(GAP_SCHEMA_NAME, SCHEMA_ENCODING, &gap_json_schema()?)?;
        let channel_id =
            self.mcap
                .add_channel(schema_id, GAP_TOPIC, MESSAGE_ENCODING, &BTreeMap::new())?;
        self.channels.insert(GAP_TOPIC, channel_id);
        Ok(channel_id)
    }

    /// Appends a gap record, stamped with the latest time written (it sits
    /// where the recording's data stops).
    pub fn write_gap(&mut self, gap: &RecordingGap) -> Result<(), RecordingError> {
        let channel_id = self.add_gap_channel()?;
        let data = serde_json::to_vec(gap).map_err(|source| RecordingError::Encode {
            topic: GAP_TOPIC,
            source,
        })?;
        let header = MessageHeader {
            channel_id,
            sequence: gap.first_missing_tick as u32,
            log_time: self.last_log_time_ns,
            publish_time: self.last_log_time_ns,
        };
        self.mcap.write_to_known_channel(&header, &data)?;
        Ok(())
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
        let sequence = message.mcap_sequence();
        let log_time = match message.stamp() {
            Some((_, time_s)) => log_time_ns(time_s),
            None => self.last_log_time_ns,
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
    /// Every slot's commands, in file order.
    pub brake: Vec<BrakeCommand>,
    pub sequence: Vec<SequenceState>,
    pub safety: Vec<SafetyState>,
    pub heartbeat: Vec<Heartbeat>,
    pub run_control: Vec<RunControl>,
    pub brake_select: Vec<BrakeSelect>,
    /// The gap records: ticks the recording does not have, and why.
    pub gaps: Vec<RecordingGap>,
    /// The logger's closing record, if the file has one (in a merged
    /// recording: the totals over its parts).
    pub logger: Option<LoggerMetadata>,
    /// Other metadata records by name (e.g. [`RUN_METADATA`], and in a merged
    /// recording each part's as `<name>.part<NN>`).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// The file does not end with its footer and end magic (a writer
    /// killed mid-run): what was read is everything up to the cut.
    pub torn_tail: bool,
    /// The error reading stopped at, if it stopped at one.
    pub tail_error: Option<String>,
    /// Messages on topics this version does not know.
    pub unknown_messages: u64,
}

/// How a linear read of a recording ended.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
struct ReadEnd {
    /// No footer, no end magic, or stopped at an error.
    torn: bool,
    tail_error: Option<String>,
}

/// Reads `bytes` linearly, records inside chunks flattened, and calls `f`
/// for each; stops quietly at the first read error (a torn tail). Fails
/// only when the bytes are no MCAP at all (or `f` fails).
fn read_records<'a>(
    bytes: &'a [u8],
    mut f: impl FnMut(Record<'a>) -> Result<(), RecordingError>,
) -> Result<ReadEnd, RecordingError> {
    let records = mcap::read::ChunkFlattener::new_with_options(
        bytes,
        mcap::read::Options::IgnoreEndMagic.into(),
    )?;
    let mut end = ReadEnd::default();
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
                end.tail_error = Some(e.to_string());
                break;
            }
        };
        match &record {
            Record::Header(_) => seen_header = true,
            Record::Footer(_) => seen_footer = true,
            _ => {}
        }
        f(record)?;
    }
    end.torn = end.tail_error.is_some() || !seen_footer || !bytes.ends_with(mcap::MAGIC);
    Ok(end)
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
        let mut topics: BTreeMap<u16, String> = BTreeMap::new();
        let end = read_records(bytes, |record| {
            match record {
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
                _ => {}
            }
            Ok(())
        })?;
        out.torn_tail = end.torn;
        out.tail_error = end.tail_error;
        Ok(out)
    }

    fn push(&mut self, topic: &str, sequence: u32, data: &[u8]) -> Result<(), RecordingError> {
        fn decode<T: DeserializeOwned>(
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
            t if t == topics::SENSOR.name => self.sensor.push(decode(topic, sequence, data)?),
            t if t == topics::ACTUATOR.name => self.actuator.push(decode(topic, sequence, data)?),
            t if t == topics::EMULATOR.name => self.emulator.push(decode(topic, sequence, data)?),
            t if t == topics::BRAKE.name => self.brake.push(decode(topic, sequence, data)?),
            t if t == topics::SEQUENCE.name => self.sequence.push(decode(topic, sequence, data)?),
            t if t == topics::SAFETY.name => self.safety.push(decode(topic, sequence, data)?),
            t if t == topics::HEARTBEAT.name => self.heartbeat.push(decode(topic, sequence, data)?),
            t if t == topics::RUN_CONTROL.name => {
                self.run_control.push(decode(topic, sequence, data)?)
            }
            t if t == topics::BRAKE_SELECT.name => {
                self.brake_select.push(decode(topic, sequence, data)?)
            }
            GAP_TOPIC => self.gaps.push(decode(topic, sequence, data)?),
            _ => self.unknown_messages += 1,
        }
        Ok(())
    }

    /// One record per tick that has its sensor frame, emulator state,
    /// actuator command and applied brake command, in sensor-frame order.
    /// The applied brake command is the one of the slot the tick's
    /// `SafetyState::brake_slot` names (a tick without a safety state is
    /// incomplete); [`slot::NONE`] applies a released brake
    /// ([`BrakeCommand::released`]), and a shadow's command never stands in for the
    /// applied one. The closing `RUN_COMPLETE` frame is not a tick of the
    /// run and is left out; ticks lacking one of the four are left out and
    /// counted by [`Self::incomplete_ticks`]; ticks the recording does not
    /// have at all (a gap) simply have no record. The plant's internals are
    /// not recorded, so they are NaN ([`PlantInternals::UNKNOWN`]).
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
    /// emulator state, actuator command or applied brake command is missing.
    pub fn incomplete_ticks(&self) -> usize {
        self.join(|_, _, _, _| {})
    }

    /// The slot whose brake command applies at each tick that has a safety
    /// state.
    pub fn applied_slots(&self) -> BTreeMap<u64, u8> {
        self.safety.iter().map(|s| (s.tick, s.brake_slot)).collect()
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
        let brake: BTreeMap<(u64, u8), &BrakeCommand> =
            self.brake.iter().map(|m| ((m.tick, m.slot), m)).collect();
        let applied = self.applied_slots();
        // Parts that overlap (a logger restarted early) repeat frames; a
        // tick is one record.
        let mut seen = BTreeSet::new();
        let mut incomplete = 0;
        for frame in self
            .sensor
            .iter()
            .filter(|f| f.status & status::RUN_COMPLETE == 0)
        {
            if !seen.insert(frame.tick) {
                continue;
            }
            // The watchdog's decision names the applied slot; a tick without
            // one has no applied command the recording could show.
            let Some(&slot) = applied.get(&frame.tick) else {
                incomplete += 1;
                continue;
            };
            let released;
            let brake = if slot == slot::NONE {
                released = BrakeCommand::released(frame.tick, frame.time_s);
                Some(&released)
            } else {
                brake.get(&(frame.tick, slot)).copied()
            };
            match (emulator.get(&frame.tick), actuator.get(&frame.tick), brake) {
                (Some(e), Some(a), Some(b)) => f(frame, e, a, b),
                _ => incomplete += 1,
            }
        }
        incomplete
    }

    /// Every change of the applied brake slot (`SafetyState::brake_slot`), in
    /// tick order: swaps the supervisor selected and fallbacks. The first
    /// safety state sets the slot, it is no swap. A change across a gap is
    /// reported at the first tick after it.
    pub fn controller_swaps(&self) -> Vec<ControllerSwap> {
        let applied = self.applied_slots();
        let safety: BTreeMap<u64, &SafetyState> = self.safety.iter().map(|s| (s.tick, s)).collect();
        let commands = SlotCommands::new(&self.brake);
        let mut swaps: Vec<ControllerSwap> = Vec::new();
        let mut previous: Option<u8> = None;
        for (&tick, &to_slot) in &applied {
            let Some(from_slot) = previous.replace(to_slot) else {
                continue;
            };
            if from_slot == to_slot {
                continue;
            }
            let state = safety.get(&tick);
            swaps.push(ControllerSwap {
                tick,
                time_s: state.map_or(f64::NAN, |s| s.time_s),
                from_slot,
                to_slot,
                from_controller: commands.controller_at(from_slot, tick).to_owned(),
                to_controller: commands.controller_at(to_slot, tick).to_owned(),
                selected: state.is_some_and(|s| s.slot_event == slot_event::SWITCHED),
            });
        }
        swaps
    }

    /// The two slots' commands compared, for each stretch of consecutive
    /// ticks where both slots published (a shadow beside the active
    /// controller, or a standby after a swap). A tick without both, or
    /// missing from the recording, ends a stretch.
    pub fn shadow_comparison(&self) -> Vec<ShadowComparison> {
        let mut by_tick: BTreeMap<u64, [Option<&BrakeCommand>; slot::COUNT]> = BTreeMap::new();
        for command in &self.brake {
            if let Some(entry) = by_tick
                .entry(command.tick)
                .or_default()
                .get_mut(usize::from(command.slot))
            {
                *entry = Some(command);
            }
        }
        let mut out = Vec::new();
        let mut current: Option<(ShadowComparison, u64)> = None;
        let mut finish = |current: &mut Option<(ShadowComparison, u64)>| {
            if let Some((mut stretch, agreeing)) = current.take() {
                stretch.valve_agreement = agreeing as f64 / stretch.ticks as f64;
                out.push(stretch);
            }
        };
        for (&tick, slots) in &by_tick {
            let [Some(a), Some(b)] = *slots else {
                finish(&mut current);
                continue;
            };
            if current
                .as_ref()
                .is_some_and(|(s, _)| s.last_tick + 1 != tick)
            {
                finish(&mut current);
            }
            let (stretch, agreeing) = current.get_or_insert_with(|| {
                (
                    ShadowComparison {
                        first_tick: tick,
                        last_tick: tick,
                        ticks: 0,
                        valve_agreement: 0.0,
                        max_abs_supply_difference_bar: 0.0,
                        slot_controllers: [
                            controller_name(a.controller).to_owned(),
                            controller_name(b.controller).to_owned(),
                        ],
                    },
                    0,
                )
            });
            stretch.last_tick = tick;
            stretch.ticks += 1;
            *agreeing += u64::from(a.valves == b.valves);
            // f64::max ignores a NaN operand: a slot without a supply
            // pressure does not poison the stretch.
            stretch.max_abs_supply_difference_bar = stretch
                .max_abs_supply_difference_bar
                .max((a.supply_pressure_bar - b.supply_pressure_bar).abs());
        }
        finish(&mut current);
        out
    }
}

/// A change of the applied brake slot, from the recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerSwap {
    /// The first tick with the new slot applied.
    pub tick: u64,
    pub time_s: f64,
    /// [`slot::NONE`] (255) is no controller, brake released.
    pub from_slot: u8,
    pub to_slot: u8,
    /// `ControllerKind::as_str` of the slot's command at `tick` (or its
    /// nearest one: a dead controller's last), [`RELEASED_CONTROLLER`] for
    /// no slot, [`UNKNOWN_CONTROLLER`] for a slot that never published.
    pub from_controller: String,
    pub to_controller: String,
    /// The watchdog's decision at this tick was a supervisor's selection
    /// taking effect (`slot_event` SWITCHED); otherwise the active slot
    /// missed its deadline (a fallback, or no slot at all).
    pub selected: bool,
}

/// Two controllers that ran side by side on the same ticks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShadowComparison {
    pub first_tick: u64,
    pub last_tick: u64,
    pub ticks: u64,
    /// Fraction of the ticks where both slots commanded the same valves.
    pub valve_agreement: f64,
    pub max_abs_supply_difference_bar: f64,
    /// The controller of slot 0 and of slot 1 at `first_tick`.
    pub slot_controllers: [String; slot::COUNT],
}

fn controller_name(code: u8) -> &'static str {
    controller_from_code(code).map_or(UNKNOWN_CONTROLLER, ControllerKind::as_str)
}

/// Each slot's brake commands by tick.
struct SlotCommands<'a> {
    by_slot_tick: BTreeMap<(u8, u64), &'a BrakeCommand>,
}

impl<'a> SlotCommands<'a> {
    fn new(commands: &'a [BrakeCommand]) -> Self {
        SlotCommands {
            by_slot_tick: commands.iter().map(|c| ((c.slot, c.tick), c)).collect(),
        }
    }

    /// The controller of `slot` at `tick`: its command there, else its
    /// latest before, else its first after.
    fn controller_at(&self, slot: u8, tick: u64) -> &'static str {
        if slot == slot::NONE {
            return RELEASED_CONTROLLER;
        }
        let before = self
            .by_slot_tick
            .range((slot, 0)..=(slot, tick))
            .next_back();
        let after = || {
            self.by_slot_tick
                .range((slot, tick)..=(slot, u64::MAX))
                .next()
        };
        before
            .or_else(after)
            .map_or(UNKNOWN_CONTROLLER, |(_, c)| controller_name(c.controller))
    }
}

/// Ticks as a set of inclusive ranges.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
struct TickRanges(BTreeMap<u64, u64>);

impl TickRanges {
    fn insert(&mut self, tick: u64) {
        self.insert_range(tick, tick);
    }

    fn insert_range(&mut self, mut first: u64, mut last: u64) {
        if first > last {
            return;
        }
        if let Some((&start, &end)) = self.0.range(..=first).next_back()
            && end.saturating_add(1) >= first
        {
            first = start;
            last = last.max(end);
        }
        while let Some((&start, &end)) = self.0.range(first..).next() {
            if start > last.saturating_add(1) {
                break;
            }
            self.0.remove(&start);
            last = last.max(end);
        }
        self.0.insert(first, last);
    }

    fn union(&mut self, other: &TickRanges) {
        for (&first, &last) in &other.0 {
            self.insert_range(first, last);
        }
    }

    fn first(&self) -> Option<u64> {
        self.0.keys().next().copied()
    }

    fn last(&self) -> Option<u64> {
        self.0.values().next_back().copied()
    }

    /// The runs of `first..=last` that are not in the set.
    fn missing(&self, first: u64, last: u64) -> Vec<(u64, u64)> {
        let mut out = Vec::new();
        if first > last {
            return out;
        }
        let from = self
            .0
            .range(..=first)
            .next_back()
            .map_or(first, |(&start, _)| start);
        let mut next = first;
        for (&start, &end) in self.0.range(from..) {
            if start > last {
                break;
            }
            if end < next {
                continue;
            }
            if start > next {
                out.push((next, start - 1));
            }
            if end >= last {
                return out;
            }
            next = end + 1;
        }
        out.push((next, last));
        out
    }
}

/// File name of part `index` of a recording: `recording.part<NN>.mcap`.
pub fn part_file_name(index: usize) -> String {
    format!("recording.part{index:02}.mcap")
}

/// Where the logger incarnation `index` (0 for the first) of a run writes.
pub fn part_path(out_dir: &Path, index: usize) -> PathBuf {
    out_dir.join(part_file_name(index))
}

/// The parts in `out_dir` (`recording.part<NN>.mcap`), in part order.
pub fn find_parts(out_dir: &Path) -> Result<Vec<PathBuf>, RecordingError> {
    let io = |source| RecordingError::Io {
        path: out_dir.to_owned(),
        source,
    };
    let mut parts = Vec::new();
    for entry in std::fs::read_dir(out_dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        let name = entry.file_name();
        let index = name
            .to_str()
            .and_then(|n| n.strip_prefix("recording.part"))
            .and_then(|n| n.strip_suffix(".mcap"))
            .filter(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
            .and_then(|n| n.parse::<usize>().ok());
        if let Some(index) = index {
            parts.push((index, entry.path()));
        }
    }
    parts.sort();
    Ok(parts.into_iter().map(|(_, path)| path).collect())
}

/// The name part `index`'s metadata record `name` has in a merged recording.
pub fn part_metadata_name(name: &str, index: usize) -> String {
    format!("{name}.part{index:02}")
}

/// What [`merge_segments`] did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MergeReport {
    /// Parts read.
    pub parts: usize,
    /// Indices of the parts that were torn (their logger was killed).
    pub torn_parts: Vec<usize>,
    /// Every gap record of the merged recording: the parts' own and the
    /// ones the merge added, in file order.
    pub gaps: Vec<RecordingGap>,
    /// Messages written (gap records included).
    pub messages: u64,
}

/// What the first, reading pass over a part found.
#[derive(Debug, Default)]
struct PartScan {
    end: ReadEnd,
    /// Ticks present, per tick topic.
    ticks: BTreeMap<&'static str, TickRanges>,
    /// The part's own gap records, and the ticks they cover per topic.
    gaps: Vec<RecordingGap>,
    gapped: BTreeMap<String, TickRanges>,
    /// Its metadata records, in file order.
    metadata: Vec<Metadata>,
    /// Messages per topic.
    messages: BTreeMap<String, u64>,
    /// `log_time` per tick, from its sensor frames.
    ns_per_tick: Option<f64>,
}

impl PartScan {
    fn logger(&self) -> Option<&Metadata> {
        self.metadata
            .iter()
            .rev()
            .find(|m| m.name == LOGGER_METADATA)
    }
}

fn scan_part(bytes: &[u8]) -> Result<PartScan, RecordingError> {
    #[derive(Deserialize)]
    struct Stamp {
        tick: u64,
    }
    let mut scan = PartScan::default();
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    scan.end = read_records(bytes, |record| {
        match record {
            Record::Channel(channel) => {
                topics.insert(channel.id, channel.topic);
            }
            Record::Message { header, data } => {
                let topic = topics
                    .get(&header.channel_id)
                    .ok_or(RecordingError::UnknownChannel(header.channel_id))?;
                *scan.messages.entry(topic.clone()).or_default() += 1;
                let decode_error = |source| RecordingError::Decode {
                    topic: topic.clone(),
                    sequence: header.sequence,
                    source,
                };
                if let Some(&tick_topic) = TICK_TOPICS.iter().find(|t| **t == topic.as_str()) {
                    let stamp: Stamp = serde_json::from_slice(&data).map_err(decode_error)?;
                    scan.ticks.entry(tick_topic).or_default().insert(stamp.tick);
                    if tick_topic == topics::SENSOR.name && stamp.tick > 0 {
                        scan.ns_per_tick = Some(header.log_time as f64 / stamp.tick as f64);
                    }
                } else if topic == GAP_TOPIC {
                    let gap: RecordingGap = serde_json::from_slice(&data).map_err(decode_error)?;
                    if gap.missing_ticks > 0 {
                        scan.gapped
                            .entry(gap.topic.clone())
                            .or_default()
                            .insert_range(gap.first_missing_tick, gap.last_missing_tick);
                    }
                    scan.gaps.push(gap);
                }
            }
            Record::Metadata(metadata) => scan.metadata.push(metadata),
            _ => {}
        }
        Ok(())
    })?;
    Ok(scan)
}

/// The second pass over a part: copies its schemas, channels and messages
/// (up to the same point the first pass reached) into `writer`. Returns
/// the messages copied per topic and the latest `log_time`.
fn copy_part<W: Write + Seek>(
    bytes: &[u8],
    writer: &mut mcap::Writer<W>,
) -> Result<(BTreeMap<String, u64>, u64), RecordingError> {
    let mut schemas: BTreeMap<u16, u16> = BTreeMap::new();
    let mut channels: BTreeMap<u16, (u16, String)> = BTreeMap::new();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut last_log_time = 0;
    read_records(bytes, |record| {
        match record {
            // The writer coalesces identical schemas and channels, so the
            // parts of one logger build share them.
            Record::Schema { header, data } => {
                let id = writer.add_schema(&header.name, &header.encoding, &data)?;
                schemas.insert(header.id, id);
            }
            Record::Channel(channel) => {
                let schema_id = match channel.schema_id {
                    0 => 0,
                    id => *schemas.get(&id).ok_or(RecordingError::UnknownSchema {
                        topic: channel.topic.clone(),
                        schema_id: id,
                    })?,
                };
                let id = writer.add_channel(
                    schema_id,
                    &channel.topic,
                    &channel.message_encoding,
                    &channel.metadata,
                )?;
                channels.insert(channel.id, (id, channel.topic));
            }
            Record::Message { header, data } => {
                let (id, topic) = channels
                    .get(&header.channel_id)
                    .ok_or(RecordingError::UnknownChannel(header.channel_id))?;
                writer.write_to_known_channel(
                    &MessageHeader {
                        channel_id: *id,
                        ..header
                    },
                    &data,
                )?;
                *counts.entry(topic.clone()).or_default() += 1;
                last_log_time = last_log_time.max(header.log_time);
            }
            _ => {}
        }
        Ok(())
    })?;
    Ok((counts, last_log_time))
}

/// Merges the parts a run's logger incarnations wrote (in order; a torn
/// part, whose logger was killed, counts up to its last complete chunk)
/// into one well-formed recording `out`:
///
/// - every message of every part, in order, on the same channels and
///   schemas;
/// - a gap record ([`GAP_TOPIC`]) for each run of ticks of a tick topic
///   that no part has and no part's own gap record covers: between two
///   parts with the reason [`gap_reason::TORN`] or
///   [`gap_reason::RESTARTED`] after the earlier one, inside a part
///   [`gap_reason::NOT_RECEIVED`]; the ticks a final torn part had begun on
///   other topics; and one [`GAP_ALL_TOPICS`] record for a torn part whose
///   loss shows as no tick range, and always for a final torn part (the
///   rest of its run is not recorded);
/// - each part's metadata records as `<name>.part<NN>` (the first part's
///   also under their own names, e.g. [`RUN_METADATA`]), each logger's
///   closing record as `rigstack.logger.part<NN>` (made up from what was
///   read for a torn part) with `part.file`, `part.torn`,
///   `part.message_count` and `part.tail_error`; and a merged
///   [`LOGGER_METADATA`] record: messages per topic as written, lost per
///   topic the parts' losses plus the gap records' ticks, `end` the last
///   part's (`torn` if it was), `parts`, `torn_parts` and `gaps`.
///
/// A missing part file counts as an empty torn part. It reads one part at a
/// time (its file in memory, decompressed chunk by chunk, twice) and writes
/// `out` through a temporary file renamed into place.
pub fn merge_segments(parts: &[PathBuf], out: &Path) -> Result<MergeReport, RecordingError> {
    if parts.iter().any(|p| same_path(p, out)) {
        return Err(RecordingError::MergeIntoPart(out.to_owned()));
    }
    let mut tmp_name = out.as_os_str().to_owned();
    tmp_name.push(".merging");
    let tmp = PathBuf::from(tmp_name);
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| RecordingError::Io { path, source }
    };
    let file = File::create(&tmp).map_err(io(&tmp))?;
    let result = merge_into(parts, BufWriter::new(file), &tmp);
    let report = match result {
        Ok(report) => report,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
    };
    std::fs::rename(&tmp, out).map_err(io(out))?;
    Ok(report)
}

fn same_path(a: &Path, b: &Path) -> bool {
    a == b
        || matches!(
            (std::fs::canonicalize(a), std::fs::canonicalize(b)),
            (Ok(a), Ok(b)) if a == b
        )
}

/// The merge's running state across parts.
#[derive(Default)]
struct MergeState {
    /// Per tick topic: the ticks the merged file has so far, as messages or
    /// gap records.
    covered: BTreeMap<&'static str, TickRanges>,
    ns_per_tick: Option<f64>,
    last_log_time: u64,
    gaps: Vec<RecordingGap>,
    messages: BTreeMap<String, u64>,
    lost: BTreeMap<String, u64>,
    /// Metadata names already written under their own name.
    named: BTreeSet<String>,
}

impl MergeState {
    fn gap_log_time(&self, tick: u64) -> u64 {
        self.ns_per_tick
            .map_or(self.last_log_time, |ns| (tick as f64 * ns).round() as u64)
    }

    fn last_tick(&self) -> Option<u64> {
        self.covered.values().filter_map(TickRanges::last).max()
    }

    /// A gap the merge adds is a loss of its topic (the parts' own gap
    /// records are in their loggers' counts).
    fn count_lost(&mut self, gap: &RecordingGap) {
        if gap.topic != GAP_ALL_TOPICS {
            *self.lost.entry(gap.topic.clone()).or_default() += gap.missing_ticks;
        }
    }
}

fn merge_into(
    parts: &[PathBuf],
    out: BufWriter<File>,
    out_path: &Path,
) -> Result<MergeReport, RecordingError> {
    let mut writer = mcap::WriteOptions::new()
        .compression_threads(0)
        .disable_seeking(true)
        .create(out)?;
    let gap_schema = writer.add_schema(GAP_SCHEMA_NAME, SCHEMA_ENCODING, &gap_json_schema()?)?;
    let gap_channel =
        writer.add_channel(gap_schema, GAP_TOPIC, MESSAGE_ENCODING, &BTreeMap::new())?;
    let mut state = MergeState::default();
    let mut torn_parts = Vec::new();
    let mut logger_topics: BTreeSet<String> = BTreeSet::new();
    let mut end = String::new();
    let mut previous_torn: Option<bool> = None;
    let mut gap_records = 0u64;

    for (index, path) in parts.iter().enumerate() {
        let bytes = match std::fs::read(path) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                tracing::warn!(part = %path.display(), "recording part missing: merged as empty and torn");
                Vec::new()
            }
            Err(source) => {
                return Err(RecordingError::Io {
                    path: path.clone(),
                    source,
                });
            }
        };
        let scan = scan_part(&bytes)?;
        if scan.end.torn {
            torn_parts.push(index);
        }
        state.ns_per_tick = scan.ns_per_tick.or(state.ns_per_tick);

        for metadata in scan.metadata.iter().filter(|m| m.name != LOGGER_METADATA) {
            if state.named.insert(metadata.name.clone()) {
                writer.write_metadata(metadata)?;
            }
            writer.write_metadata(&Metadata {
                name: part_metadata_name(&metadata.name, index),
                metadata: metadata.metadata.clone(),
            })?;
        }

        // The ticks before and inside this part that nothing covers.
        let boundary_reason = match previous_torn {
            None => gap_reason::NOT_RECEIVED,
            Some(true) => gap_reason::TORN,
            Some(false) => gap_reason::RESTARTED,
        };
        let last_before = state.last_tick();
        let mut new_gaps = Vec::new();
        for topic in TICK_TOPICS {
            let Some(present) = scan.ticks.get(topic) else {
                continue;
            };
            let (Some(first_here), Some(last_here)) = (present.first(), present.last()) else {
                continue;
            };
            let before = state.covered.get(topic).and_then(TickRanges::last);
            let mut known = state.covered.get(topic).cloned().unwrap_or_default();
            known.union(present);
            if let Some(gapped) = scan.gapped.get(topic) {
                known.union(gapped);
            }
            for (first, last) in known.missing(0, last_here) {
                let between = before.is_none_or(|b| first > b) && last < first_here;
                let reason = if between {
                    boundary_reason
                } else {
                    gap_reason::NOT_RECEIVED
                };
                new_gaps.push(RecordingGap::new(topic, first, last, reason));
            }
        }
        if previous_torn == Some(true) && !new_gaps.iter().any(|g| g.reason == gap_reason::TORN) {
            new_gaps.push(torn_marker(last_before.map_or(0, |l| l + 1)));
        }
        for gap in &new_gaps {
            let log_time = state.gap_log_time(gap.first_missing_tick);
            write_gap(&mut writer, gap_channel, gap, log_time)?;
            state.count_lost(gap);
        }
        gap_records += new_gaps.len() as u64;

        let (copied, last_log_time) = copy_part(&bytes, &mut writer)?;
        state.last_log_time = state.last_log_time.max(last_log_time);
        for (topic, n) in &copied {
            *state.messages.entry(topic.clone()).or_default() += n;
        }
        gap_records += copied.get(GAP_TOPIC).copied().unwrap_or(0);

        // Losses: a closed part's logger counted its own; a torn part's
        // are its gap records that survived.
        let part_logger = match scan.logger() {
            Some(record) => LoggerMetadata::from_metadata(&record.metadata),
            None => {
                let mut made_up = LoggerMetadata {
                    end: "torn".to_owned(),
                    ..LoggerMetadata::default()
                };
                for (topic, n) in scan.messages.iter().filter(|(t, _)| *t != GAP_TOPIC) {
                    made_up.topics.entry(topic.clone()).or_default().messages = *n;
                }
                for gap in &scan.gaps {
                    made_up.topics.entry(gap.topic.clone()).or_default().lost += gap.missing_ticks;
                }
                made_up.topics.remove(GAP_ALL_TOPICS);
                made_up
            }
        };
        for (topic, counts) in &part_logger.topics {
            logger_topics.insert(topic.clone());
            *state.lost.entry(topic.clone()).or_default() += counts.lost;
        }
        end = if scan.end.torn {
            "torn".to_owned()
        } else {
            part_logger.end.clone()
        };
        let mut part_record = part_logger.to_metadata();
        part_record.name = part_metadata_name(LOGGER_METADATA, index);
        part_record.metadata.extend([
            ("part.file".to_owned(), path.display().to_string()),
            ("part.torn".to_owned(), scan.end.torn.to_string()),
            (
                "part.message_count".to_owned(),
                copied.values().sum::<u64>().to_string(),
            ),
            (
                "part.tail_error".to_owned(),
                scan.end.tail_error.clone().unwrap_or_default(),
            ),
        ]);
        writer.write_metadata(&part_record)?;

        for (topic, present) in &scan.ticks {
            state.covered.entry(topic).or_default().union(present);
        }
        for topic in TICK_TOPICS {
            if let Some(gapped) = scan.gapped.get(topic) {
                state.covered.entry(topic).or_default().union(gapped);
            }
        }
        for gap in &new_gaps {
            if let Some(topic) = TICK_TOPICS.iter().find(|t| **t == gap.topic) {
                state
                    .covered
                    .entry(topic)
                    .or_default()
                    .insert_range(gap.first_missing_tick, gap.last_missing_tick);
            }
        }
        state.gaps.extend(new_gaps);
        state.gaps.extend(scan.gaps);
        previous_torn = Some(scan.end.torn);
    }

    // A final torn part: the ticks it had begun on some topics but not on
    // others, and a marker for the rest of the run, which no part has.
    if previous_torn == Some(true) {
        let last_tick = state.last_tick();
        let mut tail = Vec::new();
        if let Some(last_tick) = last_tick {
            for topic in TICK_TOPICS {
                if let Some(last) = state.covered.get(topic).and_then(TickRanges::last)
                    && last < last_tick
                {
                    tail.push(RecordingGap::new(
                        topic,
                        last + 1,
                        last_tick,
                        gap_reason::TORN,
                    ));
                }
            }
        }
        tail.push(torn_marker(last_tick.map_or(0, |t| t + 1)));
        for gap in &tail {
            write_gap(&mut writer, gap_channel, gap, state.last_log_time)?;
            state.count_lost(gap);
        }
        gap_records += tail.len() as u64;
        state.gaps.extend(tail);
    }

    let mut merged = LoggerMetadata {
        end,
        ..LoggerMetadata::default()
    };
    for topic in logger_topics
        .iter()
        .chain(state.messages.keys())
        .filter(|t| *t != GAP_TOPIC && *t != GAP_ALL_TOPICS)
    {
        let counts = merged.topics.entry(topic.clone()).or_default();
        counts.messages = state.messages.get(topic).copied().unwrap_or(0);
        counts.lost = state.lost.get(topic).copied().unwrap_or(0);
    }
    let mut record = merged.to_metadata();
    record.metadata.extend([
        ("parts".to_owned(), parts.len().to_string()),
        ("torn_parts".to_owned(), torn_parts.len().to_string()),
        ("gaps".to_owned(), gap_records.to_string()),
    ]);
    writer.write_metadata(&record)?;
    let io_error = |source| RecordingError::Io {
        path: out_path.to_owned(),
        source,
    };
    writer.finish()?;
    writer
        .into_inner()
        .into_inner()
        .map_err(|e| io_error(e.into_error()))?
        .sync_all()
        .map_err(io_error)?;
    let messages = state.messages.values().sum::<u64>() + gap_records
        - state.messages.get(GAP_TOPIC).copied().unwrap_or(0);
    Ok(MergeReport {
        parts: parts.len(),
        torn_parts,
        gaps: state.gaps,
        messages,
    })
}

/// The record of a torn part whose loss shows as no tick range: an empty
/// range at `next`, the tick after the last the recording has.
fn torn_marker(next: u64) -> RecordingGap {
    RecordingGap {
        topic: GAP_ALL_TOPICS.to_owned(),
        first_missing_tick: next,
        last_missing_tick: next.saturating_sub(1),
        missing_ticks: 0,
        reason: gap_reason::TORN.to_owned(),
    }
}

fn write_gap<W: Write + Seek>(
    writer: &mut mcap::Writer<W>,
    channel_id: u16,
    gap: &RecordingGap,
    log_time: u64,
) -> Result<(), RecordingError> {
    let data = serde_json::to_vec(gap).map_err(|source| RecordingError::Encode {
        topic: GAP_TOPIC,
        source,
    })?;
    writer.write_to_known_channel(
        &MessageHeader {
            channel_id,
            sequence: gap.first_missing_tick as u32,
            log_time,
            publish_time: log_time,
        },
        &data,
    )?;
    Ok(())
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

    use rig_msgs::{process_state, role};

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
        write_part(
            0,
            0..ticks,
            flush_every,
            skip_brake_at,
            Some("run_complete"),
        )
    }

    /// What logger incarnation `part` writes for `ticks`, flushed every
    /// `flush_every` ticks; with an `end`, the closing frame (for
    /// `run_complete`) and metadata follow.
    fn write_part(
        part: usize,
        ticks: std::ops::Range<u64>,
        flush_every: u64,
        skip_brake_at: Option<u64>,
        end: Option<&str>,
    ) -> Vec<u8> {
        let mut writer = RecordingWriter::new(Cursor::new(Vec::new())).expect("writer");
        writer
            .write_metadata(&Metadata {
                name: RUN_METADATA.to_owned(),
                metadata: BTreeMap::from([
                    ("scenario".to_owned(), "abs-stop".to_owned()),
                    ("logger_pid".to_owned(), (1000 + part).to_string()),
                ]),
            })
            .expect("run metadata");
        let first_tick = ticks.start;
        let end_tick = ticks.end;
        writer
            .write(&RunControl {
                sequence: 1,
                command: 1,
                ..RunControl::default()
            })
            .expect("write");
        for tick in ticks {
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
        let Some(end) = end else {
            // Finished only so the caller can cut it where it likes.
            return writer.finish().expect("finish").into_inner();
        };
        let complete = end == "run_complete";
        if complete {
            let last = SensorFrame {
                status: status::RUN_COMPLETE | status::SIMULATED,
                ..sensor(end_tick)
            };
            writer.write(&last).expect("write");
        }
        let counts = LoggerMetadata {
            topics: BTreeMap::from([(
                topics::SENSOR.name.to_owned(),
                TopicCounts {
                    messages: end_tick - first_tick + u64::from(complete),
                    lost: 0,
                },
            )]),
            end: end.to_owned(),
        };
        writer
            .write_metadata(&counts.to_metadata())
            .expect("metadata");
        writer.finish().expect("finish").into_inner()
    }

    fn rig_config() -> RigConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/rig.toml");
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
            logger.topics[topics::SENSOR.name],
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
            if message.channel.topic == topics::SENSOR.name {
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

    /// A directory for one test's files, removed on drop.
    struct TestDir(PathBuf);

    impl TestDir {
        fn new(name: &str) -> Self {
            let dir =
                std::env::temp_dir().join(format!("rig-recording-{name}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).expect("test dir");
            TestDir(dir)
        }

        fn write_part(&self, index: usize, bytes: &[u8]) -> PathBuf {
            let path = part_path(&self.0, index);
            std::fs::write(&path, bytes).expect("write part");
            path
        }
    }

    impl Drop for TestDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// Every message of a file as (topic, sequence, log_time, data), in
    /// file order, tolerating a torn tail.
    fn raw_messages(bytes: &[u8]) -> Vec<(String, u32, u64, Vec<u8>)> {
        let mut topics = BTreeMap::new();
        let mut out = Vec::new();
        read_records(bytes, |record| {
            match record {
                Record::Channel(c) => {
                    topics.insert(c.id, c.topic);
                }
                Record::Message { header, data } => out.push((
                    topics[&header.channel_id].clone(),
                    header.sequence,
                    header.log_time,
                    data.into_owned(),
                )),
                _ => {}
            }
            Ok(())
        })
        .expect("reads");
        out
    }

    fn last_tick_of(messages: &[(String, u32, u64, Vec<u8>)], topic: &str) -> u64 {
        messages
            .iter()
            .filter(|m| m.0 == topic)
            .map(|m| u64::from(m.1))
            .max()
            .expect("topic has messages")
    }

    #[test]
    fn tick_ranges_merge_neighbours_and_list_what_is_missing() {
        let mut r = TickRanges::default();
        for t in [5, 7, 6, 1, 2, 10, 20, 19] {
            r.insert(t);
        }
        assert_eq!(r.0, BTreeMap::from([(1, 2), (5, 7), (10, 10), (19, 20)]));
        assert_eq!(
            r.missing(0, 25),
            vec![(0, 0), (3, 4), (8, 9), (11, 18), (21, 25)]
        );
        assert_eq!(r.missing(6, 7), vec![]);
        assert_eq!(r.missing(6, 12), vec![(8, 9), (11, 12)]);
        r.insert_range(3, 18);
        assert_eq!(r.0, BTreeMap::from([(1, 20)]));
        assert_eq!((r.first(), r.last()), (Some(1), Some(20)));
    }

    #[test]
    fn part_paths_are_numbered_and_found_in_part_order() {
        let dir = TestDir::new("find-parts");
        for index in [10, 2, 0, 1] {
            dir.write_part(index, b"");
        }
        std::fs::write(dir.0.join("recording.mcap"), b"").expect("write");
        std::fs::write(dir.0.join("recording.partXY.mcap"), b"").expect("write");
        assert_eq!(
            part_path(&dir.0, 3).file_name().and_then(|n| n.to_str()),
            Some("recording.part03.mcap")
        );
        let found = find_parts(&dir.0).expect("lists");
        assert_eq!(found, [0, 1, 2, 10].map(|i| part_path(&dir.0, i)).to_vec());
    }

    #[test]
    fn gap_records_and_brake_selections_round_trip_through_a_recording() {
        let mut writer = RecordingWriter::new(Cursor::new(Vec::new())).expect("writer");
        writer.write(&sensor(0)).expect("write");
        let select = BrakeSelect {
            sequence: 3,
            from_tick: 120,
            active_slot: 1,
            standby_slot: 0,
            ..BrakeSelect::default()
        };
        writer.write(&select).expect("write");
        let gap = RecordingGap::new(topics::ACTUATOR.name, 4, 9, gap_reason::NOT_RECEIVED);
        writer.write_gap(&gap).expect("write gap");
        let bytes = writer.finish().expect("finish").into_inner();
        let rec = Recording::from_bytes(&bytes).expect("reads");
        assert_eq!(rec.brake_select, vec![select]);
        assert_eq!(rec.gaps, vec![gap.clone()]);
        assert_eq!(gap.missing_ticks, 6);
        assert_eq!(rec.unknown_messages, 0);
        let raw = raw_messages(&bytes);
        assert!(raw.iter().any(|m| m.0 == GAP_TOPIC && m.1 == 4));
        assert!(
            raw.iter()
                .any(|m| m.0 == topics::BRAKE_SELECT.name && m.1 == 3)
        );
    }

    #[test]
    fn merging_one_complete_part_is_lossless() {
        let dir = TestDir::new("merge-one");
        let bytes = write_run(500, 64, None);
        let part = dir.write_part(0, &bytes);
        let out = dir.0.join("recording.mcap");
        let report = merge_segments(&[part], &out).expect("merges");
        let merged = std::fs::read(&out).expect("merged file");

        assert_eq!(
            raw_messages(&merged),
            raw_messages(&bytes),
            "same messages, in order"
        );
        assert_eq!(report.parts, 1);
        assert!(report.torn_parts.is_empty());
        assert!(report.gaps.is_empty(), "{:?}", report.gaps);
        assert_eq!(report.messages as usize, raw_messages(&bytes).len());

        let rec = Recording::from_bytes(&merged).expect("reads");
        let original = Recording::from_bytes(&bytes).expect("reads");
        assert!(!rec.torn_tail, "{:?}", rec.tail_error);
        assert!(rec.gaps.is_empty());
        assert_eq!(rec.sensor, original.sensor);
        assert_eq!(rec.metadata[RUN_METADATA], original.metadata[RUN_METADATA]);
        assert_eq!(
            rec.metadata[&part_metadata_name(RUN_METADATA, 0)],
            original.metadata[RUN_METADATA]
        );
        let logger = rec.logger.expect("merged logger record");
        assert_eq!(logger.end, "run_complete");
        assert_eq!(logger.total_lost(), 0);
        assert_eq!(logger.topics[topics::SENSOR.name].messages, 501);
        assert_eq!(logger.topics[topics::ACTUATOR.name].messages, 500);
        let part_logger = &rec.metadata[&part_metadata_name(LOGGER_METADATA, 0)];
        assert_eq!(part_logger["part.torn"], "false");
        assert_eq!(
            part_logger[&format!("{}.messages", topics::SENSOR.name)],
            "501"
        );
        // Schemas and channels as the part had them.
        let schemas = |bytes: &[u8]| {
            let mut out = BTreeMap::new();
            for m in mcap::MessageStream::new(bytes).expect("stream") {
                let m = m.expect("message");
                let schema = m.channel.schema.as_ref().expect("schema");
                out.insert(
                    m.channel.topic.clone(),
                    (
                        schema.name.clone(),
                        schema.encoding.clone(),
                        schema.data.to_vec(),
                    ),
                );
            }
            out
        };
        assert_eq!(schemas(&merged), schemas(&bytes));
    }

    #[test]
    fn merging_a_torn_part_with_the_next_keeps_its_complete_chunks_and_reports_the_gap() {
        let dir = TestDir::new("merge-torn");
        // Part 0: its logger killed at tick ~500 of 1000 (flushed every 50).
        let whole = write_part(0, 0..1000, 50, None, None);
        let torn = &whole[..whole.len() / 2];
        // Part 1: the restarted logger, from tick 1200 to the end.
        let next = write_part(1, 1200..1500, 50, None, Some("run_complete"));
        let parts = [dir.write_part(0, torn), dir.write_part(1, &next)];
        let out = dir.0.join("recording.mcap");
        let report = merge_segments(&parts, &out).expect("merges");
        let merged = std::fs::read(&out).expect("merged file");

        let torn_messages = raw_messages(torn);
        let next_messages = raw_messages(&next);
        assert!(
            torn_messages.len() > 1000,
            "the torn part has complete chunks"
        );
        // Every message of the completed chunks, then all of part 1, plus
        // the gap records between them.
        let merged_messages = raw_messages(&merged);
        let without_gaps: Vec<_> = merged_messages
            .iter()
            .filter(|m| m.0 != GAP_TOPIC)
            .cloned()
            .collect();
        assert_eq!(
            without_gaps,
            [torn_messages.clone(), next_messages].concat(),
            "every message, in order"
        );

        assert_eq!(report.parts, 2);
        assert_eq!(report.torn_parts, vec![0]);
        let expected: Vec<RecordingGap> = TICK_TOPICS
            .iter()
            .map(|topic| {
                let last = last_tick_of(&torn_messages, topic);
                RecordingGap::new(topic, last + 1, 1199, gap_reason::TORN)
            })
            .collect();
        assert_eq!(report.gaps, expected);
        let sensor_gap = &report.gaps[0];
        assert!(
            sensor_gap.first_missing_tick > 400 && sensor_gap.first_missing_tick < 600,
            "{sensor_gap:?}"
        );
        assert_eq!(
            sensor_gap.missing_ticks,
            1200 - sensor_gap.first_missing_tick
        );

        let rec = Recording::from_bytes(&merged).expect("reads");
        assert!(
            !rec.torn_tail,
            "the merged file is well-formed: {:?}",
            rec.tail_error
        );
        assert_eq!(rec.gaps, report.gaps);
        let torn_rec = Recording::from_bytes(torn).expect("reads");
        assert_eq!(rec.sensor.len(), torn_rec.sensor.len() + 301);
        // Ticks of the gap have no record, and do not count as incomplete.
        let records = rec.tick_records(&rig_config());
        assert!(
            records
                .iter()
                .all(|r| !sensor_gap.covers(r.tick) && r.tick < 1500)
        );
        assert_eq!(
            records.len() + rec.incomplete_ticks(),
            torn_rec.sensor.len() + 300
        );
        assert!(rec.incomplete_ticks() <= 1, "at most the tick cut in half");
        assert_eq!(records.last().map(|r| r.tick), Some(1499));

        // Metadata: each part's, and the totals.
        assert_eq!(rec.metadata[RUN_METADATA]["logger_pid"], "1000");
        assert_eq!(
            rec.metadata[&part_metadata_name(RUN_METADATA, 1)]["logger_pid"],
            "1001"
        );
        let part0 = &rec.metadata[&part_metadata_name(LOGGER_METADATA, 0)];
        assert_eq!(part0["part.torn"], "true");
        assert_eq!(part0["end"], "torn");
        assert_eq!(
            part0[&format!("{}.messages", topics::SENSOR.name)],
            torn_rec.sensor.len().to_string()
        );
        let logger = rec.logger.as_ref().expect("merged logger record");
        assert_eq!(logger.end, "run_complete");
        assert_eq!(
            logger.topics[topics::SENSOR.name],
            TopicCounts {
                messages: rec.sensor.len() as u64,
                lost: sensor_gap.missing_ticks,
            }
        );
        assert_eq!(
            logger.total_lost(),
            report.gaps.iter().map(|g| g.missing_ticks).sum::<u64>()
        );
        let merged_meta = Recording::from_bytes(&merged)
            .map(|_| ())
            .and_then(|_| {
                let mut found = None;
                read_records(&merged, |r| {
                    if let Record::Metadata(m) = r
                        && m.name == LOGGER_METADATA
                    {
                        found = Some(m.metadata);
                    }
                    Ok(())
                })?;
                Ok(found)
            })
            .expect("reads")
            .expect("merged record");
        assert_eq!(merged_meta["parts"], "2");
        assert_eq!(merged_meta["torn_parts"], "1");
        assert_eq!(merged_meta["gaps"], TICK_TOPICS.len().to_string());
    }

    #[test]
    fn a_restart_a_hole_inside_a_part_and_a_final_torn_part_each_get_their_gap_records() {
        let dir = TestDir::new("merge-three");
        // Part 0 closed by SIGTERM, with the brake command of tick 17
        // missing and no gap record for it; part 1 from tick 400, killed.
        let part0 = write_part(0, 0..300, 100, Some(17), Some("stopped"));
        let whole = write_part(1, 400..700, 50, None, None);
        let torn = &whole[..whole.len() * 2 / 3];
        let parts = [dir.write_part(0, &part0), dir.write_part(1, torn)];
        let out = dir.0.join("recording.mcap");
        let report = merge_segments(&parts, &out).expect("merges");
        assert_eq!(report.torn_parts, vec![1]);

        let torn_messages = raw_messages(torn);
        let last_tick = TICK_TOPICS
            .iter()
            .map(|t| last_tick_of(&torn_messages, t))
            .max()
            .expect("ticks");
        // Part 0's hole when part 0 is merged, then the restart before part 1.
        let mut expected = vec![RecordingGap::new(
            topics::BRAKE.name,
            17,
            17,
            gap_reason::NOT_RECEIVED,
        )];
        for topic in TICK_TOPICS {
            expected.push(RecordingGap::new(topic, 300, 399, gap_reason::RESTARTED));
        }
        for topic in TICK_TOPICS {
            let last = last_tick_of(&torn_messages, topic);
            if last < last_tick {
                expected.push(RecordingGap::new(
                    topic,
                    last + 1,
                    last_tick,
                    gap_reason::TORN,
                ));
            }
        }
        expected.push(RecordingGap {
            topic: GAP_ALL_TOPICS.to_owned(),
            first_missing_tick: last_tick + 1,
            last_missing_tick: last_tick,
            missing_ticks: 0,
            reason: gap_reason::TORN.to_owned(),
        });
        assert_eq!(report.gaps, expected);

        let rec = Recording::read(&out).expect("reads");
        assert!(!rec.torn_tail);
        assert_eq!(rec.gaps, expected);
        let logger = rec.logger.expect("merged logger record");
        assert_eq!(logger.end, "torn", "the last part was torn");
        assert_eq!(logger.topics[topics::BRAKE.name].lost, 100 + 1);
        assert_eq!(
            rec.metadata[&part_metadata_name(LOGGER_METADATA, 0)]["end"],
            "stopped"
        );
    }

    #[test]
    fn a_missing_or_empty_part_merges_as_torn_and_its_ticks_as_a_gap() {
        let dir = TestDir::new("merge-missing");
        let empty = dir.write_part(0, b"");
        let part1 = dir.write_part(1, &write_part(1, 50..80, 100, None, Some("run_complete")));
        let out = dir.0.join("recording.mcap");
        let report = merge_segments(&[empty, part1.clone()], &out).expect("merges");
        assert_eq!(report.torn_parts, vec![0]);
        assert_eq!(
            report.gaps,
            TICK_TOPICS
                .iter()
                .map(|t| RecordingGap::new(t, 0, 49, gap_reason::TORN))
                .collect::<Vec<_>>()
        );
        let missing = dir.0.join("recording.part07.mcap");
        let report = merge_segments(&[part1.clone(), missing], &out).expect("merges");
        assert_eq!(report.torn_parts, vec![1]);
        assert_eq!(
            report.gaps.last().map(|g| g.topic.as_str()),
            Some(GAP_ALL_TOPICS)
        );
        assert!(matches!(
            merge_segments(std::slice::from_ref(&part1), &part1),
            Err(RecordingError::MergeIntoPart(_))
        ));
        assert!(
            Recording::read(&part1).is_ok(),
            "a refused merge leaves its parts alone"
        );
    }

    /// Ticks 0..200: slot 0 (rule-based) throughout, slot 1 (slip
    /// regulator) in shadow from tick 50 and active from 100 (selected),
    /// no controller applied for 150..160 (brake released), then slot 0
    /// again (fallback); slot 1 skips tick 70; tick 190 has no safety state.
    fn two_slot_recording() -> Recording {
        let mut rec = Recording::default();
        for tick in 0..200 {
            rec.sensor.push(sensor(tick));
            rec.emulator.push(emulator(tick));
            rec.actuator.push(actuator(tick));
            rec.brake.push(BrakeCommand {
                valves: (tick % 3) as u8,
                ..brake(tick)
            });
            if (50..150).contains(&tick) && tick != 70 {
                rec.brake.push(BrakeCommand {
                    controller: ControllerKind::SlipRegulator as u8,
                    // The same valves as slot 0 on every other tick.
                    valves: if tick % 2 == 0 { (tick % 3) as u8 } else { 3 },
                    supply_pressure_bar: 120.0 + (tick - 50) as f64 * 0.01,
                    pressure_demand_bar: 60.0,
                    slot: 1,
                    ..brake(tick)
                });
            }
            let (brake_slot, slot_event) = match tick {
                100 => (1, slot_event::SWITCHED),
                101..150 => (1, slot_event::NONE),
                150..160 => (slot::NONE, slot_event::STALE),
                160 => (0, slot_event::FELL_BACK),
                _ => (0, slot_event::NONE),
            };
            if tick != 190 {
                rec.safety.push(SafetyState {
                    tick,
                    time_s: tick as f64 / 1000.0,
                    brake_slot,
                    slot_event,
                    ..SafetyState::default()
                });
            }
        }
        rec.brake_select.push(BrakeSelect {
            sequence: 1,
            from_tick: 100,
            active_slot: 1,
            standby_slot: 0,
            ..BrakeSelect::default()
        });
        rec
    }

    #[test]
    fn tick_records_take_the_brake_command_of_the_slot_the_watchdog_applied() {
        let rec = two_slot_recording();
        let records = rec.tick_records(&rig_config());
        assert_eq!(records.len(), 199, "tick 190 has no decision");
        assert_eq!(rec.incomplete_ticks(), 1);
        let at = |tick: u64| &records[tick as usize];
        assert_eq!(at(99).controller, ControllerKind::RuleBased);
        assert_eq!(
            at(60).controller,
            ControllerKind::RuleBased,
            "a shadow is not applied"
        );
        assert_eq!(at(100).controller, ControllerKind::SlipRegulator);
        assert_eq!(at(149).pressure_demand_bar, 60.0);
        assert_eq!(at(149).supply_pressure_bar, 120.99);
        for tick in 150..160 {
            let r = at(tick);
            assert_eq!(r.controller, ControllerKind::None, "tick {tick}");
            assert_eq!(r.supply_pressure_bar, 0.0, "released: no supply");
            assert!(r.pressure_demand_bar.is_nan());
        }
        assert_eq!(at(160).controller, ControllerKind::RuleBased);
        assert!(
            records.iter().all(|r| r.tick != 190),
            "no safety state, no applied command: not joined"
        );

        // The applied slot missing its command makes the tick incomplete,
        // even with the other slot's there.
        let mut rec = two_slot_recording();
        rec.brake.retain(|b| !(b.tick == 120 && b.slot == 0));
        rec.safety[120].brake_slot = 0;
        assert_eq!(rec.incomplete_ticks(), 2);
        assert!(
            rec.tick_records(&rig_config())
                .iter()
                .all(|r| r.tick != 120)
        );
    }

    #[test]
    fn controller_swaps_are_the_changes_of_the_applied_slot() {
        let swaps = two_slot_recording().controller_swaps();
        let summary: Vec<_> = swaps
            .iter()
            .map(|s| {
                (
                    s.tick,
                    s.from_slot,
                    s.to_slot,
                    s.from_controller.as_str(),
                    s.to_controller.as_str(),
                    s.selected,
                )
            })
            .collect();
        assert_eq!(
            summary,
            vec![
                (100, 0, 1, "rule_based", "slip_regulator", true),
                (
                    150,
                    1,
                    slot::NONE,
                    "slip_regulator",
                    RELEASED_CONTROLLER,
                    false
                ),
                (160, slot::NONE, 0, RELEASED_CONTROLLER, "rule_based", false),
            ]
        );
        assert_eq!(swaps[0].time_s, 0.1);
        let json = serde_json::to_value(&swaps[0]).expect("serializes");
        assert_eq!(json["to_controller"], "slip_regulator");
        assert!(Recording::default().controller_swaps().is_empty());
    }

    #[test]
    fn shadow_comparison_covers_each_stretch_where_both_slots_published() {
        let comparisons = two_slot_recording().shadow_comparison();
        assert_eq!(comparisons.len(), 2, "{comparisons:#?}");
        let (a, b) = (&comparisons[0], &comparisons[1]);
        assert_eq!((a.first_tick, a.last_tick, a.ticks), (50, 69, 20));
        assert_eq!((b.first_tick, b.last_tick, b.ticks), (71, 149, 79));
        assert_eq!(a.valve_agreement, 0.5, "every even tick of 50..=69");
        assert_eq!(b.valve_agreement, 39.0 / 79.0, "the even ticks of 71..=149");
        // Supply differs by 0.01 bar per tick from 50; the difference of
        // two doubles near 120 is exact to ~1e-13.
        assert!(
            (a.max_abs_supply_difference_bar - 0.19).abs() < 1e-9,
            "{a:?}"
        );
        assert!(
            (b.max_abs_supply_difference_bar - 0.99).abs() < 1e-9,
            "{b:?}"
        );
        assert_eq!(
            a.slot_controllers,
            ["rule_based".to_owned(), "slip_regulator".to_owned()]
        );
        let json = serde_json::to_value(&comparisons).expect("serializes");
        assert_eq!(json[1]["ticks"], 79);
        assert!(Recording::default().shadow_comparison().is_empty());
    }
}
