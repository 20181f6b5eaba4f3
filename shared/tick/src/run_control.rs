//! Run control: the supervisor's START begins the run; STOP (the run is
//! stopped) and SAFE_STOP (a critical process died) end it in the safe
//! state, each with its cause; in lockstep HOLD, SHADOW and RELEASE hold
//! the ticks for a swap (`hold.rs`).
//!
//! Until START the owner beats READY (every [`IDLE_BEAT_PERIOD`]); STOP
//! before START ends the process without a run. During the run the
//! requests are taken as they come and looked at once per tick, after the
//! tick's inputs are collected (a hold: before the tick's frame).

use std::time::Instant;

use rig_msgs::{RunControl, process_state, run_command};
use rig_node::ipc::{Connect, IpcError, Receiver, connect_all};
use rig_node::process::{Heartbeats, StopFlag};
use rig_node::session::IDLE_BEAT_PERIOD;

use crate::hold::Holds;

/// What a run-control command means before the run has started.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum BeforeStart {
    Start,
    Stop,
    Ignore,
}

pub(crate) fn before_start(command: u8) -> BeforeStart {
    match command {
        run_command::START => BeforeStart::Start,
        run_command::STOP => BeforeStart::Stop,
        _ => BeforeStart::Ignore,
    }
}

/// Beats READY until START (true) or until STOP or the stop flag (false),
/// keeping `ports` connected (`Connect`: so that tick 0 does not pay for it).
pub(crate) fn await_start(
    control: &Receiver<RunControl>,
    ports: &[&dyn Connect],
    heartbeats: &mut Heartbeats,
    stop: &StopFlag,
) -> Result<bool, IpcError> {
    loop {
        if stop.raised() {
            return Ok(false);
        }
        connect_all(ports)?;
        heartbeats.connect()?;
        heartbeats.beat(0, 0.0, process_state::READY, 0, 0)?;
        if control.wait(IDLE_BEAT_PERIOD)? {
            let mut start = false;
            while let Some(c) = control.try_receive()? {
                match before_start(c.command) {
                    BeforeStart::Start => start = true,
                    BeforeStart::Stop => return Ok(false),
                    BeforeStart::Ignore => {}
                }
            }
            if start {
                return Ok(true);
            }
        }
    }
}

/// How the run goes on after the tick's inputs are in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Ending {
    /// The tick goes on.
    No,
    /// The supervisor's STOP (`rig ctl stop`, a signal of `rig test`): the
    /// safe state for the stop (`SafeStateCause::Stopped`), one tick of it
    /// on record, then the run-complete frame.
    Stop,
    /// SAFE_STOP, or the process's own stop flag (a signal: its supervisor
    /// died, `PR_SET_PDEATHSIG`, or someone stopped it): the same, for a
    /// safe stop (`SafeStateCause::SafeStop`).
    SafeStop,
}

/// The run-control requests taken during the run.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub(crate) struct RunRequests {
    stop: bool,
    safe_stop: bool,
    /// Lockstep: the supervisor's hold and shadow (`hold.rs`).
    pub(crate) hold: Holds,
}

impl RunRequests {
    /// Takes a request received at `now`.
    pub(crate) fn take(&mut self, c: &RunControl, now: Instant) {
        match c.command {
            run_command::STOP => self.stop = true,
            run_command::SAFE_STOP => self.safe_stop = true,
            _ => self.hold.take(c, now),
        }
    }

    /// Both end the run in the safe state; the cause it records is the
    /// graver one: SAFE_STOP (a process died) before STOP, STOP (the
    /// supervisor's word) before a signal to the owner itself, which comes
    /// without it and is taken as a safe stop.
    pub(crate) fn ending(&self, stop_raised: bool) -> Ending {
        if self.safe_stop {
            Ending::SafeStop
        } else if self.stop {
            Ending::Stop
        } else if stop_raised {
            Ending::SafeStop
        } else {
            Ending::No
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_start_and_stop_count_before_the_run() {
        assert_eq!(before_start(run_command::START), BeforeStart::Start);
        assert_eq!(before_start(run_command::STOP), BeforeStart::Stop);
        assert_eq!(before_start(run_command::SAFE_STOP), BeforeStart::Ignore);
        assert_eq!(before_start(u8::MAX), BeforeStart::Ignore);
    }

    fn take(requests: &mut RunRequests, command: u8) {
        requests.take(&RunControl::new(1, command, 0), Instant::now());
    }

    #[test]
    fn the_run_goes_on_until_a_stop_is_requested() {
        let mut requests = RunRequests::default();
        assert_eq!(requests.ending(false), Ending::No);
        take(&mut requests, run_command::START);
        take(&mut requests, u8::MAX);
        assert_eq!(requests.ending(false), Ending::No);
        assert_eq!(
            requests.ending(true),
            Ending::SafeStop,
            "the stop flag ends it in the safe state"
        );
        take(&mut requests, run_command::STOP);
        assert_eq!(requests.ending(false), Ending::Stop);
        assert_eq!(
            requests.ending(true),
            Ending::Stop,
            "the supervisor's word says why"
        );
    }

    #[test]
    fn a_safe_stop_ends_the_run_as_one_even_with_a_stop_beside_it() {
        let mut requests = RunRequests::default();
        take(&mut requests, run_command::SAFE_STOP);
        assert_eq!(requests.ending(false), Ending::SafeStop);
        assert_eq!(requests.ending(true), Ending::SafeStop);
        take(&mut requests, run_command::STOP);
        assert_eq!(
            requests.ending(false),
            Ending::SafeStop,
            "a process died: that is why the rig is held"
        );
        let mut requests = RunRequests::default();
        take(&mut requests, run_command::STOP);
        take(&mut requests, run_command::SAFE_STOP);
        assert_eq!(requests.ending(false), Ending::SafeStop, "in either order");
    }

    #[test]
    fn a_hold_is_no_ending_and_a_stop_ends_the_run_while_held() {
        let mut requests = RunRequests::default();
        requests.take(&RunControl::hold(1, 0, 7), Instant::now());
        assert!(requests.hold.holds(7));
        assert_eq!(requests.ending(false), Ending::No);
        take(&mut requests, run_command::STOP);
        assert_eq!(requests.ending(false), Ending::Stop);
        assert!(requests.hold.holds(7), "the hold ends by the ending");
    }
}
