//! The vertical corner on the rig: actuator drive, adapter plate, suspension,
//! unsprung mass and tire, eqs. (3)-(5) and (11).
//!
//! Signs as in [`crate::linear`]: positions up, zero where the springs are
//! unloaded; F_A is the actuator's force on the plate, positive up. The
//! actuator is mounted above the plate, so holding up less than the plate's
//! load means pushing down, and the load cell between rod and plate reads that
//! as compression: F_LC = -F_A, compression positive.
//!
//! The drive runs its loops at its own rate (`drive.velocity_loop_rate_hz`),
//! sub-stepping each emulation tick: a P position loop (position mode) over a
//! PI velocity loop with conditional-integration anti-windup, a velocity
//! command limit, a force limit and a first-order force lag. Between drive
//! cycles the mechanics are integrated by RK4 with the force held.
//!
//! Suspension geometry (anti-dive): the braking force F_x at the contact
//! patch, reacted through the side-view swing arm (outboard brakes, so the
//! brake torque stays in the upright and the contact-patch force is what the
//! links see), puts F_c = F_x tan(theta) (`corner.anti_dive_tan`) between
//! unsprung mass and plate: up on the plate, down on the wheel. At constant
//! F_x with the emulation holding the load cell, the tire load is unchanged
//! and the plate rises by F_c / K_S (Gillespie, Fundamentals of Vehicle
//! Dynamics, ch. 8). The plant sets F_x once per drive cycle
//! ([`VerticalCorner::set_braking_force`]); it is held over the cycle.

use rig_config::{ReferenceMode, RigConfig};

use crate::linear::{self, LinearParams};

/// End-stop stiffness and damping beyond the usable stroke, N/m and N s/m:
/// stiff enough to stop the plate within millimetres at full speed.
const END_STOP_STIFFNESS_N_PER_M: f64 = 2.0e6;
const END_STOP_DAMPING_N_S_PER_M: f64 = 2.0e4;

/// The mechanical state: plate (= actuator rod = load cell) and unsprung mass.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Mechanics {
    pub plate_position_m: f64,
    pub plate_velocity_m_per_s: f64,
    pub unsprung_position_m: f64,
    pub unsprung_velocity_m_per_s: f64,
}

impl Mechanics {
    fn axpy(self, k: f64, d: Mechanics) -> Mechanics {
        Mechanics {
            plate_position_m: self.plate_position_m + k * d.plate_position_m,
            plate_velocity_m_per_s: self.plate_velocity_m_per_s + k * d.plate_velocity_m_per_s,
            unsprung_position_m: self.unsprung_position_m + k * d.unsprung_position_m,
            unsprung_velocity_m_per_s: self.unsprung_velocity_m_per_s
                + k * d.unsprung_velocity_m_per_s,
        }
    }
}

/// What the corner's sensors read.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VerticalSensors {
    /// Load cell, compression positive, N.
    pub load_cell_force_n: f64,
    pub actuator_position_m: f64,
    pub actuator_velocity_m_per_s: f64,
    /// Tire contact force on the road (drum), N; 0 when the tire lifts off.
    pub tire_normal_force_n: f64,
    /// The plate is beyond the usable stroke, on the end stops.
    pub on_end_stop: bool,
    /// The drive is limiting its force.
    pub force_saturated: bool,
}

#[derive(Debug, Clone)]
struct Params {
    m_ap: f64,
    m_us: f64,
    k_s: f64,
    c_s: f64,
    k_t: f64,
    c_t: f64,
    g: f64,
    k_pp: f64,
    k_pv: f64,
    k_iv: f64,
    force_limit_n: f64,
    velocity_limit_m_per_s: f64,
    stroke_centre_m: f64,
    stroke_limit_m: f64,
    /// tan(theta) of the side-view swing arm: F_c = F_x tan(theta).
    anti_dive_tan: f64,
    substeps: usize,
    substep_s: f64,
    /// Per-substep blend of the force lag, 1 - exp(-dt / tau).
    force_lag_blend: f64,
}

/// The vertical corner with its drive.
#[derive(Debug, Clone)]
pub struct VerticalCorner {
    p: Params,
    mech: Mechanics,
    /// The velocity loop's integral of its error, m (F = K_PV e + K_IV q).
    velocity_integral_m: f64,
    actuator_force_n: f64,
    drive_enabled: bool,
    force_saturated: bool,
    /// F_c, the anti-dive force between unsprung mass and plate, N (up on
    /// the plate): exactly 0.0 when `anti_dive_tan` is 0.
    coupling_force_n: f64,
}

impl VerticalCorner {
    /// This corner's state with `config`'s parameters (a session's next
    /// run on the simulated plant, configured as its scenario says).
    pub fn with_parameters_of(&self, config: &RigConfig) -> Self {
        VerticalCorner {
            p: Self::at_equilibrium(config).p,
            ..self.clone()
        }
    }

    /// The corner at the emulated sprung mass's static equilibrium, with the
    /// drive holding it there.
    pub fn at_equilibrium(config: &RigConfig) -> Self {
        let lp = LinearParams::from(config);
        let (z_sp, z_us) = linear::static_positions(&lp);
        let d = &config.drive;
        let period_s = config.sample_period_s();
        let substeps = ((d.velocity_loop_rate_hz * period_s).round() as usize).max(1);
        let substep_s = period_s / substeps as f64;
        let force_lag_blend = if d.force_lag_s > 0.0 {
            1.0 - (-substep_s / d.force_lag_s).exp()
        } else {
            1.0
        };
        // At rest the drive holds -(M_sprung - M_AP) g through its integral.
        let hold_force_n = -lp.m_emulated() * lp.g;
        VerticalCorner {
            p: Params {
                m_ap: lp.m_ap,
                m_us: lp.m_us,
                k_s: lp.k_s,
                c_s: lp.c_s,
                k_t: lp.k_t,
                c_t: lp.c_t,
                g: lp.g,
                k_pp: lp.k_pp,
                k_pv: lp.k_pv,
                k_iv: lp.k_iv,
                force_limit_n: d.force_limit_n,
                velocity_limit_m_per_s: d.velocity_limit_m_per_s,
                stroke_centre_m: z_sp,
                stroke_limit_m: d.stroke_limit_m,
                anti_dive_tan: config.corner.anti_dive_tan,
                substeps,
                substep_s,
                force_lag_blend,
            },
            mech: Mechanics {
                plate_position_m: z_sp,
                plate_velocity_m_per_s: 0.0,
                unsprung_position_m: z_us,
                unsprung_velocity_m_per_s: 0.0,
            },
            velocity_integral_m: hold_force_n / lp.k_iv,
            actuator_force_n: hold_force_n,
            drive_enabled: true,
            force_saturated: false,
            coupling_force_n: 0.0,
        }
    }

    pub fn mechanics(&self) -> Mechanics {
        self.mech
    }

    /// Moves the plate (and the emulated mass's start) off equilibrium, as the
    /// paper's operator did before switching position mode on (Fig. 8).
    pub fn offset_plate(&mut self, offset_m: f64) {
        self.mech.plate_position_m += offset_m;
    }

    /// Sets the mechanical state directly (tests).
    pub fn set_mechanics(&mut self, mech: Mechanics) {
        self.mech = mech;
    }

    /// The static equilibrium of the plate, the centre of the usable stroke, m.
    pub fn stroke_centre_m(&self) -> f64 {
        self.p.stroke_centre_m
    }

    /// Disconnects the drive: no actuator force at all (tests, energy checks).
    pub fn disconnect_drive(&mut self) {
        self.drive_enabled = false;
        self.actuator_force_n = 0.0;
    }

    pub fn sensors(&self) -> VerticalSensors {
        VerticalSensors {
            load_cell_force_n: -self.actuator_force_n,
            actuator_position_m: self.mech.plate_position_m,
            actuator_velocity_m_per_s: self.mech.plate_velocity_m_per_s,
            tire_normal_force_n: self.tire_force_n(&self.mech),
            on_end_stop: self.end_stop_force_n(&self.mech) != 0.0,
            force_saturated: self.force_saturated,
        }
    }

    /// Total mechanical energy (kinetic, springs, gravity), J; for checks.
    pub fn energy_j(&self) -> f64 {
        let p = &self.p;
        let m = &self.mech;
        let deflection = m.plate_position_m - m.unsprung_position_m;
        0.5 * p.m_ap * m.plate_velocity_m_per_s.powi(2)
            + 0.5 * p.m_us * m.unsprung_velocity_m_per_s.powi(2)
            + 0.5 * p.k_s * deflection.powi(2)
            + 0.5 * p.k_t * m.unsprung_position_m.min(0.0).powi(2)
            + p.g * (p.m_ap * m.plate_position_m + p.m_us * m.unsprung_position_m)
    }

    /// One emulation tick with the drive tracking `reference` (m/s in
    /// velocity mode, m in position mode), held for the whole tick.
    pub fn step(&mut self, mode: ReferenceMode, reference: f64) {
        for _ in 0..self.p.substeps {
            self.substep(mode, reference);
        }
    }

    /// Drive cycles per emulation tick.
    pub fn substeps(&self) -> usize {
        self.p.substeps
    }

    /// One drive cycle: the drive's loops, then the mechanics over one cycle.
    pub fn substep(&mut self, mode: ReferenceMode, reference: f64) {
        if self.drive_enabled {
            self.drive_cycle(mode, reference);
        }
        self.integrate_mechanics();
    }

    /// The tire's longitudinal force at the contact patch, N (positive when
    /// braking), held until the next call: the anti-dive force F_x tan(theta)
    /// it makes acts up on the plate and down on the wheel. With
    /// `anti_dive_tan` = 0 the term is absent, not a multiplied zero, so a
    /// non-finite F_x cannot enter and the corner is bit for bit the one
    /// without the coupling.
    pub fn set_braking_force(&mut self, braking_force_n: f64) {
        self.coupling_force_n = if self.p.anti_dive_tan == 0.0 {
            0.0
        } else {
            self.p.anti_dive_tan * braking_force_n
        };
    }

    /// F_c, the anti-dive force on the plate now, N (up positive).
    pub fn anti_dive_force_n(&self) -> f64 {
        self.coupling_force_n
    }

    /// The tire's contact force on the drum now, N.
    pub fn tire_normal_force_n(&self) -> f64 {
        self.tire_force_n(&self.mech)
    }

    fn drive_cycle(&mut self, mode: ReferenceMode, reference: f64) {
        let p = &self.p;
        let vmax = p.velocity_limit_m_per_s;
        let velocity_command = match mode {
            ReferenceMode::Velocity => reference,
            ReferenceMode::Position => p.k_pp * (reference - self.mech.plate_position_m),
        }
        .clamp(-vmax, vmax);
        let error = velocity_command - self.mech.plate_velocity_m_per_s;
        let integral = self.velocity_integral_m + error * p.substep_s;
        let unlimited = p.k_pv * error + p.k_iv * integral;
        let command = unlimited.clamp(-p.force_limit_n, p.force_limit_n);
        self.force_saturated = command != unlimited;
        // Conditional integration: do not wind up against the limit.
        if !self.force_saturated || (unlimited > 0.0) != (error > 0.0) {
            self.velocity_integral_m = integral;
        }
        self.actuator_force_n += p.force_lag_blend * (command - self.actuator_force_n);
    }

    fn tire_force_n(&self, m: &Mechanics) -> f64 {
        // Unilateral contact: the tire pushes, it never pulls.
        (-self.p.k_t * m.unsprung_position_m - self.p.c_t * m.unsprung_velocity_m_per_s).max(0.0)
    }

    fn end_stop_force_n(&self, m: &Mechanics) -> f64 {
        let excursion = m.plate_position_m - self.p.stroke_centre_m;
        let beyond = excursion.abs() - self.p.stroke_limit_m;
        if beyond <= 0.0 {
            return 0.0;
        }
        -excursion.signum()
            * (END_STOP_STIFFNESS_N_PER_M * beyond
                + END_STOP_DAMPING_N_S_PER_M * m.plate_velocity_m_per_s * excursion.signum())
            .max(0.0)
    }

    fn derivative(&self, m: &Mechanics) -> Mechanics {
        let p = &self.p;
        let suspension_n = p.k_s * (m.plate_position_m - m.unsprung_position_m)
            + p.c_s * (m.plate_velocity_m_per_s - m.unsprung_velocity_m_per_s);
        // The coupling is added last, so with it 0.0 every force is the same
        // number (at most a zero's sign flips, which `/ m - g` erases).
        let plate_n =
            self.actuator_force_n - suspension_n + self.end_stop_force_n(m) + self.coupling_force_n;
        let unsprung_n = suspension_n + self.tire_force_n(m) - self.coupling_force_n;
        Mechanics {
            plate_position_m: m.plate_velocity_m_per_s,
            plate_velocity_m_per_s: plate_n / p.m_ap - p.g,
            unsprung_position_m: m.unsprung_velocity_m_per_s,
            unsprung_velocity_m_per_s: unsprung_n / p.m_us - p.g,
        }
    }

    fn integrate_mechanics(&mut self) {
        let h = self.p.substep_s;
        let x = self.mech;
        let k1 = self.derivative(&x);
        let k2 = self.derivative(&x.axpy(0.5 * h, k1));
        let k3 = self.derivative(&x.axpy(0.5 * h, k2));
        let k4 = self.derivative(&x.axpy(h, k3));
        self.mech = x
            .axpy(h / 6.0, k1)
            .axpy(h / 3.0, k2)
            .axpy(h / 3.0, k3)
            .axpy(h / 6.0, k4);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> RigConfig {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/rig.toml");
        RigConfig::load(path, &[]).expect("shipped config")
    }

    #[test]
    fn corner_at_equilibrium_stays_there_with_the_drive_holding_the_emulated_weight() {
        let config = config();
        let mut corner = VerticalCorner::at_equilibrium(&config);
        let start = corner.mechanics();
        for _ in 0..2000 {
            corner.step(ReferenceMode::Velocity, 0.0);
        }
        let end = corner.mechanics();
        // 1 um over 2 s: equilibrium to rounding.
        assert!((end.plate_position_m - start.plate_position_m).abs() < 1e-6);
        let expected_n = config.emulated_mass_kg() * config.physics.gravity_m_per_s2;
        let sensors = corner.sensors();
        assert!(
            (sensors.load_cell_force_n - expected_n).abs() < 1e-6,
            "load cell {}",
            sensors.load_cell_force_n
        );
        let static_load_n = (config.emulation.sprung_mass_kg + config.corner.unsprung_mass_kg)
            * config.physics.gravity_m_per_s2;
        assert!((sensors.tire_normal_force_n - static_load_n).abs() < 1e-6);
    }

    /// A braking-force trace like an ABS stop's, with the non-finite values
    /// a broken tire model could hand over.
    const BRAKING_TRACE_N: [f64; 6] = [0.0, 1500.0, 2200.0, f64::NAN, f64::INFINITY, -300.0];

    fn drive_with_braking_force(corner: &mut VerticalCorner, feed: bool) -> Vec<(Mechanics, u64)> {
        (0..600)
            .map(|i| {
                if feed {
                    corner.set_braking_force(BRAKING_TRACE_N[(i / 100) % BRAKING_TRACE_N.len()]);
                }
                corner.substep(ReferenceMode::Velocity, 1e-3 * ((i % 7) as f64 - 3.0));
                (
                    corner.mechanics(),
                    corner.sensors().load_cell_force_n.to_bits(),
                )
            })
            .collect()
    }

    #[test]
    fn with_anti_dive_at_zero_no_braking_force_enters_the_corner_bit_for_bit_not_even_nan() {
        let mut config = config();
        config.corner.anti_dive_tan = 0.0;
        let fed = drive_with_braking_force(&mut VerticalCorner::at_equilibrium(&config), true);
        let unfed = drive_with_braking_force(&mut VerticalCorner::at_equilibrium(&config), false);
        // Debug prints each f64 exactly; `==` would call NaN unequal to itself.
        assert_eq!(format!("{fed:?}"), format!("{unfed:?}"));
        assert!(fed.iter().all(|(m, _)| m.plate_position_m.is_finite()));

        // The same trace with the shipped coupling does move the corner (and
        // the NaN reaches the state, where the watchdog sees it).
        config.corner.anti_dive_tan = 0.0873;
        let coupled = drive_with_braking_force(&mut VerticalCorner::at_equilibrium(&config), true);
        assert_ne!(coupled[150].0, unfed[150].0);
        assert!(coupled[350].0.plate_position_m.is_nan());
    }

    #[test]
    fn a_constant_anti_dive_force_lifts_the_plate_by_it_over_k_s_and_leaves_the_wheel() {
        // Drive disconnected, so the plate's own weight settles on the spring:
        // the closed form is then F_c / K_S for the plate and 0 for the wheel
        // (the tire carries the same total weight, F_c is internal).
        let mut config = config();
        config.corner.suspension_damping_n_s_per_m = 1200.0;
        config.corner.tire_damping_n_s_per_m = 100.0;
        config.corner.anti_dive_tan = 0.0873;
        let settle = |braking_force_n: f64| {
            let mut corner = VerticalCorner::at_equilibrium(&config);
            corner.disconnect_drive();
            corner.set_braking_force(braking_force_n);
            for _ in 0..20_000 {
                corner.step(ReferenceMode::Velocity, 0.0);
            }
            corner.mechanics()
        };
        let (free, braked) = (settle(0.0), settle(2000.0));
        let coupling_n = 0.0873 * 2000.0;
        let expected_m = coupling_n / config.corner.suspension_stiffness_n_per_m;
        let lift_m = braked.plate_position_m - free.plate_position_m;
        assert!(
            (lift_m - expected_m).abs() <= 1e-3 * expected_m,
            "plate rose {lift_m} m, F_c / K_S = {expected_m} m"
        );
        let wheel_m = braked.unsprung_position_m - free.unsprung_position_m;
        assert!(
            wheel_m.abs() <= 1e-3 * expected_m,
            "wheel moved {wheel_m} m"
        );
    }

    #[test]
    fn free_vertical_model_keeps_its_energy_within_0_1_percent_over_10_s() {
        let mut config = config();
        config.corner.suspension_damping_n_s_per_m = 0.0;
        config.corner.tire_damping_n_s_per_m = 0.0;
        let mut corner = VerticalCorner::at_equilibrium(&config);
        corner.disconnect_drive();
        // Without the drive the 90 kg plate alone rests higher than the 150 kg
        // emulated mass did, so from there it oscillates (~4 cm, tire loaded).
        // The energy that must be kept is the oscillation's: total energy above
        // the free system's own equilibrium.
        let g = config.physics.gravity_m_per_s2;
        let (m_ap, m_us) = (
            config.corner.adapter_plate_mass_kg,
            config.corner.unsprung_mass_kg,
        );
        let z_us = -(m_ap + m_us) * g / config.corner.tire_stiffness_n_per_m;
        let mut at_rest = corner.clone();
        at_rest.set_mechanics(Mechanics {
            plate_position_m: z_us - m_ap * g / config.corner.suspension_stiffness_n_per_m,
            plate_velocity_m_per_s: 0.0,
            unsprung_position_m: z_us,
            unsprung_velocity_m_per_s: 0.0,
        });
        let e0 = corner.energy_j();
        let oscillation_j = e0 - at_rest.energy_j();
        assert!(
            oscillation_j > 10.0,
            "a real oscillation: {oscillation_j} J"
        );
        let mut worst = 0.0f64;
        for _ in 0..10_000 {
            corner.step(ReferenceMode::Velocity, 0.0);
            worst = worst.max((corner.energy_j() - e0).abs() / oscillation_j);
            assert!(
                corner.sensors().tire_normal_force_n > 0.0,
                "tire stays on the drum"
            );
        }
        assert!(worst < 1e-3, "oscillation energy drift {worst}");
    }
}
