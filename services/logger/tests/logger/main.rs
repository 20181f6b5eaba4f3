//! `rig-logger` as the launcher runs it: the real binary on real iceoryx2
//! services, fed by this test acting as the other processes.
//!
//! Nothing here asserts wall-clock timing: waits have generous deadlines that
//! only turn a hang into a failure.

mod harness;
mod parts;
mod recording;
