//! The supervise step of a run (inputs, deaths, swaps, `rig ctl`), run
//! control, the exits and the stopping of processes.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use rig_msgs::{Heartbeat, RunResult, SafetyState, process_state, run_command};

use super::spawn::ProcState;
use super::{POLL, Supervisor};

impl Supervisor<'_> {
    pub(super) fn send_control(&mut self, command: u8) -> Result<()> {
        let run = self.session.run_id();
        self.send_control_for(command, run)
    }

    /// `command` about run `run` (0: the whole set, e.g. a session's
    /// `down`).
    pub(super) fn send_control_for(&mut self, command: u8, run: u16) -> Result<()> {
        self.link.send_control(command, run)
    }

    /// One poll of a run: STOP once when `stop_now`, then inputs, deaths,
    /// swaps and `rig ctl`. Returns the tick owner's index.
    pub(super) fn supervise_step(&mut self, stop_now: bool, stop_sent: &mut bool) -> Result<usize> {
        if stop_now && !*stop_sent {
            self.send_control(run_command::STOP)?;
            *stop_sent = true;
        }
        // A plain sleep: iceoryx2's timed wait rounds up to the kernel's
        // 4 ms tick here, and heartbeats wake no one anyway.
        std::thread::sleep(POLL);
        self.poll_inputs()?;
        self.watch_deaths()?;
        self.step_swaps()?;
        self.serve_ctl();
        self.table.owner().context("the set has no tick owner")
    }

    /// Drains heartbeats, the tick owner's run result, safety states and
    /// brake commands.
    pub(super) fn poll_inputs(&mut self) -> Result<()> {
        let now = Instant::now();
        while let Some(beat) = self.link.ports.beats.try_receive()? {
            if self.session.in_run() && of_the_run(beat.tick, beat.state) {
                self.run.last_beats.insert(beat.role, beat);
            }
            if let Some(p) = self
                .table
                .procs
                .iter_mut()
                .find(|p| p.pid == Some(beat.pid) && p.state.alive())
            {
                p.last_beat = Some(beat);
                p.rate.update(now, beat.tick);
                match beat.state {
                    // A session's persistent process beats IDLE until its
                    // first run.
                    process_state::READY | process_state::IDLE
                        if p.state == ProcState::Starting =>
                    {
                        p.state = ProcState::Ready;
                    }
                    process_state::RUNNING => p.state = ProcState::Running,
                    _ => {}
                }
            }
        }
        // After the beats: the owner sends its result before its DONE beat,
        // so a poll that saw the run end has the result as well.
        self.take_results()?;
        while let Some(s) = self.link.ports.safety.try_receive()? {
            if self.session.in_run() && !rig_msgs::is_idle_tick(s.tick) {
                self.run.last_safety = Some(s);
            }
            self.on_safety(s)?;
        }
        while let Some(b) = self.link.ports.brake.try_receive()? {
            self.slots.swaps.on_brake(b);
        }
        self.slots.swaps.compare_shadow();
        Ok(())
    }
}

impl Supervisor<'_> {
    /// The tick owner's run results come in (the newest is the run's).
    pub(super) fn take_results(&mut self) -> Result<()> {
        while let Some(result) = self.link.ports.result.try_receive()? {
            if self.session.in_run() {
                self.run.result = Some(result);
            }
        }
        Ok(())
    }
}

/// The run going: who stopped it, when it started, its logger's parts and
/// the wall-clock date its recording starts at. Fresh for each run.
#[derive(Debug, Default)]
pub(super) struct RunState {
    /// Who stopped the run, and when ([`super::RunStop`]).
    pub stop: Option<super::RunStop>,
    /// START sent.
    pub started: Option<Instant>,
    /// The run's processes' start: first spawn to all ready, s.
    pub start_wall_s: Option<f64>,
    pub logger_parts: Vec<PathBuf>,
    /// The run's wall-clock start as its recording and live view have it
    /// (ns since the Unix epoch; 0: not yet taken): taken when the run's
    /// first logger part or viewer starts, and given to every part and
    /// viewer of the run.
    pub recording_wall_start_ns: u64,
    /// The newest beat of each role from the run's own ticks (not the idle
    /// ones around it): the run's figures (its last tick, its misses).
    pub last_beats: BTreeMap<u8, Heartbeat>,
    /// The watchdog's newest state of the run's own ticks: a trip latched
    /// in the idle after the run is not the run's.
    pub last_safety: Option<SafetyState>,
    /// The tick owner's own view of the run, sent at its end.
    pub result: Option<RunResult>,
}

/// Whether a beat is of a run's own ticks: not an idle beat, nor one of the
/// idle ticks a realtime session numbers from `IDLE_TICK_BASE`.
fn of_the_run(tick: u64, state: u8) -> bool {
    state != process_state::IDLE && !rig_msgs::is_idle_tick(tick)
}
