//! The parameters of the linear corner in the paper's symbols, and its static
//! equilibrium in closed form. The matrices and eigenvalues of eqs. (10) and
//! (14) are in `rig_analysis::linear`, which carries the sign convention.

use rig_config::RigConfig;

/// The parameters the linear models need, in the paper's symbols.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearParams {
    pub m_sprung: f64,
    pub m_ap: f64,
    pub m_us: f64,
    pub k_s: f64,
    pub c_s: f64,
    pub k_t: f64,
    pub c_t: f64,
    pub k_pp: f64,
    pub k_pv: f64,
    pub k_iv: f64,
    pub g: f64,
}

impl From<&RigConfig> for LinearParams {
    fn from(c: &RigConfig) -> Self {
        LinearParams {
            m_sprung: c.emulation.sprung_mass_kg,
            m_ap: c.corner.adapter_plate_mass_kg,
            m_us: c.corner.unsprung_mass_kg,
            k_s: c.corner.suspension_stiffness_n_per_m,
            c_s: c.corner.suspension_damping_n_s_per_m,
            k_t: c.corner.tire_stiffness_n_per_m,
            c_t: c.corner.tire_damping_n_s_per_m,
            k_pp: c.drive.kpp,
            k_pv: c.drive.kpv,
            k_iv: c.drive.kiv,
            g: c.physics.gravity_m_per_s2,
        }
    }
}

impl LinearParams {
    /// M_sprung - M_AP, the mass the actuator emulates.
    pub fn m_emulated(&self) -> f64 {
        self.m_sprung - self.m_ap
    }
}

/// The emulated corner's static deflections, closed form: with the whole sprung
/// weight on the suspension and sprung plus unsprung weight on the tire.
/// Returns (Z_SP, Z_US), m.
pub fn static_positions(p: &LinearParams) -> (f64, f64) {
    let z_us = -(p.m_sprung + p.m_us) * p.g / p.k_t;
    let z_sp = z_us - p.m_sprung * p.g / p.k_s;
    (z_sp, z_us)
}
