//! Two ABS controllers: a rule-based wheel-deceleration / slip threshold state
//! machine in the style of the Bosch handbook, and a PI slip regulator.
//!
//! Both derive everything from the measurements of the present and previous
//! tick, so after `reset` they take over in the middle of a stop from the
//! measured state alone: no phase is assumed that the signals do not show.

use crate::control::{BrakeMeasurement, OpenValves, WheelController, measured_slip};
use rig_config::{Abs, RigConfig};
use rig_msgs::ControllerKind;
use rig_msgs::ValveState;

/// Wheel circumferential acceleration and slip from measured speeds.
#[derive(Debug, Clone)]
pub struct WheelSignals {
    radius_m: f64,
    filter_s: f64,
    previous_speed_m_per_s: Option<f64>,
    accel_m_per_s2: f64,
}

impl WheelSignals {
    pub fn new(radius_m: f64, filter_s: f64) -> Self {
        WheelSignals {
            radius_m,
            filter_s,
            previous_speed_m_per_s: None,
            accel_m_per_s2: 0.0,
        }
    }

    pub fn reset(&mut self) {
        self.previous_speed_m_per_s = None;
        self.accel_m_per_s2 = 0.0;
    }

    /// Updates with this tick's measurement; returns (acceleration m/s^2, slip).
    pub fn update(&mut self, m: &BrakeMeasurement) -> (f64, f64) {
        let speed = m.wheel_speed_rad_per_s * self.radius_m;
        if let Some(previous) = self.previous_speed_m_per_s {
            let raw = (speed - previous) / m.period_s;
            let blend = if self.filter_s > 0.0 {
                1.0 - (-m.period_s / self.filter_s).exp()
            } else {
                1.0
            };
            self.accel_m_per_s2 += blend * (raw - self.accel_m_per_s2);
        }
        self.previous_speed_m_per_s = Some(speed);
        let slip = measured_slip(m.drum_speed_m_per_s, m.wheel_speed_rad_per_s, self.radius_m);
        (self.accel_m_per_s2, slip)
    }
}

/// Phases of the rule-based cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RulePhase {
    /// Initial full build.
    Apply,
    /// Wheel decelerating past -a: hold and watch slip.
    HoldDecel,
    /// Slip past threshold: dump until the deceleration eases.
    Dump,
    /// Wheel recovering: hold while it spins up.
    HoldRecover,
    /// Stepped re-apply: short build pulses with holds between.
    Reapply,
}

/// Rule-based ABS: thresholds -a, +a, +A on the wheel's circumferential
/// acceleration and a slip threshold; stepped re-apply.
#[derive(Debug, Clone)]
pub struct RuleBasedAbs {
    signals: WheelSignals,
    cutoff_m_per_s: f64,
    minus_a: f64,
    plus_a: f64,
    plus_big_a: f64,
    slip_threshold: f64,
    reapply_slip: f64,
    pulse_build_s: f64,
    pulse_hold_s: f64,
    phase: Option<RulePhase>,
    pulse_timer_s: f64,
    /// Measured pressure when the wheel last started to slip, bar: the
    /// re-apply builds quickly back to a fraction of it, then in steps.
    slip_pressure_bar: Option<f64>,
    fast_reapply_fraction: f64,
}

impl RuleBasedAbs {
    pub fn new(config: &RigConfig) -> Self {
        let abs: &Abs = &config.abs;
        let r = &abs.rule_based;
        let g = config.physics.gravity_m_per_s2;
        RuleBasedAbs {
            signals: WheelSignals::new(config.wheel.rolling_radius_m, abs.accel_filter_s),
            cutoff_m_per_s: abs.cutoff_speed_m_per_s,
            minus_a: r.decel_threshold_g * g,
            plus_a: r.accel_threshold_g * g,
            plus_big_a: r.large_accel_threshold_g * g,
            slip_threshold: r.slip_threshold,
            reapply_slip: r.reapply_slip,
            pulse_build_s: r.reapply_build_s,
            pulse_hold_s: r.reapply_hold_s,
            phase: None,
            pulse_timer_s: 0.0,
            slip_pressure_bar: None,
            fast_reapply_fraction: r.fast_reapply_fraction,
        }
    }

    pub fn phase(&self) -> Option<RulePhase> {
        self.phase
    }

    /// The phase the measured state shows, for a start or a take-over.
    fn infer_phase(&self, accel: f64, slip: f64, m: &BrakeMeasurement) -> RulePhase {
        if slip > self.slip_threshold {
            RulePhase::Dump
        } else if accel < -self.minus_a {
            RulePhase::HoldDecel
        } else if m.brake_pressure_bar < 0.1 * m.supply_pressure_bar.max(1.0) {
            // Nothing applied yet: the first full build of a stop.
            RulePhase::Apply
        } else {
            // Pressure already on and the wheel stable: build gently.
            RulePhase::Reapply
        }
    }
}

impl WheelController for RuleBasedAbs {
    fn kind(&self) -> ControllerKind {
        ControllerKind::RuleBased
    }

    fn reset(&mut self) {
        self.signals.reset();
        self.phase = None;
        self.pulse_timer_s = 0.0;
        self.slip_pressure_bar = None;
    }

    fn step(&mut self, m: &BrakeMeasurement) -> ValveState {
        let (accel, slip) = self.signals.update(m);
        if m.drum_speed_m_per_s < self.cutoff_m_per_s {
            self.phase = None;
            return ValveState::Build;
        }
        let phase = self
            .phase
            .unwrap_or_else(|| self.infer_phase(accel, slip, m));
        let decelerating = accel < -self.minus_a;
        let slipping = slip > self.slip_threshold;
        let next = match phase {
            // 1: full build until the wheel decelerates past -a.
            RulePhase::Apply if slipping => RulePhase::Dump,
            RulePhase::Apply if decelerating => RulePhase::HoldDecel,
            // 2: hold; dump once the slip passes its threshold, build more
            // if the deceleration eases first.
            RulePhase::HoldDecel if slipping => RulePhase::Dump,
            RulePhase::HoldDecel if !decelerating => RulePhase::Reapply,
            // 3: dump until the wheel stops decelerating past -a.
            RulePhase::Dump if !(decelerating || slipping && accel < 0.0) => RulePhase::HoldRecover,
            // 4: hold while the wheel spins up; a large +A means the tire has
            // grip to spare, so build at once; once the acceleration falls back
            // under +a, or the slip has fallen to the re-apply slip, the wheel
            // is near the vehicle speed: re-apply in steps.
            RulePhase::HoldRecover if accel > self.plus_big_a => RulePhase::Apply,
            RulePhase::HoldRecover
                if (accel < self.plus_a && !slipping) || slip < self.reapply_slip =>
            {
                self.pulse_timer_s = 0.0;
                RulePhase::Reapply
            }
            // 5: stepped build until the slip passes its threshold again.
            RulePhase::Reapply if slipping => RulePhase::Dump,
            RulePhase::Reapply if decelerating => RulePhase::HoldDecel,
            other => other,
        };
        if next == RulePhase::Dump && phase != RulePhase::Dump {
            self.slip_pressure_bar = Some(m.brake_pressure_bar);
        }
        self.phase = Some(next);
        match next {
            RulePhase::Apply => ValveState::Build,
            RulePhase::HoldDecel | RulePhase::HoldRecover => ValveState::Hold,
            RulePhase::Dump => ValveState::Dump,
            // Until the wheel has shown where it slips, or while well below
            // that pressure, build at the valve's rate.
            RulePhase::Reapply
                if self
                    .slip_pressure_bar
                    .is_none_or(|p| m.brake_pressure_bar < self.fast_reapply_fraction * p) =>
            {
                ValveState::Build
            }
            RulePhase::Reapply => {
                let period = self.pulse_build_s + self.pulse_hold_s;
                let in_pulse = self.pulse_timer_s < self.pulse_build_s;
                self.pulse_timer_s = (self.pulse_timer_s + m.period_s) % period;
                if in_pulse {
                    ValveState::Build
                } else {
                    ValveState::Hold
                }
            }
        }
    }
}

/// PI regulator on slip. It computes a pressure demand and drives the valves
/// to track it with the measured brake pressure.
#[derive(Debug, Clone)]
pub struct SlipRegulator {
    signals: WheelSignals,
    cutoff_m_per_s: f64,
    target_slip: f64,
    kp_bar: f64,
    ki_bar_per_s: f64,
    deadband_bar: f64,
    max_pressure_bar: f64,
    integral_bar: Option<f64>,
    demand_bar: Option<f64>,
}

impl SlipRegulator {
    pub fn new(config: &RigConfig) -> Self {
        let abs = &config.abs;
        let s = &abs.slip_regulator;
        SlipRegulator {
            signals: WheelSignals::new(config.wheel.rolling_radius_m, abs.accel_filter_s),
            cutoff_m_per_s: abs.cutoff_speed_m_per_s,
            target_slip: s.target_slip,
            kp_bar: s.kp_bar,
            ki_bar_per_s: s.ki_bar_per_s,
            deadband_bar: s.deadband_bar,
            max_pressure_bar: config.brake.max_pressure_bar,
            integral_bar: None,
            demand_bar: None,
        }
    }
}

impl WheelController for SlipRegulator {
    fn kind(&self) -> ControllerKind {
        ControllerKind::SlipRegulator
    }

    fn reset(&mut self) {
        self.signals.reset();
        self.integral_bar = None;
        self.demand_bar = None;
    }

    fn pressure_demand_bar(&self) -> Option<f64> {
        self.demand_bar
    }

    fn step(&mut self, m: &BrakeMeasurement) -> ValveState {
        let (_accel, slip) = self.signals.update(m);
        if m.drum_speed_m_per_s < self.cutoff_m_per_s {
            self.integral_bar = None;
            self.demand_bar = None;
            return ValveState::Build;
        }
        let error = self.target_slip - slip;
        let ceiling = m.supply_pressure_bar.min(self.max_pressure_bar);
        // Bumpless start: the integrator begins where the measured pressure is,
        // so the first demand equals what the wheel already has.
        let integral = self
            .integral_bar
            .unwrap_or(m.brake_pressure_bar - self.kp_bar * error);
        let integral = (integral + self.ki_bar_per_s * error * m.period_s).clamp(0.0, ceiling);
        self.integral_bar = Some(integral);
        let demand = (integral + self.kp_bar * error).clamp(0.0, ceiling);
        self.demand_bar = Some(demand);
        let pressure_error = demand - m.brake_pressure_bar;
        if pressure_error > self.deadband_bar {
            ValveState::Build
        } else if pressure_error < -self.deadband_bar {
            ValveState::Dump
        } else {
            ValveState::Hold
        }
    }
}

/// Builds the controller a configuration or scenario names.
pub fn controller(kind: ControllerKind, config: &RigConfig) -> Box<dyn WheelController> {
    match kind {
        // An external kind has no implementation here: valves open, as for none.
        ControllerKind::None | ControllerKind::LockedWheel | ControllerKind::External => {
            Box::new(OpenValves(kind))
        }
        ControllerKind::RuleBased => Box::new(RuleBasedAbs::new(config)),
        ControllerKind::SlipRegulator => Box::new(SlipRegulator::new(config)),
    }
}
