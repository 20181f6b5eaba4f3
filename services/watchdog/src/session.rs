//! The watchdog in a session (`--session-runs`): per run, the run's limits
//! and its own monitoring from tick 0 (the lockstep waits, the arbiter's
//! timing, the counts); across runs, the latched trip, until a RESET clears
//! it. In realtime idle it checks the idle frames (limits, the staleness of
//! the tick owner and the emulator, no brake command expected) and
//! publishes a `SafetyState` for each idle tick with `brake_slot = NONE`.
//! In lockstep idle nothing flows; a RESET then judges the last frame
//! checked and publishes the result once, with tick `IDLE_TICK_BASE`.

use rig_config::RigConfig;
use rig_msgs::{IDLE_TICK_BASE, SafetyState, SensorFrame, process_state, slot, slot_event, trip};
use rig_node::ipc::{IpcError, Sender};
use rig_node::process::{Heartbeats, ProcessArgs};
use rig_node::session::BeatTimer;

use crate::ports::Ports;
use crate::{HeartbeatAges, Limits, SafetyMonitor, WatchdogStats};

/// Where the watchdog is in a session.
pub(crate) struct Session {
    /// `--session-runs` given.
    pub(crate) on: bool,
    in_run: bool,
    prepared: Option<(u16, Box<RigConfig>)>,
    /// What the beats between runs say (IDLE, READY, FAILED) and their tick.
    pub(crate) state: u8,
    pub(crate) beat_at: (u64, f64),
    pub(crate) timer: BeatTimer,
    /// The last run frame checked, for a reset in lockstep idle.
    last_checked: Option<SensorFrame>,
    /// The first idle tick of this idle stretch (realtime).
    pub(crate) idle_first: Option<u64>,
}

impl Session {
    pub(crate) fn new(on: bool) -> Self {
        Session {
            on,
            in_run: false,
            prepared: None,
            state: process_state::IDLE,
            beat_at: (0, 0.0),
            timer: BeatTimer::default(),
            last_checked: None,
            idle_first: None,
        }
    }

    /// A session, not in a run.
    pub(crate) fn between_runs(&self) -> bool {
        self.on && !self.in_run
    }

    /// PREPARE(run): the run's configuration, READY; a bad spec: FAILED.
    pub(crate) fn prepare(&mut self, run: u16, args: &ProcessArgs, beats: &mut Heartbeats) {
        beats.set_run(run);
        match args.load_run(run) {
            Ok((config, _)) => {
                tracing::info!(run, "session run prepared");
                self.prepared = Some((run, Box::new(config)));
                self.state = process_state::READY;
            }
            Err(e) => {
                tracing::error!(run, "session run refused: {e}");
                self.prepared = None;
                self.state = process_state::FAILED;
            }
        }
        self.timer = BeatTimer::default();
    }

    /// A run's first frame: the prepared run, if any.
    pub(crate) fn start_run(&mut self) -> Option<(u16, Box<RigConfig>)> {
        self.in_run = true;
        self.state = process_state::RUNNING;
        self.prepared.take()
    }

    /// The run-complete frame: idle from here.
    pub(crate) fn end_run(&mut self, frame: &SensorFrame) {
        self.in_run = false;
        self.idle_first = None;
        self.state = process_state::IDLE;
        self.beat_at = (frame.tick, frame.time_s);
        self.timer = BeatTimer::default();
    }

    /// An idle frame was checked.
    pub(crate) fn idle_frame(&mut self, frame: &SensorFrame) {
        self.idle_first.get_or_insert(frame.tick);
        if self.state == process_state::IDLE {
            self.beat_at = (frame.tick, frame.time_s);
        }
    }

    /// A run frame was checked.
    pub(crate) fn checked(&mut self, frame: &SensorFrame) {
        self.last_checked = Some(*frame);
    }
}

/// A fresh monitor's judgement of `frame` (a RESET): cleared if every
/// check passes, else the current failure latched.
pub(crate) fn reset_monitor(
    limits: Limits,
    frame: &SensorFrame,
    ports: &Ports,
    ages: &HeartbeatAges,
    first_tick: u64,
) -> SafetyMonitor {
    let mut fresh = SafetyMonitor::with_limits(limits);
    fresh.check_idle(
        frame,
        ports.latest_actuator.as_ref(),
        ports.latest_emulator.as_ref(),
        ages,
        first_tick,
    );
    log_reset(&fresh, frame.tick);
    fresh
}

pub(crate) fn log_reset(fresh: &SafetyMonitor, tick: u64) {
    match fresh.trip() {
        None => tracing::warn!(tick, "reset: every check passes; trip cleared"),
        Some(t) => tracing::error!(
            tick,
            reason = trip::name(t.reason),
            quantity = t.quantity,
            "reset refused: a check still fails"
        ),
    }
}

/// The safety state of an idle frame: no brake slot applies.
pub(crate) fn idle_state(
    monitor: &mut SafetyMonitor,
    frame: &SensorFrame,
    ports: &Ports,
    ages: &HeartbeatAges,
    first_tick: u64,
) -> SafetyState {
    let mut state = monitor.check_idle(
        frame,
        ports.latest_actuator.as_ref(),
        ports.latest_emulator.as_ref(),
        ages,
        first_tick,
    );
    state.brake_slot = slot::NONE;
    state.active_slot = ports.arbiter.active();
    state.standby_slot = ports.arbiter.standby();
    state.slot_event = slot_event::NONE;
    state
}

/// A trip new at this frame (idle between a session's runs, or in a run):
/// logged once and kept for the stats.
pub(crate) fn log_new_trip(
    monitor: &SafetyMonitor,
    was_tripped: bool,
    stats: &mut WatchdogStats,
    idle: bool,
) {
    if !was_tripped && let Some(t) = monitor.trip() {
        tracing::error!(
            reason = trip::name(t.reason),
            tick = t.tick,
            value = t.value,
            quantity = t.quantity,
            idle,
            "watchdog tripped"
        );
        stats.trip = Some(t);
    }
}

/// Lockstep idle RESET: a tripped watchdog judges the last frame it checked
/// afresh and says the result once, at tick `IDLE_TICK_BASE` (the tick
/// owner, idle, takes only idle-tick states).
pub(crate) fn idle_reset(
    monitor: &mut SafetyMonitor,
    stats: &mut WatchdogStats,
    ports: &Ports,
    session: &Session,
    safety: &Sender<SafetyState>,
    limits: Limits,
) -> Result<(), IpcError> {
    let Some(frame) = session.last_checked.filter(|_| monitor.tripped()) else {
        return Ok(());
    };
    let ages = ports.heartbeats.ages(std::time::Instant::now());
    // Nothing is owed while lockstep time stands still: the reset judges
    // the last frame's limits, not how old the last command is (the
    // run-complete frame is never answered).
    let idle_limits = Limits {
        max_command_age_ticks: u64::MAX,
        ..limits
    };
    *monitor = reset_monitor(idle_limits, &frame, ports, &ages, 0);
    stats.trip = monitor.trip();
    let mut state = idle_state(monitor, &frame, ports, &ages, 0);
    state.tick = IDLE_TICK_BASE;
    state.time_s = 0.0;
    safety.send(state)
}
