//! The watchdog's ports: the newest message of each kind, kept apart by
//! tick space in a session (idle or run), and the inputs a lockstep tick
//! waits for.

use core::time::Duration;
use std::time::Instant;

use rig_arbiter::Arbiter;
use rig_msgs::{
    ActuatorCommand, BrakeCommand, BrakeSelect, EmulatorState, Heartbeat, RunControl, SensorFrame,
    is_idle_tick, run_command, slot,
};
use rig_node::ipc::{Connect, IpcError, Receiver, connect_all};

use crate::HeartbeatTracker;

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

/// The watchdog's ports and the newest message of each kind.
pub(crate) struct Ports {
    pub(crate) sensor: Receiver<SensorFrame>,
    pub(crate) actuator: Receiver<ActuatorCommand>,
    pub(crate) emulator: Receiver<EmulatorState>,
    pub(crate) brake: Receiver<BrakeCommand>,
    pub(crate) heartbeat: Receiver<Heartbeat>,
    pub(crate) select: Receiver<BrakeSelect>,
    pub(crate) control: Receiver<RunControl>,
    pub(crate) latest_actuator: Option<ActuatorCommand>,
    pub(crate) latest_emulator: Option<EmulatorState>,
    pub(crate) latest_brake: [Option<BrakeCommand>; slot::COUNT],
    pub(crate) arbiter: Arbiter,
    pub(crate) reset_requested: bool,
    pub(crate) heartbeats: HeartbeatTracker,
    /// A session between runs: only idle-tick messages count; in a run,
    /// only run-tick ones.
    pub(crate) idle: bool,
    /// A session's PREPARE(run) not yet handled.
    pub(crate) prepare: Option<u16>,
    /// A session's STOP.
    pub(crate) stop_requested: bool,
    /// Idle: the newest run-tick messages, which the next run's first frame
    /// takes over (they may come before the watchdog has read that frame).
    pub(crate) early: Early,
}

/// Run-tick messages that came while the watchdog was still idle.
#[derive(Default)]
pub(crate) struct Early {
    actuator: Option<ActuatorCommand>,
    emulator: Option<EmulatorState>,
    brake: [Option<BrakeCommand>; slot::COUNT],
}

impl Connect for Ports {
    fn connect(&self) -> Result<(), IpcError> {
        connect_all(&[
            &self.sensor,
            &self.actuator,
            &self.emulator,
            &self.brake,
            &self.heartbeat,
            &self.select,
            &self.control,
        ])
    }
}

impl Ports {
    /// A run's first frame: what the run has sent so far is all it has.
    pub(crate) fn begin_run(&mut self) {
        let early = std::mem::take(&mut self.early);
        self.idle = false;
        self.latest_actuator = early.actuator;
        self.latest_emulator = early.emulator;
        self.latest_brake = early.brake;
    }

    /// The run is over: its messages say nothing about the idle after it.
    pub(crate) fn end_run(&mut self) {
        self.idle = true;
        self.early = Early::default();
        self.latest_actuator = None;
        self.latest_emulator = None;
        self.latest_brake = [None; slot::COUNT];
    }
}

impl Ports {
    pub(crate) fn drain(&mut self) -> Result<(), IpcError> {
        // A session keeps idle-tick and run-tick messages apart: idle, the
        // run's go to `early`; in a run, late idle ones are dropped.
        let idle = self.idle;
        while let Some(m) = self.actuator.try_receive()? {
            keep_newest(
                idle,
                m.tick,
                m,
                &mut self.latest_actuator,
                &mut self.early.actuator,
                |l| l.tick,
            );
        }
        while let Some(m) = self.emulator.try_receive()? {
            keep_newest(
                idle,
                m.tick,
                m,
                &mut self.latest_emulator,
                &mut self.early.emulator,
                |l| l.tick,
            );
        }
        // Each slot's newest, kept apart: a shadow controller's commands say
        // nothing about the active one's.
        while let Some(m) = self.brake.try_receive()? {
            let i = usize::from(m.slot);
            if let (Some(latest), Some(early)) =
                (self.latest_brake.get_mut(i), self.early.brake.get_mut(i))
            {
                keep_newest(idle, m.tick, m, latest, early, |l| l.tick);
            }
        }
        // Run control before the selections: a session's PREPARE starts the
        // run's arbiter afresh, and the run's selection comes after it.
        while let Some(c) = self.control.try_receive()? {
            match c.command {
                run_command::RESET => self.reset_requested = true,
                run_command::PREPARE => {
                    self.prepare = Some(c.run);
                    self.arbiter = Arbiter::default();
                }
                // A session's STOP for a run ends that run (the tick
                // owner's); `down`'s (run 0) between runs ends the session.
                run_command::STOP if self.idle && c.run == 0 => self.stop_requested = true,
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
            Input::Actuator => self.latest_actuator.map(|m| m.tick),
            Input::Emulator => self.latest_emulator.map(|m| m.tick),
            Input::Brake => self
                .latest_brake
                .get(usize::from(self.arbiter.active()))
                .copied()
                .flatten()
                .map(|m| m.tick),
            Input::Standby => self
                .latest_brake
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
