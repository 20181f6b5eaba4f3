//! One tick as a record: what it measured at its start and decided in it,
//! joined from the tick's messages. The in-process runner, the summary and
//! the recording reader all speak it.

use rig_config::RigConfig;
use rig_msgs::{
    ActuatorCommand, BrakeCommand, ControllerKind, EmulatorState, Phase, SensorFrame, ValveState,
    controller_from_code, phase_from_code, status, valves_from_code,
};

use crate::control::measured_slip;

/// Everything one tick shows, as measured at its start and decided in it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickRecord {
    pub tick: u64,
    pub time_s: f64,
    pub phase: Phase,
    pub controller: ControllerKind,
    pub valves: ValveState,
    pub supply_pressure_bar: f64,
    pub brake_pressure_bar: f64,
    /// NaN where the controller does not work with a pressure demand.
    pub pressure_demand_bar: f64,
    pub drum_speed_m_per_s: f64,
    pub drum_distance_m: f64,
    /// Wheel circumferential speed omega r, m/s.
    pub wheel_speed_m_per_s: f64,
    /// Slip from the measured speeds.
    pub slip: f64,
    pub wheel_locked: bool,
    pub tire_force_n: f64,
    pub tire_normal_force_n: f64,
    /// Compression positive.
    pub load_cell_force_n: f64,
    pub actuator_position_m: f64,
    pub actuator_velocity_m_per_s: f64,
    pub on_end_stop: bool,
    pub force_saturated: bool,
    pub emulated_position_m: f64,
    pub emulated_velocity_m_per_s: f64,
    pub load_transfer_n: f64,
    pub drum_decel_m_per_s2: f64,
    /// The reference the drive applies this tick.
    pub applied_reference: f64,
}

/// The tick record of one tick from its messages (and, in process, the
/// plant's internals that no sensor reports; NaN when not known).
pub fn tick_record(
    config: &RigConfig,
    frame: &SensorFrame,
    emulator: &EmulatorState,
    actuator: &ActuatorCommand,
    brake: &BrakeCommand,
    internals: PlantInternals,
) -> TickRecord {
    let radius_m = config.wheel.rolling_radius_m;
    TickRecord {
        tick: frame.tick,
        time_s: frame.time_s,
        phase: phase_from_code(brake.phase).unwrap_or(Phase::HoldSpeed),
        controller: controller_from_code(brake.controller).unwrap_or(ControllerKind::None),
        valves: valves_from_code(brake.valves).unwrap_or(ValveState::Dump),
        supply_pressure_bar: brake.supply_pressure_bar,
        brake_pressure_bar: frame.brake_pressure_bar,
        pressure_demand_bar: brake.pressure_demand_bar,
        drum_speed_m_per_s: frame.drum_speed_m_per_s,
        drum_distance_m: frame.drum_distance_m,
        wheel_speed_m_per_s: frame.wheel_speed_rad_per_s * radius_m,
        slip: measured_slip(
            frame.drum_speed_m_per_s,
            frame.wheel_speed_rad_per_s,
            radius_m,
        ),
        wheel_locked: frame.wheel_speed_rad_per_s == 0.0 && frame.drum_speed_m_per_s > 0.0,
        tire_force_n: internals.tire_force_n,
        tire_normal_force_n: internals.tire_normal_force_n,
        load_cell_force_n: frame.load_cell_force_n,
        actuator_position_m: frame.actuator_position_m,
        actuator_velocity_m_per_s: frame.actuator_velocity_m_per_s,
        on_end_stop: frame.status & status::END_STOP != 0,
        force_saturated: frame.status & status::FORCE_SATURATED != 0,
        emulated_position_m: emulator.position_m,
        emulated_velocity_m_per_s: emulator.velocity_m_per_s,
        load_transfer_n: emulator.load_transfer_n,
        drum_decel_m_per_s2: emulator.drum_decel_m_per_s2,
        applied_reference: if internals.applied_reference.is_nan() {
            actuator.value
        } else {
            internals.applied_reference
        },
    }
}

/// Plant quantities no sensor reports; the in-process runner knows them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantInternals {
    pub tire_force_n: f64,
    pub tire_normal_force_n: f64,
    pub applied_reference: f64,
}

impl PlantInternals {
    pub const UNKNOWN: PlantInternals = PlantInternals {
        tire_force_n: f64::NAN,
        tire_normal_force_n: f64::NAN,
        applied_reference: f64::NAN,
    };
}
