//! Faults a rig meets (issue 13), each reproduced with the real binaries:
//! a full disk and broken log pipes, hangs as well as deaths, a standby
//! controller, the tick owner's and the supervisor's deaths, colliding
//! namespaces, a dead run recovered (`rig recover`), swaps that cannot start, incomplete sets and implausible
//! input. The book's fault table (`docs/src/faults.md`) names the test of each row.

#[path = "../common/mod.rs"]
mod common;
#[allow(dead_code)] // Shared with tests/supervisor; each file uses its part.
#[path = "../supervisor/harness.rs"]
mod harness;

mod disk;
mod disk_sweep;
mod drive;
mod hangs;
mod inputs;
mod lifecycle;
mod namespace;
mod recover;
mod room;
mod sets;
mod short_recording;
mod standby;
mod swap_failures;
