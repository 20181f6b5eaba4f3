//! How big a recording can get ([`RecordingBound`]): what a run's disk must
//! have free before it starts.
//!
//! The bound is the recording *uncompressed*: every message of every topic
//! at its exact encoded size (the payloads are fixed-size, so a default
//! value encodes to the size of every value), plus its MCAP record header
//! and its message-index entry, which sit outside the compressed chunks.
//! zstd makes the file 4-5× smaller on the simulated plant (abs-stop:
//! 696 kB in lockstep against a bound of 3.4 MB for its 3,433 ticks,
//! 1.37 MB realtime against 7.6 MB for 7,977), but a real sensor's noise
//! compresses worse, and "at most" must hold for any data.

use crate::RecordingError;
use crate::format::Recorded;
use rig_msgs::topics::Cadence;

/// An MCAP message record's bytes besides its payload: opcode (1), record
/// length (8), channel id (2), sequence (4), log and publish time (8 + 8).
pub const MESSAGE_RECORD_OVERHEAD_BYTES: u64 = 31;
/// A message's entry in its chunk's message index: log time and offset.
pub const MESSAGE_INDEX_ENTRY_BYTES: u64 = 16;
/// Braking-controller slots that may publish the same tick (the active one
/// and a standby or a shadow).
pub const CONTROLLER_SLOTS: u64 = 2;
/// Heartbeats recorded per process and tick, as counted here. A beat that
/// changes nothing is recorded once every
/// [`HEARTBEAT_RECORD_INTERVAL_TICKS`](crate::HEARTBEAT_RECORD_INTERVAL_TICKS)
/// (0.01), one that changes something (a miss, a loss) at once: a realtime
/// abs-stop on a loaded 2-vCPU machine recorded 6,225 beats of 6 processes
/// in 8,000 ticks, 0.13 per process. Twice that.
pub const HEARTBEATS_PER_PROCESS_PER_TICK: f64 = 0.25;
/// What a recording holds besides its messages, whatever its length: the
/// schemas and channels (twice: data and summary section), metadata
/// records, gap records, commands, the summary section and footer.
pub const FIXED_BYTES: u64 = 256 * 1024;
/// Chunk framing per tick: a chunk record and one message-index record per
/// channel every 200 ticks or fewer (the logger's flushes), rounded up.
pub const CHUNK_BYTES_PER_TICK: u64 = 2;

/// One topic's share of a tick, at most.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopicBytes {
    pub topic: &'static str,
    /// A message's bytes in the file: payload, record header, index entry.
    pub bytes_per_message: u64,
    pub messages_per_tick: f64,
}

impl TopicBytes {
    pub fn bytes_per_tick(&self) -> f64 {
        self.bytes_per_message as f64 * self.messages_per_tick
    }
}

/// The most a recording of a run can take on its disk.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingBound {
    pub topics: Vec<TopicBytes>,
}

/// One [`TopicBytes`] per topic of the table, in table order.
macro_rules! topic_bytes {
    ($($(#[$doc:meta])* $field:ident: $ty:ty = $spec:ident $body:tt),* $(,)?) => {
        fn topic_bytes(processes: usize) -> Result<Vec<TopicBytes>, RecordingError> {
            Ok(vec![$(share::<$ty>(processes)?),*])
        }
    };
}

rig_msgs::for_each_topic!(topic_bytes);

fn share<T: Recorded>(processes: usize) -> Result<TopicBytes, RecordingError> {
    let payload = rig_cdr::encode(&T::default()).map_err(|source| RecordingError::Encode {
        topic: T::SPEC.name,
        source,
    })?;
    let messages_per_tick = match T::SPEC.cadence {
        Cadence::EveryTick => 1.0,
        Cadence::EveryTickPerSlot => CONTROLLER_SLOTS as f64,
        // Commands come now and then (FIXED_BYTES holds them); heartbeats
        // from every process.
        Cadence::Unticked if T::SPEC.name == rig_msgs::topics::HEARTBEAT.name => {
            processes as f64 * HEARTBEATS_PER_PROCESS_PER_TICK
        }
        Cadence::Unticked => 0.0,
    };
    Ok(TopicBytes {
        topic: T::SPEC.name,
        bytes_per_message: payload.len() as u64
            + MESSAGE_RECORD_OVERHEAD_BYTES
            + MESSAGE_INDEX_ENTRY_BYTES,
        messages_per_tick,
    })
}

impl RecordingBound {
    /// The bound for a set of `processes` that beat.
    pub fn new(processes: usize) -> Result<Self, RecordingError> {
        Ok(RecordingBound {
            topics: topic_bytes(processes)?,
        })
    }

    /// Bytes a tick adds at most.
    pub fn bytes_per_tick(&self) -> f64 {
        self.topics
            .iter()
            .map(TopicBytes::bytes_per_tick)
            .sum::<f64>()
            + CHUNK_BYTES_PER_TICK as f64
    }

    /// The most a recording of `ticks` ticks takes.
    pub fn bytes(&self, ticks: u64) -> u64 {
        (self.bytes_per_tick() * ticks as f64).ceil() as u64 + FIXED_BYTES
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bound_counts_every_topic_of_the_table_and_both_controller_slots() {
        let bound = RecordingBound::new(6).expect("bound");
        assert_eq!(bound.topics.len(), rig_msgs::topics::TOPICS.len());
        let brake = bound
            .topics
            .iter()
            .find(|t| t.topic == rig_msgs::topics::BRAKE.name)
            .expect("brake topic");
        assert_eq!(brake.messages_per_tick, 2.0);
        let sensor = bound
            .topics
            .iter()
            .find(|t| t.topic == rig_msgs::topics::SENSOR.name)
            .expect("sensor topic");
        // The payload (4-byte CDR header and the fields) and 47 bytes of
        // record header and index entry.
        let payload = rig_cdr::encode(&rig_msgs::SensorFrame::default())
            .expect("encodes")
            .len() as u64;
        assert_eq!(sensor.bytes_per_message, payload + 47);
        assert_eq!(sensor.messages_per_tick, 1.0);
    }

    #[test]
    fn the_bound_grows_with_the_ticks_from_its_fixed_part() {
        let bound = RecordingBound::new(6).expect("bound");
        assert_eq!(bound.bytes(0), FIXED_BYTES);
        let per_tick = bound.bytes_per_tick();
        assert!((400.0..2000.0).contains(&per_tick), "{per_tick} B per tick");
        assert_eq!(
            bound.bytes(1000) - FIXED_BYTES,
            (per_tick * 1000.0).ceil() as u64
        );
    }
}
