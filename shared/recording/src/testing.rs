//! Fixtures of the crate's tests: messages, recordings written the way the
//! logger writes them, and a look at a file's raw messages.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use mcap::records::Record;
use rig_config::RigConfig;
use rig_msgs::topics;
use rig_msgs::{
    ActuatorCommand, BrakeCommand, EmulatorState, Heartbeat, RunControl, SafetyState, SensorFrame,
    SequenceState, process_state, role, status,
};

use crate::reader::read_records;
use crate::{LoggerMetadata, Metadata, RUN_METADATA, RecordingWriter, TopicCounts, part_path};

/// The fixtures' runs start at 2026-12-19 00:00:00 UTC.
pub(crate) const WALL_START_NS: u64 = 1_797_638_400_000_000_000;

pub(crate) fn sensor(tick: u64) -> SensorFrame {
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

pub(crate) fn emulator(tick: u64) -> EmulatorState {
    EmulatorState {
        tick,
        time_s: tick as f64 / 1000.0,
        position_m: 0.01,
        ..EmulatorState::default()
    }
}

pub(crate) fn actuator(tick: u64) -> ActuatorCommand {
    ActuatorCommand {
        tick,
        time_s: tick as f64 / 1000.0,
        value: -0.02,
        ..ActuatorCommand::default()
    }
}

pub(crate) fn brake(tick: u64) -> BrakeCommand {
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
pub(crate) fn write_run(ticks: u64, flush_every: u64, skip_brake_at: Option<u64>) -> Vec<u8> {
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
pub(crate) fn write_part(
    part: usize,
    ticks: std::ops::Range<u64>,
    flush_every: u64,
    skip_brake_at: Option<u64>,
    end: Option<&str>,
) -> Vec<u8> {
    let mut writer = RecordingWriter::new(Cursor::new(Vec::new()), WALL_START_NS).expect("writer");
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
                unrecorded: 0,
            },
        )]),
        end: end.to_owned(),
        cpu_ns: None,
    };
    writer
        .write_metadata(&counts.to_metadata())
        .expect("metadata");
    writer.finish().expect("finish").into_inner()
}

pub(crate) fn rig_config() -> RigConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/rig.toml");
    RigConfig::load(path, &[]).expect("shipped config")
}

/// A directory for one test's files, removed on drop.
pub(crate) struct TestDir(pub(crate) PathBuf);

impl TestDir {
    pub(crate) fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("rig-recording-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("test dir");
        TestDir(dir)
    }

    pub(crate) fn write_part(&self, index: usize, bytes: &[u8]) -> PathBuf {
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
pub(crate) fn raw_messages(bytes: &[u8]) -> Vec<(String, u32, u64, Vec<u8>)> {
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

pub(crate) fn last_tick_of(messages: &[(String, u32, u64, Vec<u8>)], topic: &str) -> u64 {
    messages
        .iter()
        .filter(|m| m.0 == topic)
        .map(|m| u64::from(m.1))
        .max()
        .expect("topic has messages")
}

/// A file's header profile and each channel's metadata by topic.
pub(crate) fn profile_and_channels(
    bytes: &[u8],
) -> (String, BTreeMap<String, BTreeMap<String, String>>) {
    let mut profile = String::new();
    let mut channels = BTreeMap::new();
    read_records(bytes, |record| {
        match record {
            Record::Header(header) => profile = header.profile,
            Record::Channel(c) => {
                channels.insert(c.topic, c.metadata);
            }
            _ => {}
        }
        Ok(())
    })
    .expect("reads");
    (profile, channels)
}
