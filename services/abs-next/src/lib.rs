//! `rig-abs-next`: a braking-controller process that is a separate binary
//! with its own wheel controller, the way a newer controller build is
//! swapped onto the rig. It speaks the same topics as `rig-brake` (it runs
//! [`rig_brake::run_with`]); only the controller differs.
//!
//! The controller is a PI regulator on slip with a damping term on the slip
//! rate: the wheel's rotational mode is lightly damped near the friction
//! peak, and the rate term lets the regulator back off pressure before the
//! slip overshoots, where a PI alone acts only on the overshoot itself.
//! Anti-windup is by conditional integration: the integrator stops while
//! the demand is clipped at zero or at the supply.

use rig_config::RigConfig;
use rig_model::control::abs::WheelSignals;
use rig_model::control::{BrakeMeasurement, WheelController};
use rig_msgs::ControllerKind;
use rig_msgs::ValveState;

/// Slip-rate damping gain, bar per (1/s) of slip rate. Chosen so the rate
/// term equals the proportional term for a slip error changing by its own
/// size in 20 ms, about a quarter period of the wheel mode under braking.
pub const SLIP_RATE_GAIN_BAR_S: f64 = 2.0;
/// Low-pass time constant of the slip-rate estimate, s.
pub const SLIP_RATE_FILTER_S: f64 = 0.005;

pub struct DampedSlipRegulator {
    signals: WheelSignals,
    cutoff_m_per_s: f64,
    target_slip: f64,
    kp_bar: f64,
    ki_bar_per_s: f64,
    kd_bar_s: f64,
    deadband_bar: f64,
    max_pressure_bar: f64,
    integral_bar: Option<f64>,
    previous_slip: Option<f64>,
    slip_rate_per_s: f64,
    demand_bar: Option<f64>,
}

impl DampedSlipRegulator {
    /// The configuration's slip-regulator target and gains plus the damping.
    pub fn new(config: &RigConfig) -> Self {
        let abs = &config.abs;
        let s = &abs.slip_regulator;
        DampedSlipRegulator {
            signals: WheelSignals::new(config.wheel.rolling_radius_m, abs.accel_filter_s),
            cutoff_m_per_s: abs.cutoff_speed_m_per_s,
            target_slip: s.target_slip,
            kp_bar: s.kp_bar,
            ki_bar_per_s: s.ki_bar_per_s,
            kd_bar_s: SLIP_RATE_GAIN_BAR_S,
            deadband_bar: s.deadband_bar,
            max_pressure_bar: config.brake.max_pressure_bar,
            integral_bar: None,
            previous_slip: None,
            slip_rate_per_s: 0.0,
            demand_bar: None,
        }
    }
}

impl WheelController for DampedSlipRegulator {
    fn kind(&self) -> ControllerKind {
        ControllerKind::External
    }

    fn reset(&mut self) {
        self.signals.reset();
        self.integral_bar = None;
        self.previous_slip = None;
        self.slip_rate_per_s = 0.0;
        self.demand_bar = None;
    }

    fn pressure_demand_bar(&self) -> Option<f64> {
        self.demand_bar
    }

    fn step(&mut self, m: &BrakeMeasurement) -> ValveState {
        let (_accel, slip) = self.signals.update(m);
        if m.drum_speed_m_per_s < self.cutoff_m_per_s {
            self.reset();
            return ValveState::Build;
        }
        let raw_rate = self
            .previous_slip
            .map_or(0.0, |previous| (slip - previous) / m.period_s);
        self.previous_slip = Some(slip);
        let blend = m.period_s / (SLIP_RATE_FILTER_S + m.period_s);
        self.slip_rate_per_s += blend * (raw_rate - self.slip_rate_per_s);
        let error = self.target_slip - slip;
        let ceiling = m.supply_pressure_bar.min(self.max_pressure_bar);
        // Bumpless start: the first demand is the pressure the wheel has.
        let integral = self
            .integral_bar
            .unwrap_or(m.brake_pressure_bar - self.kp_bar * error);
        let unclipped = integral + self.kp_bar * error - self.kd_bar_s * self.slip_rate_per_s;
        let demand = unclipped.clamp(0.0, ceiling);
        let winding_up = (unclipped >= ceiling && error > 0.0) || (unclipped <= 0.0 && error < 0.0);
        let integral = if winding_up {
            integral
        } else {
            integral + self.ki_bar_per_s * error * m.period_s
        };
        self.integral_bar = Some(integral.clamp(0.0, ceiling));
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

#[cfg(test)]
mod tests {
    use super::*;
    use rig_analysis::sim::Simulation;
    use rig_analysis::summary::Summary;
    use rig_config::ConfigSource;
    use rig_config::scenario::Scenario;

    fn abs_stop() -> (RigConfig, Scenario) {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
        let scenario =
            Scenario::load(format!("{root}/config/scenarios/abs-stop.toml")).expect("scenario");
        let source = ConfigSource::read(format!("{root}/config/rig.toml")).expect("config");
        let config = scenario.rig_config(&source, &[]).expect("valid");
        (config, scenario)
    }

    #[test]
    fn the_damped_regulator_stops_the_abs_scenario_without_locking_the_wheel() {
        let (config, scenario) = abs_stop();
        let mut sim = Simulation::new(config.clone(), &scenario);
        sim.swap_controller(Box::new(DampedSlipRegulator::new(&config)));
        let records = sim.run(|_, _| {});
        let summary = Summary::from_records(&records, &config, &scenario);
        assert_eq!(
            summary.wheel_locked_above_cutoff,
            Some(false),
            "{summary:?}"
        );
        // Slip bounded: the regulator targets 0.14; a lock would be 1.0.
        let max_slip = summary
            .max_slip_above_cutoff
            .expect("slip above the cutoff");
        assert!(max_slip < 0.35, "max slip {max_slip}");
        assert!(summary.stop_time_s.is_some_and(|t| t > 0.0), "{summary:?}");
    }

    #[test]
    fn its_first_demand_is_the_measured_pressure() {
        let (config, _) = abs_stop();
        let mut c = DampedSlipRegulator::new(&config);
        let m = BrakeMeasurement {
            tick: 0,
            time_s: 0.0,
            period_s: 0.001,
            wheel_speed_rad_per_s: 27.0 / config.wheel.rolling_radius_m,
            drum_speed_m_per_s: 27.0,
            brake_pressure_bar: 40.0,
            supply_pressure_bar: 120.0,
        };
        c.step(&m);
        let demand = c.pressure_demand_bar().expect("demand");
        // kp * e is added once to the integral's start and once to the
        // output; with no slip rate yet the demand is the pressure plus one
        // integration step.
        let step_bar = config.abs.slip_regulator.ki_bar_per_s
            * (config.abs.slip_regulator.target_slip)
            * 0.001;
        assert!((demand - 40.0).abs() <= step_bar + 1e-9, "demand {demand}");
    }
}
