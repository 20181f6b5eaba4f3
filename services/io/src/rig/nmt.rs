//! NMT: the nodes reset, booted and started before the run, stopped after.

use std::time::{Duration, Instant};

use rig_can::rig::{Node, nmt};
use rig_can::{CanBus, RigMessage};

use super::{CanRig, CanRigError};

/// After the last boot-up, how long the bus must be quiet before the nodes
/// are started.
const BOOT_SETTLE: Duration = Duration::from_millis(50);

impl<B: CanBus> CanRig<B> {
    /// Resets the nodes' communication (so every node announces itself,
    /// whenever it was started), waits for the three boot-up frames, lets
    /// the bus settle, then starts all nodes (NMT operational). Frames from
    /// before the reset, and any others meanwhile, are discarded. What it
    /// sends is counted outside the run, as the bring-up's cycles are.
    pub fn boot(&mut self, timeout: Duration) -> Result<(), CanRigError> {
        self.outside_run = true;
        let booted = self.boot_nodes(timeout);
        self.outside_run = false;
        booted
    }

    fn boot_nodes(&mut self, timeout: Duration) -> Result<(), CanRigError> {
        // What was queued before the reset (an earlier boot-up) says nothing.
        for _ in 0..4096 {
            if self.bus.recv_timeout(Duration::ZERO)?.is_none() {
                break;
            }
        }
        let started = Instant::now();
        let mut booted = [false; 3];
        let mut last_reset: Option<Instant> = None;
        while booted.iter().any(|b| !b) {
            let now = Instant::now();
            if now.duration_since(started) >= timeout {
                let missing: Vec<&str> = Node::ALL
                    .iter()
                    .zip(booted)
                    .filter(|(_, b)| !b)
                    .map(|(n, _)| n.name())
                    .collect();
                return Err(CanRigError::Boot {
                    timeout,
                    missing: missing.join(", "),
                });
            }
            // Asked again every second: a node started later hears it.
            if last_reset.is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1)) {
                let reset = self
                    .map
                    .encode_nmt(nmt::RESET_COMMUNICATION, nmt::ALL_NODES);
                self.send(&reset)?;
                last_reset = Some(now);
            }
            if let Some(frame) = self.bus.recv_timeout(Duration::from_millis(20))?
                && let Ok(RigMessage::NmtState {
                    node,
                    state: nmt::state::BOOT_UP,
                }) = self.map.decode(&frame)
            {
                let i = Node::ALL.iter().position(|n| *n == node).unwrap_or(0);
                if !booted[i] {
                    tracing::info!(node = node.name(), "node booted");
                }
                booted[i] = true;
            }
        }
        // A node that booted on its own just before the reset announces
        // itself twice: let the second boot-up pass before the run.
        let settle = Instant::now() + BOOT_SETTLE;
        loop {
            let wait = settle.saturating_duration_since(Instant::now());
            if wait.is_zero() || self.bus.recv_timeout(wait)?.is_none() {
                break;
            }
        }
        let start = self.map.encode_nmt(nmt::START, nmt::ALL_NODES);
        self.send(&start)?;
        Ok(())
    }

    /// Stops every node (NMT stopped): the end of the run.
    pub fn shutdown(&mut self) -> Result<(), CanRigError> {
        let stop = self.map.encode_nmt(nmt::STOP, nmt::ALL_NODES);
        self.send(&stop)
    }
}
