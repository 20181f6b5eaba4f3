//! The topic table: every topic's name and service limits, in one place.
//! The iceoryx2 ports (`rig_node::ipc`), the logger's channels and the
//! recording reader all come from it.

/// A topic and its service settings.
#[derive(Debug, Clone, Copy)]
pub struct TopicSpec {
    pub name: &'static str,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// The deepest buffer any subscriber may ask for, samples.
    pub max_buffer: usize,
}

/// Deep enough for the logger to trail the plant by `LOCKSTEP_LOGGER_WINDOW`.
pub const LOGGER_BUFFER: usize = 4096;
/// In lockstep the plant runs at most this many ticks ahead of the logger.
pub const LOCKSTEP_LOGGER_WINDOW: u64 = 1024;

pub const SENSOR: TopicSpec = TopicSpec {
    name: "rigstack/sensor",
    max_publishers: 1,
    max_subscribers: 8,
    max_buffer: LOGGER_BUFFER,
};
/// Only the emulator may command the actuator.
pub const ACTUATOR: TopicSpec = TopicSpec {
    name: "rigstack/actuator",
    max_publishers: 1,
    max_subscribers: 8,
    max_buffer: LOGGER_BUFFER,
};
pub const EMULATOR: TopicSpec = TopicSpec {
    name: "rigstack/emulator",
    max_publishers: 1,
    max_subscribers: 8,
    max_buffer: LOGGER_BUFFER,
};
/// Two slots' worth of publishers: the active controller and one in shadow.
pub const BRAKE: TopicSpec = TopicSpec {
    name: "rigstack/brake",
    max_publishers: 2,
    max_subscribers: 8,
    max_buffer: LOGGER_BUFFER,
};
pub const SEQUENCE: TopicSpec = TopicSpec {
    name: "rigstack/sequence",
    max_publishers: 2,
    max_subscribers: 8,
    max_buffer: LOGGER_BUFFER,
};
pub const SAFETY: TopicSpec = TopicSpec {
    name: "rigstack/safety",
    max_publishers: 1,
    max_subscribers: 8,
    max_buffer: LOGGER_BUFFER,
};
/// Every process beats here.
pub const HEARTBEAT: TopicSpec = TopicSpec {
    name: "rigstack/heartbeat",
    max_publishers: 16,
    max_subscribers: 8,
    max_buffer: LOGGER_BUFFER,
};
pub const RUN_CONTROL: TopicSpec = TopicSpec {
    name: "rigstack/run_control",
    max_publishers: 2,
    max_subscribers: 8,
    max_buffer: 16,
};
/// The supervisor's choice of the active braking-controller slot.
pub const BRAKE_SELECT: TopicSpec = TopicSpec {
    name: "rigstack/brake_select",
    max_publishers: 2,
    max_subscribers: 8,
    max_buffer: 16,
};

pub const TOPICS: [TopicSpec; 9] = [
    SENSOR,
    ACTUATOR,
    EMULATOR,
    BRAKE,
    SEQUENCE,
    SAFETY,
    HEARTBEAT,
    RUN_CONTROL,
    BRAKE_SELECT,
];
