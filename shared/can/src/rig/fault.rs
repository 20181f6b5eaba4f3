//! Frames that are not good rig messages, by kind, and their counts.

use thiserror::Error;

/// A frame that is not a good rig message. `signal` is the index in the
/// message's DBC signal list ([`RigCanMap::describe`](super::RigCanMap::describe) names it).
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
