//! The viewer's own channel, [`STATUS_TOPIC`]: the run's state, the trip,
//! the applied brake slot and its controller, and the derived signals, one
//! message per shown sensor frame.

use rig_msgs::{
    BrakeCommand, Heartbeat, RunControl, SafetyState, SensorFrame, controller_from_code, role,
    slot, status, trip,
};
use serde::{Deserialize, Serialize};

use crate::derived;

/// The status channel's topic.
pub const STATUS_TOPIC: &str = "rigstack/viewer/status";
/// Its type name (and layout version), as the iceoryx2 payloads name theirs.
pub const STATUS_TYPE_NAME: &str = "rigstack::ViewerStatus/1";

/// `ViewerStatus::run_state`.
pub mod run_state {
    /// No frame of the run yet.
    pub const WAITING: u8 = 0;
    pub const RUNNING: u8 = 1;
    /// The tick owner is in its safe state (`status::SAFE_STATE`).
    pub const SAFE_STATE: u8 = 2;
    /// The run-complete frame came.
    pub const COMPLETE: u8 = 3;
}

/// A process state no beat has shown yet (`ViewerStatus::*_state`).
pub const STATE_UNSEEN: u8 = u8::MAX;
/// `ViewerStatus::brake_controller` when no slot applies.
pub const CONTROLLER_NONE: u8 = u8::MAX;

/// One status message. Strings are the names of the codes beside them,
/// for an indicator or a table without a lookup of its own.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ViewerStatus {
    /// The sensor frame this status goes with.
    pub tick: u64,
    pub time_s: f64,
    /// [`run_state`].
    pub run_state: u8,
    /// The newest `RunControl` command (`rig_msgs::run_command`), 0: none.
    pub last_command: u8,
    /// The frame's `status` bits (`rig_msgs::status`).
    pub sensor_status: u32,
    /// Why the tick owner is in its safe state (`rig_msgs::safe_state_cause`).
    pub safe_state_cause: u32,
    /// The newest `SafetyState`'s latched trip.
    pub tripped: bool,
    pub trip_reason: u32,
    pub trip_reason_name: String,
    pub trip_tick: u64,
    /// The slot whose brake command applies (`SafetyState::brake_slot`;
    /// `rig_msgs::slot::NONE`: released), and the arbiter's slots.
    pub brake_slot: u8,
    pub active_slot: u8,
    pub standby_slot: u8,
    /// The applied slot's controller (`BrakeCommand::controller`,
    /// [`CONTROLLER_NONE`] if no slot applies or none was seen) and its name
    /// (`released` when no slot applies, `unseen` without its command).
    pub brake_controller: u8,
    pub brake_controller_name: String,
    /// The applied slot's pressure demand and supply pressure (NaN: none).
    pub pressure_demand_bar: f64,
    pub supply_pressure_bar: f64,
    /// Slip λ = 1 − ωR/v (NaN below `viewer.slip_min_speed_m_per_s`).
    pub slip: f64,
    /// The drum's surface speed, the vehicle's on the rig, km/h.
    pub vehicle_speed_kmh: f64,
    /// The wheel's circumferential speed ωR, m/s and km/h.
    pub wheel_speed_m_per_s: f64,
    pub wheel_speed_kmh: f64,
    /// Samples that never reached the viewer (tick and beat-counter gaps),
    /// its own count: a slow viewer loses them, no one else.
    pub viewer_lost_samples: u64,
    /// Each role's newest heartbeat state (`rig_msgs::process_state`;
    /// [`STATE_UNSEEN`] before its first beat). The owner is the plant or
    /// `rig-io`.
    pub owner_state: u8,
    pub emulator_state: u8,
    pub brake_state: u8,
    pub watchdog_state: u8,
    pub logger_state: u8,
}

/// What the status is made of, from the messages as they arrive.
#[derive(Debug, Clone)]
pub struct Tracker {
    wheel_radius_m: f64,
    slip_min_speed_m_per_s: f64,
    run_state: u8,
    last_command: u8,
    safety: Option<SafetyState>,
    /// The newest command of each slot (0, 1).
    brake: [Option<BrakeCommand>; 2],
    states: [u8; role::COUNT],
}

impl Tracker {
    pub fn new(wheel_radius_m: f64, slip_min_speed_m_per_s: f64) -> Self {
        Tracker {
            wheel_radius_m,
            slip_min_speed_m_per_s,
            run_state: run_state::WAITING,
            last_command: 0,
            safety: None,
            brake: [None; 2],
            states: [STATE_UNSEEN; role::COUNT],
        }
    }

    pub fn run_state(&self) -> u8 {
        self.run_state
    }

    pub fn on_sensor(&mut self, frame: &SensorFrame) {
        self.run_state = if frame.status & status::RUN_COMPLETE != 0 {
            run_state::COMPLETE
        } else if frame.status & status::SAFE_STATE != 0 {
            run_state::SAFE_STATE
        } else {
            run_state::RUNNING
        };
    }

    pub fn on_safety(&mut self, safety: &SafetyState) {
        self.safety = Some(*safety);
    }

    pub fn on_brake(&mut self, command: &BrakeCommand) {
        if let Some(newest) = self.brake.get_mut(usize::from(command.slot)) {
            *newest = Some(*command);
        }
    }

    pub fn on_control(&mut self, control: &RunControl) {
        self.last_command = control.command;
    }

    pub fn on_beat(&mut self, beat: &Heartbeat) {
        if let Some(state) = self.states.get_mut(usize::from(beat.role)) {
            *state = beat.state;
        }
    }

    /// The status that goes with `frame`, the newest of everything else,
    /// and the viewer's loss count.
    pub fn status(&self, frame: &SensorFrame, viewer_lost_samples: u64) -> ViewerStatus {
        let safety = self.safety.unwrap_or(SafetyState {
            brake_slot: slot::NONE,
            active_slot: slot::NONE,
            standby_slot: slot::NONE,
            ..SafetyState::default()
        });
        let applied = self
            .brake
            .get(usize::from(safety.brake_slot))
            .copied()
            .flatten();
        let controller = applied.map_or(CONTROLLER_NONE, |b| b.controller);
        let wheel_m_per_s = derived::wheel_circumferential_speed_m_per_s(
            frame.wheel_speed_rad_per_s,
            self.wheel_radius_m,
        );
        let state = |r: u8| self.states[usize::from(r)];
        let owner = match state(role::PLANT) {
            STATE_UNSEEN => state(role::IO),
            s => s,
        };
        ViewerStatus {
            tick: frame.tick,
            time_s: frame.time_s,
            run_state: self.run_state,
            last_command: self.last_command,
            sensor_status: frame.status,
            safe_state_cause: frame.safe_state_cause,
            tripped: safety.tripped != 0,
            trip_reason: safety.trip_reason,
            trip_reason_name: trip::name(safety.trip_reason).to_owned(),
            trip_tick: safety.trip_tick,
            brake_slot: safety.brake_slot,
            active_slot: safety.active_slot,
            standby_slot: safety.standby_slot,
            brake_controller: controller,
            brake_controller_name: controller_name(safety.brake_slot, controller).to_owned(),
            pressure_demand_bar: applied.map_or(f64::NAN, |b| b.pressure_demand_bar),
            supply_pressure_bar: applied.map_or(f64::NAN, |b| b.supply_pressure_bar),
            slip: derived::slip(
                frame.drum_speed_m_per_s,
                frame.wheel_speed_rad_per_s,
                self.wheel_radius_m,
                self.slip_min_speed_m_per_s,
            ),
            vehicle_speed_kmh: frame.drum_speed_m_per_s * derived::KMH_PER_M_PER_S,
            wheel_speed_m_per_s: wheel_m_per_s,
            wheel_speed_kmh: wheel_m_per_s * derived::KMH_PER_M_PER_S,
            viewer_lost_samples,
            owner_state: owner,
            emulator_state: state(role::EMULATOR),
            brake_state: state(role::BRAKE),
            watchdog_state: state(role::WATCHDOG),
            logger_state: state(role::LOGGER),
        }
    }
}

/// The name of the applied controller: `released` when no slot applies,
/// `unseen` when the slot's commands have not reached the viewer.
fn controller_name(brake_slot: u8, controller: u8) -> &'static str {
    if brake_slot == slot::NONE {
        return "released";
    }
    controller_from_code(controller).map_or("unseen", |c| c.as_str())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_msgs::{ControllerKind, process_state};

    #[test]
    fn the_status_definition_lists_its_fields_in_order_with_ros_2_types() {
        // Written out by hand from the struct above.
        let expected = "uint64 tick\nfloat64 time_s\nuint8 run_state\nuint8 last_command\n\
            uint32 sensor_status\nuint32 safe_state_cause\nbool tripped\nuint32 trip_reason\n\
            string trip_reason_name\nuint64 trip_tick\nuint8 brake_slot\nuint8 active_slot\n\
            uint8 standby_slot\nuint8 brake_controller\nstring brake_controller_name\n\
            float64 pressure_demand_bar\nfloat64 supply_pressure_bar\nfloat64 slip\n\
            float64 vehicle_speed_kmh\nfloat64 wheel_speed_m_per_s\nfloat64 wheel_speed_kmh\n\
            uint64 viewer_lost_samples\nuint8 owner_state\nuint8 emulator_state\n\
            uint8 brake_state\nuint8 watchdog_state\nuint8 logger_state\n";
        let definition =
            rig_cdr::message_definition(&ViewerStatus::default()).expect("a flat struct");
        assert_eq!(definition, expected);
        assert_eq!(
            rig_cdr::schema_name(STATUS_TYPE_NAME),
            "rigstack/msg/ViewerStatus"
        );
    }

    #[test]
    fn a_status_round_trips_through_cdr_with_its_strings_and_nan() {
        let status = ViewerStatus {
            tick: 7,
            trip_reason_name: "stroke_limit".to_owned(),
            slip: f64::NAN,
            ..ViewerStatus::default()
        };
        let back: ViewerStatus =
            rig_cdr::decode(&rig_cdr::encode(&status).expect("encodes")).expect("decodes");
        assert_eq!(back.tick, 7);
        assert_eq!(back.trip_reason_name, "stroke_limit");
        assert!(back.slip.is_nan());
    }

    #[test]
    fn the_status_names_the_applied_slots_controller_and_the_latched_trip() {
        let mut tracker = Tracker::new(0.31, 1.0);
        let frame = SensorFrame {
            tick: 100,
            drum_speed_m_per_s: 20.0,
            wheel_speed_rad_per_s: 50.0,
            ..SensorFrame::default()
        };
        let before = tracker.status(&frame, 0);
        assert_eq!(before.brake_slot, slot::NONE);
        assert_eq!(before.brake_controller, CONTROLLER_NONE);
        assert_eq!(before.brake_controller_name, "released");
        assert_eq!(before.owner_state, STATE_UNSEEN);
        tracker.on_brake(&BrakeCommand {
            slot: 1,
            controller: ControllerKind::SlipRegulator as u8,
            pressure_demand_bar: 42.0,
            supply_pressure_bar: 120.0,
            ..BrakeCommand::default()
        });
        tracker.on_brake(&BrakeCommand {
            slot: 0,
            controller: ControllerKind::RuleBased as u8,
            ..BrakeCommand::default()
        });
        tracker.on_safety(&SafetyState {
            tripped: 1,
            trip_reason: trip::STROKE_LIMIT,
            trip_tick: 90,
            brake_slot: 1,
            ..SafetyState::default()
        });
        tracker.on_beat(&Heartbeat {
            role: role::PLANT,
            state: process_state::RUNNING,
            ..Heartbeat::default()
        });
        tracker.on_sensor(&SensorFrame {
            status: status::SAFE_STATE,
            ..frame
        });
        let s = tracker.status(&frame, 3);
        assert_eq!((s.brake_slot, s.brake_controller), (1, 3));
        assert_eq!(s.brake_controller_name, "slip_regulator");
        assert_eq!(
            (s.pressure_demand_bar, s.supply_pressure_bar),
            (42.0, 120.0)
        );
        assert!(s.tripped);
        assert_eq!(
            (s.trip_reason_name.as_str(), s.trip_tick),
            ("stroke_limit", 90)
        );
        assert_eq!(s.run_state, run_state::SAFE_STATE);
        assert_eq!(s.owner_state, process_state::RUNNING);
        assert_eq!(s.viewer_lost_samples, 3);
        // 50 rad/s x 0.31 m = 15.5 m/s against 20 m/s: slip 0.225 (by hand).
        assert!((s.slip - 0.225).abs() < 1e-12, "{}", s.slip);
        assert!((s.wheel_speed_kmh - 55.8).abs() < 1e-9);
        assert!((s.vehicle_speed_kmh - 72.0).abs() < 1e-9);
    }
}
