//! What the observers share: the logger, the live view and the gateway
//! each read every topic of a run and never make anyone wait. This crate
//! is the part they do alike; each service keeps only its policy (what it
//! keeps of a message, and where it sends it).
//!
//! - [`topic::TopicObserver`]: one topic's receiver (polled, no listener;
//!   iceoryx2's safe overflow drops the oldest of a full queue, never
//!   holding up the publisher), drained whole, with the session's idle
//!   messages left out, the losses counted and the thinning applied;
//! - [`decimate::Decimator`]: every n-th tick on the grid of its multiples;
//! - [`loss`]: the one lost-sample rule, [`loss::Losses`];
//! - [`beats::ObserverBeats`]: READY until the run's first frame, RUNNING
//!   with the newest tick every [`rig_node::session::IDLE_BEAT_PERIOD`],
//!   DONE or FAILED at the end;
//! - [`cpu_seconds`]: the process's CPU time, for its closing log line.

pub mod beats;
pub mod decimate;
pub mod loss;
pub mod topic;

pub use beats::ObserverBeats;
pub use decimate::Decimator;
pub use loss::{Losses, Sequences};
pub use topic::{Observed, TopicObserver};

/// CPU time of this process so far, every thread (a server's or zenoh's
/// too), from `/proc/self/task/*/schedstat` (ns on the CPU), if the kernel
/// has it.
pub fn cpu_seconds() -> Option<f64> {
    let mut ns = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let text = std::fs::read_to_string(task.path().join("schedstat")).ok()?;
        ns += text.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(ns as f64 * 1e-9)
}
