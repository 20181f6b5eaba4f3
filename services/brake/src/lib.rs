//! The braking-controller process: the test sequencer and the wheel
//! controller the scenario selects, between the sensor frames and the brake
//! commands.

use core::time::Duration;

use rig_shared::ipc::{BRAKE, IpcError, Receiver, SENSOR, SEQUENCE, Sender};
use rig_shared::messages::{BrakeCommand, SensorFrame, SequenceState, process_state, role, status};
use rig_shared::process::{Heartbeats, ProcessArgs, StopFlag};
use rig_shared::scenario::ScenarioError;
use rig_shared::sim::BrakeCore;

#[derive(Debug, thiserror::Error)]
pub enum BrakeError {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BrakeStats {
    pub ticks: u64,
    pub lost_frames: u64,
}

/// Runs until the run-complete frame or a stop signal.
pub fn run(args: &ProcessArgs, stop: &StopFlag) -> Result<BrakeStats, BrakeError> {
    let (config, scenario) = args.load()?;
    let node = args.ipc().node("brake")?;
    let sensor = Receiver::<SensorFrame>::open(&node, SENSOR, 16)?;
    let command = Sender::<BrakeCommand>::open(&node, BRAKE)?;
    let sequence = Sender::<SequenceState>::open(&node, SEQUENCE)?;
    let mut heartbeats = Heartbeats::open(&node, role::BRAKE)?;

    let mut core = BrakeCore::new(&config, &scenario);
    let mut stats = BrakeStats::default();
    let mut last_tick: Option<u64> = None;
    while !stop.raised() {
        if !sensor.wait(Duration::from_millis(10))? {
            if last_tick.is_none() {
                heartbeats.beat(0, 0.0, process_state::READY, 0, 0)?;
            }
            continue;
        }
        while let Some(frame) = sensor.try_receive()? {
            if frame.status & status::RUN_COMPLETE != 0 {
                heartbeats.beat(
                    frame.tick,
                    frame.time_s,
                    process_state::DONE,
                    stats.lost_frames,
                    0,
                )?;
                return Ok(stats);
            }
            if let Some(last) = last_tick
                && frame.tick > last + 1
            {
                stats.lost_frames += frame.tick - last - 1;
            }
            last_tick = Some(frame.tick);
            let (brake, seq) = core.step(&frame);
            command.send(brake)?;
            // Nobody blocks on the sequence state; the logger drains it.
            sequence.publish(seq)?;
            stats.ticks += 1;
            heartbeats.beat(
                frame.tick,
                frame.time_s,
                process_state::RUNNING,
                stats.lost_frames,
                0,
            )?;
        }
    }
    Ok(stats)
}
