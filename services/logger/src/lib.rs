//! The logger process: records every topic to one MCAP file
//! ([`rig_recording`] defines the format).
//!
//! It blocks on the sensor topic's listener (with a short timeout, so that it
//! also drains the other topics and beats while the plant is quiet), drains
//! every topic into the file, and beats after each batch of sensor frames
//! with the last tick written: in lockstep the plant keeps within
//! [`rig_msgs::topics::LOCKSTEP_LOGGER_WINDOW`] ticks of that beat, so the
//! logger's deep buffers never overflow and the recording is complete.
//!
//! Samples that never arrived are counted from tick gaps on the tick topics
//! (on the brake and sequence topics across both controller slots, which
//! publish the same ticks), logged as warnings, written as gap records
//! ([`rig_recording::RecordingGap`], reason
//! [`gap_reason::NOT_RECEIVED`]) and counted in the closing metadata record;
//! heartbeats are counted per process by beat counter. A logger counts only
//! gaps after the first sample it saw on a topic: a restarted logger's part
//! begins mid-run, and [`rig_recording::merge_segments`] accounts
//! for the ticks between parts.
//!
//! The file is flushed (its chunk finished) every [`FLUSH_INTERVAL`] of
//! wall time, so a killed logger loses at most that much.

use core::time::Duration;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rig_node::ipc::{IpcError, IpcNode, IpcSettings, Receiver};

use rig_msgs::topics::{
    ACTUATOR, BRAKE, BRAKE_SELECT, EMULATOR, HEARTBEAT, LOGGER_BUFFER, RUN_CONTROL, SAFETY, SENSOR,
    SEQUENCE,
};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, BrakeSelect, EmulatorState, Heartbeat, RunControl, SafetyState,
    SensorFrame, SequenceState, process_state, role, status,
};
use rig_node::process::Heartbeats;
use rig_recording::{
    LoggerMetadata, Metadata, RUN_METADATA, Recorded, RecordingError, RecordingGap,
    RecordingWriter, TopicCounts, gap_reason,
};

/// How long one wait on the sensor topic blocks at most.
pub const WAIT_TIMEOUT: Duration = Duration::from_millis(5);
/// Beat interval while no sensor frame flows.
pub const IDLE_BEAT_INTERVAL: Duration = Duration::from_millis(10);
/// Wall time between flushes: a killed logger loses at most about this much.
pub const FLUSH_INTERVAL: Duration = Duration::from_millis(200);
/// Gap warnings per topic before further gaps are only counted.
const GAP_WARNINGS_PER_TOPIC: u64 = 10;
/// On the topics two controller slots publish, how far (ticks) the newest
/// tick may run ahead of a missing one before it counts as lost: a lagging
/// slot may still deliver it.
pub const SLOT_LAG_WINDOW_TICKS: u64 = 1024;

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

/// Counts lost samples from sequence gaps, per publisher key (heartbeat
/// counters).
#[derive(Debug, Default)]
struct Gaps {
    /// Next expected sequence number per key. Only gaps after a key's first
    /// sample count (processes beat before the logger comes up).
    next: BTreeMap<u64, u64>,
}

impl Gaps {
    /// The samples missing before `seq`. Repeats and older sequence
    /// numbers (a second publisher, a restart) count nothing.
    fn observe(&mut self, key: u64, seq: u64) -> u64 {
        match self.next.get(&key).copied() {
            None => {
                self.next.insert(key, seq.saturating_add(1));
                0
            }
            Some(expected) if seq >= expected => {
                self.next.insert(key, seq.saturating_add(1));
                seq - expected
            }
            Some(_) => 0,
        }
    }
}

/// Finds the ticks of a tick topic that never arrived. Counting starts
/// after the first tick seen. A missing tick is declared lost once the
/// newest tick is more than `window` ticks past it (0: at once); until
/// then an older sample (a lagging second publisher) may fill it.
#[derive(Debug, Default)]
struct TickGaps {
    window: u64,
    /// The tick after the newest seen.
    next: Option<u64>,
    /// Missing ranges (inclusive, ascending) not yet declared lost.
    pending: Vec<(u64, u64)>,
}

impl TickGaps {
    fn new(window: u64) -> Self {
        TickGaps {
            window,
            ..TickGaps::default()
        }
    }

    /// Takes `tick` in; appends the ranges now declared lost to `lost`.
    fn observe(&mut self, tick: u64, lost: &mut Vec<(u64, u64)>) {
        match self.next {
            None => self.next = Some(tick.saturating_add(1)),
            Some(next) if tick >= next => {
                if tick > next {
                    self.pending.push((next, tick - 1));
                }
                self.next = Some(tick.saturating_add(1));
            }
            // An older tick: a repeat, or a late one filling a pending gap.
            Some(_) => {
                if let Some(i) = self
                    .pending
                    .iter()
                    .position(|&(first, last)| (first..=last).contains(&tick))
                {
                    let (first, last) = self.pending[i];
                    let mut rest = Vec::with_capacity(2);
                    if first < tick {
                        rest.push((first, tick - 1));
                    }
                    if tick < last {
                        rest.push((tick + 1, last));
                    }
                    self.pending.splice(i..=i, rest);
                }
            }
        }
        let newest = self.next.map_or(0, |n| n - 1);
        let due = self
            .pending
            .iter()
            .take_while(|&&(_, last)| last.saturating_add(self.window) < newest)
            .count();
        lost.extend(self.pending.drain(..due));
    }

    /// Declares every pending range lost (the file is closing).
    fn finish(&mut self, lost: &mut Vec<(u64, u64)>) {
        lost.append(&mut self.pending);
    }
}

/// One topic's receiver, its counts and its gap counters.
struct Topic<T: Recorded> {
    receiver: Receiver<T>,
    counts: TopicCounts,
    /// Per publisher counters, for topics without ticks (heartbeats).
    gaps: Gaps,
    gap_events: u64,
    /// Publisher key and sequence number of a message, if counted by `gaps`.
    sequence: fn(&T) -> Option<(u64, u64)>,
    /// For tick topics: their tick gaps, which are written as gap records.
    ticks: Option<TickGaps>,
    lost_ranges: Vec<(u64, u64)>,
}

impl<T: Recorded> Topic<T> {
    fn open(
        node: &IpcNode,
        sequence: fn(&T) -> Option<(u64, u64)>,
        ticks: Option<TickGaps>,
    ) -> Result<Self, IpcError> {
        Ok(Topic {
            // Only the sensor frames wake the logger; the rest it drains then.
            receiver: if T::TOPIC.name == rig_msgs::topics::SENSOR.name {
                Receiver::open(node, T::TOPIC, LOGGER_BUFFER)?
            } else {
                Receiver::open_unwoken(node, T::TOPIC, LOGGER_BUFFER)?
            },
            counts: TopicCounts::default(),
            gaps: Gaps::default(),
            gap_events: 0,
            sequence,
            ticks,
            lost_ranges: Vec::new(),
        })
    }

    /// A tick topic, counted by tick; `window` as in [`TickGaps`].
    fn ticked(node: &IpcNode, window: u64) -> Result<Self, IpcError> {
        Self::open(node, |_| None, Some(TickGaps::new(window)))
    }

    /// Counts `lost` samples found at `at` and warns (the first few times).
    fn note_lost(&mut self, publisher: u64, at: u64, lost: u64) {
        self.counts.lost += lost;
        self.gap_events += 1;
        if self.gap_events <= GAP_WARNINGS_PER_TOPIC {
            tracing::warn!(
                topic = T::TOPIC.name,
                publisher,
                at,
                lost,
                total_lost = self.counts.lost,
                "samples lost"
            );
        } else {
            tracing::debug!(topic = T::TOPIC.name, publisher, at, lost, "samples lost");
        }
    }

    /// Writes the gap records of the ranges declared lost so far.
    fn write_lost_ranges<W: Write + std::io::Seek>(
        &mut self,
        writer: &mut RecordingWriter<W>,
    ) -> Result<(), LoggerError> {
        for i in 0..self.lost_ranges.len() {
            let (first, last) = self.lost_ranges[i];
            let gap = RecordingGap::new(T::TOPIC.name, first, last, gap_reason::NOT_RECEIVED);
            writer.write_gap(&gap)?;
            self.note_lost(0, first, gap.missing_ticks);
        }
        self.lost_ranges.clear();
        Ok(())
    }

    /// Declares the pending tick gaps lost and records them (closing).
    fn finish_gaps<W: Write + std::io::Seek>(
        &mut self,
        writer: &mut RecordingWriter<W>,
    ) -> Result<(), LoggerError> {
        if let Some(ticks) = &mut self.ticks {
            ticks.finish(&mut self.lost_ranges);
        }
        self.write_lost_ranges(writer)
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
                    self.note_lost(key, seq, lost);
                }
            }
            if let (Some(ticks), Some((tick, _))) = (&mut self.ticks, message.stamp()) {
                ticks.observe(tick, &mut self.lost_ranges);
                if !self.lost_ranges.is_empty() {
                    self.write_lost_ranges(writer)?;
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
    brake_select: Topic<BrakeSelect>,
}

impl Topics {
    fn open(node: &IpcNode) -> Result<Self, IpcError> {
        Ok(Topics {
            sensor: Topic::ticked(node, 0)?,
            actuator: Topic::ticked(node, 0)?,
            emulator: Topic::ticked(node, 0)?,
            // Both slots publish the same ticks, and controllers come and go
            // on a slot (a swap replaces the standby): a tick counts once
            // either slot has it, and a slot may lag.
            brake: Topic::ticked(node, SLOT_LAG_WINDOW_TICKS)?,
            sequence: Topic::ticked(node, SLOT_LAG_WINDOW_TICKS)?,
            safety: Topic::ticked(node, 0)?,
            // Per process; the beat counter counts every beat sent.
            heartbeat: Topic::<Heartbeat>::open(
                node,
                |m| Some(((u64::from(m.role) << 32) | u64::from(m.pid), m.counter)),
                None,
            )?,
            run_control: Topic::<RunControl>::open(node, |_| None, None)?,
            brake_select: Topic::<BrakeSelect>::open(node, |_| None, None)?,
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
        self.brake_select.drain(writer, |_| {})?;
        Ok(())
    }

    /// Records the tick gaps still pending (closing).
    fn finish_gaps<W: Write + std::io::Seek>(
        &mut self,
        writer: &mut RecordingWriter<W>,
    ) -> Result<(), LoggerError> {
        self.sensor.finish_gaps(writer)?;
        self.actuator.finish_gaps(writer)?;
        self.emulator.finish_gaps(writer)?;
        self.brake.finish_gaps(writer)?;
        self.sequence.finish_gaps(writer)?;
        self.safety.finish_gaps(writer)?;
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
            + self.brake_select.counts.lost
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
            (BRAKE_SELECT.name, self.brake_select.counts),
        ];
        debug_assert_eq!(topics.len(), rig_msgs::topics::TOPICS.len());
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
    writer.write_metadata(&Metadata {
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
    topics.finish_gaps(&mut writer)?;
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
    use super::{Gaps, TickGaps};

    fn observe_all(gaps: &mut TickGaps, ticks: impl IntoIterator<Item = u64>) -> Vec<(u64, u64)> {
        let mut lost = Vec::new();
        for tick in ticks {
            gaps.observe(tick, &mut lost);
        }
        lost
    }

    #[test]
    fn tick_gaps_report_missing_tick_ranges_at_once_without_a_window() {
        let mut gaps = TickGaps::new(0);
        assert_eq!(
            observe_all(&mut gaps, [500, 501, 504, 504, 502, 505, 510]),
            vec![(502, 503), (506, 509)],
            "counting starts at the first tick seen; repeats and older ticks count nothing"
        );
        let mut rest = Vec::new();
        gaps.finish(&mut rest);
        assert!(rest.is_empty());
    }

    #[test]
    fn tick_gaps_with_a_window_let_a_lagging_slot_fill_a_gap_before_it_counts() {
        let mut gaps = TickGaps::new(4);
        // Slot 1 runs three ticks ahead of slot 0, which catches up.
        assert!(observe_all(&mut gaps, [0, 1, 4, 2, 3, 5, 6, 7, 8, 9, 10]).is_empty());
        // Tick 12 never comes from either slot: lost once 17 is in.
        let lost = observe_all(&mut gaps, [11, 13, 14, 15, 16]);
        assert!(lost.is_empty(), "still within the window: {lost:?}");
        assert_eq!(observe_all(&mut gaps, [17]), vec![(12, 12)]);
        // A gap still pending when the file closes counts then.
        assert!(observe_all(&mut gaps, [20]).is_empty());
        let mut rest = Vec::new();
        gaps.finish(&mut rest);
        assert_eq!(rest, vec![(18, 19)]);
    }

    #[test]
    fn a_late_tick_splits_a_pending_gap() {
        let mut gaps = TickGaps::new(100);
        assert!(observe_all(&mut gaps, [0, 10, 5]).is_empty());
        let mut rest = Vec::new();
        gaps.finish(&mut rest);
        assert_eq!(rest, vec![(1, 4), (6, 9)]);
    }

    #[test]
    fn publisher_counters_count_the_missing_beats_per_publisher_and_ignore_repeats() {
        let mut gaps = Gaps::default();
        assert_eq!(gaps.observe(0, 0), 0);
        assert_eq!(gaps.observe(0, 1), 0);
        assert_eq!(gaps.observe(0, 5), 3);
        assert_eq!(gaps.observe(0, 5), 0, "a repeat");
        assert_eq!(gaps.observe(0, 2), 0, "an older counter");
        assert_eq!(gaps.observe(0, 6), 0);
        assert_eq!(gaps.observe(1, 4), 0, "another publisher starts late");
        assert_eq!(gaps.observe(1, 7), 2);
    }

    #[test]
    fn heartbeat_counters_count_only_after_the_first_beat_seen() {
        let mut gaps = Gaps::default();
        assert_eq!(gaps.observe(7, 40), 0);
        assert_eq!(gaps.observe(7, 41), 0);
        assert_eq!(gaps.observe(7, 44), 2);
    }
}
