//! CAN for the hardware I/O process.
//!
//! - [`dbc`]: loads a Vector DBC file (parsed by the `can-dbc` crate) into
//!   the project's own [`signal::SignalTable`].
//! - [`signal`]: the bit-level codec, Intel and Motorola byte order.
//! - [`rig`]: the rig's CAN map on top, [`rig::RigCanMap`]: typed encode and
//!   decode of SYNC, the CiA 402 drive PDOs, the DAQ and valve-driver PDOs
//!   and NMT, with every bad frame classified as a [`rig::BusFault`].
//! - [`bus`]: the [`bus::CanBus`] trait with a SocketCAN implementation and
//!   a deterministic in-memory bus with fault injection.
//!
//! The map itself is `config/rig.dbc`; its comments say why each scaling is
//! what it is.

pub mod bus;
pub mod dbc;
pub mod rig;
pub mod signal;

pub use bus::{BusError, CanBus, MemoryBus, SocketCanBus};
pub use dbc::{DbcError, load_table};
pub use rig::{BusFault, BusFaultCounts, BusFaultKind, RigCanMap, RigMessage};

/// SocketCAN error classes (`linux/can/error.h`): the bits of an error
/// frame's identifier.
pub mod error_class {
    pub const TX_TIMEOUT: u32 = 0x001;
    pub const LOST_ARBITRATION: u32 = 0x002;
    pub const CONTROLLER: u32 = 0x004;
    pub const PROTOCOL: u32 = 0x008;
    pub const TRANSCEIVER: u32 = 0x010;
    pub const NO_ACK: u32 = 0x020;
    pub const BUS_OFF: u32 = 0x040;
    pub const BUS_ERROR: u32 = 0x080;
    pub const RESTARTED: u32 = 0x100;
    /// Every class bit (`CAN_ERR_MASK`).
    pub const MASK: u32 = 0x1FFF_FFFF;
}

/// What a frame is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameKind {
    Data,
    /// Remote transmission request: no payload, `dlc` is the length asked for.
    Remote,
    /// A controller's error report: `id` holds the [`error_class`] bits.
    Error,
}

/// One classic CAN frame: small and `Copy`, so nothing on the hot path
/// allocates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanFrame {
    /// 11- or 29-bit identifier without flags; error class bits for errors.
    pub id: u32,
    pub extended: bool,
    pub kind: FrameKind,
    /// Payload length, 0..=8 (a received frame may claim more: decoders
    /// treat that as a wrong length, never index past 8).
    pub dlc: u8,
    /// The payload; bytes past `dlc` are zero.
    pub data: [u8; 8],
}

impl CanFrame {
    /// A data frame with the first `dlc` bytes of `data` (the rest zeroed);
    /// `dlc` is clamped to 8.
    pub fn with_dlc(id: u32, extended: bool, dlc: u8, mut data: [u8; 8]) -> Self {
        let dlc = dlc.min(8);
        for b in &mut data[usize::from(dlc)..] {
            *b = 0;
        }
        CanFrame {
            id,
            extended,
            kind: FrameKind::Data,
            dlc,
            data,
        }
    }

    /// A standard-id data frame with this payload; None beyond 8 bytes.
    pub fn data_frame(id: u16, payload: &[u8]) -> Option<Self> {
        if payload.len() > 8 {
            return None;
        }
        let mut data = [0u8; 8];
        data[..payload.len()].copy_from_slice(payload);
        Some(Self::with_dlc(
            u32::from(id) & 0x7FF,
            false,
            payload.len() as u8,
            data,
        ))
    }

    /// An error frame with these class bits and error detail bytes.
    pub fn error(class: u32, data: [u8; 8]) -> Self {
        CanFrame {
            id: class & error_class::MASK,
            extended: false,
            kind: FrameKind::Error,
            dlc: 8,
            data,
        }
    }

    /// The payload bytes (at most 8).
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.dlc.min(8))]
    }
}
