//! Pacing: when the tick owner moves on from tick k to applying it (step 4
//! of the run protocol, `docs/src/architecture.md`; here the details).
//!
//! - **Lockstep**: tick k goes on once actuator command k and safety state
//!   k are in. The watchdog publishes its state after the controller's
//!   command or after declaring it stale, so safety k comes last and is what
//!   the owner waits on. The brake command the state names reaches the
//!   owner through its own queue, which the controller fills after (or
//!   while) it fills the watchdog's: a controller preempted in between
//!   leaves the owner with safety k but not yet command k, so the owner
//!   then polls for it, at most [`BRAKE_GRACE`] ([`Lockstep::brake_step`]);
//!   applying the released brake instead made a loaded machine's runs
//!   differ. No word for [`SAFETY_TIMEOUT`]: the safe state on
//!   its own, and from then on the owner waits for the actuator command
//!   alone. It then keeps within [`LOCKSTEP_LOGGER_WINDOW`] ticks of the
//!   logger so the recording is complete; a logger that does not keep up
//!   within [`LOGGER_TIMEOUT`] is given up on until it is back within the
//!   window, so a dead logger costs one timeout, not one per tick.
//! - **Realtime**: the owner is the tick source. It ticks at the emulation
//!   rate on absolute deadlines and never waits for a reader beyond them;
//!   until the deadline it waits on the actuator topic to time the tick's
//!   command.
//!
//! Either way, a tick applied without the actuator command computed from
//! its own frame is a deadline miss; the newest command is used.
//!
//! A lockstep owner that waits beats its last completed tick every
//! [`IDLE_BEAT_PERIOD`] ([`WaitBeat`]), so the supervisor tells an owner
//! waiting for the set from a hung one.
//!
//! The decisions ([`Lockstep::next`], [`LoggerWindow`], [`Realtime::next`])
//! are pure; the `await_*` functions carry them out on the IPC inputs.

use core::time::Duration;
use std::time::Instant;

use rig_arbiter::Timing;
use rig_msgs::topics::LOCKSTEP_LOGGER_WINDOW;
use rig_msgs::{Heartbeat, process_state, role};
use rig_node::ipc::IpcError;
use rig_node::process::{Clock, Heartbeats, StopFlag};
use rig_node::session::IDLE_BEAT_PERIOD;

use crate::inputs::Inputs;
use crate::latency::CommandTiming;
use crate::run_control::Ending;
use crate::{LOGGER_TIMEOUT, LatencySummary, SAFETY_TIMEOUT};

/// The longest single lockstep wait, so that run control and signals are
/// seen soon.
const POLL: Duration = Duration::from_millis(2);

/// How long a lockstep owner waits for the brake command the watchdog's
/// state names once it has that state: the command is on its way (the
/// watchdog had it), so this only bounds a controller preempted mid-send.
/// Past it, the brake is released for the tick, and the owner does not wait
/// for the brake again until a command is in on time.
pub(crate) const BRAKE_GRACE: Duration = Duration::from_millis(500);

/// The beats of a waiting lockstep owner: RUNNING with its last completed
/// tick (0 before the first), every [`IDLE_BEAT_PERIOD`], the liveness
/// beat period of every waiting process.
pub(crate) struct WaitBeat<'a> {
    heartbeats: &'a mut Heartbeats,
    tick: u64,
    time_s: f64,
    misses: u64,
    last: Instant,
}

impl<'a> WaitBeat<'a> {
    /// While waiting for tick `waiting_for` (`period_s` apart), with
    /// `misses` deadline misses so far.
    pub(crate) fn new(
        heartbeats: &'a mut Heartbeats,
        waiting_for: u64,
        period_s: f64,
        misses: u64,
    ) -> Self {
        let tick = waiting_for.saturating_sub(1);
        WaitBeat {
            heartbeats,
            tick,
            time_s: tick as f64 * period_s,
            misses,
            last: Instant::now(),
        }
    }

    /// Beats if one is due.
    pub(crate) fn due(&mut self) -> Result<(), IpcError> {
        let now = Instant::now();
        if now.saturating_duration_since(self.last) >= IDLE_BEAT_PERIOD {
            self.last = now;
            self.heartbeats.beat(
                self.tick,
                self.time_s,
                process_state::RUNNING,
                0,
                self.misses,
            )?;
        }
        Ok(())
    }
}

/// Whether a tick applied with the newest actuator command (from
/// `newest_command_tick`) misses its deadline: the command is not its own.
pub(crate) fn missed_deadline(tick: u64, newest_command_tick: Option<u64>) -> bool {
    newest_command_tick != Some(tick)
}

/// The pacing of a run, by its clock.
#[derive(Debug)]
pub(crate) enum Pacing {
    Lockstep(Lockstep),
    Realtime(Realtime),
}

impl Pacing {
    /// The pacing of `clock`; a realtime run starts its deadlines at
    /// `started`, one `period` apart.
    pub(crate) fn new(clock: Clock, started: Instant, period: Duration) -> Self {
        Self::from_tick(clock, started, period, 0)
    }

    /// The same, ticking from `first_tick` on (a session's idle).
    pub(crate) fn from_tick(
        clock: Clock,
        started: Instant,
        period: Duration,
        first_tick: u64,
    ) -> Self {
        match clock {
            Clock::Lockstep => Pacing::Lockstep(Lockstep::default()),
            Clock::Realtime => Pacing::Realtime(Realtime::from_tick(started, period, first_tick)),
        }
    }

    /// How the brake arbiter's freshness rules see this pacing (the tick
    /// owner's own wait is never "over" for the arbiter).
    pub(crate) fn arbiter_timing(&self) -> Timing {
        match self {
            Pacing::Lockstep(_) => Timing::Lockstep { wait_over: false },
            Pacing::Realtime(_) => Timing::Realtime,
        }
    }

    /// Realtime: the tick-to-command latency so far.
    pub(crate) fn command_latency(&self) -> Option<LatencySummary> {
        match self {
            Pacing::Lockstep(_) => None,
            Pacing::Realtime(realtime) => realtime.timing.summary(),
        }
    }
}

/// How a lockstep wait for a tick's inputs ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Waited {
    /// The tick's inputs are in.
    Complete,
    /// The run is ending: the wait was cut short.
    Ending,
    /// [`SAFETY_TIMEOUT`] ran out: the owner must go to its safe state.
    TimedOut,
}

/// The next step of a lockstep wait for the named brake command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum BrakeStep {
    /// In, or not waited for: apply the tick.
    Go,
    /// Look again.
    Poll,
    /// [`BRAKE_GRACE`] is over: release the brake for this tick.
    GiveUp,
}

/// The next step of a lockstep wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum TickWait {
    Done(Waited),
    /// Wait on the safety topic (safety k is the last to come in).
    ForSafety,
    /// The watchdog is lost: wait on the actuator topic.
    ForActuator,
}

/// Lockstep pacing.
#[derive(Debug, Default)]
pub(crate) struct Lockstep {
    /// No safety state came within [`SAFETY_TIMEOUT`] once: the owner waits
    /// for the actuator command alone from then on.
    watchdog_lost: bool,
    /// A named brake command missed [`BRAKE_GRACE`]: not waited for until
    /// one is in on time again.
    brake_lost: bool,
}

impl Lockstep {
    /// What to do next while waiting for tick `tick`'s inputs, given the
    /// newest commands' ticks, whether the run is ending, and the wait's
    /// `deadline`.
    pub(crate) fn next(
        &self,
        tick: u64,
        newest_command_tick: Option<u64>,
        newest_safety_tick: Option<u64>,
        ending: bool,
        now: Instant,
        deadline: Instant,
    ) -> TickWait {
        let covers = |newest: Option<u64>| newest.is_some_and(|t| t >= tick);
        if covers(newest_command_tick) && (self.watchdog_lost || covers(newest_safety_tick)) {
            TickWait::Done(Waited::Complete)
        } else if ending {
            TickWait::Done(Waited::Ending)
        } else if now >= deadline {
            TickWait::Done(Waited::TimedOut)
        } else if self.watchdog_lost {
            TickWait::ForActuator
        } else {
            TickWait::ForSafety
        }
    }

    /// Once safety state k is in: whether the brake command it names
    /// (`brake_in`) lets the tick go on, by `deadline`.
    pub(crate) fn brake_step(
        &mut self,
        brake_in: bool,
        now: Instant,
        deadline: Instant,
    ) -> BrakeStep {
        if brake_in {
            self.brake_lost = false;
            BrakeStep::Go
        } else if self.brake_lost {
            BrakeStep::Go
        } else if now >= deadline {
            self.brake_lost = true;
            BrakeStep::GiveUp
        } else {
            BrakeStep::Poll
        }
    }

    /// Waits for the brake command safety state `tick` names (see
    /// [`Lockstep::brake_step`]); polls, since nothing notifies the owner
    /// of brake commands.
    fn await_named_brake(&mut self, tick: u64, inputs: &mut Inputs) -> Result<(), IpcError> {
        let deadline = Instant::now() + BRAKE_GRACE;
        loop {
            match self.brake_step(inputs.named_brake_in(tick), Instant::now(), deadline) {
                BrakeStep::Go => return Ok(()),
                BrakeStep::GiveUp => {
                    tracing::warn!(
                        tick,
                        grace_ms = BRAKE_GRACE.as_millis() as u64,
                        "the brake command the watchdog named is not in: released for this tick"
                    );
                    return Ok(());
                }
                BrakeStep::Poll => {
                    std::thread::yield_now();
                    inputs.drain()?;
                }
            }
        }
    }

    /// Waits for actuator command `tick` and safety state `tick`, at most
    /// [`SAFETY_TIMEOUT`]; a timeout marks the watchdog lost. Then for the
    /// brake command the state names, at most [`BRAKE_GRACE`].
    pub(crate) fn await_tick(
        &mut self,
        tick: u64,
        inputs: &mut Inputs,
        stop: &StopFlag,
        beat: &mut WaitBeat<'_>,
    ) -> Result<Waited, IpcError> {
        let deadline = Instant::now() + SAFETY_TIMEOUT;
        inputs.drain()?;
        loop {
            let ending = inputs.requests.ending(stop.raised()) != Ending::No;
            let step = self.next(
                tick,
                inputs.newest_command_tick(),
                inputs.newest_safety_tick(),
                ending,
                Instant::now(),
                deadline,
            );
            match step {
                TickWait::Done(waited) => {
                    match waited {
                        Waited::TimedOut => self.watchdog_lost = true,
                        Waited::Complete => self.await_named_brake(tick, inputs)?,
                        Waited::Ending => {}
                    }
                    return Ok(waited);
                }
                TickWait::ForSafety => inputs.safety.wait(POLL)?,
                TickWait::ForActuator => inputs.actuator.wait(POLL)?,
            };
            beat.due()?;
            inputs.drain()?;
        }
    }

    /// The run's last frame, tick `tick` in the safe state (a stop's, a
    /// safe stop's), is out: waits, at most [`BRAKE_GRACE`], for the
    /// watchdog's state of it, which comes last, so that the recording
    /// has that tick whole before the run-complete frame ends it. A lost
    /// watchdog is not waited for.
    pub(crate) fn await_last_answer(
        &self,
        tick: u64,
        inputs: &mut Inputs,
        beat: &mut WaitBeat<'_>,
    ) -> Result<(), IpcError> {
        let deadline = Instant::now() + BRAKE_GRACE;
        loop {
            inputs.drain()?;
            let answered = inputs.newest_safety_tick().is_some_and(|t| t >= tick);
            if answered || self.watchdog_lost || Instant::now() >= deadline {
                return Ok(());
            }
            inputs.safety.wait(POLL)?;
            beat.due()?;
        }
    }

    /// Keeps the logger within its window at tick `tick`, at most
    /// [`LOGGER_TIMEOUT`]. Returns whether the logger was given up on.
    pub(crate) fn await_logger(
        &self,
        tick: u64,
        inputs: &mut Inputs,
        stop: &StopFlag,
        beat: &mut WaitBeat<'_>,
    ) -> Result<bool, IpcError> {
        if !inputs.logger.begin(tick) {
            return Ok(false);
        }
        let deadline = Instant::now() + LOGGER_TIMEOUT;
        loop {
            match inputs
                .logger
                .next(tick, Instant::now(), deadline, stop.raised())
            {
                LoggerWait::Within => return Ok(false),
                LoggerWait::GiveUp => {
                    tracing::warn!(tick, "logger not keeping up: going on without it");
                    return Ok(true);
                }
                LoggerWait::Wait => {
                    inputs.heartbeat.wait(POLL)?;
                    beat.due()?;
                    inputs.drain()?;
                    inputs.logger.restart_at(tick);
                }
            }
        }
    }
}

/// The next step of keeping the logger within its window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum LoggerWait {
    Within,
    Wait,
    GiveUp,
}

/// Lockstep: how far the logger has come, from its heartbeats, and whether
/// the owner has given up waiting for it.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub(crate) struct LoggerWindow {
    /// The tick of the logger's newest RUNNING beat.
    logger_tick: Option<u64>,
    /// It beat READY during the run: it was restarted and records from now
    /// on, so the window starts afresh.
    restarted: bool,
    /// It did not keep up within [`LOGGER_TIMEOUT`]: not waited for until
    /// it is back within the window.
    given_up: bool,
}

impl LoggerWindow {
    /// Takes a heartbeat; only the logger's count.
    pub(crate) fn on_beat(&mut self, beat: &Heartbeat) {
        if beat.role != role::LOGGER {
            return;
        }
        match beat.state {
            process_state::RUNNING => self.logger_tick = Some(beat.tick),
            process_state::READY if self.logger_tick.is_some() => self.restarted = true,
            _ => {}
        }
    }

    /// A restarted logger's window starts afresh at `tick`.
    pub(crate) fn restart_at(&mut self, tick: u64) {
        if self.restarted {
            self.restarted = false;
            self.logger_tick = Some(tick);
            self.given_up = false;
        }
    }

    /// The logger is more than the window behind `tick` (or has not run).
    pub(crate) fn behind(&self, tick: u64) -> bool {
        self.logger_tick
            .is_none_or(|t| t + LOCKSTEP_LOGGER_WINDOW < tick)
    }

    /// At tick `tick`: whether to wait for the logger at all. A logger given
    /// up on is not, and is taken back once it is within the window.
    pub(crate) fn begin(&mut self, tick: u64) -> bool {
        self.restart_at(tick);
        if self.given_up {
            if !self.behind(tick) {
                self.given_up = false;
            }
            return false;
        }
        true
    }

    /// The next step of waiting for the logger at `tick`, until `deadline`.
    pub(crate) fn next(
        &mut self,
        tick: u64,
        now: Instant,
        deadline: Instant,
        stop_raised: bool,
    ) -> LoggerWait {
        if !self.behind(tick) {
            LoggerWait::Within
        } else if now >= deadline || stop_raised {
            self.given_up = true;
            LoggerWait::GiveUp
        } else {
            LoggerWait::Wait
        }
    }
}

/// The next step of a realtime tick before its deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum DeadlineWait {
    /// The deadline is reached: the tick goes on with what it has.
    Passed,
    /// Wait on the actuator topic, at most this long.
    ForCommand(Duration),
    /// The command is in: sleep out the rest of the period.
    Sleep(Duration),
}

/// Realtime pacing.
#[derive(Debug)]
pub(crate) struct Realtime {
    started: Instant,
    period: Duration,
    /// The tick that starts at `started`: 0 for a run, the first idle tick
    /// of a session's idle stretch.
    first_tick: u64,
    timing: CommandTiming,
}

impl Realtime {
    /// Ticks from `first_tick` on, the first one starting at `started`.
    pub(crate) fn from_tick(started: Instant, period: Duration, first_tick: u64) -> Self {
        Realtime {
            started,
            period,
            first_tick,
            timing: CommandTiming::default(),
        }
    }

    /// The tick that starts at its start.
    pub(crate) fn first_tick(&self) -> u64 {
        self.first_tick
    }

    /// Tick `tick` ends where tick `tick + 1`'s period starts, counted from
    /// the start of the run, so a late tick does not shift the ones after.
    pub(crate) fn deadline(&self, tick: u64) -> Instant {
        let period_ns = u64::try_from(self.period.as_nanos()).unwrap_or(u64::MAX);
        let index = tick.saturating_sub(self.first_tick);
        self.started + Duration::from_nanos(period_ns.saturating_mul(index.saturating_add(1)))
    }

    /// What to do at `now` before `deadline`, awaiting the tick's command
    /// or not. Never past the deadline.
    pub(crate) fn next(now: Instant, deadline: Instant, awaiting_command: bool) -> DeadlineWait {
        if now >= deadline {
            DeadlineWait::Passed
        } else if awaiting_command {
            DeadlineWait::ForCommand(deadline - now)
        } else {
            DeadlineWait::Sleep(deadline - now)
        }
    }

    /// Takes tick `tick`'s inputs until its deadline, timing its command
    /// from `sent_at`, when its frame went out.
    pub(crate) fn await_deadline(
        &mut self,
        tick: u64,
        sent_at: Instant,
        inputs: &mut Inputs,
    ) -> Result<(), IpcError> {
        let deadline = self.deadline(tick);
        self.timing.frame_sent(tick, sent_at);
        loop {
            inputs.drain()?;
            let now = Instant::now();
            self.timing.commands_seen(inputs.newest_command_tick(), now);
            match Self::next(now, deadline, self.timing.awaiting()) {
                DeadlineWait::Passed => {
                    self.timing.deadline_passed();
                    return Ok(());
                }
                DeadlineWait::ForCommand(left) => {
                    inputs.actuator.wait(left)?;
                }
                DeadlineWait::Sleep(left) => std::thread::sleep(left),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    fn beat(role: u8, state: u8, tick: u64) -> Heartbeat {
        Heartbeat {
            role,
            state,
            tick,
            ..Heartbeat::default()
        }
    }

    #[test]
    fn a_tick_counts_as_a_deadline_miss_unless_its_own_command_is_applied() {
        assert!(!missed_deadline(5, Some(5)));
        assert!(missed_deadline(5, Some(4)));
        assert!(missed_deadline(5, None));
    }

    #[test]
    fn lockstep_waits_for_the_safety_state_after_the_command() {
        let lockstep = Lockstep::default();
        let t0 = Instant::now();
        let deadline = t0 + SAFETY_TIMEOUT;
        let next = |command, safety| lockstep.next(7, command, safety, false, t0, deadline);
        assert_eq!(next(None, None), TickWait::ForSafety);
        assert_eq!(next(Some(7), Some(6)), TickWait::ForSafety);
        assert_eq!(next(Some(6), Some(7)), TickWait::ForSafety);
        assert_eq!(next(Some(7), Some(7)), TickWait::Done(Waited::Complete));
        assert_eq!(next(Some(8), Some(9)), TickWait::Done(Waited::Complete));
    }

    #[test]
    fn lockstep_polls_for_the_named_brake_command_until_it_is_in() {
        let mut lockstep = Lockstep::default();
        let t0 = Instant::now();
        let deadline = t0 + BRAKE_GRACE;
        assert_eq!(lockstep.brake_step(false, t0, deadline), BrakeStep::Poll);
        assert_eq!(
            lockstep.brake_step(false, t0 + MS, deadline),
            BrakeStep::Poll
        );
        assert_eq!(
            lockstep.brake_step(true, t0 + 2 * MS, deadline),
            BrakeStep::Go
        );
    }

    #[test]
    fn a_named_brake_command_past_its_grace_is_released_and_not_waited_for_until_one_is_in_on_time()
    {
        let mut lockstep = Lockstep::default();
        let t0 = Instant::now();
        let deadline = t0 + BRAKE_GRACE;
        assert_eq!(
            lockstep.brake_step(false, deadline, deadline),
            BrakeStep::GiveUp
        );
        // The next ticks do not wait for a controller that is not answering.
        assert_eq!(lockstep.brake_step(false, t0, deadline), BrakeStep::Go);
        // One in on time, and the owner waits for it again.
        assert_eq!(lockstep.brake_step(true, t0, deadline), BrakeStep::Go);
        assert_eq!(lockstep.brake_step(false, t0, deadline), BrakeStep::Poll);
    }

    #[test]
    fn lockstep_times_out_into_waiting_for_the_command_alone() {
        let mut lockstep = Lockstep::default();
        let t0 = Instant::now();
        let deadline = t0 + SAFETY_TIMEOUT;
        assert_eq!(
            lockstep.next(7, Some(7), Some(6), false, deadline, deadline),
            TickWait::Done(Waited::TimedOut)
        );
        lockstep.watchdog_lost = true;
        assert_eq!(
            lockstep.next(8, Some(7), Some(6), false, t0, deadline),
            TickWait::ForActuator
        );
        assert_eq!(
            lockstep.next(8, Some(8), Some(6), false, t0, deadline),
            TickWait::Done(Waited::Complete)
        );
    }

    #[test]
    fn lockstep_stops_waiting_when_the_run_ends_but_not_when_the_tick_is_in() {
        let lockstep = Lockstep::default();
        let t0 = Instant::now();
        let late = t0 + SAFETY_TIMEOUT;
        assert_eq!(
            lockstep.next(3, Some(2), None, true, late, t0),
            TickWait::Done(Waited::Ending),
            "ending wins over the timeout"
        );
        assert_eq!(
            lockstep.next(3, Some(3), Some(3), true, late, t0),
            TickWait::Done(Waited::Complete)
        );
    }

    #[test]
    fn the_logger_window_follows_the_loggers_running_beats_only() {
        let mut window = LoggerWindow::default();
        assert!(window.behind(0), "no logger yet");
        window.on_beat(&beat(role::PLANT, process_state::RUNNING, 100));
        window.on_beat(&beat(role::LOGGER, process_state::READY, 0));
        assert!(
            window.behind(0),
            "a READY logger before the run is not running"
        );
        window.on_beat(&beat(role::LOGGER, process_state::RUNNING, 100));
        assert!(!window.behind(100 + LOCKSTEP_LOGGER_WINDOW));
        assert!(window.behind(101 + LOCKSTEP_LOGGER_WINDOW));
    }

    #[test]
    fn a_lagging_logger_is_given_up_on_at_the_timeout_or_the_stop() {
        let t0 = Instant::now();
        let deadline = t0 + LOGGER_TIMEOUT;
        let tick = LOCKSTEP_LOGGER_WINDOW + 10;
        let mut window = LoggerWindow::default();
        window.on_beat(&beat(role::LOGGER, process_state::RUNNING, 0));
        assert!(window.begin(tick));
        assert_eq!(window.next(tick, t0, deadline, false), LoggerWait::Wait);
        assert_eq!(window.next(tick, t0, deadline, true), LoggerWait::GiveUp);
        let mut window = LoggerWindow::default();
        window.on_beat(&beat(role::LOGGER, process_state::RUNNING, 0));
        assert_eq!(
            window.next(tick, deadline, deadline, false),
            LoggerWait::GiveUp
        );
        window.on_beat(&beat(role::LOGGER, process_state::RUNNING, 10));
        assert_eq!(window.next(tick, t0, deadline, false), LoggerWait::Within);
    }

    #[test]
    fn a_logger_given_up_on_costs_one_timeout_until_it_is_back_in_the_window() {
        let t0 = Instant::now();
        let tick = LOCKSTEP_LOGGER_WINDOW + 10;
        let mut window = LoggerWindow::default();
        window.on_beat(&beat(role::LOGGER, process_state::RUNNING, 0));
        assert!(window.begin(tick));
        assert_eq!(window.next(tick, t0, t0, false), LoggerWait::GiveUp);
        assert!(!window.begin(tick + 1), "no second wait");
        assert!(!window.begin(tick + 2));
        window.on_beat(&beat(role::LOGGER, process_state::RUNNING, tick));
        assert!(
            !window.begin(tick + 3),
            "back within the window: taken back"
        );
        assert!(window.begin(tick + 4), "waited for again");
    }

    #[test]
    fn a_restarted_logger_starts_its_window_afresh() {
        let t0 = Instant::now();
        let tick = LOCKSTEP_LOGGER_WINDOW + 10;
        let mut window = LoggerWindow::default();
        window.on_beat(&beat(role::LOGGER, process_state::RUNNING, 0));
        assert_eq!(window.next(tick, t0, t0, false), LoggerWait::GiveUp);
        window.on_beat(&beat(role::LOGGER, process_state::READY, 0));
        assert!(window.begin(tick + 1), "a restart ends the giving up");
        assert_eq!(
            window.next(tick + 1, t0, t0 + LOGGER_TIMEOUT, false),
            LoggerWait::Within
        );
        assert!(window.behind(tick + 2 + LOCKSTEP_LOGGER_WINDOW));
    }

    #[test]
    fn realtime_deadlines_are_absolute_from_the_start() {
        let t0 = Instant::now();
        let realtime = Realtime::from_tick(t0, MS, 0);
        assert_eq!(realtime.deadline(0), t0 + MS);
        assert_eq!(realtime.deadline(999), t0 + Duration::from_secs(1));
        let far = u64::from(u32::MAX) + 5;
        assert_eq!(
            realtime.deadline(far),
            t0 + Duration::from_millis(far + 1),
            "no wrap-around on long runs"
        );
    }

    #[test]
    fn realtime_never_waits_past_the_deadline() {
        let t0 = Instant::now();
        let deadline = t0 + MS;
        assert_eq!(
            Realtime::next(t0, deadline, true),
            DeadlineWait::ForCommand(MS)
        );
        assert_eq!(
            Realtime::next(t0 + MS / 4, deadline, false),
            DeadlineWait::Sleep(3 * MS / 4)
        );
        assert_eq!(
            Realtime::next(deadline, deadline, true),
            DeadlineWait::Passed
        );
        assert_eq!(
            Realtime::next(deadline + MS, deadline, false),
            DeadlineWait::Passed
        );
    }

    #[test]
    fn the_arbiter_sees_lockstep_waits_as_never_over() {
        let t0 = Instant::now();
        assert_eq!(
            Pacing::new(Clock::Lockstep, t0, MS).arbiter_timing(),
            Timing::Lockstep { wait_over: false }
        );
        assert_eq!(
            Pacing::new(Clock::Realtime, t0, MS).arbiter_timing(),
            Timing::Realtime
        );
        assert_eq!(Pacing::new(Clock::Lockstep, t0, MS).command_latency(), None);
    }
}
