//! The run summary: what a brake engineer reads off a test, computed from the
//! tick records. Keys that do not apply to a test are null.

use serde::Serialize;

use rig_config::scenario::{Scenario, SurfaceTrigger};
use rig_config::{DrumMass, RigConfig, Surface};
use rig_model::emulation::load_transfer_mass_kg;
use rig_model::plant::tire::FrictionCurve;
use rig_model::record::TickRecord;
use rig_msgs::ControllerKind;
use rig_msgs::Phase;
use rig_msgs::ValveState;

/// Slip below which the stop has not yet begun for the slip-band check.
pub const SLIP_ONSET: f64 = 0.05;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub scenario: String,
    pub controller: &'static str,
    pub surface: &'static str,
    pub reference_mode: &'static str,
    pub load_transfer: bool,
    pub initial_speed_mps: f64,
    /// From the brake command to the drum's stop, m.
    pub stopping_distance_m: Option<f64>,
    pub stop_time_s: Option<f64>,
    /// Mean fully developed deceleration (ECE R13): between 80% and 10% of
    /// the initial speed, (v_b^2 - v_e^2) / (2 (s_e - s_b)), in g.
    pub mean_decel_g: Option<f64>,
    /// v0^2 / (2 d) over the whole stop, in g.
    pub mean_decel_whole_stop_g: Option<f64>,
    /// The stop an ideal controller holding peak friction from the brake
    /// command would make on the same tire curve and load, m.
    pub ideal_stopping_distance_m: Option<f64>,
    /// Over the drum speeds above the ABS cut-off after the brake command.
    pub max_slip_above_cutoff: Option<f64>,
    /// Likewise, from the first time slip reached SLIP_ONSET.
    pub min_slip_above_cutoff: Option<f64>,
    pub wheel_locked_above_cutoff: Option<bool>,
    /// Time from the brake command until the wheel first stopped turning, s.
    pub wheel_lock_time_s: Option<f64>,
    /// Pressure dumps per second above the cut-off, for ABS controllers.
    pub abs_cycles_per_s: Option<f64>,
    pub peak_load_transfer_n: Option<f64>,
    /// The vertical emulation ran off its stroke or force limits, or blew up.
    pub diverged: bool,
    pub ticks: u64,
    pub simulated_s: f64,
}

impl Summary {
    pub fn from_records(records: &[TickRecord], config: &RigConfig, scenario: &Scenario) -> Self {
        let g = config.physics.gravity_m_per_s2;
        let v0 = scenario.initial_speed_m_per_s();
        let cutoff = config.abs.cutoff_speed_m_per_s;
        let apply = records.iter().position(|r| r.phase != Phase::HoldSpeed);
        let stop = apply.and_then(|a| {
            records[a..]
                .iter()
                .position(|r| matches!(r.phase, Phase::Stopped | Phase::Release | Phase::Done))
                .map(|i| a + i)
        });
        let (stopping_distance_m, stop_time_s) = match (apply, stop) {
            (Some(a), Some(s)) => (
                Some(records[s].drum_distance_m - records[a].drum_distance_m),
                Some(records[s].time_s - records[a].time_s),
            ),
            _ => (None, None),
        };
        let braking: &[TickRecord] = match (apply, stop) {
            (Some(a), Some(s)) => &records[a..s],
            (Some(a), None) => &records[a..],
            _ => &[],
        };
        let above: Vec<&TickRecord> = braking
            .iter()
            .filter(|r| r.drum_speed_m_per_s > cutoff)
            .collect();
        let onset = above.iter().position(|r| r.slip >= SLIP_ONSET);
        let max_slip = above
            .iter()
            .map(|r| r.slip)
            .fold(None, |m: Option<f64>, s| Some(m.map_or(s, |m| m.max(s))));
        let min_slip = onset.and_then(|o| {
            above[o..]
                .iter()
                .map(|r| r.slip)
                .fold(None, |m: Option<f64>, s| Some(m.map_or(s, |m| m.min(s))))
        });
        let locked = (!above.is_empty()).then(|| above.iter().any(|r| r.wheel_locked));
        let wheel_lock_time_s = apply.and_then(|a| {
            braking
                .iter()
                .find(|r| r.wheel_locked)
                .map(|r| r.time_s - records[a].time_s)
        });

        let abs_cycles_per_s = if scenario.controller.is_abs() && above.len() > 1 {
            let dumps = above
                .windows(2)
                .filter(|w| w[1].valves == ValveState::Dump && w[0].valves != ValveState::Dump)
                .count();
            let span = above[above.len() - 1].time_s - above[0].time_s;
            (span > 0.0).then(|| dumps as f64 / span)
        } else {
            None
        };

        let mfdd = mean_fully_developed_decel(braking, v0).map(|a| a / g);
        let whole = stopping_distance_m
            .filter(|d| *d > 0.0)
            .map(|d| v0 * v0 / (2.0 * d) / g);
        let ideal_stopping_distance_m = scenario.brake.map(|_| {
            if scenario.surface_changes.is_empty() {
                v0 * v0 / (2.0 * ideal_decel_m_per_s2(config, config.tire.surface))
            } else {
                let (time_s, distance_m) = apply.map_or((0.0, 0.0), |a| {
                    (records[a].time_s, records[a].drum_distance_m)
                });
                ideal_stop_over_schedule_m(config, scenario, v0, time_s, distance_m)
            }
        });
        let peak_load_transfer_n = config.emulation.load_transfer.then(|| {
            records
                .iter()
                .map(|r| r.load_transfer_n)
                .fold(0.0, f64::max)
        });
        let diverged = records.iter().any(|r| {
            r.on_end_stop
                || r.force_saturated
                || !r.actuator_position_m.is_finite()
                || !r.load_cell_force_n.is_finite()
        });
        Summary {
            scenario: scenario.name.clone(),
            controller: scenario.controller.as_str(),
            surface: config.tire.surface.as_str(),
            reference_mode: config.emulation.reference_mode.as_str(),
            load_transfer: config.emulation.load_transfer,
            initial_speed_mps: v0,
            stopping_distance_m,
            stop_time_s,
            mean_decel_g: mfdd,
            mean_decel_whole_stop_g: whole,
            ideal_stopping_distance_m,
            max_slip_above_cutoff: max_slip,
            min_slip_above_cutoff: min_slip,
            wheel_locked_above_cutoff: locked,
            wheel_lock_time_s,
            abs_cycles_per_s,
            peak_load_transfer_n,
            diverged,
            ticks: records.len() as u64,
            simulated_s: records.len() as f64 * config.sample_period_s(),
        }
    }

    /// Controller that ran last, for a summary of a run with a swap.
    pub fn with_controller(mut self, kind: ControllerKind) -> Self {
        self.controller = kind.as_str();
        self
    }
}

/// The drum's deceleration at the surface's peak friction, m/s^2: mu_peak
/// times the tire's load over the drum's mass. With load transfer
/// (eq. 16-17) the tire carries W + m_T a at deceleration a, so
/// a m_drum = mu (W + m_T a) and a = mu W / (m_drum - mu m_T); a drum that
/// follows the normal load (`normal_load`) stops at mu g either way.
pub fn ideal_decel_m_per_s2(config: &RigConfig, surface: Surface) -> f64 {
    let g = config.physics.gravity_m_per_s2;
    let (_, mu_peak) = FrictionCurve::for_surface(config, surface).peak();
    let static_load_n = (config.emulation.sprung_mass_kg + config.corner.unsprung_mass_kg) * g;
    if config.drum.emulated_mass == DrumMass::NormalLoad {
        return mu_peak * g;
    }
    let transfer_kg = if config.emulation.load_transfer {
        load_transfer_mass_kg(config)
    } else {
        0.0
    };
    // A transfer that outgrows the drum's mass would be no car; the ideal
    // stays finite and positive.
    let effective_mass_kg = (config.drum_mass_kg() - mu_peak * transfer_kg).max(f64::EPSILON);
    mu_peak * static_load_n / effective_mass_kg
}

/// The ideal peak-friction stop from `v0`, braking from run time `time_s` at
/// drum distance `distance_m`, over the scenario's surface schedule: on each
/// stretch the deceleration is that surface's peak mu times the load (the
/// static load, plus the transferred load of eq. 16 when
/// `emulation.load_transfer` is on) over the drum mass, integrated
/// piecewise in closed form, m.
pub fn ideal_stop_over_schedule_m(
    config: &RigConfig,
    scenario: &Scenario,
    v0: f64,
    mut time_s: f64,
    mut distance_m: f64,
) -> f64 {
    let decel = |surface| ideal_decel_m_per_s2(config, surface);
    let (mut v, mut travelled_m) = (v0, 0.0);
    let mut surface = scenario.surface;
    for change in &scenario.surface_changes {
        if change.reached(time_s, distance_m) {
            surface = change.surface;
            continue;
        }
        let a = decel(surface);
        let to_stop_m = v * v / (2.0 * a);
        match change.trigger() {
            SurfaceTrigger::AtTime { time_s: at } => {
                let dt = at - time_s;
                if v / a <= dt {
                    return travelled_m + to_stop_m;
                }
                let d = v * dt - 0.5 * a * dt * dt;
                (time_s, distance_m, travelled_m, v) =
                    (at, distance_m + d, travelled_m + d, v - a * dt);
            }
            SurfaceTrigger::AtDistance { distance_m: at } => {
                let d = at - distance_m;
                if to_stop_m <= d {
                    return travelled_m + to_stop_m;
                }
                let v_next = (v * v - 2.0 * a * d).sqrt();
                (time_s, distance_m, travelled_m, v) =
                    (time_s + (v - v_next) / a, at, travelled_m + d, v_next);
            }
        }
        surface = change.surface;
    }
    travelled_m + v * v / (2.0 * decel(surface))
}

/// MFDD between 0.8 v0 and 0.1 v0, m/s^2, by the distances where the drum
/// crossed those speeds (interpolated between ticks).
fn mean_fully_developed_decel(braking: &[TickRecord], v0: f64) -> Option<f64> {
    let (vb, ve) = (0.8 * v0, 0.1 * v0);
    let crossing = |target: f64| {
        braking.windows(2).find_map(|w| {
            let (a, b) = (&w[0], &w[1]);
            (a.drum_speed_m_per_s >= target && b.drum_speed_m_per_s < target).then(|| {
                let f =
                    (a.drum_speed_m_per_s - target) / (a.drum_speed_m_per_s - b.drum_speed_m_per_s);
                a.drum_distance_m + f * (b.drum_distance_m - a.drum_distance_m)
            })
        })
    };
    let (sb, se) = (crossing(vb)?, crossing(ve)?);
    (se > sb).then(|| (vb * vb - ve * ve) / (2.0 * (se - sb)))
}
