//! What the backend is told (the options) and what it names: the feedback
//! messages of a tick and the causes of its own safe state.

use std::time::Duration;

/// The feedback messages of a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feedback {
    DrivePosition = 0,
    DriveVelocity = 1,
    DaqForceWheel = 2,
    DaqDrumBrake = 3,
    DaqDistance = 4,
}

impl Feedback {
    pub const ALL: [Feedback; 5] = [
        Feedback::DrivePosition,
        Feedback::DriveVelocity,
        Feedback::DaqForceWheel,
        Feedback::DaqDrumBrake,
        Feedback::DaqDistance,
    ];
    pub const COUNT: usize = 5;

    pub fn name(self) -> &'static str {
        match self {
            Feedback::DrivePosition => "drive_tpdo1",
            Feedback::DriveVelocity => "drive_tpdo2",
            Feedback::DaqForceWheel => "daq_tpdo1",
            Feedback::DaqDrumBrake => "daq_tpdo2",
            Feedback::DaqDistance => "daq_tpdo3",
        }
    }

    pub(super) fn bit(self) -> u8 {
        1 << (self as u8)
    }
}

pub(super) const ALL_FEEDBACK: u8 = 0b1_1111;

/// Why the backend went to its safe state by itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkCause {
    /// A feedback message was missing for too many ticks in a row.
    FeedbackLost,
    /// The CAN controller reported bus-off.
    BusOff,
    /// The actuator command was not finite.
    InvalidCommand,
    /// After a drive fault, the drive could not be walked back to
    /// Operation Enabled.
    DriveNotEnabled,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IoOptions {
    /// Tick period, s.
    pub period_s: f64,
    /// How long after SYNC the tick's frames may arrive.
    pub window: Duration,
    /// Deceleration of the fail-safe velocity ramp, m/s^2.
    pub fail_safe_decel_m_per_s2: f64,
    /// Consecutive ticks a feedback message may be missing before the
    /// backend enters its safe state on its own.
    pub max_silent_ticks: u32,
    /// How many consecutive failed transmissions end the run with an error
    /// (the interface is gone; the drive's own SYNC watchdog takes over).
    pub max_tx_failures: u32,
    /// Cycles outside the run (bring-up, approach, shutdown) keep the tick
    /// period (realtime); otherwise they run as fast as the nodes answer.
    pub pace_outside_run: bool,
    /// How long each step of the drive's power state machine may take.
    pub drive_step_timeout: Duration,
}

impl IoOptions {
    /// Defaults for a tick period: the fail-safe ramps at 10 m/s^2 (a fifth
    /// of what the 5 kN drive can give the 90 kg plate, so the ramp itself
    /// never saturates it), and 20 ticks without a feedback message or 100
    /// failed sends in a row are the limits; a drive state step may take
    /// 2 s; cycles outside the run are not paced.
    pub fn new(period_s: f64, window: Duration) -> Self {
        IoOptions {
            period_s,
            window,
            fail_safe_decel_m_per_s2: 10.0,
            max_silent_ticks: 20,
            max_tx_failures: 100,
            pace_outside_run: false,
            drive_step_timeout: Duration::from_secs(2),
        }
    }
}
