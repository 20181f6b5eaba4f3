//! The logger process: records every topic to one MCAP file
//! ([`rig_shared::recording`] defines the format).
//!
//! It blocks on the sensor topic's listener (with a short timeout, so that it
//! also drains the other topics and beats while the plant is quiet), drains
//! every topic into the file, and beats after each batch of sensor frames
//! with the last tick written: in lockstep the plant keeps within
//! [`rig_shared::ipc::LOCKSTEP_LOGGER_WINDOW`] ticks of that beat, so the
//! logger's deep buffers never overflow and the recording is complete.
//!
//! Samples that never arrived are counted from tick gaps per publisher (per
//! slot on the brake topic, per process on the heartbeat topic, by beat
//! counter), logged as warnings and written in the closing metadata record.
//! The file is flushed (its chunk finished) every [`FLUSH_INTERVAL`] of
//! wall time, so a killed logger loses at most that much.

use core::time::Duration;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rig_shared::ipc::{
    self, ACTUATOR, BRAKE, EMULATOR, HEARTBEAT, IpcError, IpcSettings, LOGGER_BUFFER, RUN_CONTROL,
    Receiver, SAFETY, SENSOR, SEQUENCE,
};
use rig_shared::messages::{
    ActuatorCommand, BrakeCommand, EmulatorState, Heartbeat, RunControl, SafetyState, SensorFrame,
    SequenceState, process_state, role, status,
};
use rig_shared::process::Heartbeats;
use rig_shared::recording::{
    LoggerMetadata, RUN_METADATA, Recorded, RecordingError, RecordingWriter, TopicCounts,
};

/// How long one wait on the sensor topic blocks at most.
pub const WAIT_TIMEOUT: Duration = Duration::from_millis(5);
/// Beat interval while no sensor frame flows.
pub const IDLE_BEAT_INTERVAL: Duration = Duration::from_millis(10);
/// Wall time between flushes: a killed logger loses at most about this much.
pub const FLUSH_INTERVAL: Duration = Duration::from_millis(200);
/// Gap warnings per topic before further gaps are only counted.
const GAP_WARNINGS_PER_TOPIC: u64 = 10;

#[derive(Debug, thiserror::Error)]
pub enum LoggerError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Why the logger closed its file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The plant's `RUN_COMPLETE` frame arrived.
    RunComplete,
    /// SIGINT/SIGTERM (or the caller's stop condition).
    Stopped,
}

impl End {
    pub fn as_str(self) -> &'static str {
        match self {
            End::RunComplete => "run_complete",
            End::Stopped => "stopped",
        }
    }
}

/// What a finished logger saw.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoggerReport {
    pub end: End,
    /// Per-topic message and loss counts (as written to the file).
    pub counts: LoggerMetadata,
    /// The last sensor frame's tick written.
    pub last_tick: Option<u64>,
}

/// Counts lost samples from sequence gaps, per publisher key.
#[derive(Debug, Default)]
struct Gaps {
    /// Next expected sequence number per key.
    next: BTreeMap<u64, u64>,
    /// The first sample of a key is expected to be sequence 0 (ticks);
    /// otherwise only gaps after the first count (heartbeat counters of
    /// processes that beat before the logger came up).
    from_zero: bool,
}

impl Gaps {
    /// The samples missing before `seq`. Repeats and older sequence
    /// numbers (a second publisher, a restart) count nothing.
    fn observe(&mut self, key: u64, seq: u64) -> u64 {
        match self.next.get(&key).copied() {
            None => {
                self.next.insert(key, seq.saturating_add(1));
                if self.from_zero { seq } else { 0 }
            }
            Some(expected) if seq >= expected => {
                self.next.insert(key, seq.saturating_add(1));
                seq - expected
            }
            Some(_) => 0,
        }
    }
}

/// One topic's receiver, its counts and its gap counter.
struct Topic<T: Recorded> {
    receiver: Receiver<T>,
    counts: TopicCounts,
    gaps: Gaps,
    gap_events: u64,
    /// Publisher key and sequence number of a message, if gaps are counted.
    sequence: fn(&T) -> Option<(u64, u64)>,
}

impl<T: Recorded> Topic<T> {
    fn open(
        node: &iceoryx2::node::Node<iceoryx2::service::ipc::Service>,
        from_zero: bool,
        sequence: fn(&T) -> Option<(u64, u64)>,
    ) -> Result<Self, IpcError> {
        Ok(Topic {
            // Only the sensor frames wake the logger; the rest it drains then.
            receiver: if T::TOPIC.name == rig_shared::ipc::SENSOR.name {
                Receiver::open(node, T::TOPIC, LOGGER_BUFFER)?
            } else {
                Receiver::open_unwoken(node, T::TOPIC, LOGGER_BUFFER)?
            },
            counts: TopicCounts::default(),
            gaps: Gaps {
                from_zero,
                ..Gaps::default()
            },
            gap_events: 0,
            sequence,
        })
    }

    /// Writes every buffered message; calls `seen` for each.
    fn drain<W: Write + std::io::Seek>(
        &mut self,
        writer: &mut RecordingWriter<W>,
        mut seen: impl FnMut(&T),
    ) -> Result<usize, LoggerError> {
        let mut n = 0;
        while let Some(message) = self.receiver.try_receive()? {
            writer.write(&message)?;
            self.counts.messages += 1;
            n += 1;
            if let Some((key, seq)) = (self.sequence)(&message) {
                let lost = self.gaps.observe(key, seq);
                if lost > 0 {
                    self.counts.lost += lost;
                    self.gap_events += 1;
                    if self.gap_events <= GAP_WARNINGS_PER_TOPIC {
                        tracing::warn!(
                            topic = T::TOPIC.name,
                            publisher = key,
                            at = seq,
                            lost,
                            total_lost = self.counts.lost,
                            "samples lost"
                        );
                    } else {
                        tracing::debug!(
                            topic = T::TOPIC.name,
                            publisher = key,
                            at = seq,
                            lost,
                            "samples lost"
                        );
                    }
                }
            }
            seen(&message);
        }
        Ok(n)
    }
}

/// Every topic.
struct Topics {
    sensor: Topic<SensorFrame>,
    actuator: Topic<ActuatorCommand>,
    emulator: Topic<EmulatorState>,
    brake: Topic<BrakeCommand>,
    sequence: Topic<SequenceState>,
    safety: Topic<SafetyState>,
    heartbeat: Topic<Heartbeat>,
    run_control: Topic<RunControl>,
}

impl Topics {
    fn open(
        node: &iceoryx2::node::Node<iceoryx2::service::ipc::Service>,
    ) -> Result<Self, IpcError> {
        Ok(Topics {
            sensor: Topic::<SensorFrame>::open(node, true, |m| Some((0, m.tick)))?,
            actuator: Topic::<ActuatorCommand>::open(node, true, |m| Some((0, m.tick)))?,
            emulator: Topic::<EmulatorState>::open(node, true, |m| Some((0, m.tick)))?,
            // The active controller and its shadow publish the same ticks.
            brake: Topic::<BrakeCommand>::open(node, true, |m| Some((u64::from(m.slot), m.tick)))?,
            sequence: Topic::<SequenceState>::open(node, true, |m| Some((0, m.tick)))?,
            safety: Topic::<SafetyState>::open(node, true, |m| Some((0, m.tick)))?,
            // Per process; the beat counter counts every beat sent.
            heartbeat: Topic::<Heartbeat>::open(node, false, |m| {
                Some(((u64::from(m.role) << 32) | u64::from(m.pid), m.counter))
            })?,
            run_control: Topic::<RunControl>::open(node, false, |_| None)?,
        })
    }

    /// Drains every topic but the sensor's.
    fn drain_others<W: Write + std::io::Seek>(
        &mut self,
        writer: &mut RecordingWriter<W>,
    ) -> Result<(), LoggerError> {
        self.actuator.drain(writer, |_| {})?;
        self.emulator.drain(writer, |_| {})?;
        self.brake.drain(writer, |_| {})?;
        self.sequence.drain(writer, |_| {})?;
        self.safety.drain(writer, |_| {})?;
        self.heartbeat.drain(writer, |_| {})?;
        self.run_control.drain(writer, |_| {})?;
        Ok(())
    }

    fn lost(&self) -> u64 {
        self.sensor.counts.lost
            + self.actuator.counts.lost
            + self.emulator.counts.lost
            + self.brake.counts.lost
            + self.sequence.counts.lost
            + self.safety.counts.lost
            + self.heartbeat.counts.lost
            + self.run_control.counts.lost
    }

    fn counts(&self) -> LoggerMetadata {
        let topics = [
            (SENSOR.name, self.sensor.counts),
            (ACTUATOR.name, self.actuator.counts),
            (EMULATOR.name, self.emulator.counts),
            (BRAKE.name, self.brake.counts),
            (SEQUENCE.name, self.sequence.counts),
            (SAFETY.name, self.safety.counts),
            (HEARTBEAT.name, self.heartbeat.counts),
            (RUN_CONTROL.name, self.run_control.counts),
        ];
        debug_assert_eq!(topics.len(), ipc::TOPICS.len());
        LoggerMetadata {
            topics: topics
                .into_iter()
                .map(|(name, counts)| (name.to_owned(), counts))
                .collect(),
            end: String::new(),
        }
    }
}

/// Records until the run-complete frame or until `stop()` is true, then
/// closes the file. `run_info` goes into the [`RUN_METADATA`] record at the
/// start of the file. On an error the logger beats `FAILED` (and the file
/// is closed as far as it goes).
pub fn run(
    settings: &IpcSettings,
    out: &Path,
    run_info: BTreeMap<String, String>,
    stop: impl Fn() -> bool,
) -> Result<LoggerReport, LoggerError> {
    let node = settings.node("logger")?;
    let mut topics = Topics::open(&node)?;
    let mut heartbeats = Heartbeats::open(&node, role::LOGGER)?;
    let mut last_frame: Option<(u64, f64)> = None;
    let result = record(
        settings,
        out,
        run_info,
        &stop,
        &mut topics,
        &mut heartbeats,
        &mut last_frame,
    );
    let (tick, time_s) = last_frame.unwrap_or((0, 0.0));
    match &result {
        Ok(report) => heartbeats.beat(
            tick,
            time_s,
            process_state::DONE,
            report.counts.total_lost(),
            0,
        )?,
        Err(_) => {
            // Best effort: the error being reported matters more.
            let _ = heartbeats.beat(tick, time_s, process_state::FAILED, topics.lost(), 0);
        }
    }
    result
}

fn record(
    settings: &IpcSettings,
    out: &Path,
    run_info: BTreeMap<String, String>,
    stop: &impl Fn() -> bool,
    topics: &mut Topics,
    heartbeats: &mut Heartbeats,
    last_frame: &mut Option<(u64, f64)>,
) -> Result<LoggerReport, LoggerError> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| LoggerError::Io {
            path: dir.to_owned(),
            source,
        })?;
    }
    let mut writer = RecordingWriter::create(out)?;
    writer.write_metadata(&mcap::records::Metadata {
        name: RUN_METADATA.to_owned(),
        metadata: run_info,
    })?;
    writer.flush()?;
    tracing::info!(out = %out.display(), prefix = %settings.prefix, "logger ready");

    let mut last_beat: Option<Instant> = None;
    let mut last_flush = Instant::now();
    let end = loop {
        if stop() {
            break End::Stopped;
        }
        match topics.sensor.receiver.wait(WAIT_TIMEOUT) {
            Ok(_) => {}
            // SIGINT/SIGTERM interrupt the wait (iceoryx2 reports EINTR as
            // an error); any other signal is no reason to stop either.
            Err(_) if stop() => break End::Stopped,
            Err(IpcError::Port { detail, .. }) if detail.contains("Interrupt") => continue,
            Err(e) => return Err(e.into()),
        }
        let mut complete = false;
        let frames = topics.sensor.drain(&mut writer, |frame| {
            *last_frame = Some((frame.tick, frame.time_s));
            complete |= frame.status & status::RUN_COMPLETE != 0;
        })?;
        topics.drain_others(&mut writer)?;
        if complete {
            break End::RunComplete;
        }
        // One beat per batch of frames written (the plant's flow control),
        // and every IDLE_BEAT_INTERVAL otherwise.
        if frames > 0 || last_beat.is_none_or(|t| t.elapsed() >= IDLE_BEAT_INTERVAL) {
            match *last_frame {
                Some((tick, time_s)) => heartbeats.beat_and_notify(
                    tick,
                    time_s,
                    process_state::RUNNING,
                    topics.lost(),
                    0,
                )?,
                None => heartbeats.beat(0, 0.0, process_state::READY, 0, 0)?,
            }
            last_beat = Some(Instant::now());
        }
        if last_flush.elapsed() >= FLUSH_INTERVAL {
            writer.flush()?;
            last_flush = Instant::now();
        }
    };

    // What arrived while closing (e.g. the last tick's commands).
    topics.sensor.drain(&mut writer, |frame| {
        *last_frame = Some((frame.tick, frame.time_s))
    })?;
    topics.drain_others(&mut writer)?;
    let mut counts = topics.counts();
    counts.end = end.as_str().to_owned();
    writer.write_metadata(&counts.to_metadata())?;
    let io_error = |source| LoggerError::Io {
        path: out.to_owned(),
        source,
    };
    writer
        .finish()?
        .into_inner()
        .map_err(|e| io_error(e.into_error()))?
        .sync_all()
        .map_err(io_error)?;
    if counts.total_lost() > 0 {
        tracing::warn!(lost = counts.total_lost(), "recording is missing samples");
    }
    Ok(LoggerReport {
        end,
        counts,
        last_tick: last_frame.map(|(tick, _)| tick),
    })
}

#[cfg(test)]
mod tests {
    use super::Gaps;

    #[test]
    fn tick_gaps_count_the_missing_ticks_and_ignore_repeats() {
        let mut gaps = Gaps {
            from_zero: true,
            ..Gaps::default()
        };
        assert_eq!(gaps.observe(0, 0), 0);
        assert_eq!(gaps.observe(0, 1), 0);
        assert_eq!(gaps.observe(0, 5), 3);
        assert_eq!(gaps.observe(0, 5), 0, "a repeat");
        assert_eq!(gaps.observe(0, 2), 0, "an older tick");
        assert_eq!(gaps.observe(0, 6), 0);
        assert_eq!(gaps.observe(1, 4), 4, "another publisher starts late");
    }

    #[test]
    fn heartbeat_counters_count_only_after_the_first_beat_seen() {
        let mut gaps = Gaps::default();
        assert_eq!(gaps.observe(7, 40), 0);
        assert_eq!(gaps.observe(7, 41), 0);
        assert_eq!(gaps.observe(7, 44), 2);
    }
}
