//! The plate approach, before the run: the load cell tared with the plate
//! off the corner, then the plate brought down onto the suspension in a
//! slow cyclic synchronous position move until the corner carries the
//! static load, and the drive handed to the emulation in velocity mode.
//!
//! The load cell sits between the drive's rod and the plate, compression
//! positive. Off the corner it carries exactly the plate's weight (tension,
//! -M_AP g), so its zero offset is the mean reading there plus M_AP g; the
//! offset is kept in whole ADC counts and subtracted from every reading
//! from then on, which is exact (the run's forces are bit for bit what an
//! offset-free cell would give). What the corner carries is the rod's
//! force plus the plate's weight, F_LC + M_AP g: 0 off the corner, the
//! sprung mass's weight M_sprung g at the static equilibrium, where the
//! emulation starts (at rest, from the first frame: `EmulatorCore::new`).

use std::time::Duration;

use rig_can::CanBus;
use rig_can::rig::{DriveCommand, controlword, drive_mode};

use super::{CanRig, CanRigError};

/// What the approach needs to know (from the configuration and options).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApproachPlan {
    /// M_AP g, N.
    pub plate_weight_n: f64,
    /// M_sprung g: the corner's load at the static equilibrium, N.
    pub static_load_n: f64,
    /// The move's speed until the last fifth of the load, m/s.
    pub approach_speed_m_per_s: f64,
    /// The slowest speed it slows to towards the static load, m/s.
    pub creep_speed_m_per_s: f64,
    /// Cycles averaged for the tare.
    pub tare_cycles: u32,
    /// The corner's load that counts as contact, N.
    pub contact_load_n: f64,
    /// The longest the move may take before it is refused.
    pub timeout: Duration,
    /// The farthest the plate may travel down before it is refused, m (no
    /// corner under it, or a load cell that reads nothing).
    pub max_travel_m: f64,
}

/// What the approach did (each figure is also logged).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApproachReport {
    /// The load cell's zero offset, N (in counts: `tare_counts`).
    pub tare_offset_n: f64,
    pub tare_counts: i64,
    /// Where the plate started, m.
    pub start_position_m: f64,
    /// Where the corner's load first passed `contact_load_n`, m.
    pub contact_position_m: f64,
    /// Where the move stopped and the emulation took over, m.
    pub handover_position_m: f64,
    /// The corner's load there, N (`static_load_n` reached).
    pub handover_load_n: f64,
    /// The tared load-cell force there, N: the emulation's first input.
    pub handover_load_cell_n: f64,
    /// The plate's velocity in the last cycle of the move, m/s.
    pub last_velocity_m_per_s: f64,
    /// Cycles the move took.
    pub move_cycles: u64,
}

impl<B: CanBus> CanRig<B> {
    /// A tared force, N: the reading's counts less the tare's.
    pub(super) fn tared(&self, raw_force_n: f64) -> f64 {
        match self.tare_counts {
            Some(tare) if raw_force_n.is_finite() => {
                let counts = self.map.load_cell_counts(raw_force_n);
                self.map.load_cell_force_from_counts(counts - tare)
            }
            _ => raw_force_n,
        }
    }

    fn position_cycle(&mut self, target_m: f64) -> Result<super::prerun::CycleSample, CanRigError> {
        self.cycle(DriveCommand {
            controlword: controlword::ENABLE_OPERATION,
            mode: drive_mode::CYCLIC_SYNC_POSITION,
            target: target_m,
            sync_counter: 0,
        })
    }

    /// Tares the load cell with the plate off the corner, brings the plate
    /// down onto it until the static load, and hands the drive to the
    /// emulation (velocity mode, at rest; applied at the run's first
    /// SYNC). The drive must be in Operation Enabled ([`Self::enable_drive`]).
    pub fn approach(&mut self, plan: &ApproachPlan) -> Result<ApproachReport, CanRigError> {
        self.outside_run = true;
        let refuse = |what: String| CanRigError::Approach { what };
        // The tare: the plate held where it is, off the corner.
        let mut sum_counts = 0i64;
        let mut n = 0i64;
        let (mut lo, mut hi) = (i64::MAX, i64::MIN);
        for _ in 0..plan.tare_cycles.max(1) {
            let s = self.position_cycle(self.measured_position_m)?;
            if let Some(f) = s.raw_force_n {
                let c = self.map.load_cell_counts(f);
                sum_counts += c;
                n += 1;
                lo = lo.min(c);
                hi = hi.max(c);
            }
        }
        if n == 0 {
            return Err(refuse("no load-cell reading for the tare".into()));
        }
        let mean_counts = (sum_counts as f64 / n as f64).round() as i64;
        // Off the corner the cell carries the plate's weight.
        let expected = self.map.load_cell_counts(-plan.plate_weight_n);
        let tare_counts = mean_counts - expected;
        let tare_offset_n = self.map.load_cell_force_from_counts(tare_counts)
            - self.map.load_cell_force_from_counts(0);
        self.tare_counts = Some(tare_counts);
        let spread_n =
            self.map.load_cell_force_from_counts(hi - lo) - self.map.load_cell_force_from_counts(0);
        tracing::info!(
            tare_offset_n,
            samples = n,
            spread_n,
            plate_weight_n = plan.plate_weight_n,
            "load cell tared with the plate off the corner"
        );
        let start_position_m = self.measured_position_m;
        let corner_load = |rig: &Self, raw: f64| rig.tared(raw) + plan.plate_weight_n;
        let start_load = self.last_raw_force_n.map_or(0.0, |f| corner_load(self, f));
        if start_load > plan.contact_load_n {
            return Err(refuse(format!(
                "the corner already carries {start_load:.1} N after the tare: the plate is not \
                 off the corner (the tare needs it hanging free)"
            )));
        }
        tracing::info!(
            position_m = start_position_m,
            speed_m_per_s = plan.approach_speed_m_per_s,
            creep_m_per_s = plan.creep_speed_m_per_s,
            static_load_n = plan.static_load_n,
            "plate approach: position move down onto the corner"
        );
        let max_cycles = (plan.timeout.as_secs_f64() / self.opts.period_s).ceil() as u64;
        let mut target = start_position_m;
        let mut contact: Option<f64> = None;
        let mut load = start_load;
        let mut cycles = 0u64;
        let mut last_velocity = 0.0;
        let slow_band_n = 0.2 * plan.static_load_n;
        while load < plan.static_load_n {
            let travel_m = start_position_m - self.measured_position_m;
            if travel_m > plan.max_travel_m {
                return Err(refuse(format!(
                    "the static load was not reached within {} m of travel: {load:.1} N of \
                     {:.1} N (plate at {:.4} m, contact {})",
                    plan.max_travel_m,
                    plan.static_load_n,
                    self.measured_position_m,
                    contact.map_or_else(|| "never".into(), |c| format!("at {c:.4} m")),
                )));
            }
            if cycles >= max_cycles {
                return Err(refuse(format!(
                    "the static load was not reached: {load:.1} N of {:.1} N after {:?} \
                     (plate at {:.4} m, {}; contact {})",
                    plan.static_load_n,
                    plan.timeout,
                    self.measured_position_m,
                    if contact.is_some() {
                        "in contact"
                    } else {
                        "no contact"
                    },
                    contact.map_or_else(|| "never".into(), |c| format!("at {c:.4} m")),
                )));
            }
            // Slower as the load nears its target, so the move stops within
            // a creep step of it.
            let remaining_n = plan.static_load_n - load;
            let speed = (plan.approach_speed_m_per_s * remaining_n / slow_band_n)
                .clamp(plan.creep_speed_m_per_s, plan.approach_speed_m_per_s);
            target -= speed * self.opts.period_s;
            let s = self.position_cycle(target)?;
            cycles += 1;
            if let Some(v) = s.velocity_m_per_s {
                last_velocity = v;
            }
            if let Some(f) = s.raw_force_n {
                load = corner_load(self, f);
            }
            if contact.is_none() && load > plan.contact_load_n {
                let at = self.measured_position_m;
                tracing::info!(position_m = at, load_n = load, "plate approach: contact");
                contact = Some(at);
            }
        }
        // Hold where the load was reached for a cycle, so the plate is at
        // rest when the emulation takes it.
        let s = self.position_cycle(self.measured_position_m)?;
        let raw = s.raw_force_n.or(self.last_raw_force_n).unwrap_or(f64::NAN);
        let report = ApproachReport {
            tare_offset_n,
            tare_counts,
            start_position_m,
            contact_position_m: contact.unwrap_or(self.measured_position_m),
            handover_position_m: self.measured_position_m,
            handover_load_n: corner_load(self, raw),
            handover_load_cell_n: self.tared(raw),
            last_velocity_m_per_s: last_velocity,
            move_cycles: cycles,
        };
        // The emulation's mode, at rest: applied at the run's first SYNC.
        let handover = DriveCommand {
            controlword: controlword::ENABLE_OPERATION,
            mode: drive_mode::CYCLIC_SYNC_VELOCITY,
            target: 0.0,
            sync_counter: rig_can::rig::sync_counter(0),
        };
        match self.map.encode_drive_rpdo(&handover) {
            Ok(e) => self.send(&e.frame)?,
            Err(e) => return Err(refuse(format!("handover command: {e}"))),
        }
        tracing::info!(
            position_m = report.handover_position_m,
            corner_load_n = report.handover_load_n,
            load_cell_n = report.handover_load_cell_n,
            contact_position_m = report.contact_position_m,
            cycles,
            "plate approach: static load reached; velocity mode, the emulation takes over"
        );
        self.approach_report = Some(report);
        self.outside_run = false;
        Ok(report)
    }
}
