//! Brake hydraulics behind an ABS modulator: supply (master) pressure, inlet and
//! outlet valves, wheel-cylinder pressure, and the torque it makes.

use rig_config::RigConfig;
use rig_msgs::ValveState;

/// Wheel-cylinder pressure with a first-order line lag, rate-limited by the
/// valves' flow: dp/dt = clamp((p_target - p) / tau, -dump_rate, build_rate).
#[derive(Debug, Clone)]
pub struct BrakeHydraulics {
    pressure_bar: f64,
    line_lag_s: f64,
    build_rate_bar_per_s: f64,
    dump_rate_bar_per_s: f64,
    max_pressure_bar: f64,
    torque_gain_n_m_per_bar: f64,
}

impl BrakeHydraulics {
    /// This brake's pressure with `config`'s parameters (a session's next
    /// run on the simulated plant).
    pub fn with_parameters_of(&self, config: &RigConfig) -> Self {
        BrakeHydraulics {
            pressure_bar: self.pressure_bar,
            ..Self::new(config)
        }
    }

    pub fn new(config: &RigConfig) -> Self {
        let b = &config.brake;
        BrakeHydraulics {
            pressure_bar: 0.0,
            line_lag_s: b.line_lag_s,
            build_rate_bar_per_s: b.build_rate_bar_per_s,
            dump_rate_bar_per_s: b.dump_rate_bar_per_s,
            max_pressure_bar: b.max_pressure_bar,
            torque_gain_n_m_per_bar: b.torque_gain_n_m_per_bar,
        }
    }

    pub fn pressure_bar(&self) -> f64 {
        self.pressure_bar
    }

    /// Brake torque magnitude at the present pressure, N m.
    pub fn torque_n_m(&self) -> f64 {
        self.torque_gain_n_m_per_bar * self.pressure_bar
    }

    pub fn torque_gain_n_m_per_bar(&self) -> f64 {
        self.torque_gain_n_m_per_bar
    }

    /// Advances by `dt_s` with the supply at `supply_bar` and the valves in `valves`.
    pub fn step(&mut self, supply_bar: f64, valves: ValveState, dt_s: f64) {
        let supply_bar = supply_bar.clamp(0.0, self.max_pressure_bar);
        let rate = match valves {
            // With the inlet open the line also relieves back into a lower supply.
            ValveState::Build => (supply_bar - self.pressure_bar) / self.line_lag_s,
            ValveState::Hold => 0.0,
            ValveState::Dump => -self.pressure_bar / self.line_lag_s,
        }
        .clamp(-self.dump_rate_bar_per_s, self.build_rate_bar_per_s);
        // The lag is integrated exactly when it is not rate-limited, so the
        // pressure never overshoots its target whatever dt is.
        let target = match valves {
            ValveState::Build => supply_bar,
            ValveState::Hold => self.pressure_bar,
            ValveState::Dump => 0.0,
        };
        let exact = target + (self.pressure_bar - target) * (-dt_s / self.line_lag_s).exp();
        let limited = self.pressure_bar + rate * dt_s;
        self.pressure_bar = if rate > 0.0 {
            exact.min(limited)
        } else {
            exact.max(limited)
        }
        .clamp(0.0, self.max_pressure_bar);
    }
}
