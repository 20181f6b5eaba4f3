//! One topic as an observer reads it: a receiver that never waits,
//! drained whole, with its losses counted and its thinning applied.

use rig_msgs::topics::{HEARTBEAT, Topic};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, BrakeSelect, EmulatorState, Heartbeat, RunControl, SafetyState,
    SensorFrame, SequenceState,
};
use rig_node::ipc::{IpcError, IpcNode, Receiver};

use crate::decimate::Decimator;
use crate::loss::{Losses, sequence_of};

/// A payload as an observer reads it.
pub trait Observed: Topic {
    /// What the topic's messages are counted and thinned by, besides the
    /// topic: the braking-controller slot, a heartbeat's process and state
    /// (a change of state starts a grid of its own, so each shows at once).
    fn key(&self) -> u64 {
        0
    }
}

impl Observed for SensorFrame {}
impl Observed for ActuatorCommand {}
impl Observed for EmulatorState {}
impl Observed for BrakeCommand {
    fn key(&self) -> u64 {
        u64::from(self.slot)
    }
}
impl Observed for SequenceState {
    fn key(&self) -> u64 {
        u64::from(self.slot)
    }
}
impl Observed for SafetyState {}
impl Observed for Heartbeat {
    fn key(&self) -> u64 {
        (u64::from(self.role) << 40) | (u64::from(self.pid) << 8) | u64::from(self.state)
    }
}
impl Observed for RunControl {}
impl Observed for BrakeSelect {}

/// Whether `T` is the heartbeat topic's payload.
pub fn is_heartbeat<T: Topic>() -> bool {
    T::SPEC.name == HEARTBEAT.name
}

/// One topic's receiver, thinning and losses.
pub struct TopicObserver<T: Observed> {
    receiver: Receiver<T>,
    /// The queue's depth: a drain that takes this many found it full.
    capacity: usize,
    decimator: Decimator,
    losses: Losses,
    /// Messages of a run taken (a session's idle ones not counted).
    pub received: u64,
}

impl<T: Observed> TopicObserver<T> {
    /// A receiver `buffer` deep (1 to the topic's `max_buffer`) without
    /// a listener: the observer polls, so no publisher's notify ever
    /// reaches it (a stopped observer's full socket cannot hold one up),
    /// and a full queue loses its oldest sample, never holds up the
    /// publisher. Every `step_ticks`-th tick is due.
    pub fn open(node: &IpcNode, buffer: usize, step_ticks: u64) -> Result<Self, IpcError> {
        let capacity = buffer.clamp(1, T::SPEC.max_buffer);
        Ok(TopicObserver {
            receiver: Receiver::open_unwoken(node, T::SPEC, capacity)?,
            capacity,
            decimator: Decimator::new(step_ticks),
            losses: Losses::default(),
            received: 0,
        })
    }

    /// Takes every buffered message of the run: counts it, and calls
    /// `each` with it and whether the thinning makes it due (commands are
    /// always due: they are few). Returns how many it took.
    pub fn drain<E: From<IpcError>>(
        &mut self,
        mut each: impl FnMut(&T, bool) -> Result<(), E>,
    ) -> Result<usize, E> {
        let (mut run, mut taken) = (0, 0);
        while let Some(message) = self.receiver.try_receive()? {
            taken += 1;
            // A session's idle between runs is no run's.
            if message.is_idle() {
                continue;
            }
            run += 1;
            self.received += 1;
            if let Some((key, seq)) = sequence_of(&message) {
                self.losses.note(key, seq);
            }
            let due = match message.stamp() {
                Some((tick, _)) => self.decimator.take(message.key(), tick),
                None => true,
            };
            each(&message, due)?;
        }
        self.losses.end_drain(taken, self.capacity);
        Ok(run)
    }

    /// Samples its own queue dropped ([`crate::loss`]).
    pub fn lost(&self) -> u64 {
        self.losses.lost
    }

    /// Samples missing that were never published.
    pub fn upstream_gaps(&self) -> u64 {
        self.losses.upstream_gaps
    }
}
