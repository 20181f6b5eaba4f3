//! The rig's CAN map: typed encode and decode of every frame the I/O
//! process and the rig's nodes exchange, built on the signal table of
//! `config/rig.dbc`.
//!
//! [`RigCanMap::from_table`] looks every message and signal the rig needs up
//! by name and checks that it can carry what the rig puts in it; a DBC that
//! lacks one is an error naming it. Identifiers, scalings and layouts come
//! from the DBC, so a rig engineer can re-map a signal in their own tool.
//!
//! [`RigCanMap::decode`] classifies every frame: a rig message, or a
//! [`BusFault`] (unknown id, wrong DLC, a signal out of its range, an invalid
//! value, a remote frame, an error frame, bus-off). It never panics and
//! never allocates.

use std::path::Path;

use thiserror::Error;

use super::dbc::{self, DbcError};
use super::signal::{EncodeError, Mux, SignalTable};
use super::{CanFrame, FrameKind, error_class};
use rig_msgs::ValveState;
use rig_msgs::reference_mode;

/// The SYNC counter runs 1..=240 (CiA 301 overflow value 240).
pub const SYNC_COUNTER_OVERFLOW: u8 = 240;

/// The SYNC counter of tick `tick`: `tick mod 240 + 1`.
pub fn sync_counter(tick: u64) -> u8 {
    (tick % u64::from(SYNC_COUNTER_OVERFLOW)) as u8 + 1
}

/// CiA 301 NMT command specifiers and states.
pub mod nmt {
    pub const START: u8 = 1;
    pub const STOP: u8 = 2;
    pub const ENTER_PRE_OPERATIONAL: u8 = 128;
    pub const RESET_NODE: u8 = 129;
    pub const RESET_COMMUNICATION: u8 = 130;
    /// The node id that addresses every node.
    pub const ALL_NODES: u8 = 0;

    pub mod state {
        pub const BOOT_UP: u8 = 0;
        pub const STOPPED: u8 = 4;
        pub const OPERATIONAL: u8 = 5;
        pub const PRE_OPERATIONAL: u8 = 127;
    }
}

/// CiA 402 controlword values the rig uses.
pub mod controlword {
    /// Switch on, enable voltage, quick stop off, enable operation.
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Quick stop: bit 2 low, bit 1 high.
    pub const QUICK_STOP: u16 = 0x000B;

    pub fn is_quick_stop(word: u16) -> bool {
        word & 0b110 == 0b010
    }

    pub fn enables_operation(word: u16) -> bool {
        word & 0b1111 == 0b1111
    }
}

/// CiA 402 statusword bits the rig reads.
pub mod statusword {
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    pub const SWITCHED_ON: u16 = 1 << 1;
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    pub const FAULT: u16 = 1 << 3;
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Set while quick stop is *not* active.
    pub const QUICK_STOP_OFF: u16 = 1 << 5;
    /// Internal limit active: the drive is limiting its force.
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
    /// Manufacturer-specific: an end-stop switch is made.
    pub const END_STOP: u16 = 1 << 14;
    /// "Operation enabled" state.
    pub const OPERATING: u16 =
        READY_TO_SWITCH_ON | SWITCHED_ON | OPERATION_ENABLED | VOLTAGE_ENABLED | QUICK_STOP_OFF;
    /// "Quick stop active" state.
    pub const QUICK_STOP_ACTIVE: u16 =
        READY_TO_SWITCH_ON | SWITCHED_ON | OPERATION_ENABLED | VOLTAGE_ENABLED;
}

/// CiA 402 modes of operation (object 0x6060) the drive runs in.
pub mod drive_mode {
    pub const CYCLIC_SYNC_POSITION: u8 = 8;
    pub const CYCLIC_SYNC_VELOCITY: u8 = 9;
}

/// The rig's CANopen nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Node {
    Drive,
    Daq,
    Valves,
}

impl Node {
    pub const ALL: [Node; 3] = [Node::Drive, Node::Daq, Node::Valves];

    pub fn node_id(self) -> u8 {
        match self {
            Node::Drive => 1,
            Node::Daq => 2,
            Node::Valves => 3,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Node::Drive => "drive",
            Node::Daq => "daq",
            Node::Valves => "valves",
        }
    }
}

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

/// A frame that is not a good rig message. `signal` is the index in the
/// message's DBC signal list ([`RigCanMap::describe`] names it).
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum BusFault {
    #[error("unknown identifier {id:#x} (extended: {extended})")]
    UnknownId { id: u32, extended: bool },
    #[error("identifier {id:#x}: {got} data bytes where {expected} are defined")]
    WrongDlc { id: u32, expected: u8, got: u8 },
    #[error("identifier {id:#x}: signal #{signal} = {value} is outside its range")]
    OutOfRange { id: u32, signal: u8, value: f64 },
    #[error("identifier {id:#x}: signal #{signal} = {value} is not a valid value")]
    InvalidValue { id: u32, signal: u8, value: f64 },
    #[error("remote frame for identifier {id:#x}")]
    Remote { id: u32 },
    #[error("error frame, class {class:#x}")]
    ErrorFrame { class: u32 },
    #[error("bus off (error class {class:#x})")]
    BusOff { class: u32 },
}

/// The kinds of [`BusFault`], for counting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusFaultKind {
    UnknownId,
    WrongDlc,
    OutOfRange,
    InvalidValue,
    Remote,
    ErrorFrame,
    BusOff,
}

impl BusFaultKind {
    pub const ALL: [BusFaultKind; 7] = [
        BusFaultKind::UnknownId,
        BusFaultKind::WrongDlc,
        BusFaultKind::OutOfRange,
        BusFaultKind::InvalidValue,
        BusFaultKind::Remote,
        BusFaultKind::ErrorFrame,
        BusFaultKind::BusOff,
    ];

    pub fn name(self) -> &'static str {
        match self {
            BusFaultKind::UnknownId => "unknown_id",
            BusFaultKind::WrongDlc => "wrong_dlc",
            BusFaultKind::OutOfRange => "out_of_range",
            BusFaultKind::InvalidValue => "invalid_value",
            BusFaultKind::Remote => "remote_frame",
            BusFaultKind::ErrorFrame => "error_frame",
            BusFaultKind::BusOff => "bus_off",
        }
    }
}

impl BusFault {
    pub fn kind(&self) -> BusFaultKind {
        match self {
            BusFault::UnknownId { .. } => BusFaultKind::UnknownId,
            BusFault::WrongDlc { .. } => BusFaultKind::WrongDlc,
            BusFault::OutOfRange { .. } => BusFaultKind::OutOfRange,
            BusFault::InvalidValue { .. } => BusFaultKind::InvalidValue,
            BusFault::Remote { .. } => BusFaultKind::Remote,
            BusFault::ErrorFrame { .. } => BusFaultKind::ErrorFrame,
            BusFault::BusOff { .. } => BusFaultKind::BusOff,
        }
    }
}

/// How many faults of each kind were seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct BusFaultCounts {
    pub unknown_id: u64,
    pub wrong_dlc: u64,
    pub out_of_range: u64,
    pub invalid_value: u64,
    pub remote_frame: u64,
    pub error_frame: u64,
    pub bus_off: u64,
}

impl BusFaultCounts {
    pub fn count(&mut self, fault: &BusFault) {
        *self.get_mut(fault.kind()) += 1;
    }

    pub fn get(&self, kind: BusFaultKind) -> u64 {
        match kind {
            BusFaultKind::UnknownId => self.unknown_id,
            BusFaultKind::WrongDlc => self.wrong_dlc,
            BusFaultKind::OutOfRange => self.out_of_range,
            BusFaultKind::InvalidValue => self.invalid_value,
            BusFaultKind::Remote => self.remote_frame,
            BusFaultKind::ErrorFrame => self.error_frame,
            BusFaultKind::BusOff => self.bus_off,
        }
    }

    fn get_mut(&mut self, kind: BusFaultKind) -> &mut u64 {
        match kind {
            BusFaultKind::UnknownId => &mut self.unknown_id,
            BusFaultKind::WrongDlc => &mut self.wrong_dlc,
            BusFaultKind::OutOfRange => &mut self.out_of_range,
            BusFaultKind::InvalidValue => &mut self.invalid_value,
            BusFaultKind::Remote => &mut self.remote_frame,
            BusFaultKind::ErrorFrame => &mut self.error_frame,
            BusFaultKind::BusOff => &mut self.bus_off,
        }
    }

    pub fn total(&self) -> u64 {
        BusFaultKind::ALL.iter().map(|k| self.get(*k)).sum()
    }
}

/// An encoded frame and how many of its values were saturated to their
/// signal's range (an output stage clamps; the caller counts it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Encoded {
    pub frame: CanFrame,
    pub saturated: u8,
}

/// A message of the map: its table index and identifier.
#[derive(Debug, Clone, Copy)]
struct Msg {
    index: usize,
    id: u32,
    extended: bool,
    name: &'static str,
}

/// Signal indexes inside their messages.
#[derive(Debug, Clone, Copy)]
struct Sigs {
    nmt_command: usize,
    nmt_node: usize,
    sync_counter: usize,
    controlword: usize,
    modes: usize,
    target_position: usize,
    target_velocity: usize,
    rpdo_counter: usize,
    statusword: usize,
    position: usize,
    tpdo1_counter: usize,
    velocity: usize,
    tpdo2_counter: usize,
    force: usize,
    wheel: usize,
    daq1_counter: usize,
    drum_speed: usize,
    pressure: usize,
    daq2_counter: usize,
    distance: usize,
    daq3_counter: usize,
    inlet: usize,
    outlet: usize,
    estop: usize,
    dyno: usize,
    demand_valid: usize,
    supply: usize,
    demand: usize,
    valves_counter: usize,
    nmt_state: [usize; 3],
}

/// Names of the DBC messages the rig needs.
pub mod names {
    pub const NMT: &str = "NMT_COMMAND";
    pub const SYNC: &str = "SYNC";
    pub const DRIVE_RPDO1: &str = "DRIVE_RPDO1";
    pub const DRIVE_TPDO1: &str = "DRIVE_TPDO1";
    pub const DRIVE_TPDO2: &str = "DRIVE_TPDO2";
    pub const DAQ_TPDO1: &str = "DAQ_TPDO1";
    pub const DAQ_TPDO2: &str = "DAQ_TPDO2";
    pub const DAQ_TPDO3: &str = "DAQ_TPDO3";
    pub const VALVES_RPDO1: &str = "VALVES_RPDO1";
    pub const NMT_EC: [&str; 3] = ["DRIVE_NMT_EC", "DAQ_NMT_EC", "VALVES_NMT_EC"];
}

/// The rig's CAN map, loaded from a DBC.
#[derive(Debug, Clone)]
pub struct RigCanMap {
    table: SignalTable,
    nmt: Msg,
    sync: Msg,
    drive_rpdo: Msg,
    drive_tpdo1: Msg,
    drive_tpdo2: Msg,
    daq1: Msg,
    daq2: Msg,
    daq3: Msg,
    valves: Msg,
    nmt_ec: [Msg; 3],
    s: Sigs,
}

/// What a signal must be able to carry.
enum Need {
    /// Unsigned, at least this many bits.
    Unsigned(u8),
    /// One bit.
    Flag,
    /// Any scaling.
    Any,
}

struct Lookup<'a> {
    table: &'a SignalTable,
}

impl Lookup<'_> {
    fn message(&self, name: &'static str, why: &'static str) -> Result<Msg, DbcError> {
        let index = self
            .table
            .message_index(name)
            .ok_or(DbcError::MissingMessage { message: name, why })?;
        let m = &self.table.messages()[index];
        Ok(Msg {
            index,
            id: m.id,
            extended: m.extended,
            name,
        })
    }

    fn signal(&self, msg: Msg, signal: &'static str, need: Need) -> Result<usize, DbcError> {
        let m = &self.table.messages()[msg.index];
        let message = msg.name;
        let index = m
            .signal_index(signal)
            .ok_or(DbcError::MissingSignal { message, signal })?;
        let spec = &m.signals[index];
        let unsuitable = |need: String| DbcError::Unsuitable {
            message: m.name.clone(),
            signal: spec.name.clone(),
            need,
        };
        match need {
            Need::Unsigned(bits) => {
                if spec.signed || spec.length < bits || spec.factor != 1.0 || spec.offset != 0.0 {
                    return Err(unsuitable(format!(
                        "an unsigned raw integer of at least {bits} bits (factor 1, offset 0)"
                    )));
                }
            }
            Need::Flag => {
                if spec.length != 1 || spec.factor != 1.0 || spec.offset != 0.0 {
                    return Err(unsuitable("a one-bit flag (factor 1, offset 0)".into()));
                }
            }
            Need::Any => {}
        }
        // Its whole range must be encodable, so saturating never overflows.
        if spec.has_range() && (spec.raw_for(spec.min).is_err() || spec.raw_for(spec.max).is_err())
        {
            return Err(unsuitable(
                "a range [min, max] that its raw bits can represent".into(),
            ));
        }
        Ok(index)
    }
}

impl RigCanMap {
    /// Loads `config/rig.dbc` (or another map) and checks it.
    pub fn from_dbc_file(path: &Path) -> Result<Self, DbcError> {
        Self::from_table(dbc::load_file(path)?)
    }

    pub fn from_dbc_str(text: &str) -> Result<Self, DbcError> {
        Self::from_table(dbc::load_table(text)?)
    }

    /// Looks up every message and signal the rig needs.
    pub fn from_table(table: SignalTable) -> Result<Self, DbcError> {
        let l = Lookup { table: &table };
        let nmt = l.message(names::NMT, "the NMT master starts and stops the nodes")?;
        let sync = l.message(names::SYNC, "SYNC starts every tick")?;
        let drive_rpdo = l.message(names::DRIVE_RPDO1, "the actuator reference")?;
        let drive_tpdo1 = l.message(names::DRIVE_TPDO1, "statusword and actuator position")?;
        let drive_tpdo2 = l.message(names::DRIVE_TPDO2, "actuator velocity")?;
        let daq1 = l.message(names::DAQ_TPDO1, "load cell and wheel speed")?;
        let daq2 = l.message(names::DAQ_TPDO2, "drum speed and brake pressure")?;
        let daq3 = l.message(names::DAQ_TPDO3, "drum distance")?;
        let valves = l.message(names::VALVES_RPDO1, "ABS valves, supply pressure, e-stop")?;
        let nmt_ec = [
            l.message(names::NMT_EC[0], "the drive's boot-up")?,
            l.message(names::NMT_EC[1], "the DAQ's boot-up")?,
            l.message(names::NMT_EC[2], "the valve driver's boot-up")?,
        ];
        let s = Sigs {
            nmt_command: l.signal(nmt, "NmtCommand", Need::Unsigned(8))?,
            nmt_node: l.signal(nmt, "NmtNodeId", Need::Unsigned(7))?,
            sync_counter: l.signal(sync, "SyncCounter", Need::Unsigned(8))?,
            controlword: l.signal(drive_rpdo, "Controlword", Need::Unsigned(16))?,
            modes: l.signal(drive_rpdo, "ModesOfOperation", Need::Unsigned(4))?,
            target_position: l.signal(drive_rpdo, "TargetPosition", Need::Any)?,
            target_velocity: l.signal(drive_rpdo, "TargetVelocity", Need::Any)?,
            rpdo_counter: l.signal(drive_rpdo, "SyncCounter", Need::Unsigned(8))?,
            statusword: l.signal(drive_tpdo1, "Statusword", Need::Unsigned(16))?,
            position: l.signal(drive_tpdo1, "PositionActual", Need::Any)?,
            tpdo1_counter: l.signal(drive_tpdo1, "SyncCounter", Need::Unsigned(8))?,
            velocity: l.signal(drive_tpdo2, "VelocityActual", Need::Any)?,
            tpdo2_counter: l.signal(drive_tpdo2, "SyncCounter", Need::Unsigned(8))?,
            force: l.signal(daq1, "LoadCellForce", Need::Any)?,
            wheel: l.signal(daq1, "WheelSpeed", Need::Any)?,
            daq1_counter: l.signal(daq1, "SyncCounter", Need::Unsigned(8))?,
            drum_speed: l.signal(daq2, "DrumSpeed", Need::Any)?,
            pressure: l.signal(daq2, "BrakePressure", Need::Any)?,
            daq2_counter: l.signal(daq2, "SyncCounter", Need::Unsigned(8))?,
            distance: l.signal(daq3, "DrumDistance", Need::Any)?,
            daq3_counter: l.signal(daq3, "SyncCounter", Need::Unsigned(8))?,
            inlet: l.signal(valves, "InletValveClose", Need::Flag)?,
            outlet: l.signal(valves, "OutletValveOpen", Need::Flag)?,
            estop: l.signal(valves, "EStop", Need::Flag)?,
            dyno: l.signal(valves, "DynoInertiaMode", Need::Flag)?,
            demand_valid: l.signal(valves, "PressureDemandValid", Need::Flag)?,
            supply: l.signal(valves, "SupplyPressureSetpoint", Need::Any)?,
            demand: l.signal(valves, "PressureDemand", Need::Any)?,
            valves_counter: l.signal(valves, "SyncCounter", Need::Unsigned(8))?,
            nmt_state: [
                l.signal(nmt_ec[0], "NmtState", Need::Unsigned(7))?,
                l.signal(nmt_ec[1], "NmtState", Need::Unsigned(7))?,
                l.signal(nmt_ec[2], "NmtState", Need::Unsigned(7))?,
            ],
        };
        // The drive's target is multiplexed by the CiA 402 mode.
        let rpdo = &table.messages()[drive_rpdo.index];
        let mux_need = |signal: usize, mode: u8| {
            let spec = &rpdo.signals[signal];
            if rpdo.multiplexor != Some(s.modes) || spec.mux != Mux::Selected(u64::from(mode)) {
                Err(DbcError::Unsuitable {
                    message: rpdo.name.clone(),
                    signal: spec.name.clone(),
                    need: format!("to be multiplexed by ModesOfOperation = {mode} (m{mode})"),
                })
            } else {
                Ok(())
            }
        };
        mux_need(s.target_position, drive_mode::CYCLIC_SYNC_POSITION)?;
        mux_need(s.target_velocity, drive_mode::CYCLIC_SYNC_VELOCITY)?;
        Ok(RigCanMap {
            table,
            nmt,
            sync,
            drive_rpdo,
            drive_tpdo1,
            drive_tpdo2,
            daq1,
            daq2,
            daq3,
            valves,
            nmt_ec,
            s,
        })
    }

    pub fn table(&self) -> &SignalTable {
        &self.table
    }

    /// `message/signal` names of a fault's frame, for logs.
    pub fn describe(&self, fault: &BusFault) -> String {
        let named = |id: u32, signal: Option<u8>| {
            let m = self
                .table
                .messages()
                .iter()
                .find(|m| m.id == id && !m.extended);
            match (m, signal) {
                (Some(m), Some(s)) => match m.signals.get(usize::from(s)) {
                    Some(sig) => format!("{}.{}", m.name, sig.name),
                    None => m.name.clone(),
                },
                (Some(m), None) => m.name.clone(),
                (None, _) => format!("{id:#x}"),
            }
        };
        match *fault {
            BusFault::WrongDlc { id, .. } | BusFault::Remote { id } => {
                format!("{}: {fault}", named(id, None))
            }
            BusFault::OutOfRange { id, signal, .. } | BusFault::InvalidValue { id, signal, .. } => {
                format!("{}: {fault}", named(id, Some(signal)))
            }
            _ => fault.to_string(),
        }
    }

    // ----- decoding -----

    /// Classifies and decodes any received frame.
    pub fn decode(&self, frame: &CanFrame) -> Result<RigMessage, BusFault> {
        match frame.kind {
            FrameKind::Error => {
                let class = frame.id & error_class::MASK;
                return Err(if class & error_class::BUS_OFF != 0 {
                    BusFault::BusOff { class }
                } else {
                    BusFault::ErrorFrame { class }
                });
            }
            FrameKind::Remote => return Err(BusFault::Remote { id: frame.id }),
            FrameKind::Data => {}
        }
        let is = |m: &Msg| m.id == frame.id && m.extended == frame.extended;
        let msg = [
            &self.sync,
            &self.drive_tpdo1,
            &self.drive_tpdo2,
            &self.daq1,
            &self.daq2,
            &self.daq3,
            &self.drive_rpdo,
            &self.valves,
            &self.nmt,
            &self.nmt_ec[0],
            &self.nmt_ec[1],
            &self.nmt_ec[2],
        ]
        .into_iter()
        .find(|m| is(m))
        .copied()
        .ok_or(BusFault::UnknownId {
            id: frame.id,
            extended: frame.extended,
        })?;
        let spec = &self.table.messages()[msg.index];
        if frame.dlc != spec.dlc {
            return Err(BusFault::WrongDlc {
                id: frame.id,
                expected: spec.dlc,
                got: frame.dlc,
            });
        }
        let get = |signal: usize| -> Result<f64, BusFault> {
            spec.decode_signal(frame, signal)
                .map_err(|_| BusFault::OutOfRange {
                    id: frame.id,
                    signal: signal as u8,
                    value: spec.signals[signal].value(&frame.data),
                })
        };
        let counter = |signal: usize| -> Result<u8, BusFault> {
            let v = get(signal)?;
            if !(1.0..=f64::from(SYNC_COUNTER_OVERFLOW)).contains(&v) {
                return Err(BusFault::InvalidValue {
                    id: frame.id,
                    signal: signal as u8,
                    value: v,
                });
            }
            Ok(v as u8)
        };
        let flag = |signal: usize| -> Result<bool, BusFault> { Ok(get(signal)? != 0.0) };
        let s = &self.s;
        let id = msg.index;
        Ok(if id == self.sync.index {
            RigMessage::Sync {
                counter: counter(s.sync_counter)?,
            }
        } else if id == self.drive_tpdo1.index {
            RigMessage::DrivePosition(DrivePosition {
                statusword: get(s.statusword)? as u16,
                position_m: get(s.position)?,
                sync_counter: counter(s.tpdo1_counter)?,
            })
        } else if id == self.drive_tpdo2.index {
            RigMessage::DriveVelocity(DriveVelocity {
                velocity_m_per_s: get(s.velocity)?,
                sync_counter: counter(s.tpdo2_counter)?,
            })
        } else if id == self.daq1.index {
            RigMessage::DaqForceWheel(DaqForceWheel {
                load_cell_force_n: get(s.force)?,
                wheel_speed_rad_per_s: get(s.wheel)?,
                sync_counter: counter(s.daq1_counter)?,
            })
        } else if id == self.daq2.index {
            RigMessage::DaqDrumBrake(DaqDrumBrake {
                drum_speed_m_per_s: get(s.drum_speed)?,
                brake_pressure_bar: get(s.pressure)?,
                sync_counter: counter(s.daq2_counter)?,
            })
        } else if id == self.daq3.index {
            RigMessage::DaqDistance(DaqDistance {
                drum_distance_m: get(s.distance)?,
                sync_counter: counter(s.daq3_counter)?,
            })
        } else if id == self.drive_rpdo.index {
            let mode = get(s.modes)?;
            let target = match mode as u8 {
                drive_mode::CYCLIC_SYNC_POSITION => get(s.target_position)?,
                drive_mode::CYCLIC_SYNC_VELOCITY => get(s.target_velocity)?,
                _ => {
                    return Err(BusFault::InvalidValue {
                        id: frame.id,
                        signal: s.modes as u8,
                        value: mode,
                    });
                }
            };
            RigMessage::DriveCommand(DriveCommand {
                controlword: get(s.controlword)? as u16,
                mode: mode as u8,
                target,
                sync_counter: counter(s.rpdo_counter)?,
            })
        } else if id == self.valves.index {
            let valves = match (flag(s.inlet)?, flag(s.outlet)?) {
                (false, false) => ValveState::Build,
                (true, false) => ValveState::Hold,
                (true, true) => ValveState::Dump,
                // Both paths open would vent the supply: not a valid command.
                (false, true) => {
                    return Err(BusFault::InvalidValue {
                        id: frame.id,
                        signal: s.outlet as u8,
                        value: 1.0,
                    });
                }
            };
            RigMessage::Valves(ValveCommand {
                valves,
                estop: flag(s.estop)?,
                dyno_inertia: flag(s.dyno)?,
                supply_pressure_bar: get(s.supply)?,
                pressure_demand_bar: if flag(s.demand_valid)? {
                    Some(get(s.demand)?)
                } else {
                    None
                },
                sync_counter: counter(s.valves_counter)?,
            })
        } else if id == self.nmt.index {
            RigMessage::Nmt {
                command: get(s.nmt_command)? as u8,
                node_id: get(s.nmt_node)? as u8,
            }
        } else {
            let which = self.nmt_ec.iter().position(|m| m.index == id).unwrap_or(0);
            RigMessage::NmtState {
                node: Node::ALL[which],
                state: get(s.nmt_state[which])? as u8,
            }
        })
    }

    // ----- encoding -----

    /// Writes one signal; a finite value beyond the signal's range is
    /// saturated to it and counted.
    fn put(
        &self,
        msg: Msg,
        signal: usize,
        data: &mut [u8; 8],
        value: f64,
        saturated: &mut u8,
    ) -> Result<(), EncodeError> {
        let spec = &self.table.messages()[msg.index].signals[signal];
        let mut v = value;
        if !v.is_finite() {
            return Err(EncodeError::NotFinite { value });
        }
        if spec.has_range() && (v < spec.min || v > spec.max) {
            v = v.clamp(spec.min, spec.max);
            *saturated += 1;
        }
        spec.encode_into(data, v)
    }

    fn frame(&self, msg: Msg, data: [u8; 8]) -> CanFrame {
        let dlc = self.table.messages()[msg.index].dlc;
        CanFrame::with_dlc(msg.id, msg.extended, dlc, data)
    }

    fn encoded(&self, msg: Msg, data: [u8; 8], saturated: u8) -> Encoded {
        Encoded {
            frame: self.frame(msg, data),
            saturated,
        }
    }

    /// SYNC for tick `tick`.
    pub fn encode_sync(&self, tick: u64) -> CanFrame {
        let mut data = [0u8; 8];
        let spec = &self.table.messages()[self.sync.index].signals[self.s.sync_counter];
        spec.insert(&mut data, u64::from(sync_counter(tick)));
        self.frame(self.sync, data)
    }

    /// An NMT command to `node_id` (0: all nodes).
    pub fn encode_nmt(&self, command: u8, node_id: u8) -> CanFrame {
        let m = &self.table.messages()[self.nmt.index];
        let mut data = [0u8; 8];
        m.signals[self.s.nmt_command].insert(&mut data, u64::from(command));
        m.signals[self.s.nmt_node].insert(&mut data, u64::from(node_id));
        self.frame(self.nmt, data)
    }

    /// A node's NMT error-control frame (boot-up: state 0).
    pub fn encode_nmt_state(&self, node: Node, state: u8) -> CanFrame {
        let which = Node::ALL.iter().position(|n| *n == node).unwrap_or(0);
        let msg = self.nmt_ec[which];
        let mut data = [0u8; 8];
        self.table.messages()[msg.index].signals[self.s.nmt_state[which]]
            .insert(&mut data, u64::from(state));
        self.frame(msg, data)
    }

    fn put_counter(&self, msg: Msg, signal: usize, data: &mut [u8; 8], counter: u8) {
        self.table.messages()[msg.index].signals[signal].insert(data, u64::from(counter));
    }

    pub fn encode_drive_rpdo(&self, cmd: &DriveCommand) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.drive_rpdo, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        let spec = &self.table.messages()[m.index].signals;
        spec[s.controlword].insert(&mut data, u64::from(cmd.controlword));
        spec[s.modes].insert(&mut data, u64::from(cmd.mode));
        let target = if cmd.mode == drive_mode::CYCLIC_SYNC_POSITION {
            s.target_position
        } else {
            s.target_velocity
        };
        self.put(m, target, &mut data, cmd.target, &mut sat)?;
        self.put_counter(m, s.rpdo_counter, &mut data, cmd.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    pub fn encode_drive_position(&self, v: &DrivePosition) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.drive_tpdo1, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        self.table.messages()[m.index].signals[s.statusword]
            .insert(&mut data, u64::from(v.statusword));
        self.put(m, s.position, &mut data, v.position_m, &mut sat)?;
        self.put_counter(m, s.tpdo1_counter, &mut data, v.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    pub fn encode_drive_velocity(&self, v: &DriveVelocity) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.drive_tpdo2, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        self.put(m, s.velocity, &mut data, v.velocity_m_per_s, &mut sat)?;
        self.put_counter(m, s.tpdo2_counter, &mut data, v.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    pub fn encode_daq_force_wheel(&self, v: &DaqForceWheel) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.daq1, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        self.put(m, s.force, &mut data, v.load_cell_force_n, &mut sat)?;
        self.put(m, s.wheel, &mut data, v.wheel_speed_rad_per_s, &mut sat)?;
        self.put_counter(m, s.daq1_counter, &mut data, v.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    pub fn encode_daq_drum_brake(&self, v: &DaqDrumBrake) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.daq2, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        self.put(m, s.drum_speed, &mut data, v.drum_speed_m_per_s, &mut sat)?;
        self.put(m, s.pressure, &mut data, v.brake_pressure_bar, &mut sat)?;
        self.put_counter(m, s.daq2_counter, &mut data, v.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    pub fn encode_daq_distance(&self, v: &DaqDistance) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.daq3, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        self.put(m, s.distance, &mut data, v.drum_distance_m, &mut sat)?;
        self.put_counter(m, s.daq3_counter, &mut data, v.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    pub fn encode_valves(&self, v: &ValveCommand) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.valves, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        let signals = &self.table.messages()[m.index].signals;
        let (inlet_closed, outlet_open) = match v.valves {
            ValveState::Build => (false, false),
            ValveState::Hold => (true, false),
            ValveState::Dump => (true, true),
        };
        let bit = |b: bool| u64::from(b);
        signals[s.inlet].insert(&mut data, bit(inlet_closed));
        signals[s.outlet].insert(&mut data, bit(outlet_open));
        signals[s.estop].insert(&mut data, bit(v.estop));
        signals[s.dyno].insert(&mut data, bit(v.dyno_inertia));
        self.put(m, s.supply, &mut data, v.supply_pressure_bar, &mut sat)?;
        match v.pressure_demand_bar {
            Some(p) if p.is_finite() => {
                signals[s.demand_valid].insert(&mut data, 1);
                self.put(m, s.demand, &mut data, p, &mut sat)?;
            }
            _ => {
                signals[s.demand_valid].insert(&mut data, 0);
                self.put(m, s.demand, &mut data, 0.0, &mut sat)?;
            }
        }
        self.put_counter(m, s.valves_counter, &mut data, v.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    // ----- for fault injection -----

    /// A well-formed DAQ TPDO2 whose brake pressure carries `raw`, bypassing
    /// the range (a peer's out-of-range fault).
    pub fn daq_drum_brake_with_raw_pressure(&self, v: &DaqDrumBrake, raw: u64) -> CanFrame {
        let mut frame = match self.encode_daq_drum_brake(v) {
            Ok(e) => e.frame,
            Err(_) => self.frame(self.daq2, [0; 8]),
        };
        self.table.messages()[self.daq2.index].signals[self.s.pressure]
            .insert(&mut frame.data, raw);
        frame
    }

    /// The identifier of the DAQ TPDO2 (a peer's wrong-DLC fault uses it).
    pub fn daq_drum_brake_id(&self) -> u32 {
        self.daq2.id
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> RigCanMap {
        RigCanMap::from_dbc_str(include_str!("../../../config/rig.dbc")).expect("rig.dbc loads")
    }

    #[test]
    fn sync_counters_run_from_1_to_240_and_wrap() {
        assert_eq!(sync_counter(0), 1);
        assert_eq!(sync_counter(239), 240);
        assert_eq!(sync_counter(240), 1);
        let m = map();
        assert_eq!(
            m.decode(&m.encode_sync(239)),
            Ok(RigMessage::Sync { counter: 240 })
        );
    }

    #[test]
    fn drive_commands_round_trip_in_both_modes_within_half_an_lsb() {
        let m = map();
        for (mode, value) in [
            (drive_mode::CYCLIC_SYNC_VELOCITY, -0.123_456_78),
            (drive_mode::CYCLIC_SYNC_POSITION, -0.109_876_54),
        ] {
            let cmd = DriveCommand {
                controlword: controlword::ENABLE_OPERATION,
                mode,
                target: value,
                sync_counter: 17,
            };
            let e = m.encode_drive_rpdo(&cmd).expect("encodes");
            assert_eq!(e.saturated, 0);
            let Ok(RigMessage::DriveCommand(back)) = m.decode(&e.frame) else {
                panic!("not a drive command");
            };
            assert_eq!(back.mode, mode);
            assert!((back.target - value).abs() <= 0.5e-7 + 1e-15);
            assert_eq!(back.sync_counter, 17);
        }
    }

    #[test]
    fn valve_states_map_to_the_two_coils_and_back() {
        let m = map();
        for valves in [ValveState::Build, ValveState::Hold, ValveState::Dump] {
            let cmd = ValveCommand {
                valves,
                estop: valves == ValveState::Dump,
                dyno_inertia: true,
                supply_pressure_bar: 120.0,
                pressure_demand_bar: Some(42.42),
                sync_counter: 3,
            };
            let frame = m.encode_valves(&cmd).expect("encodes").frame;
            assert_eq!(m.decode(&frame), Ok(RigMessage::Valves(cmd)));
        }
        let none = ValveCommand {
            valves: ValveState::Build,
            estop: false,
            dyno_inertia: false,
            supply_pressure_bar: 0.0,
            pressure_demand_bar: None,
            sync_counter: 1,
        };
        let frame = m.encode_valves(&none).expect("encodes").frame;
        assert_eq!(m.decode(&frame), Ok(RigMessage::Valves(none)));
    }

    #[test]
    fn out_of_range_commands_are_saturated_and_counted() {
        let m = map();
        let cmd = ValveCommand {
            valves: ValveState::Build,
            estop: false,
            dyno_inertia: false,
            supply_pressure_bar: 300.0,
            pressure_demand_bar: None,
            sync_counter: 1,
        };
        let e = m.encode_valves(&cmd).expect("encodes");
        assert_eq!(e.saturated, 1);
        let Ok(RigMessage::Valves(back)) = m.decode(&e.frame) else {
            panic!("valves");
        };
        assert!((back.supply_pressure_bar - 250.0).abs() < 1e-9);
        let nan = DriveCommand {
            target: f64::NAN,
            ..DriveCommand::from_actuator(0, 0.0, 1)
        };
        assert!(m.encode_drive_rpdo(&nan).is_err());
    }

    #[test]
    fn each_kind_of_bad_frame_is_its_own_fault() {
        let m = map();
        let unknown = CanFrame::data_frame(0x6FF, &[0; 8]).expect("frame");
        assert_eq!(
            m.decode(&unknown).map_err(|f| f.kind()),
            Err(BusFaultKind::UnknownId)
        );
        let mut short = m.encode_sync(0);
        short.dlc = 0;
        assert_eq!(
            m.decode(&short).map_err(|f| f.kind()),
            Err(BusFaultKind::WrongDlc)
        );
        let v = DaqDrumBrake {
            drum_speed_m_per_s: 10.0,
            brake_pressure_bar: 50.0,
            sync_counter: 4,
        };
        let wild = m.daq_drum_brake_with_raw_pressure(&v, 0xFFFF);
        let fault = m.decode(&wild).expect_err("out of range");
        assert_eq!(fault.kind(), BusFaultKind::OutOfRange);
        assert!(
            m.describe(&fault).contains("DAQ_TPDO2.BrakePressure"),
            "{}",
            m.describe(&fault)
        );
        let err = CanFrame::error(error_class::PROTOCOL, [0; 8]);
        assert_eq!(
            m.decode(&err).map_err(|f| f.kind()),
            Err(BusFaultKind::ErrorFrame)
        );
        let off = CanFrame::error(error_class::BUS_OFF | error_class::CONTROLLER, [0; 8]);
        assert_eq!(
            m.decode(&off).map_err(|f| f.kind()),
            Err(BusFaultKind::BusOff)
        );
        let mut bad_valves = m
            .encode_valves(&ValveCommand {
                valves: ValveState::Build,
                estop: false,
                dyno_inertia: false,
                supply_pressure_bar: 1.0,
                pressure_demand_bar: None,
                sync_counter: 1,
            })
            .expect("encodes")
            .frame;
        bad_valves.data[0] |= 0b10; // outlet open with the inlet open
        assert_eq!(
            m.decode(&bad_valves).map_err(|f| f.kind()),
            Err(BusFaultKind::InvalidValue)
        );
    }

    #[test]
    fn a_dbc_without_a_needed_signal_is_refused_naming_it() {
        let text = include_str!("../../../config/rig.dbc").replace("VelocityActual", "Velocity");
        let err = RigCanMap::from_dbc_str(&text).expect_err("lacks VelocityActual");
        assert_eq!(
            err.to_string(),
            "DBC message DRIVE_TPDO2 lacks signal VelocityActual, which the rig needs"
        );
        let text = include_str!("../../../config/rig.dbc").replace("DAQ_TPDO3", "DAQ_EXTRA");
        let err = RigCanMap::from_dbc_str(&text).expect_err("lacks DAQ_TPDO3");
        assert!(
            err.to_string().starts_with("DBC lacks message DAQ_TPDO3"),
            "{err}"
        );
    }

    #[test]
    fn nmt_and_boot_up_frames_use_the_canopen_identifiers() {
        let m = map();
        let start = m.encode_nmt(nmt::START, nmt::ALL_NODES);
        assert_eq!((start.id, start.payload()), (0x000, &[1u8, 0][..]));
        let boot = m.encode_nmt_state(Node::Valves, nmt::state::BOOT_UP);
        assert_eq!((boot.id, boot.payload()), (0x703, &[0u8][..]));
        assert_eq!(
            m.decode(&boot),
            Ok(RigMessage::NmtState {
                node: Node::Valves,
                state: 0
            })
        );
    }
}
