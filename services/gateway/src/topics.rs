//! The gateway's side of each topic: the observer's receiver, thinning and
//! loss count ([`rig_observe::TopicObserver`]), and the zenoh publisher it
//! feeds.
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

use rig_node::ipc::IpcNode;
use rig_observe::{Observed, TopicObserver};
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
pub trait Forwarded: Observed + Serialize + Default {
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
impl Forwarded for BrakeCommand {}
impl Forwarded for SequenceState {}
impl Forwarded for SafetyState {}
impl Forwarded for Heartbeat {}
impl Forwarded for RunControl {}
impl Forwarded for BrakeSelect {}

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

/// One topic's receiver, thinning and losses, and its zenoh publisher.
pub struct Link<T: Forwarded> {
    topic: TopicObserver<T>,
    /// None until the zenoh session is open ([`Topics::connect`]).
    publisher: Option<Publisher<'static>>,
    /// Whether any subscriber anywhere matches the publisher (zenoh's
    /// matching status): only then is a message encoded and put.
    matched: Arc<AtomicBool>,
    pub schema: TopicSchema,
    pub counts: TopicCounts,
}

impl<T: Forwarded> Link<T> {
    fn open(node: &IpcNode, rig_id: &str, decimation: u64) -> Result<Self, GatewayError> {
        Ok(Link {
            topic: TopicObserver::open(node, GATEWAY_BUFFER, decimation)?,
            publisher: None,
            matched: Arc::new(AtomicBool::new(false)),
            schema: TopicSchema::of::<T>(rig_id, decimation)?,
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

    /// Takes every buffered message and puts the ones the thinning keeps
    /// on zenoh; calls `seen` with each.
    pub fn drain(
        &mut self,
        buf: &mut Vec<u8>,
        mut seen: impl FnMut(&T),
    ) -> Result<usize, GatewayError> {
        let (publisher, schema, counts) = (&self.publisher, &self.schema, &mut self.counts);
        let matched = &self.matched;
        let n = self.topic.drain(|message, due| {
            let wanted = (due || message.always()) && matched.load(Ordering::Relaxed);
            if let Some(publisher) = publisher.as_ref().filter(|_| wanted) {
                rig_cdr::encode_into(message, buf)?;
                publisher
                    .put(&buf[..])
                    .wait()
                    .map_err(|e| GatewayError::Zenoh(format!("put {}: {e}", schema.key)))?;
                counts.published += 1;
            }
            seen(message);
            Ok::<_, GatewayError>(())
        })?;
        self.counts.received = self.topic.received;
        self.counts.lost = self.topic.lost();
        self.counts.upstream_gaps = self.topic.upstream_gaps();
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
