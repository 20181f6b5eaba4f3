//! The watchdog process around the check core, in the order a wake runs:
//!
//! 0. waiting for a run (before a run's first frame, and a session
//!    between runs): run control (a session's PREPARE, STOP, a lockstep
//!    idle RESET) and the waiting beat;
//! 1. **wait for a frame** (or for the silence to judge, on its own clock);
//!
//! then each frame is a tick, a run's or (a session between runs) an idle
//! one, which is a tick with no run. Per tick k:
//!
//! 2. **enter** it: a run's first frame starts the run's limits and counts;
//! 3. **await the tick's inputs** (lockstep: wait for them; realtime: the
//!    newest in hand) and count a deadline miss;
//! 4. **arbitrate** the brake slot ([`rig_arbiter`]; idle: no slot applies);
//! 5. **check**: a RESET re-arms first, then the monitor judges the tick;
//! 6. **publish** the `SafetyState`;
//! 7. **beat**.
//!
//! The run-complete frame gets no state: it ends the run (and, outside a
//! session, the process).

use std::time::Instant;

use rig_arbiter::{Decision, Timing};
use rig_config::scenario::ScenarioError;
use rig_msgs::topics::{SAFETY, SENSOR};
use rig_msgs::{
    IDLE_TICK_BASE, SafetyState, SensorFrame, process_state, role, slot, slot_event, status, trip,
};
use rig_node::ipc::{IpcError, Receiver, Sender, connect_all};
use rig_node::process::{Clock, Heartbeats, ProcessArgs, StopFlag, is_idle_frame};
use rig_node::session::IDLE_BEAT_PERIOD;

use crate::checks::{Checks, Due, Judged};
use crate::heartbeat::HeartbeatAges;
use crate::monitor::{Limits, Trip};
use crate::ports::{DUE, Ports, RECEIVE_BUFFER};
use crate::session::Session;
use crate::wait::{LockstepWait, STOP_CHECK_PERIOD, WaitingBeat, wait_result};

#[derive(Debug, thiserror::Error)]
pub enum WatchdogError {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// Counts of a finished run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WatchdogStats {
    /// Safety states published.
    pub ticks: u64,
    /// Sensor frames that never reached the watchdog (tick gaps).
    pub lost_frames: u64,
    /// Ticks published without that tick's actuator command, emulator state
    /// or brake command (realtime: without the previous tick's).
    pub deadline_misses: u64,
    pub trip: Option<Trip>,
}

/// Runs until the run-complete frame (a session: its STOP) or a stop signal.
pub fn run(args: &ProcessArgs, stop: &StopFlag) -> Result<WatchdogStats, WatchdogError> {
    Watchdog::open(args, stop)?.run()
}

/// What follows a frame.
enum Next {
    Frame,
    /// The process is done.
    End,
}

/// The process: its ports, the checks, the run and the session.
struct Watchdog<'a> {
    args: &'a ProcessArgs,
    stop: &'a StopFlag,
    frames: Receiver<SensorFrame>,
    ports: Ports,
    safety: Sender<SafetyState>,
    beats: Heartbeats,
    checks: Checks,
    run: Run,
    session: Session,
    silence: Silence,
}

/// The current run's own state, from its first frame (its counts stay
/// readable after it, for the stats and the last beat).
struct Run {
    /// The newest run frame's tick; `None`: waiting for a run.
    last_tick: Option<u64>,
    wait: LockstepWait,
    rate_hz: f64,
    stats: WatchdogStats,
}

/// The watchdog's own clock: when the newest frame came in, which names a
/// silent tick owner (no frames, so no per-frame check runs).
#[derive(Default)]
struct Silence {
    /// The newest frame's tick, run or idle: what a silence is judged after.
    tick: Option<u64>,
    last_frame_at: Option<Instant>,
}

impl Run {
    /// Frame `tick` of the run: counts the frames lost before it; returns
    /// the run's previous tick (`None`: this is its first frame).
    fn frame(&mut self, tick: u64) -> Option<u64> {
        if let Some(last) = self.last_tick
            && tick > last + 1
        {
            self.stats.lost_frames += tick - last - 1;
        }
        self.last_tick.replace(tick)
    }

    fn time_s(&self, tick: u64) -> f64 {
        tick as f64 / self.rate_hz
    }
}

impl<'a> Watchdog<'a> {
    fn open(args: &'a ProcessArgs, stop: &'a StopFlag) -> Result<Self, WatchdogError> {
        let (config, _scenario) = args.load()?;
        let limits = Limits::new(&config, args.clock);
        log_limits(args.clock, &limits);
        let node = args.ipc().node("watchdog")?;
        let session = args.session_runs.is_some();
        let frames = Receiver::open(&node, SENSOR, RECEIVE_BUFFER)?.with_wait(args.wait());
        let ports = Ports::open(&node, args.wait(), session)?;
        let safety = Sender::<SafetyState>::open(&node, SAFETY)?;
        let beats = Heartbeats::open(&node, role::WATCHDOG)?.every(args.beat_every_ticks());
        Ok(Watchdog {
            args,
            stop,
            frames,
            ports,
            safety,
            beats,
            checks: Checks::new(limits),
            run: Run {
                last_tick: None,
                wait: LockstepWait::default(),
                rate_hz: config.emulation.rate_hz,
                stats: WatchdogStats::default(),
            },
            session: Session::new(session),
            silence: Silence::default(),
        })
    }

    fn run(mut self) -> Result<WatchdogStats, WatchdogError> {
        while !self.stop.raised() {
            if let Next::End = self.idle_control()? {
                return Ok(self.run.stats);
            }
            self.await_frame()?;
            let mut frames_this_wake = 0u64;
            while let Some(frame) = self.frames.try_receive()? {
                frames_this_wake += 1;
                self.silence.last_frame_at = Some(Instant::now());
                if let Next::End = self.tick(&frame)? {
                    return Ok(self.run.stats);
                }
            }
            if frames_this_wake == 0 {
                self.judge_silence()?;
            }
        }
        tracing::info!("stop requested");
        let (tick, time_s) = self
            .run
            .last_tick
            .map_or((0, 0.0), |t| (t, self.run.time_s(t)));
        self.beat_done(tick, time_s)?;
        Ok(self.run.stats)
    }

    /// Whether the watchdog is waiting for a run's first frame.
    fn waiting(&self) -> bool {
        self.run.last_tick.is_none()
    }

    /// A session, waiting for its next run.
    fn between_runs(&self) -> bool {
        self.session.on && self.waiting()
    }

    /// Run control between a session's runs, done here since no run tick
    /// does it: PREPARE, STOP (the session ends), a lockstep RESET.
    fn idle_control(&mut self) -> Result<Next, WatchdogError> {
        if !self.between_runs() {
            return Ok(Next::Frame);
        }
        self.ports.drain()?;
        if let Some(run) = self.ports.requests.prepare.take() {
            self.session.prepare(run, self.args, &mut self.beats);
        }
        if self.ports.requests.stop {
            tracing::info!("session: stop");
            let (tick, time_s) = self.session.beat_at();
            let (lost, misses) = self.waiting_counts(process_state::DONE);
            self.beats
                .beat(tick, time_s, process_state::DONE, lost, misses)?;
            return Ok(Next::End);
        }
        if self.args.clock == Clock::Lockstep && std::mem::take(&mut self.ports.requests.reset) {
            self.rearm_idle()?;
        }
        Ok(Next::Frame)
    }

    /// Lockstep idle RESET: a tripped watchdog judges the last frame it
    /// checked afresh and says the result once, at tick `IDLE_TICK_BASE`
    /// (the tick owner, idle, takes only idle-tick states).
    fn rearm_idle(&mut self) -> Result<(), IpcError> {
        let Some(frame) = self.session.last_checked() else {
            return Ok(());
        };
        let ages = self.ports.heartbeats.ages(Instant::now());
        let judged = Judged {
            frame: &frame,
            newest: &self.ports.newest,
            due: Due::Idle { first_tick: 0 },
            ages: &ages,
        };
        if !self.checks.rearm_idle(judged) {
            return Ok(());
        }
        self.run.stats.trip = self.checks.monitor().trip();
        let (mut state, _) = self.checks.check(judged);
        stamp(&mut state, &self.idle_decision());
        state.tick = IDLE_TICK_BASE;
        state.time_s = 0.0;
        self.safety.send(state)
    }

    /// Waits for the next frame, at most [`STOP_CHECK_PERIOD`] in a run;
    /// while waiting for a run, one [`IDLE_BEAT_PERIOD`], beating first if
    /// that beat is due.
    fn await_frame(&mut self) -> Result<(), IpcError> {
        let timeout = if self.waiting() {
            if let Some((tick, time_s, state)) = self.session.beat_due() {
                // Connected before the run's first tick, not at it (`Connect`).
                connect_all(&[&self.frames, &self.ports, &self.safety, &self.beats])?;
                let (lost, misses) = self.waiting_counts(state);
                self.beats.beat(tick, time_s, state, lost, misses)?;
            }
            IDLE_BEAT_PERIOD
        } else {
            STOP_CHECK_PERIOD
        };
        wait_result(self.frames.wait(timeout), self.stop)?;
        self.ports.drain_heartbeats()
    }

    /// One frame, top to bottom.
    fn tick(&mut self, frame: &SensorFrame) -> Result<Next, WatchdogError> {
        if frame.status & status::RUN_COMPLETE != 0 {
            return self.run_complete(frame);
        }
        let entered = self.enter(frame);
        if !self.await_inputs(frame, entered)? {
            // Stopped while waiting: no state for this tick.
            self.beat_done(frame.tick, frame.time_s)?;
            return Ok(Next::End);
        }
        let ages = self.ports.heartbeats.ages(Instant::now());
        let decision = self.arbitrate(frame.tick, entered);
        let (state, new_trip) = self.check(frame, entered, &decision, &ages);
        self.publish(state, new_trip, frame, entered)?;
        self.beat(frame, entered)?;
        Ok(Next::Frame)
    }

    /// A frame's place: an idle tick (a session between runs), or a run's
    /// tick, the first of which starts the run.
    fn enter(&mut self, frame: &SensorFrame) -> Entered {
        self.silence.tick = Some(frame.tick);
        if self.session.on && is_idle_frame(frame) {
            let first_tick = self.session.idle_tick(frame);
            return Entered::Idle { first_tick };
        }
        if self.between_runs() {
            self.begin_run(frame);
        }
        let previous = self.run.frame(frame.tick);
        if previous.is_none() {
            self.ports.heartbeats.start_run(Instant::now());
        }
        Entered::Run { previous }
    }

    /// A session run's first frame: its configuration and limits, its own
    /// counts and waits; the latched trip stays.
    fn begin_run(&mut self, frame: &SensorFrame) {
        if let Some((run, config)) = self.session.start_run() {
            self.run.rate_hz = config.emulation.rate_hz;
            self.checks.start_run(Limits::new(&config, self.args.clock));
            self.beats.set_run(run);
        } else {
            tracing::error!(
                tick = frame.tick,
                "a run's frame without PREPARE: on the limits in use"
            );
        }
        self.ports.begin_run();
        self.run.wait = LockstepWait::default();
        self.run.stats = WatchdogStats {
            trip: self.run.stats.trip,
            ..WatchdogStats::default()
        };
    }

    /// The tick's inputs: lockstep waits for them, realtime takes the
    /// newest in hand. Counts a deadline miss. Returns false if a stop came
    /// while waiting.
    fn await_inputs(&mut self, frame: &SensorFrame, entered: Entered) -> Result<bool, IpcError> {
        self.ports.drain()?;
        let Entered::Run { previous } = entered else {
            return Ok(true);
        };
        let tick = frame.tick;
        self.ports.arbiter.at_tick(tick);
        let clock = self.args.clock;
        match clock {
            Clock::Lockstep => {
                let stats = &self.run.stats;
                let waiting = WaitingBeat {
                    tick: previous.unwrap_or(0),
                    rate_hz: self.run.rate_hz,
                    lost_frames: stats.lost_frames,
                    deadline_misses: stats.deadline_misses,
                };
                let (wait, ports, beats) = (&mut self.run.wait, &mut self.ports, &mut self.beats);
                if !wait.await_tick(ports, tick, self.stop, beats, waiting)? {
                    return Ok(false);
                }
            }
            Clock::Realtime => self.ports.drain()?,
        }
        // Lockstep: the tick's own inputs must be in. Realtime: the
        // watchdog answers at once, so the previous tick's will do.
        let due_tick = match clock {
            Clock::Lockstep => tick,
            Clock::Realtime => tick.saturating_sub(1),
        };
        if DUE.iter().any(|&i| !self.ports.has(i, due_tick)) {
            self.run.stats.deadline_misses += 1;
        }
        Ok(true)
    }

    /// The brake slot that applies at `tick`; idle, none.
    fn arbitrate(&mut self, tick: u64, entered: Entered) -> Decision {
        if let Entered::Idle { .. } = entered {
            return self.idle_decision();
        }
        let timing = match self.args.clock {
            Clock::Lockstep => Timing::Lockstep {
                wait_over: self.run.wait.brake_given_up(),
            },
            Clock::Realtime => Timing::Realtime,
        };
        let decision = self
            .ports
            .arbiter
            .decide(tick, &self.ports.newest.brake, timing);
        if decision.event == slot_event::FELL_BACK {
            tracing::error!(
                tick,
                now_active = decision.active,
                "active braking controller missed its deadline: fell back to the standby"
            );
            self.run.wait.fell_back();
        }
        decision
    }

    /// Between runs no brake slot applies; the slots stay as selected.
    fn idle_decision(&self) -> Decision {
        Decision {
            applied: slot::NONE,
            command: None,
            active: self.ports.arbiter.active(),
            standby: self.ports.arbiter.standby(),
            select_sequence: 0,
            event: slot_event::NONE,
        }
    }

    /// The tick's state: a RESET re-arms first (a fresh monitor judges the
    /// tick), then the monitor judges it; returns the trip new at this tick.
    fn check(
        &mut self,
        frame: &SensorFrame,
        entered: Entered,
        decision: &Decision,
        ages: &HeartbeatAges,
    ) -> (SafetyState, Option<Trip>) {
        let due = match entered {
            Entered::Run { .. } => Due::Run {
                brake: decision.command,
            },
            Entered::Idle { first_tick } => Due::Idle { first_tick },
        };
        let newest = &self.ports.newest;
        let judged = Judged {
            frame,
            newest,
            due,
            ages,
        };
        if std::mem::take(&mut self.ports.requests.reset) && self.checks.rearm(judged) {
            self.run.stats.trip = None;
        }
        let (mut state, new_trip) = self.checks.check(judged);
        stamp(&mut state, decision);
        (state, new_trip)
    }

    /// Sends the tick's state; a trip new at this tick is logged once and
    /// kept for the stats.
    fn publish(
        &mut self,
        state: SafetyState,
        new_trip: Option<Trip>,
        frame: &SensorFrame,
        entered: Entered,
    ) -> Result<(), IpcError> {
        self.safety.send(state)?;
        let idle = matches!(entered, Entered::Idle { .. });
        if !idle {
            self.session.checked(frame);
            self.run.stats.ticks += 1;
        }
        if let Some(t) = new_trip {
            tracing::error!(
                reason = trip::name(t.reason),
                tick = t.tick,
                value = t.value,
                quantity = t.quantity,
                idle,
                "watchdog tripped"
            );
            self.run.stats.trip = Some(t);
        }
        Ok(())
    }

    /// A run's tick beats it; an idle tick beats at the idle beat period.
    fn beat(&mut self, frame: &SensorFrame, entered: Entered) -> Result<(), IpcError> {
        match entered {
            Entered::Run { .. } => self.beat_running(frame.tick, frame.time_s),
            Entered::Idle { .. } => match self.session.beat_due() {
                Some((tick, time_s, state)) => {
                    let (lost, misses) = self.waiting_counts(state);
                    self.beats.beat(tick, time_s, state, lost, misses)
                }
                None => Ok(()),
            },
        }
    }

    /// The counts (lost frames, deadline misses) of a beat in `state` while
    /// waiting for a run: those of the run it names, none for one only
    /// prepared (READY, FAILED), else the last run's.
    fn waiting_counts(&self, state: u8) -> (u64, u64) {
        match state {
            process_state::READY | process_state::FAILED => (0, 0),
            _ => (self.run.stats.lost_frames, self.run.stats.deadline_misses),
        }
    }

    fn beat_running(&mut self, tick: u64, time_s: f64) -> Result<(), IpcError> {
        let stats = &self.run.stats;
        let (lost, misses) = (stats.lost_frames, stats.deadline_misses);
        self.beats
            .beat(tick, time_s, process_state::RUNNING, lost, misses)
    }

    fn beat_done(&mut self, tick: u64, time_s: f64) -> Result<(), IpcError> {
        let stats = &self.run.stats;
        let (lost, misses) = (stats.lost_frames, stats.deadline_misses);
        self.beats
            .beat(tick, time_s, process_state::DONE, lost, misses)
    }

    /// The run-complete frame: the end of the process, or of a session's run.
    fn run_complete(&mut self, frame: &SensorFrame) -> Result<Next, WatchdogError> {
        tracing::info!(tick = frame.tick, "run complete");
        self.beat_done(frame.tick, frame.time_s)?;
        if !self.session.on {
            return Ok(Next::End);
        }
        self.session.end_run(frame);
        self.ports.end_run();
        self.checks.end_run();
        self.run.last_tick = None;
        // Lockstep idle: no frames by design, no silence to judge.
        self.silence = Silence::default();
        Ok(Next::Frame)
    }

    /// A wake without a frame (the wait timed out): the silence is judged
    /// on the watchdog's own clock only then, so a watchdog that was itself
    /// held up and finds frames waiting never blames the tick owner.
    fn judge_silence(&mut self) -> Result<(), IpcError> {
        let (Some(tick), Some(at)) = (self.silence.tick, self.silence.last_frame_at) else {
            return Ok(());
        };
        let now = Instant::now();
        let silence = now.saturating_duration_since(at);
        let limit = self.checks.monitor().limits().heartbeat_timeout;
        // Held by the supervisor (a lockstep swap): waiting, not silent.
        if self.ports.heartbeats.tick_owner_held(now, limit) {
            self.silence.last_frame_at = Some(now);
        } else if let Some(t) = self.checks.check_silence(tick, silence) {
            tracing::error!(
                reason = trip::name(t.reason),
                tick = t.tick,
                value = t.value,
                quantity = t.quantity,
                "watchdog tripped: no sensor frame on its own clock; the tick owner is silent"
            );
            self.run.stats.trip = Some(t);
        }
        // Waiting, not hung: the supervisor tells the two apart by beats
        // (a session's idle beats are its own, in `await_frame`).
        if !self.between_runs() {
            self.beat_running(tick, self.run.time_s(tick))?;
        }
        Ok(())
    }
}

/// Where a frame falls.
#[derive(Debug, Clone, Copy)]
enum Entered {
    /// A run's tick; `previous`: the run's tick before it (`None`: first).
    Run { previous: Option<u64> },
    /// An idle tick; the idle stretch began at `first_tick`.
    Idle { first_tick: u64 },
}

/// The brake-slot decision, as the state reports it.
fn stamp(state: &mut SafetyState, decision: &Decision) {
    state.brake_slot = decision.applied;
    state.active_slot = decision.active;
    state.standby_slot = decision.standby;
    state.select_sequence = decision.select_sequence;
    state.slot_event = decision.event;
}

fn log_limits(clock: Clock, limits: &Limits) {
    tracing::info!(
        clock = clock.as_str(),
        stroke_centre_m = limits.stroke_centre_m,
        stroke_margin_m = limits.stroke_margin_m,
        actuator_velocity_m_per_s = limits.actuator_velocity_m_per_s,
        load_cell_force_n = limits.load_cell_force_n,
        brake_pressure_bar = limits.brake_pressure_bar,
        max_command_age_ticks = limits.max_command_age_ticks,
        heartbeat_timeout_ms = limits.heartbeat_timeout.as_millis() as u64,
        "watchdog limits"
    );
}
