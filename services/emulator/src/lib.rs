//! The emulator process: the 1 kHz emulation law between the sensor frames
//! and the actuator commands.
//!
//! This is the isolated 1 kHz path. Per frame it runs
//! [`EmulatorCore::step`] (no allocation, no locks, no I/O besides the two
//! zero-copy sends and a heartbeat) and publishes the command on the one
//! publisher slot the actuator topic allows. It waits for nothing but the
//! frames of the process that owns the tick.
//!
//! With `--session-runs` it stays up across runs and steps idle frames too
//! (it holds the corner between runs); at run N's first frame it switches
//! to that run's configuration keeping its emulated state
//! ([`EmulatorCore::reconfigure`]). The session's protocol: the book's
//! `docs/src/architecture.md`, "Sessions".

use core::time::Duration;

use rig_msgs::topics::{ACTUATOR, EMULATOR, RUN_CONTROL, SENSOR};

use rig_config::RigConfig;
use rig_config::scenario::ScenarioError;
use rig_model::cores::EmulatorCore;
use rig_msgs::{
    ActuatorCommand, EmulatorState, RunControl, SensorFrame, process_state, role, run_command,
    status,
};
use rig_node::ipc::{IpcError, Receiver, Sender};
use rig_node::process::{
    FrameStats, Heartbeats, ProcessArgs, StopFlag, for_each_frame, is_idle_frame,
};
use rig_node::session::BeatTimer;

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
    let sensor = Receiver::<SensorFrame>::open(&node, SENSOR, 16)?.with_wait(args.wait());
    let actuator = Sender::<ActuatorCommand>::open(&node, ACTUATOR)?;
    let state = Sender::<EmulatorState>::open(&node, EMULATOR)?;
    let mut heartbeats = Heartbeats::open(&node, role::EMULATOR)?.every(args.beat_every_ticks());
    if args.session_runs.is_some() {
        let control = Receiver::<RunControl>::open_unwoken(&node, RUN_CONTROL, 16)?;
        let ports = Ports {
            sensor,
            actuator,
            state,
            control,
        };
        return session(args, config, &ports, &mut heartbeats, stop);
    }
    let mut core: Option<EmulatorCore> = None;
    for_each_frame(
        &sensor,
        &[&actuator, &state],
        &mut heartbeats,
        stop,
        |frame| {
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
        },
    )
}

struct Ports {
    sensor: Receiver<SensorFrame>,
    actuator: Sender<ActuatorCommand>,
    state: Sender<EmulatorState>,
    control: Receiver<RunControl>,
}

/// One frame through the law: the state, then the command.
fn step(
    core: &mut Option<EmulatorCore>,
    config: &RigConfig,
    frame: &SensorFrame,
    ports: &Ports,
) -> Result<(), EmulatorError> {
    // In the safe state the emulated mass follows the measured plate (see
    // `run`), idle or not.
    if frame.status & status::SAFE_STATE != 0 {
        *core = Some(EmulatorCore::new(config, frame));
    }
    let core = core.get_or_insert_with(|| EmulatorCore::new(config, frame));
    let (command, emulated) = core.step(frame);
    ports.state.send(emulated)?;
    ports.actuator.send(command)?;
    Ok(())
}

/// A session: every frame stepped, idle ones too; the run's configuration
/// from its first frame on; STOP (or a signal) ends it.
fn session(
    args: &ProcessArgs,
    mut config: RigConfig,
    ports: &Ports,
    heartbeats: &mut Heartbeats,
    stop: &StopFlag,
) -> Result<FrameStats, EmulatorError> {
    let mut stats = FrameStats::default();
    let mut core: Option<EmulatorCore> = None;
    let mut prepared: Option<(u16, Box<RigConfig>)> = None;
    // The run in progress, and the last run-tick handled in it.
    let mut running: Option<u16> = None;
    let mut last_tick: Option<u64> = None;
    let mut state = process_state::IDLE;
    let mut beat_at = (0u64, 0.0f64);
    let mut timer = BeatTimer::default();
    loop {
        if stop.raised() {
            break;
        }
        while let Some(c) = ports.control.try_receive()? {
            match c.command {
                run_command::PREPARE => {
                    heartbeats.set_run(c.run);
                    match args.load_run(c.run) {
                        Ok((run_config, _)) => {
                            tracing::info!(run = c.run, "session run prepared");
                            prepared = Some((c.run, Box::new(run_config)));
                            state = process_state::READY;
                        }
                        Err(e) => {
                            tracing::error!(run = c.run, "session run refused: {e}");
                            prepared = None;
                            state = process_state::FAILED;
                        }
                    }
                    timer = BeatTimer::default();
                }
                // `down` (run 0) between runs; a run's own STOP is the
                // tick owner's to act on.
                run_command::STOP if running.is_none() && c.run == 0 => {
                    heartbeats.beat(beat_at.0, beat_at.1, process_state::DONE, 0, 0)?;
                    return Ok(stats);
                }
                _ => {}
            }
        }
        if !ports.sensor.wait(Duration::from_millis(10))? {
            // Waiting, not hung: in a run its last beat again (its last
            // tick), between runs the idle state.
            if running.is_some() {
                heartbeats.beat_again()?;
            } else if timer.due() {
                heartbeats.beat(beat_at.0, beat_at.1, state, 0, 0)?;
            }
            continue;
        }
        while let Some(frame) = ports.sensor.try_receive()? {
            let idle = is_idle_frame(&frame);
            if frame.status & status::RUN_COMPLETE != 0 {
                // The run's end: not stepped (the tick owner applies nothing
                // after it), as outside a session.
                heartbeats.beat(
                    frame.tick,
                    frame.time_s,
                    process_state::DONE,
                    stats.lost_frames,
                    0,
                )?;
                beat_at = (frame.tick, frame.time_s);
                running = None;
                last_tick = None;
                state = process_state::IDLE;
                timer = BeatTimer::default();
                continue;
            }
            if !idle && running.is_none() {
                // Run N's first frame: its configuration, the state kept.
                match prepared.take() {
                    Some((run, run_config)) => {
                        config = *run_config;
                        if let Some(core) = &mut core {
                            core.reconfigure(&config);
                        }
                        running = Some(run);
                    }
                    None => {
                        tracing::error!(
                            tick = frame.tick,
                            "a run's frame without PREPARE: on the configuration in use"
                        );
                        running = Some(0);
                    }
                }
                state = process_state::RUNNING;
                stats = FrameStats::default();
            }
            step(&mut core, &config, &frame, ports)?;
            if idle {
                if state == process_state::IDLE {
                    beat_at = (frame.tick, frame.time_s);
                }
                if timer.due() {
                    heartbeats.beat(beat_at.0, beat_at.1, state, 0, 0)?;
                }
                continue;
            }
            if let Some(last) = last_tick
                && frame.tick > last + 1
            {
                stats.lost_frames += frame.tick - last - 1;
            }
            last_tick = Some(frame.tick);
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
    heartbeats.beat(beat_at.0, beat_at.1, process_state::DONE, 0, 0)?;
    Ok(stats)
}
