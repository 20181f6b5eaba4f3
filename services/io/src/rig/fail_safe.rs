//! The backend's own safe state: latched on a link failure, and the RPDOs
//! it sends while in it (the velocity ramp, the valves dumping, the e-stop).

use rig_can::CanBus;
use rig_can::rig::{DriveCommand, ValveCommand, controlword, drive_mode};
use rig_msgs::ValveState;

use super::CanRig;
use super::options::LinkCause;

impl<B: CanBus> CanRig<B> {
    pub(super) fn enter_link_safe_state(&mut self, cause: LinkCause) {
        if self.stats.link_cause.is_none() {
            tracing::error!(tick = self.tick, ?cause, "I/O fail-safe: safe state");
            self.stats.link_cause = Some(cause);
        }
        self.latch_safe();
    }

    pub(super) fn latch_safe(&mut self) {
        if !self.safe {
            self.safe = true;
            self.ramp_velocity_m_per_s = self.last_velocity_m_per_s;
            self.stats.safe_state_at.get_or_insert(self.tick);
        }
    }
    /// The RPDOs of the safe state, one ramp step further.
    pub(super) fn safe_commands(&mut self) -> (DriveCommand, ValveCommand) {
        let step = if self.ramp_stepped_at == Some(self.tick) {
            0.0
        } else {
            self.opts.fail_safe_decel_m_per_s2 * self.opts.period_s
        };
        self.ramp_stepped_at = Some(self.tick);
        let v = self.ramp_velocity_m_per_s;
        let v = if v.is_finite() {
            v - v.signum() * v.abs().min(step)
        } else {
            0.0
        };
        self.ramp_velocity_m_per_s = v;
        self.last_velocity_m_per_s = v;
        (
            DriveCommand {
                controlword: controlword::ENABLE_OPERATION,
                mode: drive_mode::CYCLIC_SYNC_VELOCITY,
                target: v,
                sync_counter: self.counter,
            },
            ValveCommand {
                valves: ValveState::Dump,
                estop: true,
                dyno_inertia: self.dyno_inertia,
                supply_pressure_bar: 0.0,
                pressure_demand_bar: None,
                sync_counter: self.counter,
            },
        )
    }
}
