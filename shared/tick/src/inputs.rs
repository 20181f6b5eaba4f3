//! What the tick owner hears: the newest actuator command, the newest brake
//! command of each slot, the watchdog's newest state, the logger's progress
//! and the supervisor's run-control requests.

use rig_msgs::topics::{ACTUATOR, BRAKE, HEARTBEAT, RUN_CONTROL, SAFETY};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, Heartbeat, RunControl, SafetyState, is_idle_tick, slot,
};
use rig_node::ipc::{Connect, IpcError, IpcNode, Receiver, Wait, connect_all};

use crate::pacing::LoggerWindow;
use crate::run_control::RunRequests;

pub(crate) struct Inputs {
    pub(crate) actuator: Receiver<ActuatorCommand>,
    brake: Receiver<BrakeCommand>,
    pub(crate) safety: Receiver<SafetyState>,
    pub(crate) heartbeat: Receiver<Heartbeat>,
    pub(crate) control: Receiver<RunControl>,
    pub(crate) newest: Newest,
    pub(crate) logger: LoggerWindow,
    pub(crate) requests: RunRequests,
    /// A session between runs: only idle-tick messages count, and run
    /// control is kept for the idle loop ([`Self::take_commands`]). In a
    /// run, idle-tick messages are dropped.
    pub(crate) idle: bool,
    commands: CommandStash,
}

/// The newest message of each input of the current stretch.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Newest {
    pub(crate) actuator: Option<ActuatorCommand>,
    /// By slot.
    pub(crate) brake: [Option<BrakeCommand>; slot::COUNT],
    pub(crate) safety: Option<SafetyState>,
}

/// Run-control commands kept for the idle loop, in order.
#[derive(Debug, Default, Clone, Copy)]
struct CommandStash {
    commands: [RunControl; COMMAND_STASH],
    len: usize,
}

impl CommandStash {
    /// Keeps `c`; false if the stash is full.
    fn push(&mut self, c: RunControl) -> bool {
        let Some(slot) = self.commands.get_mut(self.len) else {
            return false;
        };
        *slot = c;
        self.len += 1;
        true
    }

    /// The commands kept, in order, and how many; the stash is empty after.
    fn take(&mut self) -> ([RunControl; COMMAND_STASH], usize) {
        let taken = (self.commands, self.len);
        self.len = 0;
        taken
    }
}

/// Run-control commands kept between two looks of the idle loop (it looks
/// every tick or every few milliseconds; the supervisor sends one at a time).
const COMMAND_STASH: usize = 8;

impl Connect for Inputs {
    fn connect(&self) -> Result<(), IpcError> {
        connect_all(&[
            &self.actuator,
            &self.brake,
            &self.safety,
            &self.heartbeat,
            &self.control,
        ])
    }
}

impl Inputs {
    /// The tick's inputs (actuator, safety) are waited for as `wait` says.
    pub(crate) fn open(node: &IpcNode, wait: Wait) -> Result<Self, IpcError> {
        Ok(Inputs {
            actuator: Receiver::open(node, ACTUATOR, 16)?.with_wait(wait),
            // Never waited on by a listener: the watchdog's state naming
            // the slot comes after the brake commands, and a listener costs
            // every notify (the lockstep owner's short wait for a command
            // still on its way polls: pacing::Lockstep::brake_step).
            brake: Receiver::open_unwoken(node, BRAKE, 16)?,
            safety: Receiver::open(node, SAFETY, 16)?.with_wait(wait),
            heartbeat: Receiver::open(node, HEARTBEAT, 256)?,
            control: Receiver::open(node, RUN_CONTROL, 16)?,
            newest: Newest::default(),
            logger: LoggerWindow::default(),
            requests: RunRequests::default(),
            idle: false,
            commands: CommandStash::default(),
        })
    }

    /// A new stretch (a run, or the idle between runs): the newest messages
    /// of the one before say nothing about it.
    pub(crate) fn begin(&mut self, idle: bool) {
        self.idle = idle;
        self.newest = Newest::default();
        self.logger = LoggerWindow::default();
        self.requests = RunRequests::default();
        self.commands = CommandStash::default();
    }

    /// Idle: the run-control commands that came in since the last call, in
    /// order.
    pub(crate) fn take_commands(&mut self) -> ([RunControl; COMMAND_STASH], usize) {
        self.commands.take()
    }

    /// Whether a message of `tick` belongs to the current stretch.
    fn current(&self, tick: u64) -> bool {
        is_idle_tick(tick) == self.idle
    }

    /// Takes everything that came in. Safety first: the watchdog sends its
    /// tick-k state only after it has the tick-k actuator and brake
    /// commands, so once that state is seen here, draining the command
    /// queues after it finds them too.
    pub(crate) fn drain(&mut self) -> Result<(), IpcError> {
        while let Some(m) = self.safety.try_receive()? {
            if self.current(m.tick) {
                self.newest.safety = Some(m);
            }
        }
        while let Some(m) = self.actuator.try_receive()? {
            if self.current(m.tick) {
                self.newest.actuator = Some(m);
            }
        }
        while let Some(m) = self.brake.try_receive()? {
            if self.current(m.tick)
                && let Some(latest) = self.newest.brake.get_mut(usize::from(m.slot))
            {
                *latest = Some(m);
            }
        }
        while let Some(beat) = self.heartbeat.try_receive()? {
            self.logger.on_beat(&beat);
        }
        self.drain_control()
    }

    /// Takes the run-control requests that came in (kept for the idle loop
    /// between a session's runs).
    pub(crate) fn drain_control(&mut self) -> Result<(), IpcError> {
        while let Some(c) = self.control.try_receive()? {
            if !self.idle {
                self.requests.take(&c, std::time::Instant::now());
            } else if !self.commands.push(c) {
                tracing::warn!(
                    command = c.command,
                    "run control: too many at once, dropped"
                );
            }
        }
        Ok(())
    }

    /// Whether the brake command that safety state `tick` names is in: no
    /// state of this tick yet, a trip, or no slot named need none.
    pub(crate) fn named_brake_in(&self, tick: u64) -> bool {
        match self.newest.safety {
            Some(s) if s.tick >= tick && s.tripped == 0 && s.brake_slot != slot::NONE => {
                self.brake_in(s.brake_slot, tick)
            }
            _ => true,
        }
    }

    /// Whether `slot`'s brake command of `tick` (or later) is in.
    pub(crate) fn brake_in(&self, slot: u8, tick: u64) -> bool {
        self.newest
            .brake
            .get(usize::from(slot))
            .copied()
            .flatten()
            .is_some_and(|c| c.tick >= tick)
    }

    pub(crate) fn newest_command_tick(&self) -> Option<u64> {
        self.newest.actuator.map(|a| a.tick)
    }

    pub(crate) fn newest_safety_tick(&self) -> Option<u64> {
        self.newest.safety.map(|s| s.tick)
    }
}
