//! The emulator process: the 1 kHz emulation law between the sensor frames
//! and the actuator commands.
//!
//! This is the isolated 1 kHz path. Per frame it runs
//! [`EmulatorCore::step`] (no allocation, no locks, no I/O besides the two
//! zero-copy sends and a heartbeat) and publishes the command on the one
//! publisher slot the actuator topic allows. It waits for nothing but the
//! frames of the process that owns the tick.

use rig_msgs::topics::{ACTUATOR, EMULATOR, SENSOR};

use rig_config::scenario::ScenarioError;
use rig_model::cores::EmulatorCore;
use rig_msgs::{ActuatorCommand, EmulatorState, SensorFrame, role, status};
use rig_node::ipc::{IpcError, Receiver, Sender};
use rig_node::process::{FrameStats, Heartbeats, ProcessArgs, StopFlag, for_each_frame};

#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// Runs until the run-complete frame or a stop signal.
pub fn run(args: &ProcessArgs, stop: &StopFlag) -> Result<FrameStats, EmulatorError> {
    let (config, _scenario) = args.load()?;
    let node = args.ipc().node("emulator")?;
    // A small buffer: a late emulator integrates every frame it still has,
    // and the oldest beyond that are overwritten, never blocking the plant.
    let sensor = Receiver::<SensorFrame>::open(&node, SENSOR, 16)?;
    let actuator = Sender::<ActuatorCommand>::open(&node, ACTUATOR)?;
    let state = Sender::<EmulatorState>::open(&node, EMULATOR)?;
    let mut heartbeats = Heartbeats::open(&node, role::EMULATOR)?;
    let mut core: Option<EmulatorCore> = None;
    for_each_frame(&sensor, &mut heartbeats, stop, |frame| {
        // While the I/O side holds the actuator in its safe state, the
        // emulated mass follows the measured plate, so that leaving the safe
        // state (after a reset) starts from where the rig is, without a jump.
        if frame.status & status::SAFE_STATE != 0 {
            core = Some(EmulatorCore::new(&config, frame));
        }
        let core = core.get_or_insert_with(|| EmulatorCore::new(&config, frame));
        let (command, emulated) = core.step(frame);
        // State first, command last: the command is what ends the tick for
        // its readers, so everything of the tick is out before it.
        state.send(emulated)?;
        actuator.send(command)?;
        Ok::<(), EmulatorError>(())
    })
}
