//! `rig`: the supervisor behind `rig test` and the operator's `rig ctl`.
//!
//! - [`atomic`]: files written whole or not at all (temporary name, fsync, rename).
//! - [`lifecycle`]: the steps every run goes through, named once.
//! - [`rig_test`]: `rig test`, a session of one run, and collecting a run.
//! - [`set`]: the process set file.
//! - [`preflight`]: the stability preflight every set start needs.
//! - [`room`]: the disk room a run needs before it starts.
//! - [`binaries`]: where each service's binary is found.
//! - [`supervisor`]: starting, watching, restarting and hot-swapping the set.
//! - [`ctl`]: the control socket and `rig ctl`.
//! - [`doctor`]: `rig doctor`, the host check before a rig session.
//! - [`notify`]: systemd's readiness notification for `rig up`.
//! - [`report`]: the short summary a person reads after a run.
//! - [`live`]: the one-line live status of a realtime run.
//! - [`session`]: `rig up`, a session of runs.
//! - [`run_record`]: `OUT/run.lock`, the record a dead run is recovered from.
//! - [`recover`]: `rig recover OUT`, a dead run's recording and summary.

pub mod atomic;
pub mod binaries;
pub mod ctl;
pub mod doctor;
pub mod lifecycle;
pub mod live;
pub mod notify;
pub mod preflight;
pub mod recover;
pub mod report;
pub mod reserve;
pub mod rig_test;
pub mod room;
pub mod run_record;
pub mod session;
pub mod set;
pub mod supervisor;

pub use rig_test::{
    SafetyTrip, TestArgs, TestRequest, TestSummary, ctl_socket_for, is_bad_input, run_test,
};
