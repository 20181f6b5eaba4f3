//! The watchdog process: staleness and limit checks on every tick; the first
//! trip is latched and reported in every [`SafetyState`] from then on.
//!
//! The checks live in [`SafetyMonitor`], a pure, allocation-free core that
//! sees one tick's messages at a time and reads no clock (heartbeat ages are
//! handed in). [`run`] is the process around it: it opens the ports, waits
//! for each frame and, in lockstep, for the tick's commands, and publishes.
//!
//! # Thresholds
//!
//! All limits come from the run's [`RigConfig`] (see [`Limits::new`]):
//!
//! | check | trips when | trip value |
//! |---|---|---|
//! | `NON_FINITE` | any `f64` of the frame, command, emulator state or brake command is NaN or infinite (the brake's `pressure_demand_bar` may be NaN, meaning "no demand", but not infinite) | the value |
//! | `STROKE_LIMIT` | \|x - z_sp\| > [`STROKE_MARGIN`] x `drive.stroke_limit_m`, z_sp the static equilibrium | x - z_sp, m |
//! | `ACTUATOR_VELOCITY` | \|x'\| > [`VELOCITY_MARGIN`] x `drive.velocity_limit_m_per_s` | x', m/s |
//! | `LOAD_CELL_FORCE` | \|F_LC\| > [`FORCE_MARGIN`] x `drive.force_limit_n`, or the frame has `FORCE_SATURATED` or `END_STOP` | F_LC, N |
//! | `BRAKE_PRESSURE` | p > `brake.max_pressure_bar` | p, bar |
//! | `EMULATION_DIVERGED` | \|Z* - x\| > the stroke margin, or \|Z*'\| > `drive.velocity_limit_m_per_s` | Z* - x, m, or Z*', m/s |
//! | `STALE_ACTUATOR_COMMAND` | the newest actuator command (or emulator state) is more than `max_command_age_ticks` older than the frame | age, ticks |
//! | `STALE_BRAKE_COMMAND` | the same for the active slot's brake command | age, ticks |
//! | `STALE_HEARTBEAT` | a monitored role's last beat is older than `heartbeat_timeout` | age, s |
//!
//! Staleness depends on the clock. In lockstep the tick does not advance
//! while the plant waits, so a tick's own commands must be there (age 0); the
//! process waits up to [`LOCKSTEP_WAIT_TIMEOUT`] of wall time for them, and
//! heartbeats may be [`LOCKSTEP_HEARTBEAT_TIMEOUT`] old. In realtime nothing
//! waits: commands may be [`REALTIME_COMMAND_TIMEOUT`] worth of ticks old and
//! heartbeats [`REALTIME_HEARTBEAT_TIMEOUT`].
//!
//! When several checks fail in the same tick, the first in the table wins.
//!
//! # The process
//!
//! - Beats READY every [`READY_BEAT_PERIOD`] until the first frame.
//! - Per frame k (blocking on the sensor topic's listener): in lockstep it
//!   waits, on the listeners of the topics still missing, until actuator
//!   command k, emulator state k and brake command k are in or
//!   [`LOCKSTEP_WAIT_TIMEOUT`] has passed; an input that timed out is not
//!   waited for again until it is back, so a dead peer costs one timeout, not
//!   one per tick. In realtime it answers at once with the newest it has.
//!   Then it publishes `SafetyState` k and beats RUNNING with tick k.
//! - Brake slots: two controller processes may publish brake commands, on
//!   slots 0 and 1. [`SlotSelector`] follows the supervisor's
//!   `BrakeSelect` (active and standby slot from a tick boundary on) and
//!   names, in every `SafetyState`, the slot whose command applies to that
//!   tick. If the active slot misses its deadline (lockstep: not in within
//!   [`LOCKSTEP_FALLBACK_WAIT`] while the standby's is; realtime: more than
//!   `REALTIME_BRAKE_DEADLINE_TICKS` late while the standby's is in time),
//!   the standby takes over at that same tick and
//!   stays active. With no standby, the stale check trips and the brake is
//!   released.
//! - `RunControl { RESET }`: the watchdog re-arms: a fresh monitor checks the
//!   current tick; if every check passes the trip is cleared, otherwise the
//!   current failure is latched instead.
//! - Heartbeats are timed by their arrival here; a role is monitored from
//!   its first beat until it beats DONE (so a plant and an I/O process need
//!   no configuration, and a finished peer is not stale).
//! - The run-complete frame gets no state: the watchdog beats DONE and
//!   returns, as it does on a stop signal.

use core::time::Duration;
use std::time::Instant;

use rig_arbiter::{Arbiter, Timing};
use rig_config::RigConfig;
use rig_config::scenario::ScenarioError;
use rig_model::linear::{LinearParams, static_positions};
use rig_msgs::ZeroCopySend;
use rig_msgs::topics::{
    ACTUATOR, BRAKE, BRAKE_SELECT, EMULATOR, HEARTBEAT, RUN_CONTROL, SAFETY, SENSOR,
};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, BrakeSelect, EmulatorState, Heartbeat, RunControl, SafetyState,
    SensorFrame, process_state, role, run_command, slot, slot_event, status, trip,
};
use rig_node::ipc::{IpcError, Receiver, Sender};
use rig_node::process::{Clock, Heartbeats, ProcessArgs, StopFlag};

/// The stroke check trips at this fraction of `drive.stroke_limit_m`, so a
/// runaway (position mode) is stopped before the end stops. Not lower: the
/// shipped locked-wheel stop with load transfer (Fig. 9) swings the plate
/// 82.6 mm of its 100 mm half stroke and must run through.
pub const STROKE_MARGIN: f64 = 0.9;
/// The actuator velocity check trips at this fraction of
/// `drive.velocity_limit_m_per_s`.
pub const VELOCITY_MARGIN: f64 = 0.9;
/// The load-cell check trips at this fraction of `drive.force_limit_n`.
pub const FORCE_MARGIN: f64 = 0.9;
/// Lockstep: how long (wall) the watchdog waits for a tick's actuator
/// command, emulator state and brake command after its frame. Lockstep is
/// offline, and a loaded 2-vCPU machine can stall a process for hundreds of
/// milliseconds, so this is generous: it only delays finding a dead peer.
pub const LOCKSTEP_WAIT_TIMEOUT: Duration = Duration::from_secs(1);
/// Lockstep: the oldest a monitored heartbeat may be (wall). Longer than the
/// wait above, so a dead peer is named by its missing output first.
pub const LOCKSTEP_HEARTBEAT_TIMEOUT: Duration = Duration::from_secs(3);
/// Realtime: the oldest a command may be, as ticks of the emulation rate
/// (20 ticks at 1 kHz).
pub const REALTIME_COMMAND_TIMEOUT: Duration = Duration::from_millis(20);
/// Realtime: the oldest a monitored heartbeat may be (wall).
pub const REALTIME_HEARTBEAT_TIMEOUT: Duration = Duration::from_millis(100);
/// Before the first frame the watchdog beats READY this often.
pub const READY_BEAT_PERIOD: Duration = Duration::from_millis(10);
/// Lockstep: how long the active slot may be late while the standby slot
/// has the tick's command, before the standby takes over.
pub const LOCKSTEP_FALLBACK_WAIT: Duration = Duration::from_millis(200);
/// Receive buffer of every topic the watchdog reads, samples.
pub const RECEIVE_BUFFER: usize = 64;
/// The longest single wait, so that a stop signal is seen soon.
const STOP_CHECK_PERIOD: Duration = Duration::from_millis(50);

/// The age of each role's last heartbeat, indexed by [`role`] code. `None`
/// means "not monitored": never seen, already DONE, or the watchdog itself.
pub type HeartbeatAges = [Option<Duration>; role::COUNT];

/// Every threshold the checks use, derived from the configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Static equilibrium of the plate, the centre of the stroke, m.
    pub stroke_centre_m: f64,
    /// Largest |x - z_sp| allowed, m.
    pub stroke_margin_m: f64,
    /// Largest |x'| allowed, m/s.
    pub actuator_velocity_m_per_s: f64,
    /// Largest |F_LC| allowed, N.
    pub load_cell_force_n: f64,
    /// Largest brake pressure allowed, bar.
    pub brake_pressure_bar: f64,
    /// Largest |Z* - x| allowed, m.
    pub divergence_position_m: f64,
    /// Largest |Z*'| allowed, m/s.
    pub divergence_velocity_m_per_s: f64,
    /// How many ticks older than the frame a command may be.
    pub max_command_age_ticks: u64,
    /// How old a monitored heartbeat may be.
    pub heartbeat_timeout: Duration,
}

impl Limits {
    /// The limits for a run with this configuration and clock.
    pub fn new(config: &RigConfig, clock: Clock) -> Self {
        let drive = &config.drive;
        let (stroke_centre_m, _) = static_positions(&LinearParams::from(config));
        let stroke_margin_m = STROKE_MARGIN * drive.stroke_limit_m;
        let (max_command_age_ticks, heartbeat_timeout) = match clock {
            Clock::Lockstep => (0, LOCKSTEP_HEARTBEAT_TIMEOUT),
            Clock::Realtime => {
                let ticks =
                    (REALTIME_COMMAND_TIMEOUT.as_secs_f64() * config.emulation.rate_hz).ceil();
                // The rate is validated positive and finite; the cast saturates anyway.
                (ticks.max(1.0) as u64, REALTIME_HEARTBEAT_TIMEOUT)
            }
        };
        Limits {
            stroke_centre_m,
            stroke_margin_m,
            actuator_velocity_m_per_s: VELOCITY_MARGIN * drive.velocity_limit_m_per_s,
            load_cell_force_n: FORCE_MARGIN * drive.force_limit_n,
            brake_pressure_bar: config.brake.max_pressure_bar,
            divergence_position_m: stroke_margin_m,
            divergence_velocity_m_per_s: drive.velocity_limit_m_per_s,
            max_command_age_ticks,
            heartbeat_timeout,
        }
    }
}

/// A trip: why, when, and the value that caused it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trip {
    /// A [`trip`] code.
    pub reason: u32,
    /// The tick of the frame that tripped.
    pub tick: u64,
    /// The offending value (units in the module table).
    pub value: f64,
    /// Which quantity: a field name, or the role for a stale heartbeat.
    pub quantity: &'static str,
}

/// The check core: feed it every tick, it latches the first trip.
#[derive(Debug, Clone)]
pub struct SafetyMonitor {
    limits: Limits,
    trip: Option<Trip>,
}

impl SafetyMonitor {
    pub fn new(config: &RigConfig, clock: Clock) -> Self {
        Self::with_limits(Limits::new(config, clock))
    }

    pub fn with_limits(limits: Limits) -> Self {
        SafetyMonitor { limits, trip: None }
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The latched trip, if any.
    pub fn trip(&self) -> Option<Trip> {
        self.trip
    }

    pub fn tripped(&self) -> bool {
        self.trip.is_some()
    }

    /// Checks one tick and returns its safety state.
    ///
    /// `actuator`, `emulator` and `brake` are the newest of each that the
    /// watchdog has (`None`: none yet); they are stale when older than the
    /// frame by more than [`Limits::max_command_age_ticks`] (a missing one
    /// counts as one tick older than the frame). `brake` is the active
    /// slot's. Once tripped, the trip is reported unchanged.
    pub fn check(
        &mut self,
        frame: &SensorFrame,
        actuator: Option<&ActuatorCommand>,
        emulator: Option<&EmulatorState>,
        brake: Option<&BrakeCommand>,
        heartbeat_ages: &HeartbeatAges,
    ) -> SafetyState {
        if self.trip.is_none() {
            self.trip = evaluate(
                &self.limits,
                frame,
                actuator,
                emulator,
                brake,
                heartbeat_ages,
            );
        }
        let mut state = SafetyState {
            tick: frame.tick,
            time_s: frame.time_s,
            ..SafetyState::default()
        };
        if let Some(t) = self.trip {
            state.trip_tick = t.tick;
            state.trip_value = t.value;
            state.trip_reason = t.reason;
            state.tripped = 1;
        }
        state
    }
}

/// The first check that fails this tick, in the order of the module table.
fn evaluate(
    limits: &Limits,
    frame: &SensorFrame,
    actuator: Option<&ActuatorCommand>,
    emulator: Option<&EmulatorState>,
    brake: Option<&BrakeCommand>,
    heartbeat_ages: &HeartbeatAges,
) -> Option<Trip> {
    let tick = frame.tick;
    let found = |reason: u32, value: f64, quantity: &'static str| {
        Some(Trip {
            reason,
            tick,
            value,
            quantity,
        })
    };

    if let Some((quantity, value)) = non_finite(frame, actuator, emulator, brake) {
        return found(trip::NON_FINITE, value, quantity);
    }

    let excursion_m = frame.actuator_position_m - limits.stroke_centre_m;
    if excursion_m.abs() > limits.stroke_margin_m {
        return found(
            trip::STROKE_LIMIT,
            excursion_m,
            "actuator_position_m - equilibrium",
        );
    }
    if frame.actuator_velocity_m_per_s.abs() > limits.actuator_velocity_m_per_s {
        return found(
            trip::ACTUATOR_VELOCITY,
            frame.actuator_velocity_m_per_s,
            "actuator_velocity_m_per_s",
        );
    }
    if frame.load_cell_force_n.abs() > limits.load_cell_force_n {
        return found(
            trip::LOAD_CELL_FORCE,
            frame.load_cell_force_n,
            "load_cell_force_n",
        );
    }
    if frame.status & status::FORCE_SATURATED != 0 {
        return found(
            trip::LOAD_CELL_FORCE,
            frame.load_cell_force_n,
            "status.force_saturated",
        );
    }
    if frame.status & status::END_STOP != 0 {
        return found(
            trip::LOAD_CELL_FORCE,
            frame.load_cell_force_n,
            "status.end_stop",
        );
    }
    if frame.brake_pressure_bar > limits.brake_pressure_bar {
        return found(
            trip::BRAKE_PRESSURE,
            frame.brake_pressure_bar,
            "brake_pressure_bar",
        );
    }

    if let Some(e) = emulator {
        let gap_m = e.position_m - frame.actuator_position_m;
        if gap_m.abs() > limits.divergence_position_m {
            return found(
                trip::EMULATION_DIVERGED,
                gap_m,
                "emulator.position_m - actuator_position_m",
            );
        }
        if e.velocity_m_per_s.abs() > limits.divergence_velocity_m_per_s {
            return found(
                trip::EMULATION_DIVERGED,
                e.velocity_m_per_s,
                "emulator.velocity_m_per_s",
            );
        }
    }

    let max_age = limits.max_command_age_ticks;
    let actuator_age = age_ticks(tick, actuator.map(|a| a.tick));
    if actuator_age > max_age {
        return found(
            trip::STALE_ACTUATOR_COMMAND,
            actuator_age as f64,
            "actuator_command",
        );
    }
    // The emulator publishes its state with its command: a missing state
    // means the same process is late.
    let emulator_age = age_ticks(tick, emulator.map(|e| e.tick));
    if emulator_age > max_age {
        return found(
            trip::STALE_ACTUATOR_COMMAND,
            emulator_age as f64,
            "emulator_state",
        );
    }
    let brake_age = age_ticks(tick, brake.map(|b| b.tick));
    if brake_age > max_age {
        return found(trip::STALE_BRAKE_COMMAND, brake_age as f64, "brake_command");
    }

    for (code, age) in heartbeat_ages.iter().enumerate() {
        if code == usize::from(role::WATCHDOG) {
            continue;
        }
        if let Some(age) = age
            && *age > limits.heartbeat_timeout
        {
            let name = u8::try_from(code).map_or("unknown", role::name);
            return found(trip::STALE_HEARTBEAT, age.as_secs_f64(), name);
        }
    }
    None
}

/// How many ticks the newest message is older than the frame; a missing one
/// is taken as sent the tick before the first.
fn age_ticks(frame_tick: u64, message_tick: Option<u64>) -> u64 {
    match message_tick {
        Some(t) => frame_tick.saturating_sub(t),
        None => frame_tick.saturating_add(1),
    }
}

/// The first non-finite input field, by name.
fn non_finite(
    frame: &SensorFrame,
    actuator: Option<&ActuatorCommand>,
    emulator: Option<&EmulatorState>,
    brake: Option<&BrakeCommand>,
) -> Option<(&'static str, f64)> {
    let frame_fields = [
        ("sensor.time_s", frame.time_s),
        ("load_cell_force_n", frame.load_cell_force_n),
        ("actuator_position_m", frame.actuator_position_m),
        ("actuator_velocity_m_per_s", frame.actuator_velocity_m_per_s),
        ("drum_speed_m_per_s", frame.drum_speed_m_per_s),
        ("drum_distance_m", frame.drum_distance_m),
        ("wheel_speed_rad_per_s", frame.wheel_speed_rad_per_s),
        ("brake_pressure_bar", frame.brake_pressure_bar),
    ];
    if let Some(found) = frame_fields.into_iter().find(|(_, v)| !v.is_finite()) {
        return Some(found);
    }
    if let Some(a) = actuator {
        let fields = [("actuator.time_s", a.time_s), ("actuator.value", a.value)];
        if let Some(found) = fields.into_iter().find(|(_, v)| !v.is_finite()) {
            return Some(found);
        }
    }
    if let Some(e) = emulator {
        let fields = [
            ("emulator.time_s", e.time_s),
            ("emulator.position_m", e.position_m),
            ("emulator.velocity_m_per_s", e.velocity_m_per_s),
            ("emulator.load_transfer_n", e.load_transfer_n),
            ("emulator.drum_decel_m_per_s2", e.drum_decel_m_per_s2),
        ];
        if let Some(found) = fields.into_iter().find(|(_, v)| !v.is_finite()) {
            return Some(found);
        }
    }
    if let Some(b) = brake {
        let fields = [
            ("brake.time_s", b.time_s),
            ("brake.supply_pressure_bar", b.supply_pressure_bar),
        ];
        if let Some(found) = fields.into_iter().find(|(_, v)| !v.is_finite()) {
            return Some(found);
        }
        // NaN is the wire's "no demand"; an infinity is a fault.
        if b.pressure_demand_bar.is_infinite() {
            return Some(("brake.pressure_demand_bar", b.pressure_demand_bar));
        }
    }
    None
}

/// When each role last beat, as seen here (wall clock of receipt).
#[derive(Debug, Clone, Default)]
pub struct HeartbeatTracker {
    last_seen: [Option<Instant>; role::COUNT],
}

impl HeartbeatTracker {
    /// Records a beat received at `now`. A DONE beat ends the monitoring of
    /// that role; the watchdog's own beats and unknown roles are ignored.
    pub fn record(&mut self, beat: &Heartbeat, now: Instant) {
        let code = usize::from(beat.role);
        if beat.role == role::WATCHDOG || code >= role::COUNT {
            return;
        }
        self.last_seen[code] = if beat.state == process_state::DONE {
            None
        } else {
            Some(now)
        };
    }

    /// The run starts at `now`: every monitored role's age counts from here
    /// at the latest. Idle processes beat every 10 ms, but the switch into
    /// the run can cost a loaded machine more than the realtime limit, and a
    /// beat from before the run says nothing about the run.
    pub fn start_run(&mut self, now: Instant) {
        for seen in self.last_seen.iter_mut().flatten() {
            *seen = (*seen).max(now);
        }
    }

    pub fn ages(&self, now: Instant) -> HeartbeatAges {
        self.last_seen
            .map(|seen| seen.map(|t| now.saturating_duration_since(t)))
    }
}

#[derive(Debug, thiserror::Error)]
pub enum WatchdogError {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// Counts of a finished run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WatchdogStats {
    /// Safety states published.
    pub ticks: u64,
    /// Sensor frames that never reached the watchdog (tick gaps).
    pub lost_frames: u64,
    /// Ticks published without that tick's actuator command, emulator state
    /// or brake command (realtime: without the previous tick's).
    pub deadline_misses: u64,
    pub trip: Option<Trip>,
}

/// The inputs a tick waits for, in lockstep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Input {
    Actuator,
    Emulator,
    Brake,
}

const INPUTS: [Input; 3] = [Input::Actuator, Input::Emulator, Input::Brake];

impl Input {
    fn index(self) -> usize {
        self as usize
    }
}

/// The watchdog's ports and the newest message of each kind.
struct Ports {
    sensor: Receiver<SensorFrame>,
    actuator: Receiver<ActuatorCommand>,
    emulator: Receiver<EmulatorState>,
    brake: Receiver<BrakeCommand>,
    heartbeat: Receiver<Heartbeat>,
    select: Receiver<BrakeSelect>,
    control: Receiver<RunControl>,
    latest_actuator: Option<ActuatorCommand>,
    latest_emulator: Option<EmulatorState>,
    latest_brake: [Option<BrakeCommand>; slot::COUNT],
    arbiter: Arbiter,
    reset_requested: bool,
    heartbeats: HeartbeatTracker,
}

impl Ports {
    fn drain(&mut self) -> Result<(), IpcError> {
        drain_newest(
            &self.actuator,
            &mut self.latest_actuator,
            |m| m.tick,
            |_| true,
        )?;
        drain_newest(
            &self.emulator,
            &mut self.latest_emulator,
            |m| m.tick,
            |_| true,
        )?;
        // Each slot's newest, kept apart: a shadow controller's commands say
        // nothing about the active one's.
        while let Some(m) = self.brake.try_receive()? {
            if let Some(latest) = self.latest_brake.get_mut(usize::from(m.slot))
                && latest.is_none_or(|l| m.tick >= l.tick)
            {
                *latest = Some(m);
            }
        }
        while let Some(select) = self.select.try_receive()? {
            self.arbiter.offer(select);
        }
        while let Some(c) = self.control.try_receive()? {
            if c.command == run_command::RESET {
                self.reset_requested = true;
            }
        }
        self.drain_heartbeats()
    }

    fn drain_heartbeats(&mut self) -> Result<(), IpcError> {
        let now = Instant::now();
        while let Some(beat) = self.heartbeat.try_receive()? {
            self.heartbeats.record(&beat, now);
        }
        Ok(())
    }

    /// The tick of the newest message of `input`, if any.
    fn newest_tick(&self, input: Input) -> Option<u64> {
        match input {
            Input::Actuator => self.latest_actuator.map(|m| m.tick),
            Input::Emulator => self.latest_emulator.map(|m| m.tick),
            Input::Brake => self
                .latest_brake
                .get(usize::from(self.arbiter.active()))
                .copied()
                .flatten()
                .map(|m| m.tick),
        }
    }

    fn has(&self, input: Input, tick: u64) -> bool {
        self.newest_tick(input).is_some_and(|t| t >= tick)
    }

    fn wait(&self, input: Input, timeout: Duration) -> Result<bool, IpcError> {
        match input {
            Input::Actuator => self.actuator.wait(timeout),
            Input::Emulator => self.emulator.wait(timeout),
            Input::Brake => self.brake.wait(timeout),
        }
    }
}

/// Keeps the newest accepted message (by tick) of everything buffered.
fn drain_newest<T: core::fmt::Debug + ZeroCopySend + Copy + 'static>(
    rx: &Receiver<T>,
    latest: &mut Option<T>,
    tick: impl Fn(&T) -> u64,
    accept: impl Fn(&T) -> bool,
) -> Result<(), IpcError> {
    while let Some(m) = rx.try_receive()? {
        if accept(&m) && latest.as_ref().is_none_or(|l| tick(&m) >= tick(l)) {
            *latest = Some(m);
        }
    }
    Ok(())
}

/// A wait that a signal interrupted is a wake-up like any other; the caller
/// checks the stop flag next. `IpcError` only carries iceoryx2's message, so
/// the interruption is recognised by its name.
fn wait_result(result: Result<bool, IpcError>, stop: &StopFlag) -> Result<bool, IpcError> {
    match result {
        Ok(woke) => Ok(woke),
        Err(_) if stop.raised() => Ok(false),
        Err(IpcError::Port { detail, .. }) if detail.contains("InterruptSignal") => Ok(false),
        Err(e) => Err(e),
    }
}

/// Runs until the run-complete frame or a stop signal.
pub fn run(args: &ProcessArgs, stop: &StopFlag) -> Result<WatchdogStats, WatchdogError> {
    let (config, _scenario) = args.load()?;
    let clock = args.clock;
    let mut monitor = SafetyMonitor::new(&config, clock);
    let limits = *monitor.limits();
    tracing::info!(
        clock = clock.as_str(),
        stroke_centre_m = limits.stroke_centre_m,
        stroke_margin_m = limits.stroke_margin_m,
        actuator_velocity_m_per_s = limits.actuator_velocity_m_per_s,
        load_cell_force_n = limits.load_cell_force_n,
        brake_pressure_bar = limits.brake_pressure_bar,
        max_command_age_ticks = limits.max_command_age_ticks,
        heartbeat_timeout_ms = limits.heartbeat_timeout.as_millis() as u64,
        "watchdog limits"
    );

    let node = args.ipc().node("watchdog")?;
    let mut ports = Ports {
        sensor: Receiver::open(&node, SENSOR, RECEIVE_BUFFER)?,
        actuator: Receiver::open(&node, ACTUATOR, RECEIVE_BUFFER)?,
        emulator: Receiver::open(&node, EMULATOR, RECEIVE_BUFFER)?,
        brake: Receiver::open(&node, BRAKE, RECEIVE_BUFFER)?,
        heartbeat: Receiver::open(&node, HEARTBEAT, RECEIVE_BUFFER)?,
        select: Receiver::open_unwoken(&node, BRAKE_SELECT, 16)?,
        control: Receiver::open_unwoken(&node, RUN_CONTROL, 16)?,
        latest_actuator: None,
        latest_emulator: None,
        latest_brake: [None; slot::COUNT],
        arbiter: Arbiter::default(),
        reset_requested: false,
        heartbeats: HeartbeatTracker::default(),
    };
    let safety = Sender::<SafetyState>::open(&node, SAFETY)?;
    let mut beats = Heartbeats::open(&node, role::WATCHDOG)?;

    let mut stats = WatchdogStats::default();
    let mut last_tick: Option<u64> = None;
    // Lockstep: inputs that timed out are not waited for again until they
    // come back, so a dead process costs one timeout, not one per tick.
    let mut given_up = [false; INPUTS.len()];
    let mut last_ready_beat: Option<Instant> = None;

    while !stop.raised() {
        // Before the first frame: beat READY every READY_BEAT_PERIOD.
        let timeout = if last_tick.is_none() {
            let now = Instant::now();
            let due = last_ready_beat
                .is_none_or(|t| now.saturating_duration_since(t) >= READY_BEAT_PERIOD);
            if due {
                beats.beat(0, 0.0, process_state::READY, 0, 0)?;
                last_ready_beat = Some(now);
            }
            READY_BEAT_PERIOD
        } else {
            STOP_CHECK_PERIOD
        };
        wait_result(ports.sensor.wait(timeout), stop)?;
        ports.drain_heartbeats()?;

        while let Some(frame) = ports.sensor.try_receive()? {
            if frame.status & status::RUN_COMPLETE != 0 {
                tracing::info!(tick = frame.tick, "run complete");
                return finish(&mut beats, &frame, stats);
            }
            if let Some(last) = last_tick
                && frame.tick > last + 1
            {
                stats.lost_frames += frame.tick - last - 1;
            }
            if last_tick.is_none() {
                ports.heartbeats.start_run(Instant::now());
            }
            last_tick = Some(frame.tick);

            ports.drain()?;
            ports.arbiter.at_tick(frame.tick);
            match clock {
                Clock::Lockstep => {
                    if !await_inputs(&mut ports, frame.tick, &mut given_up, stop)? {
                        // Stopped while waiting: no state for this tick.
                        return finish(&mut beats, &frame, stats);
                    }
                }
                Clock::Realtime => ports.drain()?,
            }
            // Lockstep: the tick's own inputs must be in. Realtime: the
            // watchdog answers at once, so the previous tick's will do.
            let due_tick = match clock {
                Clock::Lockstep => frame.tick,
                Clock::Realtime => frame.tick.saturating_sub(1),
            };
            if INPUTS.iter().any(|&i| !ports.has(i, due_tick)) {
                stats.deadline_misses += 1;
            }

            let ages = ports.heartbeats.ages(Instant::now());
            let timing = match clock {
                Clock::Lockstep => Timing::Lockstep {
                    wait_over: given_up[Input::Brake.index()],
                },
                Clock::Realtime => Timing::Realtime,
            };
            let decision = ports
                .arbiter
                .decide(frame.tick, &ports.latest_brake, timing);
            let brake = decision.command;
            if decision.event == slot_event::FELL_BACK {
                tracing::error!(
                    tick = frame.tick,
                    now_active = decision.active,
                    "active braking controller missed its deadline: fell back to the standby"
                );
                given_up[Input::Brake.index()] = false;
            }
            if std::mem::take(&mut ports.reset_requested) && monitor.tripped() {
                // Re-arm: a fresh monitor judges this tick on its own.
                let mut fresh = SafetyMonitor::with_limits(limits);
                fresh.check(
                    &frame,
                    ports.latest_actuator.as_ref(),
                    ports.latest_emulator.as_ref(),
                    brake.as_ref(),
                    &ages,
                );
                match fresh.trip() {
                    None => {
                        tracing::warn!(tick = frame.tick, "reset: every check passes; trip cleared")
                    }
                    Some(t) => tracing::error!(
                        tick = frame.tick,
                        reason = trip::name(t.reason),
                        quantity = t.quantity,
                        "reset refused: a check still fails"
                    ),
                }
                monitor = fresh;
                stats.trip = None;
            }
            let was_tripped = monitor.tripped();
            let mut state = monitor.check(
                &frame,
                ports.latest_actuator.as_ref(),
                ports.latest_emulator.as_ref(),
                brake.as_ref(),
                &ages,
            );
            state.brake_slot = decision.applied;
            state.active_slot = decision.active;
            state.standby_slot = decision.standby;
            state.select_sequence = decision.select_sequence;
            state.slot_event = decision.event;
            safety.send(state)?;
            stats.ticks += 1;
            if !was_tripped && let Some(t) = monitor.trip() {
                tracing::error!(
                    reason = trip::name(t.reason),
                    tick = t.tick,
                    value = t.value,
                    quantity = t.quantity,
                    "watchdog tripped"
                );
                stats.trip = Some(t);
            }
            beats.beat(
                frame.tick,
                frame.time_s,
                process_state::RUNNING,
                stats.lost_frames,
                stats.deadline_misses,
            )?;
        }
    }
    tracing::info!("stop requested");
    let (tick, time_s) = last_tick.map_or((0, 0.0), |t| (t, t as f64 / config.emulation.rate_hz));
    beats.beat(
        tick,
        time_s,
        process_state::DONE,
        stats.lost_frames,
        stats.deadline_misses,
    )?;
    Ok(stats)
}

fn finish(
    beats: &mut Heartbeats,
    frame: &SensorFrame,
    stats: WatchdogStats,
) -> Result<WatchdogStats, WatchdogError> {
    beats.beat(
        frame.tick,
        frame.time_s,
        process_state::DONE,
        stats.lost_frames,
        stats.deadline_misses,
    )?;
    Ok(stats)
}

/// Lockstep: waits (event-driven) until the tick's actuator command,
/// emulator state and brake command are in, or [`LOCKSTEP_WAIT_TIMEOUT`]
/// has passed. Returns false if a stop was requested meanwhile.
fn await_inputs(
    ports: &mut Ports,
    tick: u64,
    given_up: &mut [bool; INPUTS.len()],
    stop: &StopFlag,
) -> Result<bool, IpcError> {
    let started = Instant::now();
    let full_deadline = started + LOCKSTEP_WAIT_TIMEOUT;
    loop {
        ports.drain()?;
        ports.arbiter.at_tick(tick);
        // With the standby's command in hand, the active slot gets only the
        // fallback wait.
        let only_brake_missing = INPUTS
            .iter()
            .all(|&i| i == Input::Brake || ports.has(i, tick));
        let deadline = if only_brake_missing && ports.arbiter.standby_has(&ports.latest_brake, tick)
        {
            started + LOCKSTEP_FALLBACK_WAIT
        } else {
            full_deadline
        };
        for input in INPUTS {
            if ports.has(input, tick) {
                given_up[input.index()] = false;
            }
        }
        let Some(missing) = INPUTS
            .into_iter()
            .find(|&i| !given_up[i.index()] && !ports.has(i, tick))
        else {
            return Ok(true);
        };
        if stop.raised() {
            return Ok(false);
        }
        let now = Instant::now();
        if now >= deadline {
            for input in INPUTS {
                if !ports.has(input, tick) {
                    given_up[input.index()] = true;
                    tracing::warn!(tick, input = ?input, "input not in within the lockstep timeout");
                }
            }
            return Ok(true);
        }
        let timeout = (deadline - now).min(STOP_CHECK_PERIOD);
        wait_result(ports.wait(missing, timeout), stop)?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_config::ConfigSource;

    fn config() -> RigConfig {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/rig.toml");
        match ConfigSource::read(path).and_then(|s| s.load(&[])) {
            Ok(c) => c,
            Err(e) => panic!("shipped config loads: {e}"),
        }
    }

    /// A healthy tick k: everything at rest on the static equilibrium, all
    /// commands of tick k.
    struct Tick {
        frame: SensorFrame,
        actuator: Option<ActuatorCommand>,
        emulator: Option<EmulatorState>,
        brake: Option<BrakeCommand>,
        ages: HeartbeatAges,
    }

    fn healthy(monitor: &SafetyMonitor, tick: u64) -> Tick {
        let centre = monitor.limits().stroke_centre_m;
        let time_s = tick as f64 * 0.001;
        let mut ages = [None; role::COUNT];
        for r in [role::PLANT, role::EMULATOR, role::BRAKE, role::LOGGER] {
            ages[usize::from(r)] = Some(Duration::from_millis(1));
        }
        Tick {
            frame: SensorFrame {
                tick,
                time_s,
                load_cell_force_n: 588.6,
                actuator_position_m: centre,
                actuator_velocity_m_per_s: 0.0,
                drum_speed_m_per_s: 27.8,
                drum_distance_m: 1.0,
                wheel_speed_rad_per_s: 89.6,
                brake_pressure_bar: 100.0,
                status: status::SIMULATED,
                reserved: 0,
            },
            actuator: Some(ActuatorCommand {
                tick,
                time_s,
                value: 0.0,
                ..ActuatorCommand::default()
            }),
            emulator: Some(EmulatorState {
                tick,
                time_s,
                position_m: centre,
                ..EmulatorState::default()
            }),
            brake: Some(BrakeCommand {
                tick,
                time_s,
                supply_pressure_bar: 120.0,
                pressure_demand_bar: f64::NAN,
                ..BrakeCommand::default()
            }),
            ages,
        }
    }

    fn check(monitor: &mut SafetyMonitor, t: &Tick) -> SafetyState {
        monitor.check(
            &t.frame,
            t.actuator.as_ref(),
            t.emulator.as_ref(),
            t.brake.as_ref(),
            &t.ages,
        )
    }

    /// Asserts that the healthy tick passes on a fresh monitor and that the
    /// tick after `spoil` trips with `reason`; returns that state.
    fn trips_with(clock: Clock, reason: u32, spoil: impl FnOnce(&mut Tick)) -> SafetyState {
        let mut monitor = SafetyMonitor::new(&config(), clock);
        let t = healthy(&monitor, 5);
        let ok = check(&mut monitor, &t);
        assert_eq!(ok.tripped, 0, "healthy tick tripped: {ok:?}");
        assert_eq!(ok.trip_reason, trip::NONE);
        let mut bad = healthy(&monitor, 6);
        spoil(&mut bad);
        let bad_tick = bad.frame.tick;
        let state = check(&mut monitor, &bad);
        assert_eq!(
            state.tripped,
            1,
            "expected {} trip: {state:?}",
            trip::name(reason)
        );
        assert_eq!(
            state.trip_reason,
            reason,
            "expected {}, got {}",
            trip::name(reason),
            trip::name(state.trip_reason)
        );
        assert_eq!(state.trip_tick, bad_tick);
        state
    }

    #[test]
    fn limits_are_derived_from_the_config() {
        let c = config();
        let l = Limits::new(&c, Clock::Realtime);
        assert!((l.stroke_margin_m - 0.9 * c.drive.stroke_limit_m).abs() < 1e-12);
        assert!((l.actuator_velocity_m_per_s - 0.9 * c.drive.velocity_limit_m_per_s).abs() < 1e-12);
        assert!((l.load_cell_force_n - 0.9 * c.drive.force_limit_n).abs() < 1e-9);
        assert_eq!(l.brake_pressure_bar, c.brake.max_pressure_bar);
        assert_eq!(l.max_command_age_ticks, 20);
        assert_eq!(l.heartbeat_timeout, REALTIME_HEARTBEAT_TIMEOUT);
        let lockstep = Limits::new(&c, Clock::Lockstep);
        assert_eq!(lockstep.max_command_age_ticks, 0);
        let (z_sp, _) = static_positions(&LinearParams::from(&c));
        assert_eq!(l.stroke_centre_m, z_sp);
        assert!(z_sp < 0.0, "the springs are compressed at rest");
    }

    #[test]
    fn a_healthy_run_never_trips() {
        for clock in [Clock::Lockstep, Clock::Realtime] {
            let mut monitor = SafetyMonitor::new(&config(), clock);
            for k in 0..100 {
                let t = healthy(&monitor, k);
                let state = check(&mut monitor, &t);
                assert_eq!(state.tripped, 0, "{clock:?} tick {k}: {state:?}");
                assert_eq!(state.tick, k);
            }
        }
    }

    #[test]
    fn a_nan_load_cell_force_trips_non_finite() {
        let s = trips_with(Clock::Lockstep, trip::NON_FINITE, |t| {
            t.frame.load_cell_force_n = f64::NAN
        });
        assert!(s.trip_value.is_nan());
    }

    #[test]
    fn an_infinite_actuator_reference_trips_non_finite() {
        trips_with(Clock::Lockstep, trip::NON_FINITE, |t| {
            if let Some(a) = &mut t.actuator {
                a.value = f64::INFINITY;
            }
        });
    }

    #[test]
    fn a_nan_emulated_velocity_trips_non_finite() {
        trips_with(Clock::Lockstep, trip::NON_FINITE, |t| {
            if let Some(e) = &mut t.emulator {
                e.velocity_m_per_s = f64::NAN;
            }
        });
    }

    #[test]
    fn a_nan_pressure_demand_means_none_but_an_infinite_one_trips_non_finite() {
        // The healthy tick already carries a NaN demand (no demand).
        trips_with(Clock::Lockstep, trip::NON_FINITE, |t| {
            if let Some(b) = &mut t.brake {
                b.pressure_demand_bar = f64::NEG_INFINITY;
            }
        });
    }

    #[test]
    fn a_stroke_beyond_ninety_percent_of_the_limit_trips_stroke_limit() {
        let mut monitor = SafetyMonitor::new(&config(), Clock::Lockstep);
        let l = *monitor.limits();
        // Just inside the margin, either way, is fine.
        for sign in [1.0, -1.0] {
            let mut t = healthy(&monitor, 1);
            t.frame.actuator_position_m = l.stroke_centre_m + sign * 0.99 * l.stroke_margin_m;
            if let Some(e) = &mut t.emulator {
                e.position_m = t.frame.actuator_position_m;
            }
            assert_eq!(check(&mut monitor, &t).tripped, 0);
        }
        let s = trips_with(Clock::Lockstep, trip::STROKE_LIMIT, |t| {
            t.frame.actuator_position_m = l.stroke_centre_m - 1.01 * l.stroke_margin_m;
            if let Some(e) = &mut t.emulator {
                e.position_m = t.frame.actuator_position_m;
            }
        });
        assert!(
            (s.trip_value + 1.01 * l.stroke_margin_m).abs() < 1e-12,
            "value is the excursion: {s:?}"
        );
    }

    #[test]
    fn an_actuator_faster_than_ninety_percent_of_its_limit_trips_actuator_velocity() {
        let l = Limits::new(&config(), Clock::Lockstep);
        let s = trips_with(Clock::Lockstep, trip::ACTUATOR_VELOCITY, |t| {
            t.frame.actuator_velocity_m_per_s = -1.01 * l.actuator_velocity_m_per_s;
        });
        assert!(s.trip_value < 0.0);
    }

    #[test]
    fn a_load_cell_force_beyond_ninety_percent_of_the_drive_limit_trips_load_cell_force() {
        let l = Limits::new(&config(), Clock::Lockstep);
        trips_with(Clock::Lockstep, trip::LOAD_CELL_FORCE, |t| {
            t.frame.load_cell_force_n = 1.01 * l.load_cell_force_n;
        });
        trips_with(Clock::Lockstep, trip::LOAD_CELL_FORCE, |t| {
            t.frame.load_cell_force_n = -1.01 * l.load_cell_force_n;
        });
    }

    #[test]
    fn a_force_saturated_drive_trips_load_cell_force() {
        trips_with(Clock::Lockstep, trip::LOAD_CELL_FORCE, |t| {
            t.frame.status |= status::FORCE_SATURATED
        });
    }

    #[test]
    fn an_end_stop_switch_trips_load_cell_force() {
        trips_with(Clock::Lockstep, trip::LOAD_CELL_FORCE, |t| {
            t.frame.status |= status::END_STOP
        });
    }

    #[test]
    fn a_brake_pressure_above_the_supply_limit_trips_brake_pressure() {
        let max = config().brake.max_pressure_bar;
        let mut monitor = SafetyMonitor::new(&config(), Clock::Lockstep);
        let mut t = healthy(&monitor, 0);
        t.frame.brake_pressure_bar = max;
        assert_eq!(
            check(&mut monitor, &t).tripped,
            0,
            "the limit itself is allowed"
        );
        let s = trips_with(Clock::Lockstep, trip::BRAKE_PRESSURE, |t| {
            t.frame.brake_pressure_bar = max + 0.5
        });
        assert_eq!(s.trip_value, max + 0.5);
    }

    #[test]
    fn an_emulated_mass_running_away_from_the_actuator_trips_emulation_diverged() {
        let l = Limits::new(&config(), Clock::Lockstep);
        let s = trips_with(Clock::Lockstep, trip::EMULATION_DIVERGED, |t| {
            if let Some(e) = &mut t.emulator {
                e.position_m = t.frame.actuator_position_m + 1.01 * l.divergence_position_m;
            }
        });
        assert!(s.trip_value > l.divergence_position_m);
    }

    #[test]
    fn an_emulated_velocity_beyond_the_drive_limit_trips_emulation_diverged() {
        let l = Limits::new(&config(), Clock::Lockstep);
        trips_with(Clock::Lockstep, trip::EMULATION_DIVERGED, |t| {
            if let Some(e) = &mut t.emulator {
                e.velocity_m_per_s = 1.01 * l.divergence_velocity_m_per_s;
            }
        });
    }

    #[test]
    fn in_lockstep_a_missing_actuator_command_trips_stale_actuator_command() {
        let s = trips_with(Clock::Lockstep, trip::STALE_ACTUATOR_COMMAND, |t| {
            t.actuator = None
        });
        assert_eq!(
            s.trip_value, 7.0,
            "a missing command counts as older than tick 0"
        );
    }

    #[test]
    fn in_lockstep_last_ticks_actuator_command_trips_stale_actuator_command() {
        let s = trips_with(Clock::Lockstep, trip::STALE_ACTUATOR_COMMAND, |t| {
            if let Some(a) = &mut t.actuator {
                a.tick -= 1;
            }
        });
        assert_eq!(s.trip_value, 1.0);
    }

    #[test]
    fn a_missing_emulator_state_trips_stale_actuator_command() {
        trips_with(Clock::Lockstep, trip::STALE_ACTUATOR_COMMAND, |t| {
            t.emulator = None
        });
    }

    #[test]
    fn in_lockstep_a_missing_brake_command_trips_stale_brake_command() {
        trips_with(Clock::Lockstep, trip::STALE_BRAKE_COMMAND, |t| {
            t.brake = None
        });
    }

    #[test]
    fn in_realtime_commands_may_lag_up_to_twenty_ticks() {
        let mut monitor = SafetyMonitor::new(&config(), Clock::Realtime);
        // At the start nothing has answered yet.
        let mut t = healthy(&monitor, 0);
        (t.actuator, t.emulator, t.brake) = (None, None, None);
        assert_eq!(check(&mut monitor, &t).tripped, 0);
        let mut t = healthy(&monitor, 100);
        for m in t.actuator.iter_mut() {
            m.tick = 80;
        }
        for m in t.emulator.iter_mut() {
            m.tick = 80;
        }
        for m in t.brake.iter_mut() {
            m.tick = 80;
        }
        assert_eq!(
            check(&mut monitor, &t).tripped,
            0,
            "20 ticks old is still fresh"
        );

        let s = trips_with(Clock::Realtime, trip::STALE_ACTUATOR_COMMAND, |t| {
            for m in t.actuator.iter_mut() {
                m.tick = 0;
            }
            t.frame.tick = 21;
        });
        assert_eq!(s.trip_value, 21.0);
    }

    #[test]
    fn in_realtime_a_brake_command_older_than_twenty_ticks_trips_stale_brake_command() {
        let s = trips_with(Clock::Realtime, trip::STALE_BRAKE_COMMAND, |t| {
            t.frame.tick = 40;
            for m in t.actuator.iter_mut() {
                m.tick = 40;
            }
            for m in t.emulator.iter_mut() {
                m.tick = 40;
            }
            for m in t.brake.iter_mut() {
                m.tick = 19;
            }
        });
        assert_eq!(s.trip_value, 21.0);
        assert_eq!(s.trip_tick, 40);
    }

    #[test]
    fn a_heartbeat_older_than_the_timeout_trips_stale_heartbeat() {
        let s = trips_with(Clock::Realtime, trip::STALE_HEARTBEAT, |t| {
            t.ages[usize::from(role::LOGGER)] = Some(Duration::from_millis(150));
        });
        assert!(
            (s.trip_value - 0.150).abs() < 1e-9,
            "value is the age in seconds"
        );
        // The same age is within the lockstep timeout.
        let mut monitor = SafetyMonitor::new(&config(), Clock::Lockstep);
        let mut t = healthy(&monitor, 1);
        t.ages[usize::from(role::LOGGER)] = Some(Duration::from_millis(150));
        assert_eq!(check(&mut monitor, &t).tripped, 0);
        trips_with(Clock::Lockstep, trip::STALE_HEARTBEAT, |t| {
            t.ages[usize::from(role::PLANT)] =
                Some(LOCKSTEP_HEARTBEAT_TIMEOUT + Duration::from_millis(1));
        });
    }

    #[test]
    fn roles_not_monitored_and_the_watchdog_itself_never_trip_stale_heartbeat() {
        let mut monitor = SafetyMonitor::new(&config(), Clock::Realtime);
        let mut t = healthy(&monitor, 1);
        t.ages = [None; role::COUNT];
        t.ages[usize::from(role::WATCHDOG)] = Some(Duration::from_secs(10));
        assert_eq!(check(&mut monitor, &t).tripped, 0);
    }

    #[test]
    fn the_first_trip_stays_latched_with_its_tick_and_value() {
        let mut monitor = SafetyMonitor::new(&config(), Clock::Lockstep);
        let max = config().brake.max_pressure_bar;
        let mut t = healthy(&monitor, 10);
        t.frame.brake_pressure_bar = max + 1.0;
        let first = check(&mut monitor, &t);
        assert_eq!(first.trip_reason, trip::BRAKE_PRESSURE);
        // Later ticks: healthy, then another fault; the first trip stays.
        let t = healthy(&monitor, 11);
        let later = check(&mut monitor, &t);
        let mut t = healthy(&monitor, 12);
        t.brake = None;
        let last = check(&mut monitor, &t);
        for s in [later, last] {
            assert_eq!(s.tripped, 1);
            assert_eq!(s.trip_reason, trip::BRAKE_PRESSURE);
            assert_eq!(s.trip_tick, 10);
            assert_eq!(s.trip_value, max + 1.0);
        }
        assert_eq!(last.tick, 12, "the state is still this tick's");
        assert_eq!(
            monitor.trip().map(|t| t.quantity),
            Some("brake_pressure_bar")
        );
    }

    #[test]
    fn a_done_heartbeat_ends_monitoring_of_that_role() {
        let mut tracker = HeartbeatTracker::default();
        let t0 = Instant::now();
        let beat = |role, state| Heartbeat {
            role,
            state,
            ..Heartbeat::default()
        };
        tracker.record(&beat(role::BRAKE, process_state::RUNNING), t0);
        tracker.record(&beat(role::WATCHDOG, process_state::RUNNING), t0);
        tracker.record(&beat(200, process_state::RUNNING), t0);
        let later = t0 + Duration::from_millis(30);
        let ages = tracker.ages(later);
        assert_eq!(
            ages[usize::from(role::BRAKE)],
            Some(Duration::from_millis(30))
        );
        assert_eq!(ages[usize::from(role::WATCHDOG)], None);
        assert_eq!(ages.iter().flatten().count(), 1);
        tracker.record(&beat(role::BRAKE, process_state::DONE), later);
        assert_eq!(tracker.ages(later).iter().flatten().count(), 0);
    }
}

#[cfg(test)]
mod heartbeat_tests {
    use super::*;

    #[test]
    fn heartbeat_ages_count_from_the_start_of_the_run_at_the_latest() {
        let t0 = Instant::now();
        let mut tracker = HeartbeatTracker::default();
        tracker.record(
            &Heartbeat {
                role: role::LOGGER,
                state: process_state::READY,
                ..Heartbeat::default()
            },
            t0,
        );
        let later = t0 + Duration::from_millis(300);
        let age = |t: &HeartbeatTracker| t.ages(later)[usize::from(role::LOGGER)];
        assert_eq!(age(&tracker), Some(Duration::from_millis(300)));
        tracker.start_run(t0 + Duration::from_millis(250));
        assert_eq!(age(&tracker), Some(Duration::from_millis(50)));
        // Roles never seen stay unmonitored.
        assert_eq!(tracker.ages(later)[usize::from(role::BRAKE)], None);
    }
}
