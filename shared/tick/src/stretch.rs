//! What the owner ticks: a **run** (ticks 0, 1, ... to its run-complete
//! frame) or a session's **idle** between runs (realtime: ticks
//! `IDLE_TICK_BASE + n`, a run with no brake and no recording that run
//! control ends, not its scenario). Both go through one tick
//! (`TickOwner::tick`); a [`Stretch`] says what differs.

use core::time::Duration;
use std::time::Instant;

use rig_arbiter::Timing;
use rig_config::RigConfig;
use rig_msgs::{IDLE_TICK_BASE, process_state, slot, status};
use rig_node::process::Clock;
use rig_node::session::BeatTimer;

use crate::pacing::Pacing;
use crate::safe_state::FailSafe;

/// The stretch being ticked, with the settings of the run it is (an idle
/// keeps the last run's, or the process's before the first run).
#[derive(Debug)]
pub(crate) struct Stretch {
    pub(crate) pacing: Pacing,
    pub(crate) fail_safe: FailSafe,
    pub(crate) rate_hz: f64,
    pub(crate) period: Duration,
    pub(crate) kind: Kind,
}

#[derive(Debug)]
pub(crate) enum Kind {
    Run(RunLimits),
    /// A session between runs: what its beats say.
    Idle(IdleBeats),
}

/// Where a run ends besides its brake sequence: at its tick limit, or once
/// the rig has held the safe state of a watchdog trip for
/// `hold_after_trip_ticks` (`Scenario::hold_after_trip_s`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct RunLimits {
    pub(crate) max_ticks: u64,
    pub(crate) hold_after_trip_ticks: u64,
    /// The tick after which a latched trip ends the run (none untripped).
    trip_ends_after: Option<u64>,
}

impl RunLimits {
    pub(crate) fn new(max_ticks: u64, hold_after_trip_ticks: u64) -> Self {
        RunLimits {
            max_ticks,
            hold_after_trip_ticks,
            trip_ends_after: None,
        }
    }
}

/// What the owner says between runs, at most every
/// [`IDLE_BEAT_PERIOD`](rig_node::session::IDLE_BEAT_PERIOD): IDLE with its
/// newest idle tick (lockstep, which ticks none: the last run's
/// run-complete tick), or READY / FAILED after a PREPARE with the tick it
/// had then. Their counts are those of the run they name (the beat's
/// `run`): IDLE the last run's, READY / FAILED the prepared run's, none
/// yet; the idle's own deadline misses are not a run's (`session.rs`).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct IdleBeats {
    state: u8,
    tick: u64,
    time_s: f64,
    deadline_misses: u64,
    timer: BeatTimer,
}

/// A beat to send: the last tick handled, the state, and the deadline
/// misses of the run the beat names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Beat {
    pub(crate) tick: u64,
    pub(crate) time_s: f64,
    pub(crate) state: u8,
    pub(crate) deadline_misses: u64,
}

impl IdleBeats {
    /// IDLE at `tick` (`time_s`) after a run with `deadline_misses` (0
    /// before the first run).
    pub(crate) fn at(tick: u64, time_s: f64, deadline_misses: u64) -> Self {
        IdleBeats {
            state: process_state::IDLE,
            tick,
            time_s,
            deadline_misses,
            timer: BeatTimer::default(),
        }
    }

    /// From now on the beats say `state` about the run just prepared
    /// (which has no count yet), the next one at once.
    pub(crate) fn say(&mut self, state: u8) {
        self.state = state;
        self.deadline_misses = 0;
        self.timer = BeatTimer::default();
    }

    /// The tick and time the beats carry.
    pub(crate) fn tick(&self) -> (u64, f64) {
        (self.tick, self.time_s)
    }

    /// The deadline misses the beats carry: their run's.
    pub(crate) fn deadline_misses(&self) -> u64 {
        self.deadline_misses
    }

    /// Idle tick `tick` is done: IDLE beats carry it.
    fn follow(&mut self, tick: u64, time_s: f64) {
        if self.state == process_state::IDLE {
            self.tick = tick;
            self.time_s = time_s;
        }
    }

    /// The beat due now, if one is.
    pub(crate) fn due(&mut self) -> Option<Beat> {
        self.timer.due().then_some(Beat {
            tick: self.tick,
            time_s: self.time_s,
            state: self.state,
            deadline_misses: self.deadline_misses,
        })
    }
}

impl Stretch {
    /// A run within `limits` on `config`; pacing starts now (a realtime
    /// run's deadlines count from here).
    pub(crate) fn run(clock: Clock, config: &RigConfig, limits: RunLimits) -> Self {
        let period = Duration::from_secs_f64(config.sample_period_s());
        Stretch {
            pacing: Pacing::new(clock, Instant::now(), period),
            fail_safe: FailSafe::realtime(config.emulation.rate_hz),
            rate_hz: config.emulation.rate_hz,
            period,
            kind: Kind::Run(limits),
        }
    }

    /// Idle from tick `first` on, at this stretch's rate, saying `beats`;
    /// pacing starts now.
    pub(crate) fn idle(&self, clock: Clock, first: u64, beats: IdleBeats) -> Self {
        Stretch {
            pacing: Pacing::from_tick(clock, Instant::now(), self.period, first),
            fail_safe: self.fail_safe,
            rate_hz: self.rate_hz,
            period: self.period,
            kind: Kind::Idle(beats),
        }
    }

    pub(crate) fn is_idle(&self) -> bool {
        matches!(self.kind, Kind::Idle(_))
    }

    /// The idle's beats (none in a run).
    pub(crate) fn idle_beats(&mut self) -> Option<&mut IdleBeats> {
        match &mut self.kind {
            Kind::Idle(beats) => Some(beats),
            Kind::Run(_) => None,
        }
    }

    /// The time of `tick` on the stretch's clock: a run's from its tick 0,
    /// an idle's from the session's first idle tick.
    pub(crate) fn time_s(&self, tick: u64) -> f64 {
        let n = match self.kind {
            Kind::Run(_) => tick,
            Kind::Idle(_) => tick - IDLE_TICK_BASE,
        };
        crate::tick_time_s(n, self.rate_hz)
    }

    /// The status bits of the stretch's frames.
    pub(crate) fn status(&self) -> u32 {
        match self.kind {
            Kind::Run(_) => 0,
            Kind::Idle(_) => status::IDLE,
        }
    }

    /// The brake slot applied of the one the watchdog names: none while
    /// idle (the brake released).
    pub(crate) fn brake_slot(&self, named: u8) -> u8 {
        match self.kind {
            Kind::Run(_) => named,
            Kind::Idle(_) => slot::NONE,
        }
    }

    /// The beat due after tick `tick` (`time_s`) with `deadline_misses`
    /// so far: a run's every tick (RUNNING; `Heartbeats` thins them out),
    /// an idle's as [`IdleBeats`] (the idle's misses are no run's).
    pub(crate) fn beat_after(
        &mut self,
        tick: u64,
        time_s: f64,
        deadline_misses: u64,
    ) -> Option<Beat> {
        match &mut self.kind {
            Kind::Run(_) => Some(Beat {
                tick,
                time_s,
                state: process_state::RUNNING,
                deadline_misses,
            }),
            Kind::Idle(beats) => {
                beats.follow(tick, time_s);
                beats.due()
            }
        }
    }

    /// The run's tick limit; an idle has none.
    pub(crate) fn max_ticks(&self) -> Option<u64> {
        match self.kind {
            Kind::Run(limits) => Some(limits.max_ticks),
            Kind::Idle(_) => None,
        }
    }

    /// The watchdog tripped at `tick` (the safe state from the next frame
    /// on): the run ends after its hold, unless the trip is cleared first.
    pub(crate) fn tripped(&mut self, tick: u64) {
        if let Kind::Run(limits) = &mut self.kind {
            limits.trip_ends_after = Some(tick + limits.hold_after_trip_ticks);
        }
    }

    /// The trip was cleared (`rig ctl reset`): the run goes on.
    pub(crate) fn trip_cleared(&mut self) {
        if let Kind::Run(limits) = &mut self.kind {
            limits.trip_ends_after = None;
        }
    }

    /// Whether a latched trip ends the run after tick `tick`.
    pub(crate) fn trip_hold_over(&self, tick: u64) -> bool {
        matches!(self.kind, Kind::Run(RunLimits { trip_ends_after: Some(end), .. }) if tick >= end)
    }

    /// How the brake arbiter's freshness rules see the pacing.
    pub(crate) fn arbiter_timing(&self) -> Timing {
        self.pacing.arbiter_timing()
    }
}

#[cfg(test)]
mod tests {
    use rig_config::scenario::Scenario;

    use super::*;

    #[test]
    fn idle_beats_follow_the_idle_ticks_until_a_prepare_and_then_keep_that_tick_and_count_their_runs_misses()
     {
        let mut beats = IdleBeats::at(500, 0.5, 7);
        let beat = |tick, time_s, state, deadline_misses| Beat {
            tick,
            time_s,
            state,
            deadline_misses,
        };
        assert_eq!(
            beats.due(),
            Some(beat(500, 0.5, process_state::IDLE, 7)),
            "IDLE with the last run's misses"
        );
        assert_eq!(beats.due(), None, "at most one per period");
        beats.follow(IDLE_TICK_BASE + 3, 0.003);
        assert_eq!(beats.tick(), (IDLE_TICK_BASE + 3, 0.003));
        beats.say(process_state::READY);
        beats.follow(IDLE_TICK_BASE + 4, 0.004);
        assert_eq!(
            beats.due(),
            Some(beat(IDLE_TICK_BASE + 3, 0.003, process_state::READY, 0)),
            "said at once, with the tick of the PREPARE; the prepared run has no miss yet"
        );
    }

    /// abs-stop on the shipped rig.
    fn abs_stop() -> (RigConfig, Scenario) {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let source =
            rig_config::ConfigSource::read(root.join("config/rig.toml")).expect("rig.toml");
        let scenario =
            Scenario::load(root.join("config/scenarios/abs-stop.toml")).expect("abs-stop");
        let config = scenario.rig_config(&source, &[]).expect("config");
        (config, scenario)
    }

    #[test]
    fn an_idle_is_a_run_with_idle_frames_no_brake_and_no_tick_limit_on_the_idle_clock() {
        let (config, scenario) = abs_stop();
        let max_ticks = rig_model::cores::max_ticks(&config, &scenario);
        let mut run = Stretch::run(Clock::Realtime, &config, RunLimits::new(max_ticks, 1000));
        let rate_hz = config.emulation.rate_hz;
        assert_eq!(run.status(), 0);
        assert_eq!(run.brake_slot(1), 1);
        assert_eq!(run.max_ticks(), Some(max_ticks));
        assert_eq!(run.time_s(250), 250.0 / rate_hz);
        let running = run.beat_after(7, 0.007, 2).expect("a run's beat");
        assert_eq!(
            (running.tick, running.state, running.deadline_misses),
            (7, process_state::RUNNING, 2)
        );
        let mut idle = run.idle(
            Clock::Realtime,
            IDLE_TICK_BASE + 40,
            IdleBeats::at(9, 0.009, 3),
        );
        assert!(idle.is_idle());
        assert_eq!(idle.status(), status::IDLE);
        assert_eq!(idle.brake_slot(1), slot::NONE);
        assert_eq!(idle.max_ticks(), None);
        assert_eq!(idle.time_s(IDLE_TICK_BASE + 40), 40.0 / rate_hz);
        assert_eq!(idle.fail_safe, run.fail_safe, "the last run's limits");
        let idle_beat = idle
            .beat_after(IDLE_TICK_BASE + 40, 0.04, 50)
            .expect("an idle's first beat");
        assert_eq!(
            (idle_beat.tick, idle_beat.state),
            (IDLE_TICK_BASE + 40, process_state::IDLE)
        );
        assert_eq!(
            idle_beat.deadline_misses, 3,
            "the last run's misses, not the idle's own"
        );
    }

    #[test]
    fn a_trip_ends_the_run_after_its_hold_unless_it_is_cleared_first_and_never_ends_an_idle() {
        let (config, _) = abs_stop();
        let mut run = Stretch::run(Clock::Lockstep, &config, RunLimits::new(30_000, 1000));
        assert!(!run.trip_hold_over(29_000), "untripped: no end");
        run.tripped(842);
        assert!(!run.trip_hold_over(1841), "999 ticks of the safe state");
        assert!(run.trip_hold_over(1842), "the 1000th ends it");
        run.trip_cleared();
        assert!(!run.trip_hold_over(1842), "cleared: the run goes on");
        run.tripped(5000);
        assert!(run.trip_hold_over(6000), "a second trip holds afresh");
        let mut idle = run.idle(Clock::Lockstep, IDLE_TICK_BASE, IdleBeats::default());
        idle.tripped(IDLE_TICK_BASE);
        assert!(
            !idle.trip_hold_over(IDLE_TICK_BASE + 5000),
            "run control ends an idle"
        );
    }
}
