//! What deaths and hangs have led to ([`Health`]): the deaths, the safe
//! stop and its cause, the hang watch. Detection and policy are the
//! supervisor's, in `deaths.rs` and `hangs.rs`.

use std::time::Instant;

use super::deaths::DeathRecord;
use super::hangs::HangWatch;

/// What deaths and hangs have led to: the deaths of the run, the critical
/// process whose death or hang stopped the set and why, and the hang watch.
pub(super) struct Health {
    pub deaths: Vec<DeathRecord>,
    /// The critical process whose death stopped the run.
    pub safe_stop: Option<String>,
    /// Why: `died` or `hung`.
    pub safe_stop_cause: Option<String>,
    pub hangs: HangWatch,
    pub last_dead_node_scan: Instant,
}

impl Health {
    pub fn new() -> Self {
        Health {
            deaths: Vec::new(),
            safe_stop: None,
            safe_stop_cause: None,
            hangs: HangWatch::default(),
            last_dead_node_scan: Instant::now(),
        }
    }

    /// A run begins: its deaths and hang watch fresh (a safe stop stays:
    /// the set is stopping).
    pub fn start_run(&mut self) {
        self.deaths.clear();
        self.hangs = HangWatch::default();
    }
}
