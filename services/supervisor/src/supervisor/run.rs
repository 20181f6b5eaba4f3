//! The supervise step of a run (inputs, deaths, swaps, `rig ctl`), run
//! control, the exits and the stopping of processes.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rig_msgs::{RunControl, process_state, run_command};

use super::spawn::{Proc, ProcState};
use super::{POLL, ProcessReport, Supervisor};

impl Supervisor<'_> {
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
        let run = self.session.run_id();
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

    /// Takes the exit status of every process `of` keeps that has exited.
    pub(super) fn reap(&mut self, of: impl Fn(&crate::set::ProcessSpec) -> bool) -> Result<()> {
        for p in self.procs.iter_mut().filter(|p| of(&p.spec) && p.state.alive()) {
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

    /// Terminates whatever still runs: SIGTERM, then SIGKILL after a grace
    /// period.
    pub(super) fn shut_down(&mut self) {
        self.stop_processes(|_| true);
    }

    /// Terminates what still runs of the processes `of` keeps: SIGTERM,
    /// then SIGKILL after a grace period. None is restarted after.
    pub(super) fn stop_processes(&mut self, of: impl Fn(&crate::set::ProcessSpec) -> bool) {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        let mut stopping: Vec<&mut Proc> = self.procs.iter_mut().filter(|p| of(&p.spec)).collect();
        for p in stopping.iter_mut() {
            p.restart_due = None;
            if let Some(child) = p.child.as_mut() {
                if let Ok(Some(s)) = child.try_wait() {
                    p.exit.get_or_insert(s);
                    continue;
                }
                if let Ok(pid) = i32::try_from(child.id()) {
                    let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
                }
            }
        }
        let deadline = Instant::now() + STOP_GRACE;
        loop {
            let mut running = false;
            for p in stopping.iter_mut() {
                if let Some(child) = p.child.as_mut() {
                    match child.try_wait() {
                        Ok(Some(s)) => {
                            p.exit.get_or_insert(s);
                        }
                        Ok(None) => running = true,
                        Err(_) => {}
                    }
                }
            }
            if !running || Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        for p in stopping.iter_mut() {
            if let Some(child) = p.child.as_mut()
                && let Ok(None) = child.try_wait()
            {
                let _ = child.kill();
                if let Ok(s) = child.wait() {
                    p.exit.get_or_insert(s);
                }
            }
            p.child = None;
            if p.state.alive() {
                p.state = if p.exit.is_some_and(|s| s.success()) {
                    ProcState::Done
                } else {
                    ProcState::Dead
                };
            }
        }
    }
}

/// How long a process gets to end on SIGTERM before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(3);
