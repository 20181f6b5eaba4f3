//! The viewer's side of each topic: the observer's receiver, thinning and
//! loss count ([`rig_observe::TopicObserver`]), and the Foxglove channel it
//! feeds.
//! [`Topics`] has one per entry of the topic table
//! (`rig_msgs::for_each_topic!`), so a new topic is shown once its payload
//! implements [`Viewed`].

use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

use foxglove::{Context, PartialMetadata, RawChannel};
use rig_msgs::topics::{SENSOR, Topic};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, BrakeSelect, EmulatorState, Heartbeat, RunControl, SafetyState,
    SensorFrame, SequenceState,
};
use rig_node::ipc::IpcNode;
use rig_observe::topic::is_heartbeat;
use rig_observe::{Observed, TopicObserver};
use serde::Serialize;

use crate::ViewerError;
use crate::status::{STATUS_TOPIC, STATUS_TYPE_NAME, Tracker, ViewerStatus};

/// Samples a 1 kHz topic keeps for the viewer: a quarter of a second
/// between two of its polls before it loses the oldest (its own loss:
/// iceoryx2's safe overflow drops them from the viewer's queue, never
/// holds up the publisher).
pub const VIEWER_BUFFER: usize = 256;
/// Heartbeats: every process beats each tick, so six or more a tick.
pub const HEARTBEAT_BUFFER: usize = 1024;

/// A payload as the viewer shows it.
pub trait Viewed: Observed + Serialize + Default {
    /// Takes what the status needs from the message.
    fn observe(&self, _tracker: &mut Tracker) {}
}

impl Viewed for SensorFrame {
    fn observe(&self, tracker: &mut Tracker) {
        tracker.on_sensor(self);
    }
}
impl Viewed for ActuatorCommand {}
impl Viewed for EmulatorState {}
impl Viewed for BrakeCommand {
    fn observe(&self, tracker: &mut Tracker) {
        tracker.on_brake(self);
    }
}
impl Viewed for SequenceState {}
impl Viewed for SafetyState {
    fn observe(&self, tracker: &mut Tracker) {
        tracker.on_safety(self);
    }
}
impl Viewed for Heartbeat {
    fn observe(&self, tracker: &mut Tracker) {
        tracker.on_beat(self);
    }
}
impl Viewed for RunControl {
    fn observe(&self, tracker: &mut Tracker) {
        tracker.on_control(self);
    }
}
impl Viewed for BrakeSelect {}

/// The iceoryx2 type name of a payload (`rigstack::SensorFrame/1`).
fn wire_type_name<T: Topic>() -> &'static str {
    // SAFETY: `type_name` is a plain getter of the name the payload
    // declares; the unsafe contract (identical layouts across processes)
    // concerns its implementors, not its callers.
    unsafe { <T as rig_msgs::ZeroCopySend>::type_name() }
}

/// A channel of `T` on `topic`: its ros2msg schema, CDR messages, and the
/// iceoryx2 type name in its metadata (as the recordings have it).
pub fn channel<T: Serialize + Default>(
    context: &Arc<Context>,
    topic: &str,
    type_name: &str,
) -> Result<Arc<RawChannel>, ViewerError> {
    let definition = rig_cdr::message_definition(&T::default())?;
    let schema = foxglove::Schema::new(
        rig_cdr::schema_name(type_name),
        rig_cdr::SCHEMA_ENCODING,
        definition.into_bytes(),
    );
    context
        .channel_builder(topic)
        .message_encoding(rig_cdr::MESSAGE_ENCODING)
        .schema(schema)
        .add_metadata(rig_cdr::TYPE_NAME_KEY, type_name)
        .build_raw()
        .map_err(|e| ViewerError::Server(format!("channel {topic}: {e}")))
}

/// The wall clock of the run: its start (the supervisor's, or taken from
/// the first run frame the viewer sees, less that frame's tick time) plus
/// tick time, so a
/// viewer shows the real date and evenly spaced ticks. Before the first
/// frame, and for messages without a tick, the time they arrive.
#[derive(Debug, Clone, Copy, Default)]
pub struct RunClock {
    start_unix_ns: Option<u64>,
}

impl RunClock {
    /// A clock of a run that started at `start_unix_ns`, if known.
    pub fn starting_at(start_unix_ns: Option<u64>) -> Self {
        RunClock { start_unix_ns }
    }

    fn now_ns() -> u64 {
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
    }

    /// The run starts `time_s` before now, unless it has started already.
    pub fn start_at(&mut self, time_s: f64) {
        if self.start_unix_ns.is_none() {
            self.start_unix_ns = Some(Self::now_ns().saturating_sub(seconds_to_ns(time_s)));
        }
    }

    /// The log time of a message at tick time `time_s` (None: now).
    pub fn log_time_ns(&self, time_s: Option<f64>) -> u64 {
        match (self.start_unix_ns, time_s) {
            (Some(start), Some(t)) => start.saturating_add(seconds_to_ns(t)),
            _ => Self::now_ns(),
        }
    }
}

fn seconds_to_ns(time_s: f64) -> u64 {
    // `as` saturates (and maps NaN to 0): a bad time cannot panic here.
    (time_s.max(0.0) * 1e9) as u64
}

/// What every topic's drain shares: the encoding buffer, the clock, the
/// status and its channel.
pub struct Output {
    buf: Vec<u8>,
    pub clock: RunClock,
    pub tracker: Tracker,
    status: Arc<RawChannel>,
    /// Status messages sent to a client.
    pub statuses_sent: u64,
}

impl Output {
    pub fn new(context: &Arc<Context>, tracker: Tracker) -> Result<Self, ViewerError> {
        Ok(Output {
            buf: Vec::with_capacity(256),
            clock: RunClock::default(),
            tracker,
            status: channel::<ViewerStatus>(context, STATUS_TOPIC, STATUS_TYPE_NAME)?,
            statuses_sent: 0,
        })
    }

    /// Sends `value` on `channel` at `log_time_ns`, if a client listens.
    fn send<T: Serialize>(
        &mut self,
        channel: &RawChannel,
        value: &T,
        log_time_ns: u64,
    ) -> Result<bool, ViewerError> {
        // Encoding costs only while someone is subscribed.
        if !channel.has_sinks() {
            return Ok(false);
        }
        rig_cdr::encode_into(value, &mut self.buf)?;
        channel.log_with_meta(&self.buf, PartialMetadata::with_log_time(log_time_ns));
        Ok(true)
    }

    /// The status of a shown sensor frame.
    pub fn send_status(&mut self, frame: &SensorFrame, lost: u64) -> Result<(), ViewerError> {
        let status = self.tracker.status(frame, lost);
        let at = self.clock.log_time_ns(Some(frame.time_s));
        let channel = Arc::clone(&self.status);
        if self.send(&channel, &status, at)? {
            self.statuses_sent += 1;
        }
        Ok(())
    }
}

/// One topic's receiver, thinning and losses, and its channel.
pub struct TopicView<T: Viewed> {
    topic: TopicObserver<T>,
    channel: Arc<RawChannel>,
    /// Messages shown (sent to a client or, with none, encoded for no one).
    pub shown: u64,
}

impl<T: Viewed> TopicView<T> {
    fn open(node: &IpcNode, context: &Arc<Context>, step_ticks: u64) -> Result<Self, ViewerError> {
        let buffer = if is_heartbeat::<T>() {
            HEARTBEAT_BUFFER
        } else {
            VIEWER_BUFFER
        };
        Ok(TopicView {
            topic: TopicObserver::open(node, buffer, step_ticks)?,
            channel: channel::<T>(context, T::SPEC.name, wire_type_name::<T>())?,
            shown: 0,
        })
    }

    /// Takes every buffered message: feeds the status with it, and sends
    /// the ones the thinning keeps; calls `seen` for each with whether it
    /// was shown.
    pub fn drain(
        &mut self,
        out: &mut Output,
        mut seen: impl FnMut(&T, bool, &mut Output) -> Result<(), ViewerError>,
    ) -> Result<usize, ViewerError> {
        let (channel, shown_count) = (&self.channel, &mut self.shown);
        self.topic.drain(|message, shown| {
            message.observe(&mut out.tracker);
            if shown {
                *shown_count += 1;
                let at = out.clock.log_time_ns(message.stamp().map(|(_, t)| t));
                out.send(channel, message, at)?;
            }
            seen(message, shown, out)
        })
    }

    /// Samples that never reached the viewer ([`rig_observe::loss`]).
    pub fn lost(&self) -> u64 {
        self.topic.lost()
    }

    pub fn counts(&self) -> TopicCounts {
        TopicCounts {
            received: self.topic.received,
            shown: self.shown,
            lost: self.topic.lost(),
        }
    }
}

fn is_sensor<T: Topic>() -> bool {
    T::SPEC.name == SENSOR.name
}

/// Per-topic counts, for the log and the report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TopicCounts {
    pub received: u64,
    pub shown: u64,
    pub lost: u64,
}

/// `Topics`, with a [`TopicView`] per topic of the table.
macro_rules! topic_views {
    ($($(#[$doc:meta])* $field:ident: $ty:ty = $spec:ident $body:tt),* $(,)?) => {
        /// Every topic, in table order.
        pub struct Topics {
            $(pub $field: TopicView<$ty>,)*
        }

        impl Topics {
            pub fn open(
                node: &IpcNode,
                context: &Arc<Context>,
                step_ticks: u64,
            ) -> Result<Self, ViewerError> {
                Ok(Topics {
                    $($field: TopicView::open(node, context, step_ticks)?,)*
                })
            }

            /// Drains every topic but the sensor's, in table order: what
            /// the status of the next sensor frames is made of.
            pub fn drain_others(&mut self, out: &mut Output) -> Result<(), ViewerError> {
                $(
                    if !is_sensor::<$ty>() {
                        self.$field.drain(out, |_, _, _| Ok(()))?;
                    }
                )*
                Ok(())
            }

            /// Samples that never reached the viewer, over every topic.
            pub fn lost(&self) -> u64 {
                0 $(+ self.$field.lost())*
            }

            pub fn counts(&self) -> Vec<(&'static str, TopicCounts)> {
                vec![$((<$ty as Topic>::SPEC.name, self.$field.counts()),)*]
            }
        }
    };
}

rig_msgs::for_each_topic!(topic_views);
