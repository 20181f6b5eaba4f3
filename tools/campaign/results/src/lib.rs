//! A campaign's results, apart from the running of it: what the runs gave
//! ([`results`]), their comparison with a baseline ([`baseline`]) and the
//! files they are kept in ([`mod@file`]).
//!
//! A crate of its own so that the two binaries that use them, `rig` (which
//! makes them: `rig-campaign`) and `rig-plot` (which draws the report from
//! `results.json`), share the types without `rig-plot` linking what runs a
//! campaign (the supervisor's binary lookup, and through it the process
//! plumbing).

pub mod baseline;
pub mod file;
pub mod results;
