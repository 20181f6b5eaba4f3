//! The run: START, the supervise loop (inputs, deaths, swaps, `rig ctl`)
//! until the tick owner exits, the others' exits, and the shutdown that
//! always follows, also on error.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use rig_msgs::{RunControl, process_state, run_command};
use rig_node::child;
use rig_node::process::StopFlag;

use super::spawn::{Proc, ProcState};
use super::{EXIT_TIMEOUT, POLL, ProcessReport, RunFailed, Supervisor, SupervisorReport};

/// How long the set has to stop on SIGTERM at the shutdown before SIGKILL.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(3);
/// How often the shutdown looks for the exits meanwhile.
const SHUTDOWN_POLL: Duration = Duration::from_millis(10);

impl Supervisor<'_> {
    /// Starts the set, runs the test, shuts down. Always shuts the set down
    /// and releases the prefix, also on error; a failed run still reports
    /// what the supervisor knew ([`RunFailed`]).
    pub fn run(mut self, stop: &StopFlag) -> Result<SupervisorReport, RunFailed> {
        let outcome = self.start_all(stop).and_then(|()| self.supervise(stop));
        self.shut_down();
        self.ctl = None;
        let namespace = self.namespace.take();
        let (run_wall_s, error) = match outcome {
            Ok(run_wall_s) => (run_wall_s, None),
            Err(error) => (None, Some(error)),
        };
        // The report takes the supervisor apart, dropping its ports and node
        // before the set's files go.
        let report = self.report(run_wall_s);
        if let Some(namespace) = namespace {
            let removed = namespace.release();
            tracing::debug!(%removed, "iceoryx2 namespace released");
        }
        match error {
            None => Ok(report),
            Some(error) => Err(RunFailed {
                error,
                report: Box::new(report),
            }),
        }
    }

    fn report(mut self, run_wall_s: Option<f64>) -> SupervisorReport {
        self.node = None;
        SupervisorReport {
            processes: self.process_reports(),
            deaths: self.deaths,
            swaps: self.swaps.into_records(),
            safe_stop: self.safe_stop,
            safe_stop_cause: self.safe_stop_cause,
            logger_parts: self.logger_parts,
            last_beats: self.last_beats,
            run_wall_s,
            start_wall_s: self.start_wall_s,
            cleaned_at_start: self.cleaned_at_start,
            last_safety: self.latest_safety,
        }
    }

    /// Each process as it stands: exit status, restarts, real-time settings.
    pub(super) fn process_reports(&self) -> std::collections::BTreeMap<String, ProcessReport> {
        self.procs
            .iter()
            .map(|p| {
                (
                    p.spec.name.clone(),
                    ProcessReport {
                        role: p.spec.role,
                        pid: p.pid,
                        exit: p.exit.map_or_else(
                            || {
                                if p.state.alive() {
                                    "running"
                                } else {
                                    "not reaped"
                                }
                                .to_owned()
                            },
                            |s| s.to_string(),
                        ),
                        restarts: p.restarts,
                        realtime_requested: p.spec.realtime.clone(),
                        realtime_granted: p.grant.clone(),
                        realtime_problems: p.grant_problems.clone(),
                    },
                )
            })
            .collect()
    }

    pub(super) fn send_control(&mut self, command: u8) -> Result<()> {
        let run = self.session.as_ref().map_or(0, |s| s.run_id());
        self.send_control_for(command, run)
    }

    /// `command` about run `run` (0: the whole set, e.g. a session's
    /// `down`).
    pub(super) fn send_control_for(&mut self, command: u8, run: u16) -> Result<()> {
        self.control_sequence += 1;
        self.ports.control.send(RunControl {
            sequence: self.control_sequence,
            command,
            run,
            ..RunControl::default()
        })?;
        Ok(())
    }

    /// Runs the test: START, then watch until the tick owner exits.
    fn supervise(&mut self, stop: &StopFlag) -> Result<Option<f64>> {
        self.send_control(run_command::START)?;
        let started = Instant::now();
        self.run_started = Some(started);
        tracing::info!("run started");
        let mut stop_sent = false;
        loop {
            let stop_now = stop.raised() || self.stop_requested;
            let owner = self.supervise_step(stop_now, &mut stop_sent)?;
            if !self.procs[owner].state.alive() && self.procs[owner].restart_due.is_none() {
                let status = self.procs[owner].exit;
                let run_wall_s = started.elapsed().as_secs_f64();
                let success = status.is_some_and(|s| s.success());
                if !success && self.safe_stop.is_some() {
                    // Its death is on record as a safe stop (or one came
                    // first). No run-complete frame will come: the others
                    // are stopped by the shutdown, the logger closing its
                    // part up to the last tick it got.
                    return Ok(Some(run_wall_s));
                }
                if !success {
                    bail!(
                        "{} failed: {}",
                        self.procs[owner].spec.name,
                        status.map_or("no status".to_owned(), |s| s.to_string())
                    );
                }
                self.await_exits()?;
                if stop.raised() && self.safe_stop.is_none() {
                    bail!("stopped by signal");
                }
                return Ok(Some(run_wall_s));
            }
        }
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
        self.procs
            .iter()
            .position(|p| p.spec.role.owns_tick())
            .context("the set has no tick owner")
    }

    /// After the run: the others end on the run-complete frame.
    fn await_exits(&mut self) -> Result<()> {
        let deadline = Instant::now() + EXIT_TIMEOUT;
        let awaited = |p: &Proc| p.state.alive() && !restarted_too_late(p);
        while self.procs.iter().any(awaited) && Instant::now() < deadline {
            self.poll_inputs()?;
            for p in self.procs.iter_mut().filter(|p| p.state.alive()) {
                if let Some(child) = p.child.as_mut()
                    && let Some(status) = child.try_wait()?
                {
                    p.exit = Some(status);
                    p.state = if status.success() {
                        ProcState::Done
                    } else {
                        ProcState::Dead
                    };
                }
            }
            self.watch_hangs_after_run();
            self.serve_ctl();
            std::thread::sleep(POLL);
        }
        if self.safe_stop.is_some() {
            return Ok(());
        }
        for p in &self.procs {
            if restarted_too_late(p) {
                tracing::warn!(
                    process = %p.spec.name,
                    "restarted after the run's last frame: stopped, not waited for"
                );
                continue;
            }
            if p.state.alive() && p.spec.role.code().is_some() {
                bail!(
                    "{} did not exit within {EXIT_TIMEOUT:?} of the run's end",
                    p.spec.name
                );
            }
            if p.spec.critical
                && let Some(s) = p.exit
                && !s.success()
            {
                bail!("{} failed: {s}", p.spec.name);
            }
        }
        Ok(())
    }

    /// Drains heartbeats, safety states and brake commands.
    pub(super) fn poll_inputs(&mut self) -> Result<()> {
        let now = Instant::now();
        while let Some(beat) = self.ports.beats.try_receive()? {
            self.last_beats.insert(beat.role, beat);
            if let Some(p) = self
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
        while let Some(s) = self.ports.safety.try_receive()? {
            self.on_safety(s)?;
        }
        while let Some(b) = self.ports.brake.try_receive()? {
            self.swaps.on_brake(b);
        }
        self.swaps.compare_shadow();
        Ok(())
    }

    /// Terminates whatever still runs: SIGTERM to all at once, then
    /// SIGKILL to those still running after a grace period
    /// ([`rig_node::child`]).
    pub(super) fn shut_down(&mut self) {
        for p in self.procs.iter_mut() {
            p.restart_due = None;
            if let Some(c) = p.child.as_ref() {
                // One that has exited (not reaped yet) is only reaped below.
                let _ = child::terminate(c);
            }
        }
        let deadline = Instant::now() + SHUTDOWN_GRACE;
        for p in self.procs.iter_mut() {
            if let Some(c) = p.child.as_mut() {
                let exit = match child::wait_until(c, deadline, SHUTDOWN_POLL) {
                    Ok(Some(status)) => Some(status),
                    _ => child::kill(c),
                };
                if let Some(s) = exit {
                    p.exit.get_or_insert(s);
                }
            }
            p.child = None;
        }
    }
}

/// A process restarted too late to see the run-complete frame (a
/// controller killed for a late command near the end): it never ran in
/// this run and waits for one that will not come. The shutdown stops it;
/// the run is not the worse for it.
fn restarted_too_late(p: &Proc) -> bool {
    p.restarts > 0 && matches!(p.state, ProcState::Starting | ProcState::Ready)
}
