//! The watchdog in a session (`--session-runs`): per run, the run's limits
//! and its own monitoring from tick 0 (the lockstep waits, the arbiter's
//! timing, the counts); across runs, the latched trip, until a RESET clears
//! it. In realtime idle it checks the idle frames (limits, the staleness of
//! the tick owner and the emulator, no brake command expected) and
//! publishes a `SafetyState` for each idle tick with `brake_slot = NONE`.
//! In lockstep idle nothing flows; a RESET then judges the last frame
//! checked and publishes the result once, with tick `IDLE_TICK_BASE`.

use rig_config::RigConfig;
use rig_msgs::{SensorFrame, process_state};
use rig_node::process::{Heartbeats, ProcessArgs};
use rig_node::session::BeatTimer;

/// Where the watchdog is between runs, and what it beats while it waits
/// for a run's first frame. Outside a session (one run) it is never between
/// runs, and before its run's first frame it beats READY at tick 0, as a
/// prepared session does.
pub(crate) struct Session {
    /// `--session-runs` given.
    pub(crate) on: bool,
    prepared: Option<(u16, Box<RigConfig>)>,
    /// What the beats while waiting say (IDLE, READY, FAILED) and their tick.
    state: u8,
    beat_at: (u64, f64),
    timer: BeatTimer,
    /// The last run frame checked, for a reset in lockstep idle.
    last_checked: Option<SensorFrame>,
    /// The first idle tick of this idle stretch (realtime).
    idle_first: Option<u64>,
}

impl Session {
    pub(crate) fn new(on: bool) -> Self {
        Session {
            on,
            prepared: None,
            state: if on {
                process_state::IDLE
            } else {
                process_state::READY
            },
            beat_at: (0, 0.0),
            timer: BeatTimer::default(),
            last_checked: None,
            idle_first: None,
        }
    }

    /// PREPARE(run): the run's configuration, READY; a bad spec: FAILED.
    pub(crate) fn prepare(&mut self, run: u16, args: &ProcessArgs, beats: &mut Heartbeats) {
        beats.set_run(run);
        match args.load_run(run) {
            // The watchdog keeps no corner: every run's limits, counts and
            // waits start afresh at its first frame, whatever its corner.
            Ok(input) => {
                tracing::info!(run, "session run prepared");
                self.prepared = Some((run, Box::new(input.config)));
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
        self.state = process_state::RUNNING;
        self.prepared.take()
    }

    /// The run-complete frame: idle from here.
    pub(crate) fn end_run(&mut self, frame: &SensorFrame) {
        self.idle_first = None;
        self.state = process_state::IDLE;
        self.beat_at = (frame.tick, frame.time_s);
        self.timer = BeatTimer::default();
    }

    /// An idle frame: returns the first tick of this idle stretch.
    pub(crate) fn idle_tick(&mut self, frame: &SensorFrame) -> u64 {
        if self.state == process_state::IDLE {
            self.beat_at = (frame.tick, frame.time_s);
        }
        *self.idle_first.get_or_insert(frame.tick)
    }

    /// A run frame was checked.
    pub(crate) fn checked(&mut self, frame: &SensorFrame) {
        self.last_checked = Some(*frame);
    }

    /// The last run frame checked, for a reset between runs.
    pub(crate) fn last_checked(&self) -> Option<SensorFrame> {
        self.last_checked
    }

    /// The waiting beat's tick, time and state, if one is due now (at most
    /// one per `IDLE_BEAT_PERIOD`).
    pub(crate) fn beat_due(&mut self) -> Option<(u64, f64, u8)> {
        let (tick, time_s) = self.beat_at;
        self.timer.due().then_some((tick, time_s, self.state))
    }

    /// The tick and time of the waiting beats, for the last one (DONE).
    pub(crate) fn beat_at(&self) -> (u64, f64) {
        self.beat_at
    }
}
