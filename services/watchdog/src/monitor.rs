//! The check core: limit and staleness checks of one tick's messages, the
//! first trip latched. Pure and allocation-free; it reads no clock
//! (heartbeat ages are handed in). The thresholds are tabled in the crate
//! docs.

use core::time::Duration;

use rig_config::RigConfig;
use rig_model::linear::{LinearParams, static_positions};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, EmulatorState, SafetyState, SensorFrame, role, status, trip,
};
use rig_node::process::Clock;

use crate::heartbeat::HeartbeatAges;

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
/// Lockstep: the oldest a monitored heartbeat may be (wall). Longer than the
/// wait for a tick's inputs ([`LOCKSTEP_WAIT_TIMEOUT`](crate::LOCKSTEP_WAIT_TIMEOUT)),
/// so a dead peer is named by its missing output first.
pub const LOCKSTEP_HEARTBEAT_TIMEOUT: Duration = Duration::from_secs(3);
/// Realtime: the oldest a command may be, as ticks of the emulation rate
/// (20 ticks at 1 kHz).
pub const REALTIME_COMMAND_TIMEOUT: Duration = Duration::from_millis(20);
/// Realtime: the oldest a monitored heartbeat may be (wall).
pub const REALTIME_HEARTBEAT_TIMEOUT: Duration = Duration::from_millis(100);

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

    /// A session's next run: its limits from now on. A latched trip stays
    /// latched (across runs, until a reset clears it).
    pub fn set_limits(&mut self, limits: Limits) {
        self.limits = limits;
    }

    /// The latched trip, if any.
    pub fn trip(&self) -> Option<Trip> {
        self.trip
    }

    pub fn tripped(&self) -> bool {
        self.trip.is_some()
    }

    /// The watchdog's own clock, between frames: no frame for `silence`
    /// since frame `last_tick`. Past the heartbeat limit the tick owner is
    /// silent (stopped, hung, or gone): `STALE_SENSOR_FRAME` is latched,
    /// naming it, and returned, unless a trip is latched already. The next
    /// frame's state reports it.
    pub fn check_silence(&mut self, last_tick: u64, silence: Duration) -> Option<Trip> {
        if self.trip.is_some() || silence <= self.limits.heartbeat_timeout {
            return None;
        }
        let trip = Trip {
            reason: trip::STALE_SENSOR_FRAME,
            tick: last_tick,
            value: silence.as_secs_f64(),
            quantity: "sensor_frame",
        };
        self.trip = Some(trip);
        Some(trip)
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
        self.judge(frame, actuator, emulator, Some(brake), heartbeat_ages, 0)
    }

    /// Checks a session's idle frame (between runs): every check of
    /// [`Self::check`] but the brake command's, since no controller is due
    /// while idle (the brake is released). The idle stretch began at
    /// `first_tick`: a message not seen yet counts as sent the tick before.
    pub fn check_idle(
        &mut self,
        frame: &SensorFrame,
        actuator: Option<&ActuatorCommand>,
        emulator: Option<&EmulatorState>,
        heartbeat_ages: &HeartbeatAges,
        first_tick: u64,
    ) -> SafetyState {
        self.judge(frame, actuator, emulator, None, heartbeat_ages, first_tick)
    }

    /// `brake`: `None` when no brake command is due at all (idle); the
    /// stretch judged began at `first_tick` (0 in a run).
    pub(crate) fn judge(
        &mut self,
        frame: &SensorFrame,
        actuator: Option<&ActuatorCommand>,
        emulator: Option<&EmulatorState>,
        brake: Option<Option<&BrakeCommand>>,
        heartbeat_ages: &HeartbeatAges,
        first_tick: u64,
    ) -> SafetyState {
        if self.trip.is_none() {
            self.trip = evaluate(
                &self.limits,
                frame,
                actuator,
                emulator,
                brake,
                heartbeat_ages,
                first_tick,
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

/// A failed check: its [`trip`] code, the offending value and its quantity.
type Failure = (u32, f64, &'static str);

/// The first check that fails this tick, in the order of the module table.
fn evaluate(
    limits: &Limits,
    frame: &SensorFrame,
    actuator: Option<&ActuatorCommand>,
    emulator: Option<&EmulatorState>,
    due_brake: Option<Option<&BrakeCommand>>,
    heartbeat_ages: &HeartbeatAges,
    first_tick: u64,
) -> Option<Trip> {
    let brake = due_brake.flatten();
    let (reason, value, quantity) = non_finite(frame, actuator, emulator, brake)
        .map(|(quantity, value)| (trip::NON_FINITE, value, quantity))
        .or_else(|| beyond_limits(limits, frame))
        .or_else(|| emulator.and_then(|e| diverged(limits, frame, e)))
        .or_else(|| {
            stale_command(
                limits, frame.tick, actuator, emulator, due_brake, first_tick,
            )
        })
        .or_else(|| stale_heartbeat(limits, heartbeat_ages))?;
    Some(Trip {
        reason,
        tick: frame.tick,
        value,
        quantity,
    })
}

/// The frame's own limits: stroke, velocity, force, the drive, the brake
/// pressure.
fn beyond_limits(limits: &Limits, frame: &SensorFrame) -> Option<Failure> {
    let excursion_m = frame.actuator_position_m - limits.stroke_centre_m;
    if excursion_m.abs() > limits.stroke_margin_m {
        return Some((
            trip::STROKE_LIMIT,
            excursion_m,
            "actuator_position_m - equilibrium",
        ));
    }
    if frame.actuator_velocity_m_per_s.abs() > limits.actuator_velocity_m_per_s {
        return Some((
            trip::ACTUATOR_VELOCITY,
            frame.actuator_velocity_m_per_s,
            "actuator_velocity_m_per_s",
        ));
    }
    let force_n = frame.load_cell_force_n;
    if force_n.abs() > limits.load_cell_force_n {
        return Some((trip::LOAD_CELL_FORCE, force_n, "load_cell_force_n"));
    }
    if frame.status & status::FORCE_SATURATED != 0 {
        return Some((trip::LOAD_CELL_FORCE, force_n, "status.force_saturated"));
    }
    if frame.status & status::END_STOP != 0 {
        return Some((trip::LOAD_CELL_FORCE, force_n, "status.end_stop"));
    }
    // A drive in fault has stopped following its reference; inside the
    // safe state it is held anyway, so a reset can clear the trip and
    // rig-io then walks the drive back.
    if frame.status & status::DRIVE_FAULT != 0 && frame.status & status::SAFE_STATE == 0 {
        return Some((trip::DRIVE_FAULT, 1.0, "status.drive_fault"));
    }
    if frame.brake_pressure_bar > limits.brake_pressure_bar {
        return Some((
            trip::BRAKE_PRESSURE,
            frame.brake_pressure_bar,
            "brake_pressure_bar",
        ));
    }
    None
}

/// The emulated sprung mass against the actuator it drives.
fn diverged(limits: &Limits, frame: &SensorFrame, e: &EmulatorState) -> Option<Failure> {
    let gap_m = e.position_m - frame.actuator_position_m;
    if gap_m.abs() > limits.divergence_position_m {
        return Some((
            trip::EMULATION_DIVERGED,
            gap_m,
            "emulator.position_m - actuator_position_m",
        ));
    }
    if e.velocity_m_per_s.abs() > limits.divergence_velocity_m_per_s {
        return Some((
            trip::EMULATION_DIVERGED,
            e.velocity_m_per_s,
            "emulator.velocity_m_per_s",
        ));
    }
    None
}

/// A command older than the frame by more than the limit allows.
fn stale_command(
    limits: &Limits,
    tick: u64,
    actuator: Option<&ActuatorCommand>,
    emulator: Option<&EmulatorState>,
    due_brake: Option<Option<&BrakeCommand>>,
    first_tick: u64,
) -> Option<Failure> {
    let age_ticks = |message_tick| age_ticks(tick, message_tick, first_tick);
    let max_age = limits.max_command_age_ticks;
    let actuator_age = age_ticks(actuator.map(|a| a.tick));
    if actuator_age > max_age {
        let value = actuator_age as f64;
        return Some((trip::STALE_ACTUATOR_COMMAND, value, "actuator_command"));
    }
    // The emulator publishes its state with its command: a missing state
    // means the same process is late.
    let emulator_age = age_ticks(emulator.map(|e| e.tick));
    if emulator_age > max_age {
        let value = emulator_age as f64;
        return Some((trip::STALE_ACTUATOR_COMMAND, value, "emulator_state"));
    }
    if let Some(due) = due_brake {
        let brake_age = age_ticks(due.map(|b| b.tick));
        if brake_age > max_age {
            let value = brake_age as f64;
            return Some((trip::STALE_BRAKE_COMMAND, value, "brake_command"));
        }
    }
    None
}

/// A monitored role whose last beat is too old.
fn stale_heartbeat(limits: &Limits, heartbeat_ages: &HeartbeatAges) -> Option<Failure> {
    for (code, age) in heartbeat_ages.iter().enumerate() {
        if code == usize::from(role::WATCHDOG) {
            continue;
        }
        if let Some(age) = age
            && *age > limits.heartbeat_timeout
        {
            let name = u8::try_from(code).map_or("unknown", role::name);
            return Some((trip::STALE_HEARTBEAT, age.as_secs_f64(), name));
        }
    }
    None
}

/// How many ticks the newest message is older than the frame; a missing one
/// is taken as sent the tick before the first (`first_tick`: 0 in a run).
fn age_ticks(frame_tick: u64, message_tick: Option<u64>, first_tick: u64) -> u64 {
    match message_tick {
        Some(t) => frame_tick.saturating_sub(t),
        None => frame_tick.saturating_sub(first_tick).saturating_add(1),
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
                safe_state_cause: 0,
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
    #[test]
    fn a_drive_fault_trips_outside_the_safe_state_and_is_no_trip_inside_it() {
        trips_with(Clock::Lockstep, trip::DRIVE_FAULT, |t| {
            t.frame.status |= status::DRIVE_FAULT | status::DEGRADED;
        });
        // Held in the safe state, the faulted drive is what a reset finds
        // while rig-io walks it back: no trip, so the reset can clear.
        let mut monitor = SafetyMonitor::new(&config(), Clock::Lockstep);
        let mut t = healthy(&monitor, 5);
        t.frame.status |= status::DRIVE_FAULT | status::DEGRADED | status::SAFE_STATE;
        let state = check(&mut monitor, &t);
        assert_eq!(state.tripped, 0, "{state:?}");
    }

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
    fn a_silent_tick_owner_is_named_on_the_watchdogs_own_clock_past_the_heartbeat_limit() {
        let mut monitor = SafetyMonitor::new(&config(), Clock::Realtime);
        let limit = monitor.limits().heartbeat_timeout;
        assert_eq!(monitor.check_silence(41, limit), None, "at the limit");
        let t = monitor
            .check_silence(41, limit + Duration::from_millis(1))
            .expect("trips past it");
        assert_eq!(
            (t.reason, t.tick, t.quantity),
            (trip::STALE_SENSOR_FRAME, 41, "sensor_frame")
        );
        // Latched: the next frame's state reports it, and no later silence
        // replaces it.
        assert_eq!(monitor.check_silence(50, limit * 10), None);
        let tick = healthy(&monitor, 42);
        let state = monitor.check(
            &tick.frame,
            tick.actuator.as_ref(),
            tick.emulator.as_ref(),
            tick.brake.as_ref(),
            &tick.ages,
        );
        assert_eq!(
            (state.tripped, state.trip_reason, state.trip_tick),
            (1, trip::STALE_SENSOR_FRAME, 41)
        );
    }

    #[test]
    fn a_trip_stays_latched_across_a_session_run_boundary_until_a_reset_clears_it() {
        let mut monitor = SafetyMonitor::new(&config(), Clock::Lockstep);
        let mut t = healthy(&monitor, 40);
        t.frame.brake_pressure_bar = 1.0e4;
        assert_eq!(check(&mut monitor, &t).tripped, 1, "run 1 trips");
        // The next run: its limits, its ticks from 0, every check passing.
        monitor.set_limits(Limits::new(&config(), Clock::Lockstep));
        let next = healthy(&monitor, 0);
        let state = check(&mut monitor, &next);
        assert_eq!(
            (state.tripped, state.trip_tick, state.trip_reason),
            (1, 40, trip::BRAKE_PRESSURE)
        );
        // Idle between runs, too.
        let idle = monitor.check_idle(
            &next.frame,
            next.actuator.as_ref(),
            next.emulator.as_ref(),
            &next.ages,
            0,
        );
        assert_eq!(idle.tripped, 1);
        // RESET: a fresh monitor judges the current tick; all pass, cleared.
        let mut fresh = SafetyMonitor::with_limits(*monitor.limits());
        assert_eq!(check(&mut fresh, &next).tripped, 0);
    }

    #[test]
    fn an_idle_frame_expects_no_brake_command_and_counts_ages_from_the_idle_start() {
        let mut monitor = SafetyMonitor::new(&config(), Clock::Realtime);
        let first = rig_msgs::IDLE_TICK_BASE + 7;
        let mut t = healthy(&monitor, first + 3);
        t.brake = None;
        t.actuator = None;
        t.emulator = None;
        let state = monitor.check_idle(&t.frame, None, None, &t.ages, first);
        assert_eq!(state.tripped, 0, "{:?}", monitor.trip());
        // Twenty-odd idle ticks with no command: stale, as in a run.
        let late = healthy(&monitor, first + 30);
        let state = monitor.check_idle(&late.frame, None, None, &late.ages, first);
        assert_eq!(state.trip_reason, trip::STALE_ACTUATOR_COMMAND);
    }
}
