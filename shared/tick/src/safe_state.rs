//! The rig's safe state: when the tick owner enters it, when it leaves.
//!
//! - A latched watchdog trip enters it; the run goes on to its end so the
//!   recording shows the aftermath. A successful watchdog reset (trip
//!   cleared) leaves it, if the trip was what entered it.
//! - Lockstep: no word within [`SAFETY_TIMEOUT`](crate::SAFETY_TIMEOUT)
//!   enters it (see `pacing.rs`).
//! - Realtime: [`FailSafe`] enters it on its own when the actuator command or
//!   the watchdog's state has not been fresh for too many ticks, whatever
//!   the other processes do.
//! - SAFE_STOP enters it, records one more tick in it, and ends the run.
//! - A stop of the run (STOP: `rig ctl stop`, a signal of `rig test`) does
//!   the same, with its own cause, [`SafeStateCause::Stopped`]. That one is
//!   no fault: a session's next run leaves it at its start
//!   ([`leave_stopped`]), and a trip or a SAFE_STOP that comes while in it
//!   takes its place ([`takes_new_cause`]), to be left by a RESET instead.
//!   Every other cause carries over into the session's next runs until a
//!   RESET leaves it (a trip's) or for good (the owner's own fail-safe, a
//!   SAFE_STOP: the session is broken).
//!
//! Every frame in the safe state carries its cause
//! (`SensorFrame::safe_state_cause`), so the recording, and from it the
//! summary, says why: the owner's own fail-safe is never silent.

use rig_msgs::{ActuatorCommand, BrakeCommand, SafetyState, SensorFrame, safe_state_cause, status};
use rig_node::ipc::IpcError;

use crate::{OwnerStats, RigBackend, TickOwnerError, tick_time_s};

/// Why the owner entered its safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SafeStateCause {
    WatchdogTrip,
    /// Lockstep: no command or safety state within
    /// [`SAFETY_TIMEOUT`](crate::SAFETY_TIMEOUT).
    SafetyTimeout,
    /// Realtime: the actuator command went stale.
    StaleActuatorCommand,
    /// Realtime: the watchdog's state went stale.
    WatchdogLost,
    /// The supervisor's SAFE_STOP (a critical process died).
    SafeStop,
    /// The supervisor's STOP of the run (`rig ctl stop`, a signal of
    /// `rig test`): no fault.
    Stopped,
}

impl SafeStateCause {
    /// Its code on the wire (`SensorFrame::safe_state_cause`).
    pub fn code(self) -> u32 {
        match self {
            SafeStateCause::WatchdogTrip => safe_state_cause::WATCHDOG_TRIP,
            SafeStateCause::SafetyTimeout => safe_state_cause::SAFETY_TIMEOUT,
            SafeStateCause::StaleActuatorCommand => safe_state_cause::STALE_ACTUATOR_COMMAND,
            SafeStateCause::WatchdogLost => safe_state_cause::WATCHDOG_LOST,
            SafeStateCause::SafeStop => safe_state_cause::SAFE_STOP,
            SafeStateCause::Stopped => safe_state_cause::STOPPED,
        }
    }
}

/// Writes why the rig is in its safe state into a frame that says it is
/// (`status::SAFE_STATE`): the owner's recorded `cause`, or, with none, the
/// backend's own (rig-io on a bus-off or a silent drive). So the recording,
/// and from it the summary, says why.
pub(crate) fn stamp(frame: &mut SensorFrame, cause: Option<SafeStateCause>) {
    frame.safe_state_cause = if frame.status & status::SAFE_STATE == 0 {
        safe_state_cause::NONE
    } else {
        cause.map_or(safe_state_cause::BACKEND, SafeStateCause::code)
    };
}

/// The local fail-safe of a realtime owner, clock-free: it is fed the tick
/// and the ticks of the newest actuator command and safety state, and says
/// when the rig must go to its safe state on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FailSafe {
    /// An actuator command older than this many ticks is stale.
    pub max_command_age_ticks: u64,
    /// A safety state older than this many ticks means the watchdog is lost.
    pub max_safety_age_ticks: u64,
}

impl FailSafe {
    /// Realtime limits at `rate_hz`: 50 ms for the actuator command (the
    /// watchdog's own limit is 20 ms, so it names the problem first) and
    /// 200 ms for the watchdog (its heartbeat limit is 100 ms).
    pub fn realtime(rate_hz: f64) -> Self {
        FailSafe {
            max_command_age_ticks: (0.05 * rate_hz).ceil() as u64,
            max_safety_age_ticks: (0.2 * rate_hz).ceil() as u64,
        }
    }

    /// The reason to enter the safe state at `tick`, if any. Before the
    /// first message of a kind, its age counts from tick 0.
    pub fn check(
        &self,
        tick: u64,
        newest_command_tick: Option<u64>,
        newest_safety_tick: Option<u64>,
    ) -> Option<SafeStateCause> {
        let age = |newest: Option<u64>| tick.saturating_sub(newest.unwrap_or(0));
        if age(newest_command_tick) > self.max_command_age_ticks {
            Some(SafeStateCause::StaleActuatorCommand)
        } else if age(newest_safety_tick) > self.max_safety_age_ticks {
            Some(SafeStateCause::WatchdogLost)
        } else {
            None
        }
    }
}

/// What the watchdog's newest state asks of the safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum WatchdogTransition {
    /// A trip (with its `trip` reason) while out of the safe state: enter.
    Trip { reason: u32 },
    /// The trip that entered the safe state is cleared: leave.
    Cleared,
}

/// Whether a new cause puts the rig in its safe state now: it is out of
/// it, or in a stop's, which is no fault's. (A trip or a SAFE_STOP in the
/// idle after a stop is then why the rig is held, and a RESET, not the next
/// run's start, is what leaves it.)
pub(crate) fn takes_new_cause(in_safe_state: bool, cause: Option<SafeStateCause>) -> bool {
    !in_safe_state || cause == Some(SafeStateCause::Stopped)
}

/// The transition the watchdog's newest state `safety` calls for, given
/// whether the rig is in its safe state and why it entered it. A safe state
/// entered for another cause than a trip is not left on a cleared trip.
pub(crate) fn on_watchdog(
    safety: Option<&SafetyState>,
    in_safe_state: bool,
    cause: Option<SafeStateCause>,
) -> Option<WatchdogTransition> {
    let safety = safety?;
    if safety.tripped != 0 && takes_new_cause(in_safe_state, cause) {
        Some(WatchdogTransition::Trip {
            reason: safety.trip_reason,
        })
    } else if safety.tripped == 0 && in_safe_state && cause == Some(SafeStateCause::WatchdogTrip) {
        Some(WatchdogTransition::Cleared)
    } else {
        None
    }
}

/// Enters the safe state at `tick` for `cause`: the first entry's tick and
/// the newest cause go on record.
pub(crate) fn enter<B: RigBackend>(
    backend: &mut B,
    stats: &mut OwnerStats,
    tick: u64,
    cause: SafeStateCause,
) -> Result<(), TickOwnerError<B::Error>> {
    backend
        .enter_safe_state()
        .map_err(TickOwnerError::Backend)?;
    stats.safe_state_at.get_or_insert(tick);
    stats.safe_state_cause = Some(cause);
    Ok(())
}

/// Leaves the safe state (the watchdog's trip was cleared, or a session's
/// run starts after a stop).
pub(crate) fn leave<B: RigBackend>(
    backend: &mut B,
    stats: &mut OwnerStats,
) -> Result<(), TickOwnerError<B::Error>> {
    backend
        .leave_safe_state()
        .map_err(TickOwnerError::Backend)?;
    stats.safe_state_cause = None;
    Ok(())
}

/// A session's run starts: a safe state a stop entered is left, since
/// nothing is wrong and runs start out of it; one of any other cause stays.
/// Whether it was left.
pub(crate) fn leave_stopped<B: RigBackend>(
    backend: &mut B,
    stats: &mut OwnerStats,
) -> Result<bool, TickOwnerError<B::Error>> {
    let stopped =
        backend.in_safe_state() && stats.safe_state_cause == Some(SafeStateCause::Stopped);
    if stopped {
        leave(backend, stats)?;
    }
    Ok(stopped)
}

/// The run ends at `tick`, whose frame is out (SAFE_STOP or a stop, seen
/// once the tick's inputs were in): enters the safe state for `cause`
/// (unless in it: its cause stays), applies held commands to `tick`,
/// samples and `publish`es tick `tick + 1` and applies held commands to it
/// too, so one tick of the safe state is on record. Returns the tick of
/// the run-complete frame.
pub(crate) fn end_run<B: RigBackend>(
    backend: &mut B,
    stats: &mut OwnerStats,
    tick: u64,
    cause: SafeStateCause,
    rate_hz: f64,
    publish: impl FnMut(SensorFrame) -> Result<(), IpcError>,
) -> Result<u64, TickOwnerError<B::Error>> {
    if !backend.in_safe_state() {
        enter(backend, stats, tick, cause)?;
    }
    let held = held_command(tick, rate_hz);
    backend
        .apply(&held, &BrakeCommand::released(tick, held.time_s))
        .map_err(TickOwnerError::Backend)?;
    record_held_tick(backend, stats, tick + 1, &held, rate_hz, publish)
}

/// The run ends before frame `tick` is out (lockstep: a stop while the
/// frame is held for a swap): enters the safe state for `cause` (unless in
/// it), and frame `tick` is the tick of it on record, held commands
/// applied. Returns the tick of the run-complete frame.
pub(crate) fn end_run_before_frame<B: RigBackend>(
    backend: &mut B,
    stats: &mut OwnerStats,
    tick: u64,
    cause: SafeStateCause,
    rate_hz: f64,
    publish: impl FnMut(SensorFrame) -> Result<(), IpcError>,
) -> Result<u64, TickOwnerError<B::Error>> {
    if !backend.in_safe_state() {
        enter(backend, stats, tick, cause)?;
    }
    let held = held_command(tick, rate_hz);
    record_held_tick(backend, stats, tick, &held, rate_hz, publish)
}

/// The actuator command held to the run's end: the end's tick stamp on
/// every tick after it.
fn held_command(tick: u64, rate_hz: f64) -> ActuatorCommand {
    ActuatorCommand {
        tick,
        time_s: tick_time_s(tick, rate_hz),
        ..ActuatorCommand::default()
    }
}

/// Samples and `publish`es frame `tick` in the safe state and applies the
/// `held` command and a released brake to it; returns the next tick.
fn record_held_tick<B: RigBackend>(
    backend: &mut B,
    stats: &OwnerStats,
    tick: u64,
    held: &ActuatorCommand,
    rate_hz: f64,
    mut publish: impl FnMut(SensorFrame) -> Result<(), IpcError>,
) -> Result<u64, TickOwnerError<B::Error>> {
    let time_s = tick_time_s(tick, rate_hz);
    let mut frame = backend
        .sample(tick, time_s)
        .map_err(TickOwnerError::Backend)?;
    stamp(&mut frame, stats.safe_state_cause);
    publish(frame)?;
    backend
        .apply(held, &BrakeCommand::released(tick, time_s))
        .map_err(TickOwnerError::Backend)?;
    Ok(tick + 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_msgs::{slot, trip};

    /// A backend that records what the loop does to it.
    #[derive(Debug, Default)]
    struct FakeRig {
        safe: bool,
        calls: Vec<String>,
    }

    impl RigBackend for FakeRig {
        type Error = std::convert::Infallible;

        fn sample(&mut self, tick: u64, time_s: f64) -> Result<SensorFrame, Self::Error> {
            self.calls.push(format!("sample {tick}"));
            Ok(SensorFrame {
                tick,
                time_s,
                status: if self.safe { status::SAFE_STATE } else { 0 },
                ..SensorFrame::default()
            })
        }

        fn apply(
            &mut self,
            actuator: &ActuatorCommand,
            brake: &BrakeCommand,
        ) -> Result<(), Self::Error> {
            self.calls.push(format!(
                "apply actuator {} brake {} released {}",
                actuator.tick,
                brake.tick,
                brake.slot == slot::NONE
            ));
            Ok(())
        }

        fn enter_safe_state(&mut self) -> Result<(), Self::Error> {
            self.calls.push("enter".into());
            self.safe = true;
            Ok(())
        }

        fn leave_safe_state(&mut self) -> Result<(), Self::Error> {
            self.calls.push("leave".into());
            self.safe = false;
            Ok(())
        }

        fn in_safe_state(&self) -> bool {
            self.safe
        }
    }

    fn safety(tripped: bool) -> SafetyState {
        SafetyState {
            tripped: u8::from(tripped),
            trip_reason: if tripped {
                trip::STALE_BRAKE_COMMAND
            } else {
                0
            },
            ..SafetyState::default()
        }
    }

    #[test]
    fn fail_safe_trips_on_a_stale_command_before_a_lost_watchdog() {
        let fs = FailSafe::realtime(1000.0);
        assert_eq!(fs.max_command_age_ticks, 50);
        assert_eq!(fs.check(100, Some(60), Some(100)), None);
        assert_eq!(
            fs.check(100, Some(49), Some(100)),
            Some(SafeStateCause::StaleActuatorCommand)
        );
        assert_eq!(
            fs.check(1000, Some(1000), Some(799)),
            Some(SafeStateCause::WatchdogLost)
        );
        assert_eq!(fs.check(1000, Some(1000), Some(800)), None);
    }

    #[test]
    fn fail_safe_counts_ages_from_tick_zero_before_the_first_message() {
        let fs = FailSafe::realtime(1000.0);
        assert_eq!(fs.check(50, None, None), None);
        assert_eq!(
            fs.check(51, None, None),
            Some(SafeStateCause::StaleActuatorCommand)
        );
        assert_eq!(
            fs.check(201, Some(201), None),
            Some(SafeStateCause::WatchdogLost)
        );
    }

    #[test]
    fn a_watchdog_trip_enters_the_safe_state_once() {
        let tripped = safety(true);
        assert_eq!(
            on_watchdog(Some(&tripped), false, None),
            Some(WatchdogTransition::Trip {
                reason: trip::STALE_BRAKE_COMMAND
            })
        );
        assert_eq!(
            on_watchdog(Some(&tripped), true, Some(SafeStateCause::WatchdogTrip)),
            None,
            "already in the safe state"
        );
        assert_eq!(on_watchdog(None, false, None), None, "no word, no trip");
        assert_eq!(on_watchdog(Some(&safety(false)), false, None), None);
    }

    #[test]
    fn a_cleared_trip_leaves_only_a_safe_state_the_trip_entered() {
        let cleared = safety(false);
        assert_eq!(
            on_watchdog(Some(&cleared), true, Some(SafeStateCause::WatchdogTrip)),
            Some(WatchdogTransition::Cleared)
        );
        for cause in [
            SafeStateCause::SafetyTimeout,
            SafeStateCause::StaleActuatorCommand,
            SafeStateCause::WatchdogLost,
            SafeStateCause::SafeStop,
            SafeStateCause::Stopped,
        ] {
            assert_eq!(on_watchdog(Some(&cleared), true, Some(cause)), None);
        }
    }

    #[test]
    fn a_trip_while_in_a_stops_safe_state_takes_its_place_and_no_other_cause_does() {
        let tripped = safety(true);
        let stopped = Some(SafeStateCause::Stopped);
        assert_eq!(
            on_watchdog(Some(&tripped), true, stopped),
            Some(WatchdogTransition::Trip {
                reason: trip::STALE_BRAKE_COMMAND
            })
        );
        assert!(takes_new_cause(false, None));
        assert!(takes_new_cause(true, stopped));
        for cause in [
            None,
            Some(SafeStateCause::WatchdogTrip),
            Some(SafeStateCause::SafetyTimeout),
            Some(SafeStateCause::WatchdogLost),
            Some(SafeStateCause::SafeStop),
        ] {
            assert!(!takes_new_cause(true, cause), "{cause:?} stays");
            assert_eq!(on_watchdog(Some(&tripped), true, cause), None);
        }
    }

    #[test]
    fn entering_records_the_first_tick_and_the_newest_cause() {
        let mut rig = FakeRig::default();
        let mut stats = OwnerStats::default();
        enter(&mut rig, &mut stats, 10, SafeStateCause::WatchdogTrip).expect("infallible");
        assert!(rig.safe);
        leave(&mut rig, &mut stats).expect("infallible");
        assert!(!rig.safe);
        assert_eq!(stats.safe_state_cause, None);
        enter(&mut rig, &mut stats, 20, SafeStateCause::SafetyTimeout).expect("infallible");
        assert_eq!(stats.safe_state_at, Some(10));
        assert_eq!(stats.safe_state_cause, Some(SafeStateCause::SafetyTimeout));
        assert_eq!(rig.calls, ["enter", "leave", "enter"]);
    }

    #[test]
    fn safe_stop_records_one_more_tick_in_the_safe_state() {
        let mut rig = FakeRig::default();
        let mut stats = OwnerStats::default();
        let mut published = Vec::new();
        let cause = SafeStateCause::SafeStop;
        let complete_at = end_run(&mut rig, &mut stats, 5, cause, 1000.0, |f| {
            published.push(f.tick);
            Ok(())
        })
        .expect("infallible");
        assert_eq!(complete_at, 7, "the run-complete frame follows tick 6");
        assert_eq!(published, [6]);
        assert_eq!(
            rig.calls,
            [
                "enter",
                "apply actuator 5 brake 5 released true",
                "sample 6",
                "apply actuator 5 brake 6 released true",
            ]
        );
        assert_eq!(stats.safe_state_at, Some(5));
        assert_eq!(stats.safe_state_cause, Some(SafeStateCause::SafeStop));
    }

    #[test]
    fn a_frame_in_the_safe_state_carries_its_cause_and_others_none() {
        let mut frame = SensorFrame {
            status: status::SAFE_STATE,
            ..SensorFrame::default()
        };
        stamp(&mut frame, Some(SafeStateCause::WatchdogLost));
        assert_eq!(frame.safe_state_cause, safe_state_cause::WATCHDOG_LOST);
        stamp(&mut frame, None);
        assert_eq!(frame.safe_state_cause, safe_state_cause::BACKEND);
        frame.status = 0;
        stamp(&mut frame, Some(SafeStateCause::WatchdogLost));
        assert_eq!(frame.safe_state_cause, safe_state_cause::NONE);
    }

    #[test]
    fn safe_stop_in_the_safe_state_keeps_its_cause() {
        let mut rig = FakeRig {
            safe: true,
            ..FakeRig::default()
        };
        let mut stats = OwnerStats {
            safe_state_at: Some(3),
            safe_state_cause: Some(SafeStateCause::WatchdogTrip),
            ..OwnerStats::default()
        };
        for cause in [SafeStateCause::SafeStop, SafeStateCause::Stopped] {
            rig.calls.clear();
            end_run(&mut rig, &mut stats, 5, cause, 1000.0, |_| Ok(())).expect("infallible");
            assert_eq!(
                rig.calls.first().map(String::as_str),
                Some("apply actuator 5 brake 5 released true")
            );
            assert_eq!(stats.safe_state_at, Some(3));
            assert_eq!(stats.safe_state_cause, Some(SafeStateCause::WatchdogTrip));
        }
    }

    #[test]
    fn a_stop_ends_the_run_in_the_safe_state_with_its_own_cause_on_record() {
        let mut rig = FakeRig::default();
        let mut stats = OwnerStats::default();
        let mut published = Vec::new();
        let cause = SafeStateCause::Stopped;
        let complete_at = end_run(&mut rig, &mut stats, 5, cause, 1000.0, |f| {
            published.push(f);
            Ok(())
        })
        .expect("infallible");
        assert_eq!(complete_at, 7, "the run-complete frame follows tick 6");
        assert_eq!(
            rig.calls,
            [
                "enter",
                "apply actuator 5 brake 5 released true",
                "sample 6",
                "apply actuator 5 brake 6 released true",
            ]
        );
        let [frame] = published.as_slice() else {
            panic!("one frame: {published:?}");
        };
        assert_eq!(frame.tick, 6);
        assert_ne!(frame.status & status::SAFE_STATE, 0);
        assert_eq!(frame.safe_state_cause, safe_state_cause::STOPPED);
        assert_eq!(stats.safe_state_at, Some(5));
        assert_eq!(stats.safe_state_cause, Some(cause));
    }

    #[test]
    fn a_stop_before_a_held_frame_records_that_frame_in_the_safe_state() {
        let mut rig = FakeRig::default();
        let mut stats = OwnerStats::default();
        let mut published = Vec::new();
        let cause = SafeStateCause::Stopped;
        let complete_at = end_run_before_frame(&mut rig, &mut stats, 5, cause, 1000.0, |f| {
            published.push(f);
            Ok(())
        })
        .expect("infallible");
        assert_eq!(complete_at, 6, "the run-complete frame follows tick 5");
        assert_eq!(
            rig.calls,
            [
                "enter",
                "sample 5",
                "apply actuator 5 brake 5 released true"
            ]
        );
        let [frame] = published.as_slice() else {
            panic!("one frame: {published:?}");
        };
        assert_eq!(frame.tick, 5);
        assert_ne!(frame.status & status::SAFE_STATE, 0);
        assert_eq!(frame.safe_state_cause, safe_state_cause::STOPPED);
        assert_eq!(stats.safe_state_at, Some(5));
    }

    #[test]
    fn a_sessions_next_run_leaves_a_safe_state_only_a_stop_entered() {
        let mut rig = FakeRig::default();
        let mut stats = OwnerStats::default();
        assert!(!leave_stopped(&mut rig, &mut stats).expect("infallible"));
        assert!(rig.calls.is_empty(), "out of the safe state: nothing to do");
        enter(&mut rig, &mut stats, 5, SafeStateCause::Stopped).expect("infallible");
        assert!(leave_stopped(&mut rig, &mut stats).expect("infallible"));
        assert!(!rig.safe);
        assert_eq!(stats.safe_state_cause, None);
        for cause in [
            SafeStateCause::WatchdogTrip,
            SafeStateCause::SafetyTimeout,
            SafeStateCause::StaleActuatorCommand,
            SafeStateCause::WatchdogLost,
            SafeStateCause::SafeStop,
        ] {
            enter(&mut rig, &mut stats, 5, cause).expect("infallible");
            assert!(!leave_stopped(&mut rig, &mut stats).expect("infallible"));
            assert!(rig.safe, "{cause:?} carries over");
            assert_eq!(stats.safe_state_cause, Some(cause));
        }
    }
}
