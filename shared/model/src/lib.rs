//! The pure models of the rig: the plant (vertical corner, tire, wheel and
//! drum, brake hydraulics), the braking controllers, the emulation law, and
//! the per-process cores that compose them. No I/O, no clock, no iceoryx2:
//! the same code runs in process (`rig_analysis::sim`) and in the processes.

pub mod control;
pub mod cores;
pub mod emulation;
pub mod linear;
pub mod plant;
pub mod record;
