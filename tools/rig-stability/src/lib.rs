//! Stability analysis of the emulated rig, the library behind `rig-stability`.

pub mod cli;
pub mod locus;
pub mod plot;
