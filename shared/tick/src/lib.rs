//! The tick loop of the process that owns the tick: the simulated plant
//! offline, the hardware I/O process on the rig. Both run this loop around
//! a [`RigBackend`], so the rest of the set cannot tell them apart.
//!
//! Per tick k: sample the rig (frame k goes out), collect the tick's
//! commands, choose the brake command of the slot the watchdog names, apply,
//! and beat.
//!
//! - **Lockstep**: the owner advances tick k only once actuator command k and
//!   safety state k are in (the watchdog publishes its state after the
//!   controller's command or after declaring it stale), and it keeps within
//!   [`LOCKSTEP_LOGGER_WINDOW`] ticks of the logger so the recording is
//!   complete. No word for [`SAFETY_TIMEOUT`]: safe state on its own.
//! - **Realtime**: it ticks at the emulation rate on the wall clock and never
//!   waits. A tick without a fresh actuator command is a deadline miss; the
//!   newest command is used. [`FailSafe`] puts the rig in its safe state when
//!   the actuator command or the watchdog's state has not been fresh for
//!   too many ticks, whatever the other processes do.
//! - **Brake slots**: two controller processes may publish brake commands.
//!   The applied one is the slot the watchdog's newest `SafetyState`
//!   names (`brake_slot`, decided by `rig_arbiter`); the owner picks no slot
//!   itself and releases the brake when the named command is too old
//!   ([`rig_arbiter::command_to_apply`]).
//! - **Run control**: START begins the run, STOP ends it, SAFE_STOP (a
//!   critical process died) enters the safe state now, records one tick of
//!   it and ends the run.
//! - A latched trip puts the rig in its safe state. The run goes on to its
//!   end, so the recording shows the aftermath; after a successful watchdog
//!   reset (trip cleared) the rig leaves its safe state.

use core::time::Duration;
use std::time::Instant;

use rig_msgs::topics::{
    ACTUATOR, BRAKE, HEARTBEAT, LOCKSTEP_LOGGER_WINDOW, RUN_CONTROL, SAFETY, SENSOR,
};

use rig_config::scenario::ScenarioError;
use rig_model::cores::{max_ticks, run_complete};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, Heartbeat, RunControl, SafetyState, SensorFrame, process_state,
    role, run_command, slot, status, trip,
};
use rig_node::ipc::{IpcError, Receiver, Sender};
use rig_node::process::{Clock, Heartbeats, ProcessArgs, StopFlag};

/// How long a lockstep owner waits for a tick's commands before it treats
/// the set as broken and falls back to its safe state on its own. Longer
/// than the watchdog's own lockstep wait, so the watchdog names a dead peer
/// before the owner gives up on the watchdog.
pub const SAFETY_TIMEOUT: Duration = Duration::from_secs(5);
/// How long it waits for a lagging logger before it goes on without it.
pub const LOGGER_TIMEOUT: Duration = Duration::from_secs(2);
use rig_arbiter::{Timing, command_to_apply};
/// The longest single wait, so that run control and signals are seen soon.
const POLL: Duration = Duration::from_millis(2);

/// What the tick owner drives: the simulated plant or the rig's hardware.
pub trait RigBackend {
    type Error: std::error::Error + Send + Sync + 'static;
    /// Starts tick `tick` (at `time_s` of the tick clock) and returns its
    /// sensor frame, with status bits such as `DEGRADED` set.
    fn sample(&mut self, tick: u64, time_s: f64) -> Result<SensorFrame, Self::Error>;
    /// Applies the commands chosen for the tick just sampled.
    fn apply(
        &mut self,
        actuator: &ActuatorCommand,
        brake: &BrakeCommand,
    ) -> Result<(), Self::Error>;
    /// Holds the actuator (velocity reference to zero, within the drive's
    /// limits), releases the brake and raises the e-stop output.
    fn enter_safe_state(&mut self) -> Result<(), Self::Error>;
    /// Leaves the safe state after the watchdog cleared its trip.
    fn leave_safe_state(&mut self) -> Result<(), Self::Error>;
    fn in_safe_state(&self) -> bool;
}

#[derive(Debug, thiserror::Error)]
pub enum TickOwnerError<E: std::error::Error + 'static> {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("rig backend: {0}")]
    Backend(#[source] E),
}

/// Why the owner entered its safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SafeStateCause {
    WatchdogTrip,
    /// Lockstep: no command or safety state within [`SAFETY_TIMEOUT`].
    SafetyTimeout,
    /// Realtime: the actuator command went stale.
    StaleActuatorCommand,
    /// Realtime: the watchdog's state went stale.
    WatchdogLost,
    /// The supervisor's SAFE_STOP (a critical process died).
    SafeStop,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OwnerStats {
    pub ticks: u64,
    /// Ticks advanced without an actuator command computed from their frame.
    pub deadline_misses: u64,
    /// Ticks with no usable brake command at all (brake released).
    pub brake_released: u64,
    pub safety_timeouts: u64,
    pub logger_timeouts: u64,
    pub safe_state_at: Option<u64>,
    pub safe_state_cause: Option<SafeStateCause>,
    /// Realtime: tick-to-command latency percentiles.
    pub command_latency: Option<LatencySummary>,
}

/// The marker of the line a realtime tick owner prints at its end with its
/// tick-to-command latency as JSON; the supervisor reads it from the
/// owner's log into the run summary.
pub const LATENCY_LINE_MARKER: &str = "TICK_TO_COMMAND_LATENCY";

/// Percentiles of the time from a sensor frame's publication to the arrival
/// of its actuator command at the tick owner, microseconds; commands that
/// came after their tick's deadline are included, with their real latency.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LatencySummary {
    pub samples: u64,
    /// Commands overtaken by a later one before they came (not in samples).
    pub never_arrived: u64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

/// An HDR histogram of latencies, 1 ns to 10 s at 3 significant digits,
/// allocated up front.
pub struct LatencyMeter {
    histogram: hdrhistogram::Histogram<u64>,
    never: u64,
}

impl LatencyMeter {
    pub fn new() -> Self {
        // Constant, valid bounds (low >= 1, high >= 2 low, 3 digits): this
        // cannot fail.
        LatencyMeter {
            histogram: hdrhistogram::Histogram::new_with_bounds(1, 10_000_000_000, 3)
                .expect("constant histogram bounds are valid"),
            never: 0,
        }
    }

    /// A command that never came (another tick's overtook it): counted.
    pub fn never(&mut self) {
        self.never += 1;
    }

    pub fn record(&mut self, latency: Duration) {
        let ns = u64::try_from(latency.as_nanos()).unwrap_or(u64::MAX).max(1);
        self.histogram.saturating_record(ns);
    }

    pub fn summary(&self) -> Option<LatencySummary> {
        let h = &self.histogram;
        if h.is_empty() {
            return None;
        }
        let us = |ns: u64| ns as f64 / 1e3;
        Some(LatencySummary {
            samples: h.len(),
            never_arrived: self.never,
            p50_us: us(h.value_at_quantile(0.5)),
            p90_us: us(h.value_at_quantile(0.9)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            max_us: us(h.max()),
        })
    }
}

impl Default for LatencyMeter {
    fn default() -> Self {
        Self::new()
    }
}

/// The local fail-safe of a realtime owner, clock-free: it is fed the tick
/// and the ticks of the newest actuator command and safety state, and says
/// when the rig must go to its safe state on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FailSafe {
    /// An actuator command older than this many ticks is stale.
    pub max_command_age_ticks: u64,
    /// A safety state older than this many ticks means the watchdog is lost.
    pub max_safety_age_ticks: u64,
}

impl FailSafe {
    /// Realtime limits at `rate_hz`: 50 ms for the actuator command (the
    /// watchdog's own limit is 20 ms, so it names the problem first) and
    /// 200 ms for the watchdog (its heartbeat limit is 100 ms).
    pub fn realtime(rate_hz: f64) -> Self {
        FailSafe {
            max_command_age_ticks: (0.05 * rate_hz).ceil() as u64,
            max_safety_age_ticks: (0.2 * rate_hz).ceil() as u64,
        }
    }

    /// The reason to enter the safe state at `tick`, if any. Before the
    /// first message of a kind, its age counts from tick 0.
    pub fn check(
        &self,
        tick: u64,
        newest_command_tick: Option<u64>,
        newest_safety_tick: Option<u64>,
    ) -> Option<SafeStateCause> {
        let age = |newest: Option<u64>| tick.saturating_sub(newest.unwrap_or(0));
        if age(newest_command_tick) > self.max_command_age_ticks {
            Some(SafeStateCause::StaleActuatorCommand)
        } else if age(newest_safety_tick) > self.max_safety_age_ticks {
            Some(SafeStateCause::WatchdogLost)
        } else {
            None
        }
    }
}

struct Inputs {
    actuator: Receiver<ActuatorCommand>,
    brake: Receiver<BrakeCommand>,
    safety: Receiver<SafetyState>,
    heartbeat: Receiver<Heartbeat>,
    control: Receiver<RunControl>,
    latest_actuator: Option<ActuatorCommand>,
    latest_brake: [Option<BrakeCommand>; slot::COUNT],
    latest_safety: Option<SafetyState>,
    logger_tick: Option<u64>,
    logger_restarted: bool,
    stop_requested: bool,
    safe_stop_requested: bool,
}

impl Inputs {
    /// Safety first: the watchdog sends its tick-k state only after it has
    /// the tick-k actuator and brake commands, so once that state is seen
    /// here, draining the command queues after it finds them too.
    fn drain(&mut self) -> Result<(), IpcError> {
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
            if beat.role != role::LOGGER {
                continue;
            }
            match beat.state {
                process_state::RUNNING => self.logger_tick = Some(beat.tick),
                // A logger that beats READY during the run was restarted: it
                // records from now on, so the window starts afresh.
                process_state::READY if self.logger_tick.is_some() => {
                    self.logger_restarted = true;
                }
                _ => {}
            }
        }
        while let Some(c) = self.control.try_receive()? {
            match c.command {
                run_command::STOP => self.stop_requested = true,
                run_command::SAFE_STOP => self.safe_stop_requested = true,
                _ => {}
            }
        }
        Ok(())
    }

    fn has_tick(&self, tick: u64) -> bool {
        self.latest_actuator.is_some_and(|a| a.tick >= tick)
            && self.latest_safety.is_some_and(|s| s.tick >= tick)
    }
}

/// Waits for START, runs the scenario through `backend`, publishes the
/// run-complete frame. `node_name` names the iceoryx2 node ("plant", "io").
pub fn run<B: RigBackend>(
    args: &ProcessArgs,
    stop: &StopFlag,
    node_name: &str,
    owner_role: u8,
    backend: &mut B,
) -> Result<OwnerStats, TickOwnerError<B::Error>> {
    let (config, scenario) = args.load()?;
    let node = args.ipc().node(node_name)?;
    let sensor = Sender::<SensorFrame>::open(&node, SENSOR)?;
    let mut inputs = Inputs {
        actuator: Receiver::open(&node, ACTUATOR, 16)?,
        brake: Receiver::open_unwoken(&node, BRAKE, 16)?,
        safety: Receiver::open(&node, SAFETY, 16)?,
        heartbeat: Receiver::open(&node, HEARTBEAT, 256)?,
        control: Receiver::open(&node, RUN_CONTROL, 16)?,
        latest_actuator: None,
        latest_brake: [None; slot::COUNT],
        latest_safety: None,
        logger_tick: None,
        logger_restarted: false,
        stop_requested: false,
        safe_stop_requested: false,
    };
    let mut heartbeats = Heartbeats::open(&node, owner_role)?;

    // Ready until the supervisor says start.
    loop {
        if stop.raised() {
            return Ok(OwnerStats::default());
        }
        heartbeats.beat(0, 0.0, process_state::READY, 0, 0)?;
        if inputs.control.wait(Duration::from_millis(10))? {
            let mut start = false;
            while let Some(c) = inputs.control.try_receive()? {
                match c.command {
                    run_command::START => start = true,
                    run_command::STOP => return Ok(OwnerStats::default()),
                    _ => {}
                }
            }
            if start {
                break;
            }
        }
    }

    let max = max_ticks(&config, &scenario);
    let rate_hz = config.emulation.rate_hz;
    let period = Duration::from_secs_f64(config.sample_period_s());
    let fail_safe = FailSafe::realtime(rate_hz);
    let mut stats = OwnerStats::default();
    let mut watchdog_lost = false;
    let mut logger_given_up = false;
    let started = Instant::now();
    let mut tick = 0u64;
    let backend_err = TickOwnerError::Backend;
    // Realtime: frame out to command in, per tick; preallocated, so
    // recording never allocates.
    let mut latency = LatencyMeter::new();
    // A command that missed its tick's deadline is still timed when it comes.
    let mut late: Option<(u64, Instant)> = None;
    loop {
        let time_s = tick as f64 / rate_hz;
        let frame = backend.sample(tick, time_s).map_err(backend_err)?;
        sensor.send(frame)?;
        let sent_at = Instant::now();
        match args.clock {
            Clock::Lockstep => {
                let deadline = Instant::now() + SAFETY_TIMEOUT;
                inputs.drain()?;
                while !(inputs.has_tick(tick)
                    || (watchdog_lost && inputs.latest_actuator.is_some_and(|a| a.tick >= tick)))
                {
                    if stop.raised() || inputs.stop_requested || inputs.safe_stop_requested {
                        break;
                    }
                    if Instant::now() >= deadline {
                        tracing::error!(
                            tick,
                            "no actuator command or safety state within {SAFETY_TIMEOUT:?}: safe state"
                        );
                        stats.safety_timeouts += 1;
                        watchdog_lost = true;
                        enter_safe(backend, &mut stats, tick, SafeStateCause::SafetyTimeout)?;
                        break;
                    }
                    // Safety k is the last to come in; the watchdog publishes it
                    // after the emulator's and the controller's outputs.
                    if watchdog_lost {
                        inputs.actuator.wait(POLL)?;
                    } else {
                        inputs.safety.wait(POLL)?;
                    }
                    inputs.drain()?;
                }
                await_logger(&mut inputs, tick, &mut logger_given_up, &mut stats, stop)?;
            }
            Clock::Realtime => {
                // The tick source: absolute deadlines, never waiting for a
                // reader beyond them. Until the deadline it waits on the
                // actuator topic, to time this tick's command.
                let next = started + period * (tick as u32 + 1);
                let mut pending = true;
                loop {
                    inputs.drain()?;
                    if let Some((late_tick, late_sent)) = late
                        && inputs.latest_actuator.is_some_and(|a| a.tick >= late_tick)
                    {
                        latency.record(late_sent.elapsed());
                        late = None;
                    }
                    if pending && inputs.latest_actuator.is_some_and(|a| a.tick >= tick) {
                        latency.record(sent_at.elapsed());
                        pending = false;
                    }
                    let now = Instant::now();
                    if now >= next {
                        if pending {
                            if late.is_some() {
                                latency.never();
                            }
                            late = Some((tick, sent_at));
                        }
                        break;
                    }
                    if pending {
                        inputs.actuator.wait(next - now)?;
                    } else {
                        std::thread::sleep(next - now);
                    }
                }
                if !backend.in_safe_state()
                    && let Some(cause) = fail_safe.check(
                        tick,
                        inputs.latest_actuator.map(|a| a.tick),
                        inputs.latest_safety.map(|s| s.tick),
                    )
                {
                    tracing::error!(tick, ?cause, "local fail-safe: safe state");
                    enter_safe(backend, &mut stats, tick, cause)?;
                }
            }
        }
        if stop.raised() || inputs.stop_requested {
            return finish(
                &sensor,
                backend,
                &mut heartbeats,
                tick,
                rate_hz,
                stats,
                &latency,
            );
        }
        if inputs.safe_stop_requested {
            tracing::error!(tick, "supervisor: safe stop");
            if !backend.in_safe_state() {
                enter_safe(backend, &mut stats, tick, SafeStateCause::SafeStop)?;
            }
            // One tick of the safe state goes on record, then the run ends.
            let held = ActuatorCommand {
                tick,
                time_s,
                ..ActuatorCommand::default()
            };
            backend
                .apply(&held, &BrakeCommand::released(tick, time_s))
                .map_err(backend_err)?;
            tick += 1;
            let time_s = tick as f64 / rate_hz;
            let frame = backend.sample(tick, time_s).map_err(backend_err)?;
            sensor.send(frame)?;
            backend
                .apply(&held, &BrakeCommand::released(tick, time_s))
                .map_err(backend_err)?;
            return finish(
                &sensor,
                backend,
                &mut heartbeats,
                tick + 1,
                rate_hz,
                stats,
                &latency,
            );
        }
        if inputs.latest_actuator.is_none_or(|a| a.tick != tick) {
            stats.deadline_misses += 1;
        }
        match inputs.latest_safety {
            Some(safety) if safety.tripped != 0 && !backend.in_safe_state() => {
                tracing::error!(
                    tick,
                    reason = trip::name(safety.trip_reason),
                    "watchdog trip: safe state"
                );
                enter_safe(backend, &mut stats, tick, SafeStateCause::WatchdogTrip)?;
            }
            Some(safety)
                if safety.tripped == 0
                    && backend.in_safe_state()
                    && stats.safe_state_cause == Some(SafeStateCause::WatchdogTrip) =>
            {
                tracing::warn!(tick, "watchdog trip cleared: leaving the safe state");
                backend.leave_safe_state().map_err(backend_err)?;
                stats.safe_state_cause = None;
            }
            _ => {}
        }
        // The slot the watchdog's newest decision names; no decision, no brake.
        let named = inputs.latest_safety.map_or(slot::NONE, |s| s.brake_slot);
        let timing = match args.clock {
            Clock::Lockstep => Timing::Lockstep { wait_over: false },
            Clock::Realtime => Timing::Realtime,
        };
        let (brake, released) = command_to_apply(&inputs.latest_brake, named, tick, time_s, timing);
        if released {
            stats.brake_released += 1;
        }
        let actuator = inputs.latest_actuator.unwrap_or_default();
        backend.apply(&actuator, &brake).map_err(backend_err)?;
        stats.ticks += 1;
        heartbeats.beat(
            tick,
            time_s,
            process_state::RUNNING,
            0,
            stats.deadline_misses,
        )?;
        if run_complete(&frame, &brake, max) {
            return finish(
                &sensor,
                backend,
                &mut heartbeats,
                tick + 1,
                rate_hz,
                stats,
                &latency,
            );
        }
        tick += 1;
    }
}

fn enter_safe<B: RigBackend>(
    backend: &mut B,
    stats: &mut OwnerStats,
    tick: u64,
    cause: SafeStateCause,
) -> Result<(), TickOwnerError<B::Error>> {
    backend
        .enter_safe_state()
        .map_err(TickOwnerError::Backend)?;
    stats.safe_state_at.get_or_insert(tick);
    stats.safe_state_cause = Some(cause);
    Ok(())
}

/// Lockstep: keeps the logger within its buffer so it records every tick.
/// A logger that does not keep up within [`LOGGER_TIMEOUT`] is given up on
/// until it beats again, so a dead logger costs one timeout, not one per tick.
fn await_logger(
    inputs: &mut Inputs,
    tick: u64,
    given_up: &mut bool,
    stats: &mut OwnerStats,
    stop: &StopFlag,
) -> Result<(), IpcError> {
    if inputs.logger_restarted {
        inputs.logger_restarted = false;
        inputs.logger_tick = Some(tick);
        *given_up = false;
    }
    let behind = |inputs: &Inputs| {
        inputs
            .logger_tick
            .is_none_or(|t| t + LOCKSTEP_LOGGER_WINDOW < tick)
    };
    if *given_up {
        if !behind(inputs) {
            *given_up = false;
        }
        return Ok(());
    }
    let deadline = Instant::now() + LOGGER_TIMEOUT;
    while behind(inputs) {
        if Instant::now() >= deadline || stop.raised() {
            tracing::warn!(tick, "logger not keeping up: going on without it");
            stats.logger_timeouts += 1;
            *given_up = true;
            break;
        }
        inputs.heartbeat.wait(POLL)?;
        inputs.drain()?;
        if inputs.logger_restarted {
            inputs.logger_restarted = false;
            inputs.logger_tick = Some(tick);
        }
    }
    Ok(())
}

/// The last frame, marked run-complete, so every process ends its run.
fn finish<B: RigBackend>(
    sensor: &Sender<SensorFrame>,
    backend: &mut B,
    heartbeats: &mut Heartbeats,
    tick: u64,
    rate_hz: f64,
    mut stats: OwnerStats,
    latency: &LatencyMeter,
) -> Result<OwnerStats, TickOwnerError<B::Error>> {
    stats.command_latency = latency.summary();
    if let Some(summary) = stats.command_latency
        && let Ok(json) = serde_json::to_string(&summary)
    {
        eprintln!("{LATENCY_LINE_MARKER} {json}");
    }
    let time_s = tick as f64 / rate_hz;
    let mut last = backend
        .sample(tick, time_s)
        .map_err(TickOwnerError::Backend)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fail_safe_trips_on_a_stale_command_before_a_lost_watchdog() {
        let fs = FailSafe::realtime(1000.0);
        assert_eq!(fs.max_command_age_ticks, 50);
        assert_eq!(fs.check(100, Some(60), Some(100)), None);
        assert_eq!(
            fs.check(100, Some(49), Some(100)),
            Some(SafeStateCause::StaleActuatorCommand)
        );
        assert_eq!(
            fs.check(1000, Some(1000), Some(799)),
            Some(SafeStateCause::WatchdogLost)
        );
        assert_eq!(fs.check(1000, Some(1000), Some(800)), None);
    }
}
