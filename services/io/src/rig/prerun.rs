//! One cycle outside the run (bring-up, plate approach, shutdown): the
//! drive's RPDO, then SYNC, then the answers to that SYNC. The cycle is the
//! run's (the drive applies its synchronous RPDO at SYNC and answers with
//! its TPDOs), so the drive needs no other mode, but nothing of it reaches
//! the run's counts, held values or SYNC-to-frame latency.

use std::time::{Duration, Instant};

use rig_can::rig::{
    DaqForceWheel, DriveCommand, DrivePosition, DriveVelocity, ValveCommand, sync_counter,
};
use rig_can::{CanBus, RigMessage};
use rig_msgs::ValveState;

use super::{CanRig, CanRigError};

/// What one cycle outside the run read (None: its frame did not come).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CycleSample {
    pub statusword: Option<u16>,
    pub position_m: Option<f64>,
    pub velocity_m_per_s: Option<f64>,
    /// The load cell as the DAQ sends it (not tared), N.
    pub raw_force_n: Option<f64>,
}

impl<B: CanBus> CanRig<B> {
    /// Sends `drive` (its controlword and target apply at this cycle's
    /// SYNC), the SYNC, and collects the drive's and the DAQ's answers
    /// within the window. In realtime the cycles keep the tick period, as
    /// a cyclic synchronous drive needs; in lockstep (offline) they run as
    /// fast as the nodes answer.
    pub(super) fn cycle(&mut self, drive: DriveCommand) -> Result<CycleSample, CanRigError> {
        if self.opts.pace_outside_run {
            let period = Duration::from_secs_f64(self.opts.period_s);
            if let Some(last) = self.last_cycle_at {
                let next = last + period;
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                }
            }
            self.last_cycle_at = Some(Instant::now());
        }
        let tick = self.cycle_tick;
        self.cycle_tick += 1;
        let counter = sync_counter(tick);
        // As in the run, commands carry the counter of the SYNC before the
        // one they are applied at. The valve driver is kept fed too, with
        // the brake released, so no node runs on a stale command.
        let commands_counter = sync_counter(tick.saturating_sub(1));
        let drive = DriveCommand {
            sync_counter: commands_counter,
            ..drive
        };
        let valves = ValveCommand {
            valves: ValveState::Dump,
            estop: false,
            dyno_inertia: self.dyno_inertia,
            supply_pressure_bar: 0.0,
            pressure_demand_bar: None,
            sync_counter: commands_counter,
        };
        for rpdo in [
            self.map.encode_drive_rpdo(&drive),
            self.map.encode_valves(&valves),
        ] {
            match rpdo {
                Ok(e) => self.send(&e.frame)?,
                Err(e) => tracing::error!(error = %e, "command not encodable"),
            }
        }
        let sync = self.map.encode_sync(tick);
        self.send(&sync)?;
        let deadline = Instant::now() + self.opts.window;
        let mut out = CycleSample::default();
        // All five answers, so none is left over to count as late in the run.
        let mut got = 0u8;
        while got != 0b1_1111 {
            let wait = deadline.saturating_duration_since(Instant::now());
            let Some(frame) = self.bus.recv_timeout(wait)? else {
                break;
            };
            match self.map.decode(&frame) {
                Ok(RigMessage::DrivePosition(DrivePosition {
                    statusword,
                    position_m,
                    sync_counter,
                })) if sync_counter == counter => {
                    got |= 1;
                    out.statusword = Some(statusword);
                    out.position_m = Some(position_m);
                }
                Ok(RigMessage::DriveVelocity(DriveVelocity {
                    velocity_m_per_s,
                    sync_counter,
                })) if sync_counter == counter => {
                    got |= 2;
                    out.velocity_m_per_s = Some(velocity_m_per_s);
                }
                Ok(RigMessage::DaqForceWheel(DaqForceWheel {
                    load_cell_force_n,
                    sync_counter,
                    ..
                })) if sync_counter == counter => {
                    got |= 4;
                    out.raw_force_n = Some(load_cell_force_n);
                }
                Ok(RigMessage::DaqDrumBrake(d)) if d.sync_counter == counter => got |= 8,
                Ok(RigMessage::DaqDistance(d)) if d.sync_counter == counter => got |= 16,
                // The rest (late answers, boot-ups) says nothing here.
                _ => {}
            }
        }
        if let Some(p) = out.position_m {
            self.measured_position_m = p;
        }
        if out.raw_force_n.is_some() {
            self.last_raw_force_n = out.raw_force_n;
        }
        Ok(out)
    }
}
