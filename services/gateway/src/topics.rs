//! The gateway's side of each topic: a receiver that never waits, the
//! zenoh publisher it feeds, the thinning, and the count of what it lost.
//! [`Topics`] has one [`Link`] per entry of the topic table
//! (`rig_msgs::for_each_topic!`), so a new topic goes out once its payload
//! implements [`Forwarded`].

use rig_msgs::topics::{SENSOR, Topic};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, BrakeSelect, EmulatorState, Heartbeat, RunControl, SafetyState,
    SensorFrame, SequenceState,
};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use rig_node::ipc::{IpcNode, Receiver};
use serde::Serialize;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;

use crate::GatewayError;
use crate::schema::TopicSchema;

/// Samples each topic keeps for the gateway, the deepest a topic allows
/// (`rig_msgs::topics::LOGGER_BUFFER`): four seconds at 1 kHz (under a
/// second of heartbeats) between two of its drains before it loses the
/// oldest, which covers its zenoh session's opening after it is ready. Its
/// own loss: iceoryx2's safe overflow drops them from the gateway's queue,
/// never holds up the publisher (whose memory is sized for this depth
/// whoever asks for it).
pub const GATEWAY_BUFFER: usize = rig_msgs::topics::LOGGER_BUFFER;

/// A payload as the gateway forwards it.
pub trait Forwarded: Topic + Serialize + Default {
    /// What the topic's messages are counted and thinned by, besides the
    /// topic: the braking-controller slot, a heartbeat's process and state.
    fn key(&self) -> u64 {
        0
    }

    /// Whether the message goes out whatever the thinning says.
    fn always(&self) -> bool {
        false
    }
}

/// The run's last frame always goes out: a remote reader knows the run
/// ended (`status::RUN_COMPLETE`) at any decimation.
impl Forwarded for SensorFrame {
    fn always(&self) -> bool {
        self.status & rig_msgs::status::RUN_COMPLETE != 0
    }
}
impl Forwarded for ActuatorCommand {}
impl Forwarded for EmulatorState {}
impl Forwarded for BrakeCommand {
    fn key(&self) -> u64 {
        u64::from(self.slot)
    }
}
impl Forwarded for SequenceState {
    fn key(&self) -> u64 {
        u64::from(self.slot)
    }
}
impl Forwarded for SafetyState {}
/// Thinned per process and state: a change of state (READY, RUNNING,
/// DONE) starts a grid of its own, so each goes out at once.
impl Forwarded for Heartbeat {
    fn key(&self) -> u64 {
        (u64::from(self.role) << 40) | (u64::from(self.pid) << 8) | u64::from(self.state)
    }
}
impl Forwarded for RunControl {}
impl Forwarded for BrakeSelect {}

/// Every `step`-th tick per key, on the grid of its multiples: a lost
/// multiple is stood in for by the first tick after it, and the grid stays
/// put (as the live view thins, so both show the same ticks).
#[derive(Debug, Clone)]
pub struct Decimator {
    step: u64,
    /// (key, next tick due), a handful at most.
    due: Vec<(u64, u64)>,
}

impl Decimator {
    pub fn new(step: u64) -> Self {
        Decimator {
            step: step.max(1),
            due: Vec::new(),
        }
    }

    /// Whether the message of `key` at `tick` goes out.
    pub fn take(&mut self, key: u64, tick: u64) -> bool {
        let next = (tick / self.step)
            .saturating_add(1)
            .saturating_mul(self.step);
        match self.due.iter_mut().find(|(k, _)| *k == key) {
            Some((_, due)) if tick < *due => false,
            Some((_, due)) => {
                *due = next;
                true
            }
            None => {
                self.due.push((key, next));
                true
            }
        }
    }
}

/// Counts the samples missing in each key's sequence (a tick topic's
/// ticks, a process's beat counter). A gap is the gateway's own loss only
/// when its queue overflowed: iceoryx2 drops the oldest of a full queue, so
/// a drain that found it full ([`LossCounter::end_drain`]) lost what its
/// gaps say; any other gap is the publisher's (a tick it missed, a
/// controller restarted), which the recording accounts for.
#[derive(Debug, Clone, Default)]
pub struct LossCounter {
    last: Vec<(u64, u64)>,
    /// Gaps seen in the drain under way.
    pending: u64,
    /// Samples the gateway's own queue dropped.
    pub lost: u64,
    /// Samples missing upstream: never published.
    pub upstream_gaps: u64,
}

impl LossCounter {
    /// Notes sequence number `seq` of `key`.
    pub fn note(&mut self, key: u64, seq: u64) {
        match self.last.iter_mut().find(|(k, _)| *k == key) {
            Some((_, last)) => {
                if seq > last.saturating_add(1) {
                    self.pending += seq - *last - 1;
                }
                *last = (*last).max(seq);
            }
            None => self.last.push((key, seq)),
        }
    }

    /// Ends a drain that took `drained` samples from a queue of
    /// `capacity`: its gaps were the gateway's loss if the queue was full.
    pub fn end_drain(&mut self, drained: usize, capacity: usize) {
        if drained >= capacity {
            self.lost += self.pending;
        } else {
            self.upstream_gaps += self.pending;
        }
        self.pending = 0;
    }
}

/// Per-topic counts, for the log, the status and the report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct TopicCounts {
    /// Messages taken from iceoryx2 (idle frames of a session not counted).
    pub received: u64,
    /// Messages put on zenoh (only while a subscriber matches: none is
    /// encoded for no one).
    pub published: u64,
    /// Samples that never reached the gateway (its own queue overflowed).
    pub lost: u64,
    /// Samples missing in the topic's sequence that were never published
    /// (a publisher's deadline miss, a restarted controller's gap).
    pub upstream_gaps: u64,
}

/// One topic's receiver, publisher, thinning and counts.
pub struct Link<T: Forwarded> {
    receiver: Receiver<T>,
    capacity: usize,
    /// None until the zenoh session is open ([`Topics::connect`]).
    publisher: Option<Publisher<'static>>,
    /// Whether any subscriber anywhere matches the publisher (zenoh's
    /// matching status): only then is a message encoded and put.
    matched: Arc<AtomicBool>,
    pub schema: TopicSchema,
    decimator: Decimator,
    losses: LossCounter,
    pub counts: TopicCounts,
}

impl<T: Forwarded> Link<T> {
    fn open(node: &IpcNode, rig_id: &str, decimation: u64) -> Result<Self, GatewayError> {
        let buffer = GATEWAY_BUFFER.min(T::SPEC.max_buffer);
        // No listener: the gateway polls, so no publisher's notify ever
        // reaches it (a stopped gateway's full socket cannot hold one up).
        let receiver = Receiver::open_unwoken(node, T::SPEC, buffer)?;
        Ok(Link {
            receiver,
            capacity: buffer,
            publisher: None,
            matched: Arc::new(AtomicBool::new(false)),
            schema: TopicSchema::of::<T>(rig_id, decimation)?,
            decimator: Decimator::new(decimation),
            losses: LossCounter::default(),
            counts: TopicCounts::default(),
        })
    }

    /// Declares the topic's zenoh publisher.
    fn connect(&mut self, session: &zenoh::Session) -> Result<(), GatewayError> {
        let publisher = session
            .declare_publisher(self.schema.key.clone())
            .encoding(Encoding::APPLICATION_CDR.with_schema(self.schema.type_name))
            // A slow network costs the gateway its own messages; a put
            // never waits for a remote reader.
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| GatewayError::Zenoh(format!("publisher {}: {e}", self.schema.key)))?;
        let zenoh_error = |what: &str, e: zenoh::Error| {
            GatewayError::Zenoh(format!("{what} of {}: {e}", self.schema.key))
        };
        // The listener first, then the status now: no change falls between.
        let flag = Arc::clone(&self.matched);
        publisher
            .matching_listener()
            .callback(move |status| flag.store(status.matching(), Ordering::Relaxed))
            .background()
            .wait()
            .map_err(|e| zenoh_error("matching listener", e))?;
        if publisher
            .matching_status()
            .wait()
            .map_err(|e| zenoh_error("matching status", e))?
            .matching()
        {
            self.matched.store(true, Ordering::Relaxed);
        }
        self.publisher = Some(publisher);
        Ok(())
    }

    fn count_lost(&mut self, message: &T) {
        let counted = match message.publisher_count() {
            Some(key_and_count) => Some(key_and_count),
            None if T::SPEC.per_tick() => message.stamp().map(|(tick, _)| (message.key(), tick)),
            None => None,
        };
        if let Some((key, seq)) = counted {
            self.losses.note(key, seq);
        }
    }

    /// Takes every buffered message: counts it and puts the ones the
    /// thinning keeps on zenoh; calls `seen` with each.
    pub fn drain(
        &mut self,
        buf: &mut Vec<u8>,
        mut seen: impl FnMut(&T),
    ) -> Result<usize, GatewayError> {
        let (mut n, mut taken) = (0, 0);
        while let Some(message) = self.receiver.try_receive()? {
            taken += 1;
            // A session's idle between runs is no run's.
            if message.is_idle() {
                continue;
            }
            n += 1;
            self.counts.received += 1;
            self.count_lost(&message);
            let due = match message.stamp() {
                Some((tick, _)) => self.decimator.take(message.key(), tick) || message.always(),
                // Commands: every one (they are few).
                None => true,
            };
            let wanted = due && self.matched.load(Ordering::Relaxed);
            if let Some(publisher) = self.publisher.as_ref().filter(|_| wanted) {
                rig_cdr::encode_into(&message, buf)?;
                publisher
                    .put(&buf[..])
                    .wait()
                    .map_err(|e| GatewayError::Zenoh(format!("put {}: {e}", self.schema.key)))?;
                self.counts.published += 1;
            }
            seen(&message);
        }
        self.losses.end_drain(taken, self.capacity);
        self.counts.lost = self.losses.lost;
        self.counts.upstream_gaps = self.losses.upstream_gaps;
        Ok(n)
    }
}

fn is_sensor<T: Topic>() -> bool {
    T::SPEC.name == SENSOR.name
}

/// The decimation of the topic `field` (the topic table's field name);
/// commands have none (every one goes out).
fn decimation_of(decimation: &rig_config::GatewayDecimation, field: &str) -> u64 {
    decimation
        .entries()
        .iter()
        .find(|(name, _)| *name == field)
        .map_or(1, |&(_, ticks)| u64::from(ticks))
}

/// `Topics`, with a [`Link`] per topic of the table.
macro_rules! topic_links {
    ($($(#[$doc:meta])* $field:ident: $ty:ty = $spec:ident $body:tt),* $(,)?) => {
        /// Every topic, in table order.
        pub struct Topics {
            $(pub $field: Link<$ty>,)*
        }

        impl Topics {
            /// Every topic's receiver: from now on the gateway's queues
            /// keep what comes, a second's worth.
            pub fn open(
                node: &IpcNode,
                rig_id: &str,
                decimation: &rig_config::GatewayDecimation,
            ) -> Result<Self, GatewayError> {
                Ok(Topics {
                    $($field: Link::open(
                        node,
                        rig_id,
                        decimation_of(decimation, stringify!($field)),
                    )?,)*
                })
            }

            /// Every topic's zenoh publisher.
            pub fn connect(&mut self, session: &zenoh::Session) -> Result<(), GatewayError> {
                $(self.$field.connect(session)?;)*
                Ok(())
            }

            /// Drains every topic but the sensor's, in table order.
            pub fn drain_others(&mut self, buf: &mut Vec<u8>) -> Result<(), GatewayError> {
                $(
                    if !is_sensor::<$ty>() {
                        self.$field.drain(buf, |_| {})?;
                    }
                )*
                Ok(())
            }

            /// Samples that never reached the gateway, over every topic.
            pub fn lost(&self) -> u64 {
                0 $(+ self.$field.counts.lost)*
            }

            pub fn counts(&self) -> Vec<(&'static str, TopicCounts)> {
                vec![$((<$ty as Topic>::SPEC.name, self.$field.counts),)*]
            }

            pub fn schemas(&self) -> Vec<TopicSchema> {
                vec![$(self.$field.schema.clone(),)*]
            }
        }
    };
}

rig_msgs::for_each_topic!(topic_links);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_tenth_tick_is_taken_on_the_grid_and_a_lost_multiple_is_stood_in_for() {
        let mut d = Decimator::new(10);
        let ticks = [0, 1, 9, 12, 13, 19, 20, 41, 42, 50];
        let taken: Vec<u64> = ticks.into_iter().filter(|&t| d.take(0, t)).collect();
        assert_eq!(taken, [0, 12, 20, 41, 50]);
    }

    #[test]
    fn a_decimation_of_one_takes_every_tick_and_each_key_has_its_own_grid() {
        let mut d = Decimator::new(1);
        assert!((0..5).all(|t| d.take(0, t)));
        let mut d = Decimator::new(10);
        assert!(d.take(0, 5));
        assert!(d.take(1, 7));
        assert!(!d.take(0, 9));
        assert!(d.take(1, 10));
    }

    #[test]
    fn gaps_found_with_a_full_queue_are_the_gateways_loss_and_others_are_upstream() {
        let mut c = LossCounter::default();
        // A drain of 4 from a queue of 8: key 0 misses 2 and 3 (a
        // publisher's missed ticks), key 1 starts.
        for (key, seq) in [(0, 0), (0, 1), (0, 4), (1, 10)] {
            c.note(key, seq);
        }
        c.end_drain(4, 8);
        assert_eq!((c.lost, c.upstream_gaps), (0, 2));
        // A drain that found the queue full: key 1 misses 11..=19, dropped
        // from the gateway's own queue; a repeat adds nothing.
        for (key, seq) in [
            (0, 4),
            (0, 5),
            (1, 20),
            (1, 21),
            (0, 6),
            (0, 7),
            (0, 8),
            (0, 9),
        ] {
            c.note(key, seq);
        }
        c.end_drain(8, 8);
        assert_eq!((c.lost, c.upstream_gaps), (9, 2));
    }

    #[test]
    fn every_ticked_topic_has_a_decimation_key_and_commands_go_out_every_one() {
        let d = rig_config::GatewayDecimation {
            sensor: 1,
            actuator: 2,
            emulator: 3,
            brake: 4,
            sequence: 5,
            safety: 6,
            heartbeat: 7,
        };
        let ticks: Vec<u64> = [
            "sensor",
            "actuator",
            "emulator",
            "brake",
            "sequence",
            "safety",
            "heartbeat",
            "run_control",
            "brake_select",
        ]
        .iter()
        .map(|f| decimation_of(&d, f))
        .collect();
        assert_eq!(ticks, [1, 2, 3, 4, 5, 6, 7, 1, 1]);
    }
}
