//! The supervisor's link to the set: its node, the topics it reads
//! (heartbeats, safety states, brake commands, the tick owner's run result) and writes (run control,
//! brake selections), and what it last heard.

use anyhow::Result;
use rig_msgs::topics::{BRAKE, BRAKE_SELECT, HEARTBEAT, RUN_CONTROL, RUN_RESULT, SAFETY};
use rig_msgs::{BrakeCommand, BrakeSelect, Heartbeat, RunControl, RunResult, SafetyState};
use rig_node::ipc::{IpcSettings, Receiver, Sender};

pub(super) struct Ports {
    pub beats: Receiver<Heartbeat>,
    pub safety: Receiver<SafetyState>,
    pub brake: Receiver<BrakeCommand>,
    /// The tick owner's view of each run, at its end.
    pub result: Receiver<RunResult>,
    pub control: Sender<RunControl>,
    pub select: Sender<BrakeSelect>,
}

pub(super) struct Link {
    pub settings: IpcSettings,
    pub ports: Ports,
    /// The watchdog's newest state: the tick, the trip, and the brake-slot
    /// decision the supervisor follows.
    pub latest_safety: Option<SafetyState>,
    control_sequence: u64,
    // Last: the ports go before their node.
    _node: iceoryx2::node::Node<iceoryx2::service::ipc::Service>,
}

impl Link {
    pub fn open(settings: IpcSettings) -> Result<Self> {
        let node = settings.node("supervisor")?;
        let ports = Ports {
            beats: Receiver::open(&node, HEARTBEAT, 1024)?,
            safety: Receiver::open_unwoken(&node, SAFETY, 1024)?,
            brake: Receiver::open_unwoken(&node, BRAKE, 1024)?,
            result: Receiver::open_unwoken(&node, RUN_RESULT, RUN_RESULT.max_buffer)?,
            control: Sender::open(&node, RUN_CONTROL)?,
            select: Sender::open(&node, BRAKE_SELECT)?,
        };
        Ok(Link {
            settings,
            ports,
            latest_safety: None,
            control_sequence: 0,
            _node: node,
        })
    }

    /// `command` about run `run` (0: the whole set, e.g. a session's
    /// `down`).
    pub fn send_control(&mut self, command: u8, run: u16) -> Result<()> {
        self.send_control_with(|sequence| RunControl {
            sequence,
            command,
            run,
            ..RunControl::default()
        })
    }

    /// The control message `make` builds with the next sequence number.
    pub fn send_control_with(&mut self, make: impl FnOnce(u64) -> RunControl) -> Result<()> {
        self.control_sequence += 1;
        self.ports.control.send(make(self.control_sequence))?;
        Ok(())
    }

    /// The watchdog's newest tick (0 before its first state).
    pub fn current_tick(&self) -> u64 {
        self.latest_safety.map_or(0, |s| s.tick)
    }
}
