//! The peer in the I/O side's own thread: [`InlinePeerBus`].

use std::time::Duration;

use rig_can::{BusError, CanBus, CanFrame, MemoryBus};

use crate::CanPeer;

/// The I/O side's end of an in-memory bus whose peer runs in the same
/// thread: a receive that finds nothing lets the peer handle everything the
/// I/O side sent, and when the peer has nothing more to say the window is
/// over at once. No wall clock, no thread: the cycle is deterministic and
/// a lost frame costs nothing.
pub struct InlinePeerBus {
    io: MemoryBus,
    peer_end: MemoryBus,
    pub peer: CanPeer,
}

impl InlinePeerBus {
    /// A booted peer on a fresh in-memory bus.
    pub fn new(mut peer: CanPeer) -> Result<Self, BusError> {
        let (io, mut peer_end) = MemoryBus::pair();
        peer.boot(&mut peer_end)?;
        Ok(InlinePeerBus { io, peer_end, peer })
    }

    /// The I/O side's end (its fault plan drops or mangles what the I/O sends).
    pub fn io_end(&mut self) -> &mut MemoryBus {
        &mut self.io
    }

    /// The peer's end (its fault plan acts on what the peer sends).
    pub fn peer_end(&mut self) -> &mut MemoryBus {
        &mut self.peer_end
    }

    /// Lets the peer handle everything sent to it so far (its answers wait
    /// for the I/O side's next receive).
    pub fn settle(&mut self) -> Result<usize, BusError> {
        self.peer.service(&mut self.peer_end)
    }
}

impl CanBus for InlinePeerBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.io.send(frame)
    }

    fn recv_timeout(&mut self, _timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        if let Some(f) = self.io.recv_timeout(Duration::ZERO)? {
            return Ok(Some(f));
        }
        self.peer.service(&mut self.peer_end)?;
        self.io.recv_timeout(Duration::ZERO)
    }
}
