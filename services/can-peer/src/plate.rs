//! The plate before the run: above the corner, off contact, until the
//! approach brings it down onto the suspension ([`PlateApproach`]); from the
//! run's first SYNC on, the plant model ([`rig_model::cores::PlantCore`])
//! has it.
//!
//! Off contact the load cell (between the drive's rod and the plate)
//! carries the plate's weight, -M_AP g (tension; compression is positive),
//! plus its own zero offset. In contact the corner (suspension and tire in
//! series, K_S K_T / (K_S + K_T)) pushes back in proportion to the
//! compression. The contact position is chosen so that the compression
//! reaches the plant's own starting state exactly where the plant starts:
//! at the plant's initial plate position the load cell reads the plant's
//! initial force, (M_sprung - M_AP) g. So the approach ends where the run
//! begins, and the plant takes over without a jump beyond the last
//! approach step.

use rig_can::rig::{DriveCommand, drive_mode};
use rig_config::RigConfig;
use rig_msgs::SensorFrame;

/// How the simulated plate starts (the peer's options).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct PlateSetup {
    /// The load cell's zero offset the DAQ reports on top of the force, N
    /// (kept in whole ADC counts); the I/O process tares it away.
    #[arg(long, default_value_t = 12.345)]
    pub load_cell_offset_n: f64,
    /// How far above the contact position the plate starts, m.
    #[arg(long, default_value_t = 0.02)]
    pub plate_clearance_m: f64,
}

impl Default for PlateSetup {
    fn default() -> Self {
        PlateSetup {
            load_cell_offset_n: 12.345,
            plate_clearance_m: 0.02,
        }
    }
}

/// The plate and load cell before the run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlateApproach {
    pub position_m: f64,
    pub velocity_m_per_s: f64,
    /// Where the plate first touches the corner, m.
    pub contact_position_m: f64,
    /// Suspension and tire in series, N/m.
    corner_stiffness_n_per_m: f64,
    plate_weight_n: f64,
    period_s: f64,
    velocity_limit_m_per_s: f64,
}

impl PlateApproach {
    /// The plate `setup.plate_clearance_m` above the contact position that
    /// ends the approach at the plant's first frame `start`.
    pub fn new(config: &RigConfig, start: &SensorFrame, setup: &PlateSetup) -> Self {
        let c = &config.corner;
        let k = c.suspension_stiffness_n_per_m * c.tire_stiffness_n_per_m
            / (c.suspension_stiffness_n_per_m + c.tire_stiffness_n_per_m);
        let plate_weight_n = c.adapter_plate_mass_kg * config.physics.gravity_m_per_s2;
        // At the plant's start the corner carries the rod's force plus
        // the plate's weight.
        let contact_position_m =
            start.actuator_position_m + (start.load_cell_force_n + plate_weight_n) / k;
        PlateApproach {
            position_m: contact_position_m + setup.plate_clearance_m.max(0.0),
            velocity_m_per_s: 0.0,
            contact_position_m,
            corner_stiffness_n_per_m: k,
            plate_weight_n,
            period_s: config.sample_period_s(),
            velocity_limit_m_per_s: config.drive.velocity_limit_m_per_s,
        }
    }

    /// The true force on the load cell, N (compression positive).
    pub fn load_cell_force_n(&self) -> f64 {
        let compression_m = (self.contact_position_m - self.position_m).max(0.0);
        -self.plate_weight_n + self.corner_stiffness_n_per_m * compression_m
    }

    /// One SYNC: an operating drive follows the command (position mode:
    /// the target, within its velocity limit; velocity mode: the target
    /// velocity); otherwise the plate is held, at rest.
    pub fn step(&mut self, command: Option<&DriveCommand>, operating: bool) {
        let before = self.position_m;
        let max_step_m = self.velocity_limit_m_per_s * self.period_s;
        match command {
            Some(c) if operating && c.mode == drive_mode::CYCLIC_SYNC_POSITION => {
                self.position_m += (c.target - before).clamp(-max_step_m, max_step_m);
            }
            Some(c) if operating && c.mode == drive_mode::CYCLIC_SYNC_VELOCITY => {
                self.position_m += (c.target * self.period_s).clamp(-max_step_m, max_step_m);
            }
            _ => {}
        }
        self.velocity_m_per_s = (self.position_m - before) / self.period_s;
    }
}
