//! The braking-controller process: the test sequencer and the wheel
//! controller the scenario selects, between the sensor frames and the brake
//! commands.

use rig_shared::ipc::{BRAKE, IpcError, Receiver, SENSOR, SEQUENCE, Sender};
use rig_shared::messages::{BrakeCommand, SensorFrame, SequenceState, role};
use rig_shared::process::{FrameStats, Heartbeats, ProcessArgs, StopFlag, for_each_frame};
use rig_shared::scenario::ScenarioError;
use rig_shared::sim::BrakeCore;

#[derive(Debug, thiserror::Error)]
pub enum BrakeError {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// Runs until the run-complete frame or a stop signal.
pub fn run(args: &ProcessArgs, stop: &StopFlag) -> Result<FrameStats, BrakeError> {
    let (config, scenario) = args.load()?;
    let node = args.ipc().node("brake")?;
    let sensor = Receiver::<SensorFrame>::open(&node, SENSOR, 16)?;
    let command = Sender::<BrakeCommand>::open(&node, BRAKE)?;
    let sequence = Sender::<SequenceState>::open(&node, SEQUENCE)?;
    let mut heartbeats = Heartbeats::open(&node, role::BRAKE)?;
    let mut core = BrakeCore::new(&config, &scenario);
    for_each_frame(&sensor, &mut heartbeats, stop, |frame| {
        let (brake, seq) = core.step(frame);
        // The sequence state goes first: once the watchdog has the command,
        // the tick may end, and the last tick's state must already be out.
        // Nobody blocks on it; the logger drains it.
        sequence.publish(seq)?;
        command.send(brake)?;
        Ok::<(), BrakeError>(())
    })
}
