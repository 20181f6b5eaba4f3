//! The recording format: every topic of a run in one MCAP file, written by
//! the logger and read back by this crate. This module is the one
//! explanation of the format; the rest of the crate follows it.
//!
//! # Format
//!
//! - One channel per topic of the topic table (`rig_msgs::for_each_topic!`),
//!   opened in table order when the file is created, then the gap channel;
//!   its topic is the iceoryx2 service name (e.g. `rigstack/sensor`), its
//!   message encoding `cdr`, its schema the payload's ROS 2 message
//!   definition (encoding `ros2msg`) named the ROS way
//!   (`rigstack/msg/SensorFrame`); the channel's metadata
//!   [`TYPE_NAME_KEY`] holds the iceoryx2 type name with its layout version
//!   (`rigstack::SensorFrame/1`), which the reader checks. `rig_cdr`
//!   explains the encoding and why: a message is the CDR header and the
//!   payload's own bytes. Foxglove and Lichtblick decode it natively, Python
//!   with `mcap-ros2-support`.
//! - MCAP's `ros2` profile ([`PROFILE`] in the header), so that ROS 2's
//!   readers take the file (`rosbags` refuses any other): every channel also
//!   carries [`QOS_KEY`], the QoS profile its publisher offered, as rosbag2
//!   writes it ([`OFFERED_QOS_PROFILES`]).
//! - Non-finite floats (NaN, inf) are recorded as they are.
//! - `log_time` = `publish_time` = the run's wall-clock start plus the
//!   message's tick time, `start + round(time_s * 1e9)` ns, so that a
//!   viewer shows the real date; the start is the [`RUN_METADATA`] record's
//!   [`WALL_START_KEY`]. The data itself (and so a run's determinism)
//!   never depends on it. `sequence` = the tick (truncated to `u32`). A
//!   message without a tick time (`RunControl`, `BrakeSelect`) gets the
//!   latest time written so far and its own sequence number.
//! - Heartbeats are recorded when something in them changes (state, loss
//!   and miss counts, run), and otherwise once every
//!   [`HEARTBEAT_RECORD_INTERVAL_TICKS`] per process: liveness stays
//!   recoverable at that resolution, and the logger's closing record still
//!   counts every beat (and every lost one) it received.
//! - Chunked and zstd-compressed; the writer is flushed (chunk finished)
//!   regularly, so a killed writer leaves every chunk up to its last flush.
//! - At the end, a metadata record [`LOGGER_METADATA`] with the logger's
//!   per-topic message and loss counts ([`LoggerMetadata`]); at the start, a
//!   metadata record [`RUN_METADATA`] describing the run (free-form
//!   key-value pairs).
//! - Gap records: a channel [`GAP_TOPIC`] (ros2msg + cdr like the
//!   others, schema [`GAP_SCHEMA_NAME`]) of [`RecordingGap`]s, one per run of
//!   ticks of one of the [`TICK_TOPICS`] (the table's per-tick topics) that
//!   the file does not have: written
//!   by the logger for samples that never reached it (after the first it
//!   saw on the topic), and by [`merge_segments`](crate::merge_segments) for the ticks lost while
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
//! its part torn. [`merge_segments`](crate::merge_segments) reads the parts
//! linearly and writes one well-formed recording with every message of every
//! part, the gap records between them, each part's metadata records under
//! `<name>.part<NN>` ([`part_metadata_name`]) and a merged
//! [`LOGGER_METADATA`] record with totals.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub use mcap::records::Metadata;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use rig_msgs::topics::{self, Topic};

pub use rig_cdr::{MESSAGE_ENCODING, SCHEMA_ENCODING, TYPE_NAME_KEY};
/// The MCAP header's profile: ROS 2's (`ros2msg` schemas, `cdr` messages,
/// [`QOS_KEY`] on every channel).
pub const PROFILE: &str = "ros2";
/// The channel metadata key the `ros2` profile requires: the QoS profiles
/// the topic's publishers offered, a YAML list, which `ros2 bag play`
/// offers again.
pub const QOS_KEY: &str = "offered_qos_profiles";
/// Every channel's [`QOS_KEY`]: one publisher offering ROS 2's default
/// profile (keep last 10, reliable, volatile, no deadline, lifespan or
/// lease). The policies are numbers, as rosbag2 wrote them up to its
/// metadata version 8: the form every rosbag2 release reads (Humble reads
/// only numbers; Jazzy's names, `reliable`, are read by Jazzy and later
/// only), and `rosbags` reads both.
pub const OFFERED_QOS_PROFILES: &str = "\
- history: 1
  depth: 10
  reliability: 1
  durability: 2
  deadline:
    sec: 0
    nsec: 0
  lifespan:
    sec: 0
    nsec: 0
  liveliness: 0
  liveliness_lease_duration:
    sec: 0
    nsec: 0
  avoid_ros_namespace_conventions: false
";

/// The metadata of the channel of a payload whose iceoryx2 type name (or
/// the gap records' schema name) is `type_name`: [`TYPE_NAME_KEY`] and
/// [`QOS_KEY`].
pub fn channel_metadata(type_name: &str) -> BTreeMap<String, String> {
    BTreeMap::from([
        (TYPE_NAME_KEY.to_owned(), type_name.to_owned()),
        (QOS_KEY.to_owned(), OFFERED_QOS_PROFILES.to_owned()),
    ])
}

/// Name of the metadata record the logger writes when it closes the file.
pub const LOGGER_METADATA: &str = "rigstack.logger";
/// Name of the metadata record the logger writes when it opens the file.
pub const RUN_METADATA: &str = "rigstack.run";
/// The key of the [`RUN_METADATA`] record with the run's wall-clock start,
/// ns since the Unix epoch: the offset of every `log_time`.
pub const WALL_START_KEY: &str = "wall_start_unix_ns";
/// Heartbeats that change nothing are recorded once every this many ticks
/// per process (0.1 s at 1 kHz).
pub const HEARTBEAT_RECORD_INTERVAL_TICKS: u64 = 100;
/// `log_time` units per second.
pub const NANOS_PER_SECOND: f64 = 1e9;
/// Channel of the gap records ([`RecordingGap`]).
pub const GAP_TOPIC: &str = "rigstack/recording_gap";
/// Schema name of the gap records (also their [`TYPE_NAME_KEY`]).
pub const GAP_SCHEMA_NAME: &str = "rigstack/msg/RecordingGap";
/// The `topic` of a gap record about a whole part rather than one topic: a
/// torn part whose loss shows as no tick range (its range is empty).
pub const GAP_ALL_TOPICS: &str = "*";
/// The topics with one message per tick (on the brake and sequence topics:
/// per tick, from any slot), whose missing ticks get gap records: the
/// table's per-tick topics ([`rig_msgs::topics::TopicSpec::per_tick`]), in
/// table order.
pub const TICK_TOPICS: [&str; tick_topic_count()] = {
    let mut names = [""; tick_topic_count()];
    let (mut i, mut n) = (0, 0);
    while i < topics::TOPICS.len() {
        if topics::TOPICS[i].per_tick() {
            names[n] = topics::TOPICS[i].name;
            n += 1;
        }
        i += 1;
    }
    names
};

const fn tick_topic_count() -> usize {
    let (mut i, mut n) = (0, 0);
    while i < topics::TOPICS.len() {
        if topics::TOPICS[i].per_tick() {
            n += 1;
        }
        i += 1;
    }
    n
}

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

/// A payload that is recorded: a topic's payload, with its CDR encoding and
/// message definition (traced from its `Default`). Every payload of the
/// topic table is one.
pub trait Recorded: Topic + Serialize + DeserializeOwned + Default {
    /// The MCAP `sequence`: the tick (truncated), or the message's own
    /// sequence number where it has one instead.
    fn mcap_sequence(&self) -> u32 {
        self.sequence() as u32
    }

    /// The iceoryx2 type name, with its layout version: the channel's
    /// [`TYPE_NAME_KEY`].
    fn wire_type_name() -> &'static str {
        // SAFETY: `type_name` is a plain getter of the name the payload
        // declares; the unsafe contract (identical layouts across processes)
        // concerns its implementors, not its callers.
        unsafe { <Self as rig_msgs::ZeroCopySend>::type_name() }
    }
}

impl<T: Topic + Serialize + DeserializeOwned + Default> Recorded for T {}

/// A run of ticks that a recording does not have on one topic, and why.
/// Written on the [`GAP_TOPIC`] channel. The range is inclusive;
/// `missing_ticks` is its length. A record on [`GAP_ALL_TOPICS`] with
/// `missing_ticks` 0 (and `first_missing_tick = last_missing_tick + 1`)
/// only says that a part was torn.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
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

/// `round(time_s * 1e9)` ns; negative and NaN times give 0.
pub fn log_time_ns(time_s: f64) -> u64 {
    // `as` saturates (and maps NaN to 0).
    (time_s * NANOS_PER_SECOND).round() as u64
}

/// The wall clock now, ns since the Unix epoch (0 before it): a run's
/// [`WALL_START_KEY`] when nobody gave one.
pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Message and loss counts of one topic, as the logger saw them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TopicCounts {
    /// Messages written.
    pub messages: u64,
    /// Messages that never reached the logger (tick gaps).
    pub lost: u64,
    /// Messages received but left out by design (heartbeats that changed
    /// nothing, between their [`HEARTBEAT_RECORD_INTERVAL_TICKS`]).
    pub unrecorded: u64,
}

/// What the logger writes in its closing [`LOGGER_METADATA`] record.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LoggerMetadata {
    /// By topic (iceoryx2 service name).
    pub topics: BTreeMap<String, TopicCounts>,
    /// Why the logger closed the file: `run_complete` or `stopped`.
    pub end: String,
    /// The logger's CPU time over the recording, from its first frame to
    /// its close, ns (in a merged recording: over its parts), if it could
    /// tell.
    pub cpu_ns: Option<u64>,
}

impl LoggerMetadata {
    pub fn total_lost(&self) -> u64 {
        self.topics.values().map(|c| c.lost).sum()
    }

    pub fn total_messages(&self) -> u64 {
        self.topics.values().map(|c| c.messages).sum()
    }

    /// As MCAP metadata: `<topic>.messages`, `<topic>.lost` and
    /// `<topic>.unrecorded` per topic, `end`, `total.messages`,
    /// `total.lost` and (if known) `cpu_ns`.
    pub fn to_metadata(&self) -> Metadata {
        let mut map = BTreeMap::new();
        for (topic, counts) in &self.topics {
            map.insert(format!("{topic}.messages"), counts.messages.to_string());
            map.insert(format!("{topic}.lost"), counts.lost.to_string());
            map.insert(format!("{topic}.unrecorded"), counts.unrecorded.to_string());
        }
        if let Some(ns) = self.cpu_ns {
            map.insert("cpu_ns".to_owned(), ns.to_string());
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
            cpu_ns: metadata.get("cpu_ns").and_then(|v| v.parse().ok()),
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
            } else if let Some(topic) = key.strip_suffix(".unrecorded") {
                out.topics.entry(topic.to_owned()).or_default().unrecorded = n;
            }
        }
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

/// The name part `index`'s metadata record `name` has in a merged recording.
pub fn part_metadata_name(name: &str, index: usize) -> String {
    format!("{name}.part{index:02}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tick_topics_are_the_tables_per_tick_topics_in_table_order() {
        assert_eq!(
            TICK_TOPICS,
            [
                topics::SENSOR.name,
                topics::ACTUATOR.name,
                topics::EMULATOR.name,
                topics::BRAKE.name,
                topics::SEQUENCE.name,
                topics::SAFETY.name,
            ]
        );
    }

    #[test]
    fn messages_without_a_tick_take_their_own_sequence_number() {
        let select = rig_msgs::BrakeSelect {
            sequence: (1 << 32) + 3,
            from_tick: 120,
            ..rig_msgs::BrakeSelect::default()
        };
        assert_eq!(select.mcap_sequence(), 3, "truncated to u32");
        let frame = rig_msgs::SensorFrame {
            tick: 77,
            ..rig_msgs::SensorFrame::default()
        };
        assert_eq!(frame.mcap_sequence(), 77);
        assert_eq!(
            rig_msgs::SafetyState::wire_type_name(),
            "rigstack::SafetyState/3"
        );
    }

    #[test]
    fn log_times_are_the_tick_time_in_nanoseconds() {
        assert_eq!(log_time_ns(0.001), 1_000_000);
        assert_eq!(log_time_ns(1.234_567_890_4), 1_234_567_890);
        assert_eq!(log_time_ns(-1.0), 0);
        assert_eq!(log_time_ns(f64::NAN), 0);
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
                        unrecorded: 0,
                    },
                ),
                (
                    "rigstack/heartbeat".to_owned(),
                    TopicCounts {
                        messages: 7,
                        lost: 0,
                        unrecorded: 93,
                    },
                ),
            ]),
            end: "stopped".to_owned(),
            cpu_ns: Some(12_345_678),
        };
        let record = meta.to_metadata();
        assert_eq!(record.name, LOGGER_METADATA);
        assert_eq!(record.metadata["total.lost"], "2");
        assert_eq!(LoggerMetadata::from_metadata(&record.metadata), meta);
    }

    #[test]
    fn part_files_and_their_metadata_names_are_numbered_with_two_digits() {
        assert_eq!(part_file_name(3), "recording.part03.mcap");
        assert_eq!(
            part_path(Path::new("/runs/a"), 12),
            Path::new("/runs/a/recording.part12.mcap")
        );
        assert_eq!(part_metadata_name(RUN_METADATA, 1), "rigstack.run.part01");
    }
}
