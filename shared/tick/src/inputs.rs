//! What the tick owner hears: the newest actuator command, the newest brake
//! command of each slot, the watchdog's newest state, the logger's progress
//! and the supervisor's run-control requests.

use rig_msgs::topics::{ACTUATOR, BRAKE, HEARTBEAT, RUN_CONTROL, SAFETY};
use rig_msgs::{ActuatorCommand, BrakeCommand, Heartbeat, RunControl, SafetyState, slot};
use rig_node::ipc::{IpcError, IpcNode, Receiver};

use crate::pacing::LoggerWindow;
use crate::run_control::RunRequests;

pub(crate) struct Inputs {
    pub(crate) actuator: Receiver<ActuatorCommand>,
    brake: Receiver<BrakeCommand>,
    pub(crate) safety: Receiver<SafetyState>,
    pub(crate) heartbeat: Receiver<Heartbeat>,
    pub(crate) control: Receiver<RunControl>,
    pub(crate) latest_actuator: Option<ActuatorCommand>,
    /// By slot.
    pub(crate) latest_brake: [Option<BrakeCommand>; slot::COUNT],
    pub(crate) latest_safety: Option<SafetyState>,
    pub(crate) logger: LoggerWindow,
    pub(crate) requests: RunRequests,
}

impl Inputs {
    pub(crate) fn open(node: &IpcNode) -> Result<Self, IpcError> {
        Ok(Inputs {
            actuator: Receiver::open(node, ACTUATOR, 16)?,
            // Never waited on: the watchdog's state naming the slot comes
            // after the brake commands, and a listener costs every notify.
            brake: Receiver::open_unwoken(node, BRAKE, 16)?,
            safety: Receiver::open(node, SAFETY, 16)?,
            heartbeat: Receiver::open(node, HEARTBEAT, 256)?,
            control: Receiver::open(node, RUN_CONTROL, 16)?,
            latest_actuator: None,
            latest_brake: [None; slot::COUNT],
            latest_safety: None,
            logger: LoggerWindow::default(),
            requests: RunRequests::default(),
        })
    }

    /// Takes everything that came in. Safety first: the watchdog sends its
    /// tick-k state only after it has the tick-k actuator and brake
    /// commands, so once that state is seen here, draining the command
    /// queues after it finds them too.
    pub(crate) fn drain(&mut self) -> Result<(), IpcError> {
        while let Some(m) = self.safety.try_receive()? {
            self.latest_safety = Some(m);
        }
        while let Some(m) = self.actuator.try_receive()? {
            self.latest_actuator = Some(m);
        }
        while let Some(m) = self.brake.try_receive()? {
            if let Some(latest) = self.latest_brake.get_mut(usize::from(m.slot)) {
                *latest = Some(m);
            }
        }
        while let Some(beat) = self.heartbeat.try_receive()? {
            self.logger.on_beat(&beat);
        }
        while let Some(c) = self.control.try_receive()? {
            self.requests.take(c.command);
        }
        Ok(())
    }

    pub(crate) fn newest_command_tick(&self) -> Option<u64> {
        self.latest_actuator.map(|a| a.tick)
    }

    pub(crate) fn newest_safety_tick(&self) -> Option<u64> {
        self.latest_safety.map(|s| s.tick)
    }
}
