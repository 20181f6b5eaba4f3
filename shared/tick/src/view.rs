//! The tick owner's own view of a run: the ticks it ran, the stop and the
//! safe state, kept tick by tick in a few scalars (nothing allocates or
//! fails on the tick's path) and sent once at the run's end as a
//! [`RunResult`], so the summary knows what happened when the recording
//! is short (a full disk, a dead logger).
//!
//! The stop is the summary's (`rig_analysis::summary::Summary::from_records`),
//! over the same numbers a recording holds: each tick's frame (its
//! `time_s` and `drum_distance_m`) and the phase of the brake command
//! applied to it (the slot the watchdog named; released: `HoldSpeed`).
//! So a complete recording and this view give the same stop, bit for bit.

use rig_msgs::{Phase, RunResult, SensorFrame, phase_from_code, status};

/// A frame's place in the run.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Mark {
    tick: u64,
    time_s: f64,
    distance_m: f64,
}

impl Mark {
    fn of(frame: &SensorFrame) -> Self {
        Mark {
            tick: frame.tick,
            time_s: frame.time_s,
            distance_m: frame.drum_distance_m,
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct RunView {
    /// The frame published whose brake command is not yet known.
    pending: Option<Mark>,
    /// The first tick whose phase is not `HoldSpeed`: the brake command.
    apply: Option<Mark>,
    /// The first tick from the brake command on in `Stopped`, `Release` or
    /// `Done`: the stop.
    stop: Option<Mark>,
    /// The first frame in the safe state and its cause.
    safe_state: Option<(u64, u32)>,
}

impl RunView {
    /// Frame `frame` of the run went out (the run-complete frame, which is
    /// no tick of the run, only for the safe state, as a recording has it).
    pub(crate) fn published(&mut self, frame: &SensorFrame) {
        if frame.status & status::SAFE_STATE != 0 && self.safe_state.is_none() {
            self.safe_state = Some((frame.tick, frame.safe_state_cause));
        }
        self.pending = (frame.status & status::RUN_COMPLETE == 0).then(|| Mark::of(frame));
    }

    /// The brake command of the frame just published has phase `phase`
    /// (its wire code).
    pub(crate) fn applied(&mut self, phase: u8) {
        let Some(mark) = self.pending.take() else {
            return;
        };
        let phase = phase_from_code(phase).unwrap_or(Phase::HoldSpeed);
        if self.apply.is_none() && phase != Phase::HoldSpeed {
            self.apply = Some(mark);
        }
        if self.apply.is_some()
            && self.stop.is_none()
            && matches!(phase, Phase::Stopped | Phase::Release | Phase::Done)
        {
            self.stop = Some(mark);
        }
    }

    /// The run's result: it ran ticks 0 to `at_tick - 1`, its run-complete
    /// frame is tick `at_tick` at `time_s`.
    pub(crate) fn result(&self, at_tick: u64, time_s: f64, run: u16) -> RunResult {
        let stop = self.apply.zip(self.stop);
        let (safe_state_tick, safe_state_cause) = self.safe_state.unwrap_or((0, 0));
        RunResult {
            tick: at_tick,
            time_s,
            stopping_distance_m: stop.map_or(f64::NAN, |(a, s)| s.distance_m - a.distance_m),
            stop_time_s: stop.map_or(f64::NAN, |(a, s)| s.time_s - a.time_s),
            stop_tick: stop.map_or(0, |(_, s)| s.tick),
            safe_state_tick,
            safe_state_cause,
            run,
            stop_made: u8::from(stop.is_some()),
            safe_state: u8::from(self.safe_state.is_some()),
        }
    }
}

#[cfg(test)]
mod tests {
    use rig_msgs::safe_state_cause;

    use super::*;

    fn frame(tick: u64, distance_m: f64) -> SensorFrame {
        SensorFrame {
            tick,
            time_s: tick as f64 / 1000.0,
            drum_distance_m: distance_m,
            ..SensorFrame::default()
        }
    }

    #[test]
    fn the_stop_runs_from_the_first_tick_off_hold_speed_to_the_first_stopped_one_after_it() {
        let mut view = RunView::default();
        let phases = [
            Phase::HoldSpeed,
            Phase::HoldSpeed,
            Phase::Braking,
            Phase::Braking,
            Phase::Stopped,
            Phase::Release,
        ];
        for (tick, phase) in phases.into_iter().enumerate() {
            view.published(&frame(tick as u64, 10.0 + 2.5 * tick as f64));
            view.applied(phase as u8);
        }
        let result = view.result(6, 0.006, 0);
        assert_eq!(result.stop_made, 1);
        assert_eq!(result.stop_tick, 4);
        assert_eq!(result.stopping_distance_m, 20.0 - 15.0);
        assert_eq!(result.stop_time_s, 0.004 - 0.002);
        assert_eq!(result.stop(), Some((5.0, 0.004 - 0.002)));
        assert_eq!((result.tick, result.safe_state), (6, 0));
    }

    #[test]
    fn no_stop_is_made_without_a_brake_command_or_before_the_drum_stops() {
        let mut view = RunView::default();
        view.published(&frame(0, 1.0));
        view.applied(Phase::HoldSpeed as u8);
        assert_eq!(view.result(1, 0.001, 0).stop(), None);
        view.published(&frame(1, 2.0));
        view.applied(Phase::Braking as u8);
        let result = view.result(2, 0.002, 3);
        assert_eq!(result.stop(), None);
        assert!(result.stopping_distance_m.is_nan());
        assert_eq!(result.run, 3);
    }

    #[test]
    fn the_first_frame_in_the_safe_state_is_kept_with_its_cause_and_the_closing_frame_is_no_tick() {
        let mut view = RunView::default();
        view.published(&frame(0, 0.0));
        view.applied(Phase::HoldSpeed as u8);
        let mut safe = frame(1, 0.0);
        safe.status = status::SAFE_STATE;
        safe.safe_state_cause = safe_state_cause::STOPPED;
        view.published(&safe);
        view.applied(Phase::Braking as u8);
        let mut last = frame(2, 9.0);
        last.status = status::SAFE_STATE | status::RUN_COMPLETE;
        last.safe_state_cause = safe_state_cause::WATCHDOG_TRIP;
        view.published(&last);
        view.applied(Phase::Stopped as u8);
        let result = view.result(2, 0.002, 0);
        assert_eq!(
            result.safe_state_entry(),
            Some((1, safe_state_cause::STOPPED))
        );
        assert_eq!(result.stop(), None, "the run-complete frame is no tick");
    }
}
