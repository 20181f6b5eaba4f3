//! The rig's messages, typed: what [`super::RigCanMap`] encodes and decodes.

use super::canopen::{Node, controlword, drive_mode};
use crate::CanFrame;
use rig_msgs::ValveState;
use rig_msgs::reference_mode;

/// Drive RPDO1: what the drive applies at the next SYNC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveCommand {
    pub controlword: u16,
    /// A [`drive_mode`] code.
    pub mode: u8,
    /// Target position, m (CSP) or target velocity, m/s (CSV).
    pub target: f64,
    pub sync_counter: u8,
}

impl DriveCommand {
    /// The drive command for an actuator command (operation enabled).
    pub fn from_actuator(command_mode: u8, value: f64, sync_counter: u8) -> Self {
        DriveCommand {
            controlword: controlword::ENABLE_OPERATION,
            mode: if command_mode == reference_mode::POSITION {
                drive_mode::CYCLIC_SYNC_POSITION
            } else {
                drive_mode::CYCLIC_SYNC_VELOCITY
            },
            target: value,
            sync_counter,
        }
    }

    /// The actuator reference mode code ([`reference_mode`]).
    pub fn reference_mode(&self) -> u8 {
        if self.mode == drive_mode::CYCLIC_SYNC_POSITION {
            reference_mode::POSITION
        } else {
            reference_mode::VELOCITY
        }
    }
}

/// Drive TPDO1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrivePosition {
    pub statusword: u16,
    pub position_m: f64,
    pub sync_counter: u8,
}

/// Drive TPDO2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveVelocity {
    pub velocity_m_per_s: f64,
    pub sync_counter: u8,
}

/// DAQ TPDO1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DaqForceWheel {
    pub load_cell_force_n: f64,
    pub wheel_speed_rad_per_s: f64,
    pub sync_counter: u8,
}

/// DAQ TPDO2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DaqDrumBrake {
    pub drum_speed_m_per_s: f64,
    pub brake_pressure_bar: f64,
    pub sync_counter: u8,
}

/// DAQ TPDO3.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DaqDistance {
    pub drum_distance_m: f64,
    pub sync_counter: u8,
}

/// Valve driver RPDO1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValveCommand {
    pub valves: ValveState,
    pub estop: bool,
    pub dyno_inertia: bool,
    pub supply_pressure_bar: f64,
    /// None: the controller states no demand.
    pub pressure_demand_bar: Option<f64>,
    pub sync_counter: u8,
}

/// Every frame of the map, decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RigMessage {
    Nmt {
        command: u8,
        node_id: u8,
    },
    Sync {
        counter: u8,
    },
    DriveCommand(DriveCommand),
    DrivePosition(DrivePosition),
    DriveVelocity(DriveVelocity),
    DaqForceWheel(DaqForceWheel),
    DaqDrumBrake(DaqDrumBrake),
    DaqDistance(DaqDistance),
    Valves(ValveCommand),
    /// NMT error control: boot-up (state 0) or a heartbeat.
    NmtState {
        node: Node,
        state: u8,
    },
}

/// An encoded frame and how many of its values were saturated to their
/// signal's range (an output stage clamps; the caller counts it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Encoded {
    pub frame: CanFrame,
    pub saturated: u8,
}
