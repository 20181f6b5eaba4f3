//! The tick's received frames: each feedback frame matched to the tick by
//! its SYNC counter and held as the field's last good value; everything
//! else (a node reset, a second master, a bad frame) counted.

use rig_can::rig::{DaqDistance, DaqDrumBrake, DaqForceWheel, DrivePosition, DriveVelocity, nmt};
use rig_can::{BusFault, CanBus, CanFrame, RigMessage};

use super::CanRig;
use super::options::{Feedback, LinkCause};
use super::stats::TickCounts;

/// The last good value of each sensor field (NaN before the first).
#[derive(Debug, Clone, Copy)]
pub(super) struct Held {
    pub(super) statusword: Option<u16>,
    pub(super) position_m: f64,
    pub(super) velocity_m_per_s: f64,
    pub(super) force_n: f64,
    pub(super) wheel_rad_per_s: f64,
    pub(super) drum_speed_m_per_s: f64,
    pub(super) pressure_bar: f64,
    pub(super) distance_m: f64,
}

impl Default for Held {
    fn default() -> Self {
        Held {
            statusword: None,
            position_m: f64::NAN,
            velocity_m_per_s: f64::NAN,
            force_n: f64::NAN,
            wheel_rad_per_s: f64::NAN,
            drum_speed_m_per_s: f64::NAN,
            pressure_bar: f64::NAN,
            distance_m: f64::NAN,
        }
    }
}

impl<B: CanBus> CanRig<B> {
    fn note_fault(&mut self, fault: &BusFault) {
        let faults = &mut self.counts().faults;
        faults.count(fault);
        let n = faults.get(fault.kind());
        // First few, then every power of two: a fault storm must not
        // become a log storm at 1 kHz.
        if n <= 4 || n.is_power_of_two() {
            tracing::warn!(
                tick = self.tick,
                count = n,
                "CAN fault: {}",
                self.map.describe(fault)
            );
        }
        if matches!(fault, BusFault::BusOff { .. }) {
            self.enter_link_safe_state(LinkCause::BusOff);
        }
    }

    /// Handles one received frame of the current tick: sets the feedback
    /// bit it filled in `got`, and `bad` when it was a fault.
    pub(super) fn take(&mut self, frame: &CanFrame, got: &mut u8, bad: &mut bool) {
        self.counts().frames_received += 1;
        let counter = self.counter;
        let mut fill = |f: Feedback, c: u8, stats: &mut TickCounts| -> bool {
            if c != counter {
                stats.late_frames += 1;
                false
            } else if *got & f.bit() != 0 {
                stats.duplicate_frames += 1;
                false
            } else {
                *got |= f.bit();
                true
            }
        };
        match self.map.decode(frame) {
            Ok(RigMessage::DrivePosition(DrivePosition {
                statusword,
                position_m,
                sync_counter,
            })) => {
                if fill(Feedback::DrivePosition, sync_counter, self.counts()) {
                    self.held.statusword = Some(statusword);
                    self.held.position_m = position_m;
                }
            }
            Ok(RigMessage::DriveVelocity(DriveVelocity {
                velocity_m_per_s,
                sync_counter,
            })) => {
                if fill(Feedback::DriveVelocity, sync_counter, self.counts()) {
                    self.held.velocity_m_per_s = velocity_m_per_s;
                }
            }
            Ok(RigMessage::DaqForceWheel(DaqForceWheel {
                load_cell_force_n,
                wheel_speed_rad_per_s,
                sync_counter,
            })) => {
                if fill(Feedback::DaqForceWheel, sync_counter, self.counts()) {
                    self.held.force_n = self.tared(load_cell_force_n);
                    self.held.wheel_rad_per_s = wheel_speed_rad_per_s;
                }
            }
            Ok(RigMessage::DaqDrumBrake(DaqDrumBrake {
                drum_speed_m_per_s,
                brake_pressure_bar,
                sync_counter,
            })) => {
                if fill(Feedback::DaqDrumBrake, sync_counter, self.counts()) {
                    self.held.drum_speed_m_per_s = drum_speed_m_per_s;
                    self.held.pressure_bar = brake_pressure_bar;
                }
            }
            Ok(RigMessage::DaqDistance(DaqDistance {
                drum_distance_m,
                sync_counter,
            })) => {
                if fill(Feedback::DaqDistance, sync_counter, self.counts()) {
                    self.held.distance_m = drum_distance_m;
                }
            }
            Ok(RigMessage::NmtState { node, state }) => {
                if state == nmt::state::BOOT_UP {
                    // A node reset itself mid-run: it is pre-operational now
                    // and sends nothing until started again.
                    self.counts().node_resets += 1;
                    *bad = true;
                    tracing::error!(
                        tick = self.tick,
                        node = node.name(),
                        "node reset during the run: restarting it"
                    );
                    let start = self.map.encode_nmt(nmt::START, node.node_id());
                    // A failed send is counted; the miss shows next tick.
                    let _ = self.send(&start);
                }
            }
            Ok(
                RigMessage::Sync { .. }
                | RigMessage::DriveCommand(_)
                | RigMessage::Valves(_)
                | RigMessage::Nmt { .. },
            ) => {
                let n = {
                    let counts = self.counts();
                    counts.foreign_frames += 1;
                    counts.foreign_frames
                };
                *bad = true;
                if n <= 4 || n.is_power_of_two() {
                    tracing::error!(
                        tick = self.tick,
                        id = frame.id,
                        "a master's frame from someone else on the bus"
                    );
                }
            }
            Err(fault) => {
                *bad = true;
                self.note_fault(&fault);
            }
        }
    }
}
