//! Plant models of the simulated rig. Each is a small type whose `step` does
//! not allocate; parameters come from the validated [`rig_config::RigConfig`].

pub mod brake;
pub mod longitudinal;
pub mod tire;
pub mod vertical;
