//! Braking control: the test sequencer and the wheel controllers (locked
//! wheel and two ABS controllers) behind one trait.
//!
//! Controllers see only what the rig measures (wheel speed, drum speed, brake
//! pressure), so any of them can take over in the middle of a stop.

pub mod abs;
pub mod sequencer;

use crate::models::brake::ValveState;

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

/// Which controller is driving the valves; stable ids for messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum ControllerKind {
    /// No brake control; valves open (the driver's pressure passes through).
    None = 0,
    /// Valves open for the whole stop: the wheel locks.
    LockedWheel = 1,
    /// Wheel-deceleration / slip threshold state machine.
    RuleBased = 2,
    /// PI regulator on slip.
    SlipRegulator = 3,
    /// A controller built outside `rig-shared` (another binary's).
    External = 4,
}

impl ControllerKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ControllerKind::None => "none",
            ControllerKind::LockedWheel => "locked_wheel",
            ControllerKind::RuleBased => "rule_based",
            ControllerKind::SlipRegulator => "slip_regulator",
            ControllerKind::External => "external",
        }
    }

    /// The kind named `name` (as in [`ControllerKind::as_str`]; `-` for `_`
    /// is accepted too, as on command lines).
    pub fn from_name(name: &str) -> Option<ControllerKind> {
        let name = name.replace('-', "_");
        [
            ControllerKind::None,
            ControllerKind::LockedWheel,
            ControllerKind::RuleBased,
            ControllerKind::SlipRegulator,
            ControllerKind::External,
        ]
        .into_iter()
        .find(|k| k.as_str() == name)
    }

    pub fn is_abs(self) -> bool {
        matches!(
            self,
            ControllerKind::RuleBased | ControllerKind::SlipRegulator | ControllerKind::External
        )
    }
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
