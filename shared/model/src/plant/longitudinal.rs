//! The longitudinal corner: the drum (the road, carrying the emulated vehicle
//! inertia) and the braked wheel, coupled by the tire's longitudinal force.
//!
//! Slip is a relaxation state, sigma ds/dt + |V| s = V - omega r (rig-notes
//! section 4): it never divides by V, and it is frozen below
//! `wheel.slip_freeze_speed_m_per_s`, where the equation loses meaning. The
//! stiff slip/wheel dynamics are integrated semi-implicitly (the |V| s term
//! implicitly) at the drive's sub-step rate. The wheel only rolls forward; a
//! brake torque larger than the tire's torque holds it locked.

use crate::plant::tire::FrictionCurve;
use rig_config::RigConfig;

/// How the dynamometer drives the drum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DrumMode {
    /// Emulates the programmed vehicle mass: m dV/dt = -F_x.
    Inertia,
    /// Speed control at the present speed, whatever the tire does.
    HoldSpeed,
    /// A programmed deceleration, m/s^2 (positive slows the drum).
    ConstantDecel(f64),
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LongitudinalSensors {
    /// Drum surface speed = vehicle speed, m/s.
    pub drum_speed_m_per_s: f64,
    /// Distance the drum surface has travelled, m.
    pub drum_distance_m: f64,
    pub wheel_speed_rad_per_s: f64,
    /// The tire's relaxed slip state.
    pub slip: f64,
    /// Tire braking force on the road, N (positive when braking).
    pub tire_force_n: f64,
    pub wheel_locked: bool,
}

#[derive(Debug, Clone)]
pub struct Longitudinal {
    curve: FrictionCurve,
    inertia_kg_m2: f64,
    radius_m: f64,
    relaxation_length_m: f64,
    freeze_speed_m_per_s: f64,
    low_speed_damping_s_per_m: f64,
    low_speed_m_per_s: f64,
    drum_mass_kg: f64,
    mode: DrumMode,
    drum_speed_m_per_s: f64,
    drum_distance_m: f64,
    wheel_speed_rad_per_s: f64,
    slip: f64,
    tire_force_n: f64,
}

impl Longitudinal {
    /// Drum and wheel rolling freely at `speed_m_per_s`.
    pub fn rolling(config: &RigConfig, speed_m_per_s: f64) -> Self {
        let w = &config.wheel;
        Longitudinal {
            curve: FrictionCurve::from_config(config),
            inertia_kg_m2: w.inertia_kg_m2,
            radius_m: w.rolling_radius_m,
            relaxation_length_m: w.relaxation_length_m,
            freeze_speed_m_per_s: w.slip_freeze_speed_m_per_s,
            low_speed_damping_s_per_m: w.low_speed_damping_s_per_m,
            low_speed_m_per_s: w.low_speed_damping_below_m_per_s,
            drum_mass_kg: config.drum_mass_kg(),
            mode: DrumMode::Inertia,
            drum_speed_m_per_s: speed_m_per_s,
            drum_distance_m: 0.0,
            wheel_speed_rad_per_s: speed_m_per_s / w.rolling_radius_m,
            slip: 0.0,
            tire_force_n: 0.0,
        }
    }

    pub fn curve(&self) -> &FrictionCurve {
        &self.curve
    }

    pub fn drum_mass_kg(&self) -> f64 {
        self.drum_mass_kg
    }

    pub fn set_mode(&mut self, mode: DrumMode) {
        self.mode = mode;
    }

    pub fn sensors(&self) -> LongitudinalSensors {
        LongitudinalSensors {
            drum_speed_m_per_s: self.drum_speed_m_per_s,
            drum_distance_m: self.drum_distance_m,
            wheel_speed_rad_per_s: self.wheel_speed_rad_per_s,
            slip: self.slip,
            tire_force_n: self.tire_force_n,
            wheel_locked: self.wheel_speed_rad_per_s == 0.0 && self.drum_speed_m_per_s > 0.0,
        }
    }

    /// Advances by `dt_s` with brake torque magnitude `brake_torque_n_m` and
    /// tire normal load `normal_force_n`.
    pub fn step(&mut self, dt_s: f64, brake_torque_n_m: f64, normal_force_n: f64) {
        let v = self.drum_speed_m_per_s;
        let r = self.radius_m;
        if v > self.freeze_speed_m_per_s {
            let rate = dt_s / self.relaxation_length_m;
            self.slip =
                (self.slip + rate * (v - self.wheel_speed_rad_per_s * r)) / (1.0 + rate * v.abs());
        }
        // Low-speed damping (Pacejka, Tire and Vehicle Dynamics, transient
        // slip): where V/sigma no longer damps the wheel-tire mode, the slip
        // that makes the force leads by the slip velocity, faded out by V_low.
        let slip_velocity = v - self.wheel_speed_rad_per_s * r;
        let fade = if v < self.low_speed_m_per_s {
            0.5 * (1.0 + (std::f64::consts::PI * v / self.low_speed_m_per_s).cos())
        } else {
            0.0
        };
        let force_slip = self.slip + self.low_speed_damping_s_per_m * fade * slip_velocity;
        self.tire_force_n = self.curve.mu(force_slip) * normal_force_n.max(0.0);

        // The wheel: J omega' = F_x r - T_b. Braking friction at the contact
        // patch spins the wheel up, the brake slows it; at rest the brake holds
        // it as long as it can (omega never goes negative).
        let tire_torque_n_m = self.tire_force_n * r;
        self.wheel_speed_rad_per_s = (self.wheel_speed_rad_per_s
            + dt_s * (tire_torque_n_m - brake_torque_n_m) / self.inertia_kg_m2)
            .max(0.0);

        let decel = match self.mode {
            DrumMode::Inertia => self.tire_force_n / self.drum_mass_kg,
            DrumMode::HoldSpeed => 0.0,
            DrumMode::ConstantDecel(a) => a,
        };
        self.drum_speed_m_per_s = (v - decel * dt_s).max(0.0);
        self.drum_distance_m += 0.5 * (v + self.drum_speed_m_per_s) * dt_s;
    }
}
