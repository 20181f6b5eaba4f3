//! The watchdog's ports: the newest message of each kind, kept apart by
//! tick space in a session (idle or run), and the inputs a lockstep tick
//! waits for.

use core::time::Duration;
use std::time::Instant;

use rig_arbiter::Arbiter;
use rig_msgs::topics::{ACTUATOR, BRAKE, BRAKE_SELECT, EMULATOR, HEARTBEAT, RUN_CONTROL};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, BrakeSelect, EmulatorState, Heartbeat, RunControl, is_idle_tick,
    run_command, slot,
};
use rig_node::ipc::{Connect, IpcError, IpcNode, Receiver, Wait, connect_all};

use crate::heartbeat::HeartbeatTracker;

/// The inputs a tick waits for, in lockstep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Input {
    Actuator,
    Emulator,
    /// The active slot's brake command.
    Brake,
    /// The standby slot's (none: always in). Waited for so that a standby
    /// never falls behind and drops frames: it computes on every frame the
    /// active one does, so taking over leaves a lockstep run bit for bit the
    /// same. Not a deadline of the tick's own.
    Standby,
}

pub(crate) const INPUTS: [Input; 4] = [
    Input::Actuator,
    Input::Emulator,
    Input::Brake,
    Input::Standby,
];

/// The inputs whose lateness makes a deadline miss.
pub(crate) const DUE: [Input; 3] = [Input::Actuator, Input::Emulator, Input::Brake];

impl Input {
    pub(crate) fn index(self) -> usize {
        self as usize
    }
}

/// Receive buffer of every topic the watchdog reads, samples.
pub const RECEIVE_BUFFER: usize = 64;

/// The watchdog's input ports (all but the sensor frames, which pace it),
/// the newest message of each kind, and what they ask of it.
pub(crate) struct Ports {
    actuator: Receiver<ActuatorCommand>,
    emulator: Receiver<EmulatorState>,
    brake: Receiver<BrakeCommand>,
    heartbeat: Receiver<Heartbeat>,
    select: Receiver<BrakeSelect>,
    control: Receiver<RunControl>,
    pub(crate) newest: Newest,
    pub(crate) arbiter: Arbiter,
    pub(crate) heartbeats: HeartbeatTracker,
    pub(crate) requests: Requests,
}

impl Connect for Ports {
    fn connect(&self) -> Result<(), IpcError> {
        connect_all(&[
            &self.actuator,
            &self.emulator,
            &self.brake,
            &self.heartbeat,
            &self.select,
            &self.control,
        ])
    }
}

/// The newest message of each kind, kept apart by tick space in a session.
#[derive(Default)]
pub(crate) struct Newest {
    pub(crate) actuator: Option<ActuatorCommand>,
    pub(crate) emulator: Option<EmulatorState>,
    pub(crate) brake: [Option<BrakeCommand>; slot::COUNT],
    /// A session between runs: only idle-tick messages count; in a run,
    /// only run-tick ones.
    idle: bool,
    /// Idle: the newest run-tick messages, which the next run's first frame
    /// takes over (they may come before the watchdog has read that frame).
    early: Early,
}

/// Run-tick messages that came while the watchdog was still idle.
#[derive(Default)]
struct Early {
    actuator: Option<ActuatorCommand>,
    emulator: Option<EmulatorState>,
    brake: [Option<BrakeCommand>; slot::COUNT],
}

/// What run control asked for and the watchdog has not done yet.
#[derive(Default)]
pub(crate) struct Requests {
    /// RESET: re-arm at the next check.
    pub(crate) reset: bool,
    /// A session's PREPARE(run).
    pub(crate) prepare: Option<u16>,
    /// A session's STOP between runs (`down`): the session ends.
    pub(crate) stop: bool,
}

impl Newest {
    /// A run's first frame: what the run has sent so far is all it has.
    fn begin_run(&mut self) {
        let early = std::mem::take(&mut self.early);
        self.idle = false;
        self.actuator = early.actuator;
        self.emulator = early.emulator;
        self.brake = early.brake;
    }

    /// The run is over: its messages say nothing about the idle after it.
    fn end_run(&mut self) {
        *self = Newest {
            idle: true,
            ..Newest::default()
        };
    }
}

impl Ports {
    /// Opens the ports; `idle`: a session, which starts between runs.
    pub(crate) fn open(node: &IpcNode, wait: Wait, idle: bool) -> Result<Self, IpcError> {
        Ok(Ports {
            actuator: Receiver::open(node, ACTUATOR, RECEIVE_BUFFER)?.with_wait(wait),
            emulator: Receiver::open(node, EMULATOR, RECEIVE_BUFFER)?.with_wait(wait),
            brake: Receiver::open(node, BRAKE, RECEIVE_BUFFER)?.with_wait(wait),
            heartbeat: Receiver::open(node, HEARTBEAT, RECEIVE_BUFFER)?,
            select: Receiver::open_unwoken(node, BRAKE_SELECT, 16)?,
            control: Receiver::open_unwoken(node, RUN_CONTROL, 16)?,
            newest: Newest {
                idle,
                ..Newest::default()
            },
            arbiter: Arbiter::default(),
            heartbeats: HeartbeatTracker::default(),
            requests: Requests::default(),
        })
    }

    /// A session's run begins with its first frame.
    pub(crate) fn begin_run(&mut self) {
        self.newest.begin_run();
    }

    /// A session's run ended.
    pub(crate) fn end_run(&mut self) {
        self.newest.end_run();
    }

    pub(crate) fn drain(&mut self) -> Result<(), IpcError> {
        // A session keeps idle-tick and run-tick messages apart: idle, the
        // run's go to `early`; in a run, late idle ones are dropped.
        let newest = &mut self.newest;
        let idle = newest.idle;
        while let Some(m) = self.actuator.try_receive()? {
            let (latest, early) = (&mut newest.actuator, &mut newest.early.actuator);
            keep_newest(idle, m.tick, m, latest, early, |l| l.tick);
        }
        while let Some(m) = self.emulator.try_receive()? {
            let (latest, early) = (&mut newest.emulator, &mut newest.early.emulator);
            keep_newest(idle, m.tick, m, latest, early, |l| l.tick);
        }
        // Each slot's newest, kept apart: a shadow controller's commands say
        // nothing about the active one's.
        while let Some(m) = self.brake.try_receive()? {
            let i = usize::from(m.slot);
            if let (Some(latest), Some(early)) =
                (newest.brake.get_mut(i), newest.early.brake.get_mut(i))
            {
                keep_newest(idle, m.tick, m, latest, early, |l| l.tick);
            }
        }
        // Run control before the selections: a session's PREPARE starts the
        // run's arbiter afresh, and the run's selection comes after it.
        while let Some(c) = self.control.try_receive()? {
            match c.command {
                run_command::RESET => self.requests.reset = true,
                run_command::PREPARE => {
                    self.requests.prepare = Some(c.run);
                    self.arbiter = Arbiter::default();
                }
                // A session's STOP for a run ends that run (the tick
                // owner's); `down`'s (run 0) between runs ends the session.
                run_command::STOP if idle && c.run == 0 => self.requests.stop = true,
                _ => {}
            }
        }
        while let Some(select) = self.select.try_receive()? {
            self.arbiter.offer(select);
        }
        self.drain_heartbeats()
    }

    pub(crate) fn drain_heartbeats(&mut self) -> Result<(), IpcError> {
        let now = Instant::now();
        while let Some(beat) = self.heartbeat.try_receive()? {
            self.heartbeats.record(&beat, now);
        }
        Ok(())
    }

    /// The tick of the newest message of `input`, if any.
    pub(crate) fn newest_tick(&self, input: Input) -> Option<u64> {
        match input {
            Input::Actuator => self.newest.actuator.map(|m| m.tick),
            Input::Emulator => self.newest.emulator.map(|m| m.tick),
            Input::Brake => self
                .newest
                .brake
                .get(usize::from(self.arbiter.active()))
                .copied()
                .flatten()
                .map(|m| m.tick),
            Input::Standby => self
                .newest
                .brake
                .get(usize::from(self.arbiter.standby()))
                .copied()
                .flatten()
                .map(|m| m.tick),
        }
    }

    pub(crate) fn has(&self, input: Input, tick: u64) -> bool {
        if input == Input::Standby && self.arbiter.standby() == slot::NONE {
            return true;
        }
        self.newest_tick(input).is_some_and(|t| t >= tick)
    }

    pub(crate) fn wait(&self, input: Input, timeout: Duration) -> Result<bool, IpcError> {
        match input {
            Input::Actuator => self.actuator.wait(timeout),
            Input::Emulator => self.emulator.wait(timeout),
            Input::Brake | Input::Standby => self.brake.wait(timeout),
        }
    }
}

/// Keeps `m` (of `tick`) if it is the newest of its stretch: in `latest`
/// if it belongs to the current one (idle or run), in `early` if it is a
/// run's while idle; a late idle one in a run is dropped. Outside a
/// session `idle` is false and every tick is a run's.
fn keep_newest<T: Copy>(
    idle: bool,
    tick: u64,
    m: T,
    latest: &mut Option<T>,
    early: &mut Option<T>,
    tick_of: impl Fn(&T) -> u64,
) {
    let slot = if is_idle_tick(tick) == idle {
        latest
    } else if idle {
        early
    } else {
        return;
    };
    if slot.as_ref().is_none_or(|l| tick >= tick_of(l)) {
        *slot = Some(m);
    }
}
