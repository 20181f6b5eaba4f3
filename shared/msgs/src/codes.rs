//! The wire codes of the enums that messages carry as `u8`: valve state,
//! test phase and controller kind. Each enum's discriminant is its code.

use serde::{Deserialize, Serialize};

/// The modulator's valve pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum ValveState {
    /// Inlet open, outlet closed: pressure follows the supply.
    #[default]
    Build = 0,
    /// Both closed: pressure held.
    Hold = 1,
    /// Inlet closed, outlet open: pressure vented to the reservoir.
    Dump = 2,
}

impl ValveState {
    /// Every state, in code order.
    pub const ALL: [ValveState; 3] = [ValveState::Build, ValveState::Hold, ValveState::Dump];

    pub fn as_str(self) -> &'static str {
        match self {
            ValveState::Build => "build",
            ValveState::Hold => "hold",
            ValveState::Dump => "dump",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Phase {
    /// The dyno holds the test speed; brake off.
    HoldSpeed = 0,
    /// Supply pressure ramping up; the dyno emulates the vehicle's inertia.
    Apply = 1,
    /// Supply pressure at its target until the stop.
    Braking = 2,
    /// Stopped; brake still applied.
    Stopped = 3,
    /// Supply pressure ramping down.
    Release = 4,
    Done = 5,
}

impl Phase {
    /// Every phase, in code order.
    pub const ALL: [Phase; 6] = [
        Phase::HoldSpeed,
        Phase::Apply,
        Phase::Braking,
        Phase::Stopped,
        Phase::Release,
        Phase::Done,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Phase::HoldSpeed => "hold_speed",
            Phase::Apply => "apply",
            Phase::Braking => "braking",
            Phase::Stopped => "stopped",
            Phase::Release => "release",
            Phase::Done => "done",
        }
    }

    /// The brake is on and the wheel controller is in charge.
    pub fn braking(self) -> bool {
        matches!(self, Phase::Apply | Phase::Braking)
    }
}

/// Which controller is driving the valves; stable ids for messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, Serialize)]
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
    /// A controller built outside `rig-model` (another binary's).
    External = 4,
}

impl ControllerKind {
    /// Every kind, in code order.
    pub const ALL: [ControllerKind; 5] = [
        ControllerKind::None,
        ControllerKind::LockedWheel,
        ControllerKind::RuleBased,
        ControllerKind::SlipRegulator,
        ControllerKind::External,
    ];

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
        Self::ALL.into_iter().find(|k| k.as_str() == name)
    }

    pub fn is_abs(self) -> bool {
        matches!(
            self,
            ControllerKind::RuleBased | ControllerKind::SlipRegulator | ControllerKind::External
        )
    }
}

/// Wire codes of the shared enums, in one place.
pub fn valves_code(v: ValveState) -> u8 {
    v as u8
}

pub fn valves_from_code(code: u8) -> Option<ValveState> {
    ValveState::ALL.into_iter().find(|v| *v as u8 == code)
}

pub fn phase_from_code(code: u8) -> Option<Phase> {
    Phase::ALL.into_iter().find(|p| *p as u8 == code)
}

pub fn controller_from_code(code: u8) -> Option<ControllerKind> {
    ControllerKind::ALL.into_iter().find(|c| *c as u8 == code)
}
