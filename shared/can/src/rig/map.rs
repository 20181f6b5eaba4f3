//! The map itself: every message and signal the rig needs, looked up by
//! name in the DBC's signal table and checked for what it must carry.

use std::path::Path;

use super::canopen::drive_mode;
use super::fault::BusFault;
use crate::dbc::{self, DbcError};
use crate::signal::{Mux, SignalTable};

/// A message of the map: its table index and identifier.
#[derive(Debug, Clone, Copy)]
pub(super) struct Msg {
    pub(super) index: usize,
    pub(super) id: u32,
    pub(super) extended: bool,
    pub(super) name: &'static str,
}

/// Signal indexes inside their messages.
#[derive(Debug, Clone, Copy)]
pub(super) struct Sigs {
    pub(super) nmt_command: usize,
    pub(super) nmt_node: usize,
    pub(super) sync_counter: usize,
    pub(super) controlword: usize,
    pub(super) modes: usize,
    pub(super) target_position: usize,
    pub(super) target_velocity: usize,
    pub(super) rpdo_counter: usize,
    pub(super) statusword: usize,
    pub(super) position: usize,
    pub(super) tpdo1_counter: usize,
    pub(super) velocity: usize,
    pub(super) tpdo2_counter: usize,
    pub(super) force: usize,
    pub(super) wheel: usize,
    pub(super) daq1_counter: usize,
    pub(super) drum_speed: usize,
    pub(super) pressure: usize,
    pub(super) daq2_counter: usize,
    pub(super) distance: usize,
    pub(super) daq3_counter: usize,
    pub(super) inlet: usize,
    pub(super) outlet: usize,
    pub(super) estop: usize,
    pub(super) dyno: usize,
    pub(super) demand_valid: usize,
    pub(super) supply: usize,
    pub(super) demand: usize,
    pub(super) valves_counter: usize,
    pub(super) nmt_state: [usize; 3],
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
    pub(super) table: SignalTable,
    pub(super) nmt: Msg,
    pub(super) sync: Msg,
    pub(super) drive_rpdo: Msg,
    pub(super) drive_tpdo1: Msg,
    pub(super) drive_tpdo2: Msg,
    pub(super) daq1: Msg,
    pub(super) daq2: Msg,
    pub(super) daq3: Msg,
    pub(super) valves: Msg,
    pub(super) nmt_ec: [Msg; 3],
    pub(super) s: Sigs,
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
}
