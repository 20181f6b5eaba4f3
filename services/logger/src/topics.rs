//! The logger's side of each topic: its receiver, what it wrote and what it
//! lost. [`Topics`] has one per entry of the topic table
//! (`rig_msgs::for_each_topic!`), so a new topic is recorded without a
//! change here.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use rig_msgs::Heartbeat;
use rig_msgs::topics::{Cadence, LOGGER_BUFFER, SENSOR, Topic};
use rig_node::ipc::{IpcError, IpcNode, Receiver};
use rig_observe::Sequences;
use rig_recording::{
    LoggerMetadata, Recorded, RecordingGap, RecordingWriter, TopicCounts, gap_reason,
};

use crate::beats::BeatFilter;
use crate::gaps::TickGaps;
use crate::{LoggerError, SLOT_LAG_WINDOW_TICKS};

/// Gap warnings per topic before further gaps are only counted.
const GAP_WARNINGS_PER_TOPIC: u64 = 10;

/// One topic's receiver, its counts and its gap counters.
pub(crate) struct TopicLog<T: Recorded> {
    pub(crate) receiver: Receiver<T>,
    pub(crate) counts: TopicCounts,
    /// On the heartbeat topic: which beats are recorded.
    beats: BeatFilter,
    /// Per publisher counters, for payloads that carry one (heartbeats).
    gaps: Sequences,
    gap_events: u64,
    /// For tick topics: their tick gaps, which are written as gap records.
    ticks: Option<TickGaps>,
    lost_ranges: Vec<(u64, u64)>,
}

impl<T: Recorded + 'static> TopicLog<T> {
    fn open(node: &IpcNode) -> Result<Self, IpcError> {
        let ticks = match T::SPEC.cadence {
            Cadence::EveryTick => Some(TickGaps::new(0)),
            // Both slots publish the same ticks, and controllers come and go
            // on a slot (a swap replaces the standby): a tick counts once
            // either slot has it, and a slot may lag.
            Cadence::EveryTickPerSlot => Some(TickGaps::new(SLOT_LAG_WINDOW_TICKS)),
            Cadence::Unticked => None,
        };
        Ok(TopicLog {
            // Only the sensor frames wake the logger; the rest it drains then.
            receiver: if is_sensor::<T>() {
                Receiver::open(node, T::SPEC, LOGGER_BUFFER)?
            } else {
                Receiver::open_unwoken(node, T::SPEC, LOGGER_BUFFER)?
            },
            counts: TopicCounts::default(),
            beats: BeatFilter::default(),
            gaps: Sequences::default(),
            gap_events: 0,
            ticks,
            lost_ranges: Vec::new(),
        })
    }

    /// Counts `lost` samples found at `at` and warns (the first few times).
    fn note_lost(&mut self, publisher: u64, at: u64, lost: u64) {
        self.counts.lost += lost;
        self.gap_events += 1;
        if self.gap_events <= GAP_WARNINGS_PER_TOPIC {
            tracing::warn!(
                topic = T::SPEC.name,
                publisher,
                at,
                lost,
                total_lost = self.counts.lost,
                "samples lost"
            );
        } else {
            tracing::debug!(topic = T::SPEC.name, publisher, at, lost, "samples lost");
        }
    }

    /// Writes the gap records of the ranges declared lost so far.
    fn write_lost_ranges<W: Write + Seek>(
        &mut self,
        writer: &mut RecordingWriter<W>,
    ) -> Result<(), LoggerError> {
        for i in 0..self.lost_ranges.len() {
            let (first, last) = self.lost_ranges[i];
            let gap = RecordingGap::new(T::SPEC.name, first, last, gap_reason::NOT_RECEIVED);
            writer.write_gap(&gap)?;
            self.note_lost(0, first, gap.missing_ticks);
        }
        self.lost_ranges.clear();
        Ok(())
    }

    /// Declares the pending tick gaps lost and records them (closing).
    fn finish_gaps<W: Write + Seek>(
        &mut self,
        writer: &mut RecordingWriter<W>,
    ) -> Result<(), LoggerError> {
        if let Some(ticks) = &mut self.ticks {
            ticks.finish(&mut self.lost_ranges);
        }
        self.write_lost_ranges(writer)
    }

    /// Writes every buffered message; calls `seen` for each.
    pub(crate) fn drain<W: Write + Seek>(
        &mut self,
        writer: &mut RecordingWriter<W>,
        mut seen: impl FnMut(&T),
    ) -> Result<usize, LoggerError> {
        let mut n = 0;
        while let Some(message) = self.receiver.try_receive()? {
            // A session's idle between runs is no run's: not recorded.
            if message.is_idle() {
                continue;
            }
            let beat = (&message as &dyn std::any::Any).downcast_ref::<Heartbeat>();
            if beat.is_none_or(|b| self.beats.keep(b)) {
                writer.write(&message)?;
                self.counts.messages += 1;
            } else {
                self.counts.unrecorded += 1;
            }
            n += 1;
            if let Some((key, seq)) = message.publisher_count() {
                let lost = self.gaps.missing_before(key, seq);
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

/// The sensor topic is the logger's clock: it waits on it and drains it
/// first.
fn is_sensor<T: Topic>() -> bool {
    T::SPEC.name == SENSOR.name
}

/// `Topics`, with a [`TopicLog`] per topic of the table.
macro_rules! topic_logs {
    ($($(#[$doc:meta])* $field:ident: $ty:ty = $spec:ident $body:tt),* $(,)?) => {
        /// Every topic, in table order.
        pub(crate) struct Topics {
            $(pub(crate) $field: TopicLog<$ty>,)*
        }

        impl Topics {
            pub(crate) fn open(node: &IpcNode) -> Result<Self, IpcError> {
                Ok(Topics {
                    $($field: TopicLog::open(node)?,)*
                })
            }

            /// Drains every topic but the sensor's, in table order.
            pub(crate) fn drain_others<W: Write + Seek>(
                &mut self,
                writer: &mut RecordingWriter<W>,
            ) -> Result<(), LoggerError> {
                $(
                    if !is_sensor::<$ty>() {
                        self.$field.drain(writer, |_| {})?;
                    }
                )*
                Ok(())
            }

            /// Records the tick gaps still pending (closing).
            pub(crate) fn finish_gaps<W: Write + Seek>(
                &mut self,
                writer: &mut RecordingWriter<W>,
            ) -> Result<(), LoggerError> {
                $(self.$field.finish_gaps(writer)?;)*
                Ok(())
            }

            pub(crate) fn lost(&self) -> u64 {
                0 $(+ self.$field.counts.lost)*
            }

            pub(crate) fn counts(&self) -> LoggerMetadata {
                LoggerMetadata {
                    topics: BTreeMap::from([
                        $((<$ty as Topic>::SPEC.name.to_owned(), self.$field.counts),)*
                    ]),
                    end: String::new(),
                    cpu_ns: None,
                }
            }
        }
    };
}

rig_msgs::for_each_topic!(topic_logs);
