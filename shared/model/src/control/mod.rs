//! Braking control: the test sequencer and the wheel controllers (locked
//! wheel and two ABS controllers) behind one trait.
//!
//! Controllers see only what the rig measures (wheel speed, drum speed, brake
//! pressure), so any of them can take over in the middle of a stop.

pub mod abs;
pub mod sequencer;

use rig_msgs::{ControllerKind, ValveState};

/// What a wheel controller sees each tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BrakeMeasurement {
    pub tick: u64,
    pub time_s: f64,
    pub period_s: f64,
    pub wheel_speed_rad_per_s: f64,
    pub drum_speed_m_per_s: f64,
    pub brake_pressure_bar: f64,
    /// The driver's (sequencer's) supply pressure, bar.
    pub supply_pressure_bar: f64,
}

/// A wheel controller. `step` runs every tick while the brake is applied and
/// must not allocate.
pub trait WheelController: Send {
    fn kind(&self) -> ControllerKind;

    /// Forgets all history: the next `step` starts from the measurement alone.
    /// Called at the start of a stop and when taking over in the middle of one.
    fn reset(&mut self);

    fn step(&mut self, m: &BrakeMeasurement) -> ValveState;

    /// The pressure the controller asks for, bar, where it works that way.
    fn pressure_demand_bar(&self) -> Option<f64> {
        None
    }
}

/// No modulation: the valves stay open and the driver's pressure reaches the
/// wheel. As `LockedWheel` it locks the wheel on purpose; as `None` it is the
/// plain brake of a test without ABS.
#[derive(Debug, Clone)]
pub struct OpenValves(pub ControllerKind);

impl WheelController for OpenValves {
    fn kind(&self) -> ControllerKind {
        self.0
    }
    fn reset(&mut self) {}
    fn step(&mut self, _m: &BrakeMeasurement) -> ValveState {
        ValveState::Build
    }
}

/// Slip from measured speeds: (V - omega r) / V, 0 at standstill.
pub fn measured_slip(drum_speed_m_per_s: f64, wheel_speed_rad_per_s: f64, radius_m: f64) -> f64 {
    if drum_speed_m_per_s <= 1e-3 {
        0.0
    } else {
        (drum_speed_m_per_s - wheel_speed_rad_per_s * radius_m) / drum_speed_m_per_s
    }
}
