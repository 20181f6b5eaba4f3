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
//!
//! By concern: `canopen` (the SYNC counter, NMT, the CiA 402 words and node
//! ids), `messages` (the typed frames), `fault` (bad frames, counted by
//! kind), and the map: `map` (lookup and checks), `decode`, `encode`.

mod canopen;
mod decode;
mod encode;
mod fault;
mod map;
mod messages;

pub use canopen::{
    DriveState, Node, SYNC_COUNTER_OVERFLOW, controlword, describe_statusword, drive_mode, nmt,
    statusword, sync_counter,
};
pub use fault::{BusFault, BusFaultCounts, BusFaultKind};
pub use map::{RigCanMap, names};
pub use messages::{
    DaqDistance, DaqDrumBrake, DaqForceWheel, DriveCommand, DrivePosition, DriveVelocity, Encoded,
    RigMessage, ValveCommand,
};

#[cfg(test)]
mod tests;
