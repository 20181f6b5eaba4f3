//! The check core as the process holds it: the monitor with the latched
//! trip, the limits in use (a run's, or the session's base ones between
//! runs), and the re-arm of a RESET.

use core::time::Duration;

use rig_msgs::{BrakeCommand, SafetyState, SensorFrame, trip};

use crate::heartbeat::HeartbeatAges;
use crate::monitor::{Limits, SafetyMonitor, Trip};
use crate::ports::Newest;

/// What a tick owes besides its actuator command and emulator state.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Due {
    /// A run's tick: the active slot's brake command (the arbiter's pick,
    /// `None`: none yet).
    Run { brake: Option<BrakeCommand> },
    /// An idle tick between a session's runs: no brake command; the idle
    /// stretch began at `first_tick`.
    Idle { first_tick: u64 },
}

/// One tick's messages, as the checks see them.
#[derive(Clone, Copy)]
pub(crate) struct Judged<'a> {
    pub(crate) frame: &'a SensorFrame,
    pub(crate) newest: &'a Newest,
    pub(crate) due: Due,
    pub(crate) ages: &'a HeartbeatAges,
}

impl Judged<'_> {
    fn by(self, monitor: &mut SafetyMonitor) -> SafetyState {
        let (actuator, emulator) = (self.newest.actuator.as_ref(), self.newest.emulator.as_ref());
        let (brake, first_tick) = match &self.due {
            Due::Run { brake } => (Some(brake.as_ref()), 0),
            Due::Idle { first_tick } => (None, *first_tick),
        };
        monitor.judge(self.frame, actuator, emulator, brake, self.ages, first_tick)
    }
}

pub(crate) struct Checks {
    monitor: SafetyMonitor,
    /// The limits in use: the run's (its `--set`, its scenario's `[rig]`).
    limits: Limits,
    /// A session idles on its base configuration's limits.
    base: Limits,
}

impl Checks {
    pub(crate) fn new(limits: Limits) -> Self {
        Checks {
            monitor: SafetyMonitor::with_limits(limits),
            limits,
            base: limits,
        }
    }

    pub(crate) fn monitor(&self) -> &SafetyMonitor {
        &self.monitor
    }

    /// A run's limits, from its first frame; the latched trip stays.
    pub(crate) fn start_run(&mut self, limits: Limits) {
        self.limits = limits;
        self.monitor.set_limits(limits);
    }

    /// The run is over: the base limits again.
    pub(crate) fn end_run(&mut self) {
        self.start_run(self.base);
    }

    /// Checks one tick; returns its state and the trip new at this tick.
    pub(crate) fn check(&mut self, judged: Judged) -> (SafetyState, Option<Trip>) {
        let was_tripped = self.monitor.tripped();
        let state = judged.by(&mut self.monitor);
        let new = self.monitor.trip().filter(|_| !was_tripped);
        (state, new)
    }

    /// No frame for `silence` since frame `tick`
    /// ([`SafetyMonitor::check_silence`]).
    pub(crate) fn check_silence(&mut self, tick: u64, silence: Duration) -> Option<Trip> {
        self.monitor.check_silence(tick, silence)
    }

    /// RESET of a tripped watchdog: a fresh monitor on the limits in use
    /// judges this tick on its own; cleared if every check passes, else the
    /// current failure latched. Returns whether it re-armed.
    pub(crate) fn rearm(&mut self, judged: Judged) -> bool {
        self.rearm_on(self.limits, judged)
    }

    /// Lockstep idle RESET: nothing is owed while lockstep time stands
    /// still, so the last frame's limits are judged, not how old the last
    /// command is (the run-complete frame is never answered).
    pub(crate) fn rearm_idle(&mut self, judged: Judged) -> bool {
        let idle_limits = Limits {
            max_command_age_ticks: u64::MAX,
            ..self.limits
        };
        self.rearm_on(idle_limits, judged)
    }

    fn rearm_on(&mut self, limits: Limits, judged: Judged) -> bool {
        if !self.monitor.tripped() {
            return false;
        }
        let mut fresh = SafetyMonitor::with_limits(limits);
        judged.by(&mut fresh);
        let tick = judged.frame.tick;
        match fresh.trip() {
            None => tracing::warn!(tick, "reset: every check passes; trip cleared"),
            Some(t) => tracing::error!(
                tick,
                reason = trip::name(t.reason),
                quantity = t.quantity,
                "reset refused: a check still fails"
            ),
        }
        self.monitor = fresh;
        true
    }
}
