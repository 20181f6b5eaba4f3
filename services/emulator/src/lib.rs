//! The emulator process: the 1 kHz emulation law between the sensor frames
//! and the actuator commands.
//!
//! This is the isolated 1 kHz path. Per frame it runs
//! [`EmulatorCore::step`] (no allocation, no locks, no I/O besides the two
//! zero-copy sends and a heartbeat) and publishes the command on the one
//! publisher slot the actuator topic allows. It never waits for any process
//! but the one that owns the tick.

use core::time::Duration;

use rig_shared::ipc::{ACTUATOR, EMULATOR, IpcError, Receiver, SENSOR, Sender};
use rig_shared::messages::{
    ActuatorCommand, EmulatorState, SensorFrame, process_state, role, status,
};
use rig_shared::process::{Heartbeats, ProcessArgs, StopFlag};
use rig_shared::scenario::ScenarioError;
use rig_shared::sim::EmulatorCore;

#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// Counts of a finished run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmulatorStats {
    pub ticks: u64,
    /// Sensor frames that never reached this process (tick gaps).
    pub lost_frames: u64,
}

/// Runs until the run-complete frame or a stop signal.
pub fn run(args: &ProcessArgs, stop: &StopFlag) -> Result<EmulatorStats, EmulatorError> {
    let (config, _scenario) = args.load()?;
    let node = args.ipc().node("emulator")?;
    // A small buffer: a late emulator integrates every frame it still has,
    // and the oldest beyond that are overwritten, never blocking the plant.
    let sensor = Receiver::<SensorFrame>::open(&node, SENSOR, 16)?;
    let actuator = Sender::<ActuatorCommand>::open(&node, ACTUATOR)?;
    let state = Sender::<EmulatorState>::open(&node, EMULATOR)?;
    let mut heartbeats = Heartbeats::open(&node, role::EMULATOR)?;

    let mut core: Option<EmulatorCore> = None;
    let mut stats = EmulatorStats::default();
    let mut last_tick: Option<u64> = None;
    while !stop.raised() {
        if !sensor.wait(Duration::from_millis(10))? {
            if core.is_none() {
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
            let core = core.get_or_insert_with(|| EmulatorCore::new(&config, &frame));
            let (command, emulated) = core.step(&frame);
            actuator.send(command)?;
            state.send(emulated)?;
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
