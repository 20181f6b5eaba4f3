//! The topic table: every topic's name, service limits and cadence, and the
//! payload type it carries, in one place
//! ([`for_each_topic!`](crate::for_each_topic)). The iceoryx2 ports
//! (`rig_node::ipc`, from each [`TopicSpec`]), the logger's channels and
//! the recording reader all come from it.
//!
//! Adding a topic is one entry in the table, plus its payload type (which
//! implements [`Stamped`]); whatever is generated from the table (the logger,
//! the recording's channels and reader) then picks it up.

use crate::{
    ActuatorCommand, BrakeCommand, BrakeSelect, EmulatorState, Heartbeat, RunControl, SafetyState,
    SensorFrame, SequenceState, ZeroCopySend,
};

/// A topic and its service settings.
#[derive(Debug, Clone, Copy)]
pub struct TopicSpec {
    pub name: &'static str,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// The deepest buffer any subscriber may ask for, samples.
    pub max_buffer: usize,
    pub cadence: Cadence,
}

impl TopicSpec {
    /// A data topic with a message per tick (see [`Cadence`]).
    pub const fn per_tick(&self) -> bool {
        matches!(self.cadence, Cadence::EveryTick | Cadence::EveryTickPerSlot)
    }
}

/// How often a topic carries a message: what a reader can check it by.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cadence {
    /// One message per tick, from its one publisher: a data topic, whose
    /// missing ticks a reader counts (and a recording accounts for).
    EveryTick,
    /// One message per tick from each braking-controller slot that runs: a
    /// data topic on which a tick is present once any slot published it
    /// (a slot may lag behind the other).
    EveryTickPerSlot,
    /// Not tick by tick: beats from each process, commands now and then.
    Unticked,
}

/// Deep enough for the logger to trail the plant by `LOCKSTEP_LOGGER_WINDOW`.
pub const LOGGER_BUFFER: usize = 4096;
/// In lockstep the plant runs at most this many ticks ahead of the logger.
pub const LOCKSTEP_LOGGER_WINDOW: u64 = 1024;

/// Every topic but the sensor's: its readers in the worst case (logger and
/// viewer on all of them, the zenoh gateway, up to three braking controllers
/// on `sequence` and `brake_select`, a restarted logger's or controller's
/// port until its predecessor's is reaped) take at most 9 of these, so a
/// tool (`iox2`, `rigstack.subscribe`) always has at least 3 left: 6 on
/// `actuator`, 7 on `emulator`, 5 on `brake`, `safety`, `heartbeat` and
/// `run_control`, 3 on `sequence` and `brake_select`.
pub const MAX_SUBSCRIBERS: usize = 12;

/// Calls `$callback! { ... }` with the topic table, one entry per topic in
/// table order (which is the order of [`TOPICS`] and of a recording's
/// channels):
///
/// ```text
/// /// docs
/// field: $crate::Payload = SPEC_CONST { TopicSpec fields },
/// ```
///
/// `field` names the topic in per-topic structs (the logger's ports,
/// `rig_recording::Recording`'s message lists). A callback that only needs
/// the fields and types matches each entry with
/// `$(#[$doc:meta])* $field:ident: $ty:ty = $spec:ident $body:tt` and reads
/// the spec as `<$ty as Topic>::SPEC`.
#[macro_export]
macro_rules! for_each_topic {
    ($callback:ident) => {
        $callback! {
            /// Read by the most: up to three braking controllers (active,
            /// standby, a swap's candidate), emulator, watchdog, logger, the
            /// live status of `rig test` or `rig ctl run`, the viewer, the
            /// zenoh gateway, and a restarted controller's or logger's port
            /// until its predecessor's is reaped: 11 of 16, which leaves 5
            /// for tools (`iox2`, `rigstack.subscribe`, `python -m
            /// rigstack.watch`), each taking one.
            sensor: $crate::SensorFrame = SENSOR {
                name: "rigstack/sensor",
                max_publishers: 1,
                max_subscribers: 16,
                max_buffer: LOGGER_BUFFER,
                cadence: Cadence::EveryTick,
            },
            /// Only the emulator may command the actuator.
            actuator: $crate::ActuatorCommand = ACTUATOR {
                name: "rigstack/actuator",
                max_publishers: 1,
                max_subscribers: MAX_SUBSCRIBERS,
                max_buffer: LOGGER_BUFFER,
                cadence: Cadence::EveryTick,
            },
            emulator: $crate::EmulatorState = EMULATOR {
                name: "rigstack/emulator",
                max_publishers: 1,
                max_subscribers: MAX_SUBSCRIBERS,
                max_buffer: LOGGER_BUFFER,
                cadence: Cadence::EveryTick,
            },
            /// Two slots' worth of publishers: the active controller and one in shadow.
            brake: $crate::BrakeCommand = BRAKE {
                name: "rigstack/brake",
                max_publishers: 2,
                max_subscribers: MAX_SUBSCRIBERS,
                max_buffer: LOGGER_BUFFER,
                cadence: Cadence::EveryTickPerSlot,
            },
            sequence: $crate::SequenceState = SEQUENCE {
                name: "rigstack/sequence",
                max_publishers: 2,
                max_subscribers: MAX_SUBSCRIBERS,
                max_buffer: LOGGER_BUFFER,
                cadence: Cadence::EveryTickPerSlot,
            },
            safety: $crate::SafetyState = SAFETY {
                name: "rigstack/safety",
                max_publishers: 1,
                max_subscribers: MAX_SUBSCRIBERS,
                max_buffer: LOGGER_BUFFER,
                cadence: Cadence::EveryTick,
            },
            /// Every process beats here.
            heartbeat: $crate::Heartbeat = HEARTBEAT {
                name: "rigstack/heartbeat",
                max_publishers: 16,
                max_subscribers: MAX_SUBSCRIBERS,
                max_buffer: LOGGER_BUFFER,
                cadence: Cadence::Unticked,
            },
            run_control: $crate::RunControl = RUN_CONTROL {
                name: "rigstack/run_control",
                max_publishers: 2,
                max_subscribers: MAX_SUBSCRIBERS,
                max_buffer: 16,
                cadence: Cadence::Unticked,
            },
            /// The supervisor's choice of the active braking-controller slot.
            brake_select: $crate::BrakeSelect = BRAKE_SELECT {
                name: "rigstack/brake_select",
                max_publishers: 2,
                max_subscribers: MAX_SUBSCRIBERS,
                max_buffer: 16,
                cadence: Cadence::Unticked,
            },
        }
    };
}

/// The tick owner's [`RunResult`](crate::RunResult), once per run, to the
/// supervisor. Outside the table on purpose: it is no data of the run but
/// the owner's word on it for the summary, which is needed exactly when the
/// recording is short, so recording it would add a channel to every
/// recording and keep nothing the summary does not. One publisher (the
/// tick owner), a deep buffer so a session's supervisor loses none.
pub const RUN_RESULT: TopicSpec = TopicSpec {
    name: "rigstack/run_result",
    max_publishers: 1,
    max_subscribers: 4,
    max_buffer: 16,
    cadence: Cadence::Unticked,
};

/// A payload type and its entry in the topic table.
pub trait Topic: Stamped + ZeroCopySend + Copy + core::fmt::Debug + 'static {
    const SPEC: TopicSpec;
}

/// Where a payload sits in the run, from its own fields.
pub trait Stamped {
    /// The tick and its time, for the payloads that carry them; `None` for
    /// commands, which take effect when they arrive.
    fn stamp(&self) -> Option<(u64, f64)>;

    /// The message's own sequence number: its tick, or a command's
    /// `sequence`.
    fn sequence(&self) -> u64;

    /// The publisher's key and its count of messages sent, for payloads
    /// that carry a counter (heartbeats): a reader counts its losses per
    /// publisher from the gaps in it.
    fn publisher_count(&self) -> Option<(u64, u64)> {
        None
    }

    /// Whether the message belongs to a session's idle between runs (its
    /// tick is an idle tick; a heartbeat also by its IDLE state): the
    /// logger of a run records none.
    fn is_idle(&self) -> bool {
        self.stamp()
            .is_some_and(|(tick, _)| crate::is_idle_tick(tick))
    }
}

macro_rules! define_topics {
    ($($(#[$doc:meta])* $field:ident: $ty:ty = $spec:ident { $($body:tt)* }),* $(,)?) => {
        $(
            $(#[$doc])*
            pub const $spec: TopicSpec = TopicSpec { $($body)* };

            impl Topic for $ty {
                const SPEC: TopicSpec = $spec;
            }
        )*

        /// Every topic, in table order.
        pub const TOPICS: [TopicSpec; [$(stringify!($field)),*].len()] = [$($spec),*];
    };
}

for_each_topic!(define_topics);

macro_rules! stamped_by_tick {
    ($($ty:ty),* $(,)?) => {
        $(impl Stamped for $ty {
            fn stamp(&self) -> Option<(u64, f64)> {
                Some((self.tick, self.time_s))
            }
            fn sequence(&self) -> u64 {
                self.tick
            }
        })*
    };
}

stamped_by_tick!(
    SensorFrame,
    ActuatorCommand,
    EmulatorState,
    BrakeCommand,
    SequenceState,
    SafetyState,
);

/// Counted per process (role and pid) by its beat counter.
impl Stamped for Heartbeat {
    fn stamp(&self) -> Option<(u64, f64)> {
        Some((self.tick, self.time_s))
    }
    fn sequence(&self) -> u64 {
        self.tick
    }
    fn is_idle(&self) -> bool {
        crate::is_idle_tick(self.tick) || self.state == crate::process_state::IDLE
    }
    fn publisher_count(&self) -> Option<(u64, u64)> {
        Some((
            (u64::from(self.role) << 32) | u64::from(self.pid),
            self.counter,
        ))
    }
}

impl Stamped for RunControl {
    fn stamp(&self) -> Option<(u64, f64)> {
        None
    }
    fn sequence(&self) -> u64 {
        self.sequence
    }
}

/// Unstamped: `from_tick` is the future tick the selection takes effect at,
/// not the time it was made.
impl Stamped for BrakeSelect {
    fn stamp(&self) -> Option<(u64, f64)> {
        None
    }
    fn sequence(&self) -> u64 {
        self.sequence
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_lists_each_topic_once_in_its_wire_order() {
        let names: Vec<_> = TOPICS.iter().map(|t| t.name).collect();
        assert_eq!(
            names,
            [
                "rigstack/sensor",
                "rigstack/actuator",
                "rigstack/emulator",
                "rigstack/brake",
                "rigstack/sequence",
                "rigstack/safety",
                "rigstack/heartbeat",
                "rigstack/run_control",
                "rigstack/brake_select",
            ]
        );
        assert_eq!(SensorFrame::SPEC.name, SENSOR.name);
        assert_eq!(BrakeSelect::SPEC.name, BRAKE_SELECT.name);
    }

    #[test]
    fn the_data_topics_are_the_ones_with_a_message_per_tick() {
        let per_tick: Vec<_> = TOPICS
            .iter()
            .filter(|t| t.per_tick())
            .map(|t| t.name)
            .collect();
        assert_eq!(
            per_tick,
            [
                SENSOR.name,
                ACTUATOR.name,
                EMULATOR.name,
                BRAKE.name,
                SEQUENCE.name,
                SAFETY.name
            ]
        );
        assert_eq!(BRAKE.cadence, Cadence::EveryTickPerSlot);
        assert_eq!(SEQUENCE.cadence, Cadence::EveryTickPerSlot);
    }

    #[test]
    fn commands_have_no_stamp_and_count_by_their_own_sequence() {
        let select = BrakeSelect {
            sequence: 7,
            from_tick: 100,
            ..BrakeSelect::default()
        };
        assert_eq!((select.stamp(), select.sequence()), (None, 7));
        let frame = SensorFrame {
            tick: 12,
            time_s: 0.012,
            ..SensorFrame::default()
        };
        assert_eq!((frame.stamp(), frame.sequence()), (Some((12, 0.012)), 12));
        assert_eq!(frame.publisher_count(), None);
        let beat = Heartbeat {
            pid: 42,
            role: crate::role::LOGGER,
            counter: 9,
            ..Heartbeat::default()
        };
        assert_eq!(beat.publisher_count(), Some(((5 << 32) | 42, 9)));
    }

    #[test]
    fn idle_messages_are_known_by_their_tick_and_idle_beats_by_their_state() {
        let idle_frame = SensorFrame {
            tick: crate::IDLE_TICK_BASE + 3,
            ..SensorFrame::default()
        };
        assert!(idle_frame.is_idle());
        assert!(!SensorFrame::default().is_idle());
        let beat = |tick, state| Heartbeat {
            tick,
            state,
            ..Heartbeat::default()
        };
        assert!(beat(crate::IDLE_TICK_BASE, crate::process_state::READY).is_idle());
        assert!(beat(5000, crate::process_state::IDLE).is_idle());
        assert!(!beat(5000, crate::process_state::DONE).is_idle());
        assert!(!RunControl::default().is_idle(), "commands are never idle");
    }
}
