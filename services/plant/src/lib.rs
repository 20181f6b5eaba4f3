//! The plant process: the simulated rig standing in for the hardware I/O
//! process. It owns the tick and publishes sensor frames exactly as the I/O
//! process will.
//!
//! Lockstep: frame k goes out, and the plant advances only once the tick-k
//! actuator command and safety state are in (the watchdog publishes its
//! state after it has seen the brake command or declared it stale). It also
//! stays within [`LOCKSTEP_LOGGER_WINDOW`] ticks of the logger, so the
//! recording is complete. Realtime: it ticks on the wall clock and never
//! waits; a tick without a fresh command is a deadline miss and the newest
//! command is used. Either way, a tripped watchdog, or no word from it for
//! [`SAFETY_TIMEOUT`], puts the plant in its safe state on its own.

use core::time::Duration;
use std::time::Instant;

use rig_shared::ipc::{
    ACTUATOR, BRAKE, HEARTBEAT, IpcError, LOCKSTEP_LOGGER_WINDOW, RUN_CONTROL, Receiver, SAFETY,
    SENSOR, Sender,
};
use rig_shared::messages::{
    ActuatorCommand, BrakeCommand, Heartbeat, RunControl, SafetyState, SensorFrame, process_state,
    role, run_command, status,
};
use rig_shared::process::{Clock, Heartbeats, ProcessArgs, StopFlag};
use rig_shared::scenario::ScenarioError;
use rig_shared::sim::{PlantCore, max_ticks, run_complete};

/// How long the plant waits for a tick's commands in lockstep before it
/// treats the set as broken and falls back to its safe state on its own.
/// Longer than the watchdog's own lockstep wait, so the watchdog names a dead
/// peer before the plant gives up on the watchdog.
pub const SAFETY_TIMEOUT: Duration = Duration::from_secs(5);
/// How long it waits for a lagging logger before it goes on without it.
pub const LOGGER_TIMEOUT: Duration = Duration::from_secs(2);

#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PlantStats {
    pub ticks: u64,
    /// Ticks advanced without a command computed from their own frame.
    pub deadline_misses: u64,
    /// The plant gave up waiting for the watchdog.
    pub safety_timeouts: u64,
    pub logger_timeouts: u64,
    pub tripped_at: Option<u64>,
}

struct Inputs {
    actuator: Receiver<ActuatorCommand>,
    brake: Receiver<BrakeCommand>,
    safety: Receiver<SafetyState>,
    heartbeat: Receiver<Heartbeat>,
    latest_actuator: Option<ActuatorCommand>,
    latest_brake: Option<BrakeCommand>,
    latest_safety: Option<SafetyState>,
    logger_tick: Option<u64>,
}

impl Inputs {
    /// Safety first: the watchdog sends its tick-k state only after it has
    /// the tick-k actuator and brake commands, so once that state is seen
    /// here, draining the command queues after it finds them too.
    fn drain(&mut self) -> Result<(), IpcError> {
        while let Some(m) = self.safety.try_receive()? {
            // A latched trip stays latched whatever comes after.
            if self.latest_safety.is_none_or(|s| s.tripped == 0) {
                self.latest_safety = Some(m);
            }
        }
        while let Some(m) = self.actuator.try_receive()? {
            self.latest_actuator = Some(m);
        }
        while let Some(m) = self.brake.try_receive()? {
            self.latest_brake = Some(m);
        }
        while let Some(beat) = self.heartbeat.try_receive()? {
            if beat.role == role::LOGGER && beat.state == process_state::RUNNING {
                self.logger_tick = Some(beat.tick);
            }
        }
        Ok(())
    }

    fn has_tick(&self, tick: u64) -> bool {
        self.latest_actuator.is_some_and(|a| a.tick >= tick)
            && self.latest_safety.is_some_and(|s| s.tick >= tick)
    }
}

/// Waits for START, runs the scenario, publishes the run-complete frame.
pub fn run(args: &ProcessArgs, stop: &StopFlag) -> Result<PlantStats, PlantError> {
    let (config, scenario) = args.load()?;
    let node = args.ipc().node("plant")?;
    let sensor = Sender::<SensorFrame>::open(&node, SENSOR)?;
    let control = Receiver::<RunControl>::open(&node, RUN_CONTROL, 4)?;
    let mut inputs = Inputs {
        actuator: Receiver::open(&node, ACTUATOR, 16)?,
        brake: Receiver::open_unwoken(&node, BRAKE, 16)?,
        safety: Receiver::open(&node, SAFETY, 16)?,
        heartbeat: Receiver::open(&node, HEARTBEAT, 256)?,
        latest_actuator: None,
        latest_brake: None,
        latest_safety: None,
        logger_tick: None,
    };
    let mut heartbeats = Heartbeats::open(&node, role::PLANT)?;

    // Ready until the launcher says start.
    loop {
        if stop.raised() {
            return Ok(PlantStats::default());
        }
        heartbeats.beat(0, 0.0, process_state::READY, 0, 0)?;
        if control.wait(Duration::from_millis(10))? {
            let mut start = false;
            while let Some(c) = control.try_receive()? {
                match c.command {
                    run_command::START => start = true,
                    run_command::STOP => return Ok(PlantStats::default()),
                    _ => {}
                }
            }
            if start {
                break;
            }
        }
    }

    let mut plant = PlantCore::new(&config, &scenario);
    let max = max_ticks(&config, &scenario);
    let period = Duration::from_secs_f64(config.sample_period_s());
    let mut stats = PlantStats::default();
    let mut watchdog_lost = false;
    let started = Instant::now();
    loop {
        let frame = plant.sensors();
        let k = frame.tick;
        sensor.send(frame)?;
        match args.clock {
            Clock::Lockstep => {
                let deadline = Instant::now() + SAFETY_TIMEOUT;
                inputs.drain()?;
                while !(inputs.has_tick(k)
                    || (watchdog_lost && inputs.latest_actuator.is_some_and(|a| a.tick >= k)))
                {
                    if stop.raised() {
                        return finish(&sensor, &mut plant, &mut heartbeats, stats);
                    }
                    if Instant::now() >= deadline {
                        tracing::error!(
                            tick = k,
                            "no actuator command or safety state within {SAFETY_TIMEOUT:?}: safe state"
                        );
                        stats.safety_timeouts += 1;
                        watchdog_lost = true;
                        plant.enter_safe_state();
                        break;
                    }
                    // Safety k is the last to come in; the watchdog publishes it
                    // after the emulator's and the controller's outputs.
                    if watchdog_lost {
                        inputs.actuator.wait(Duration::from_millis(5))?;
                    } else {
                        inputs.safety.wait(Duration::from_millis(5))?;
                    }
                    inputs.drain()?;
                }
                // Keep the logger within its buffer so it records every tick.
                let logger_deadline = Instant::now() + LOGGER_TIMEOUT;
                while inputs
                    .logger_tick
                    .is_none_or(|t| t + LOCKSTEP_LOGGER_WINDOW < k)
                {
                    if Instant::now() >= logger_deadline || stop.raised() {
                        stats.logger_timeouts += 1;
                        break;
                    }
                    inputs.heartbeat.wait(Duration::from_millis(5))?;
                    inputs.drain()?;
                }
            }
            Clock::Realtime => {
                // The tick source: absolute deadlines, never waiting for a reader.
                let next = started + period * (k as u32 + 1);
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                }
                inputs.drain()?;
            }
        }
        if inputs.latest_actuator.is_none_or(|a| a.tick != k) {
            stats.deadline_misses += 1;
        }
        if let Some(safety) = inputs.latest_safety
            && safety.tripped != 0
            && !plant.in_safe_state()
        {
            tracing::error!(
                tick = k,
                reason = rig_shared::messages::trip::name(safety.trip_reason),
                "watchdog trip: safe state"
            );
            plant.enter_safe_state();
            stats.tripped_at = Some(k);
        }
        let actuator = inputs.latest_actuator.unwrap_or_default();
        let brake = inputs.latest_brake.unwrap_or_default();
        plant.advance(&actuator, &brake);
        stats.ticks += 1;
        heartbeats.beat(
            k,
            frame.time_s,
            process_state::RUNNING,
            0,
            stats.deadline_misses,
        )?;
        if run_complete(&frame, &brake, max) || stop.raised() {
            return finish(&sensor, &mut plant, &mut heartbeats, stats);
        }
    }
}

/// The last frame, marked run-complete, so every process ends its run.
fn finish(
    sensor: &Sender<SensorFrame>,
    plant: &mut PlantCore,
    heartbeats: &mut Heartbeats,
    stats: PlantStats,
) -> Result<PlantStats, PlantError> {
    let mut last = plant.sensors();
    last.status |= status::RUN_COMPLETE;
    sensor.send(last)?;
    heartbeats.beat(
        last.tick,
        last.time_s,
        process_state::DONE,
        0,
        stats.deadline_misses,
    )?;
    Ok(stats)
}
