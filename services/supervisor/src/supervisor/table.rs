//! The supervisor's process table: every process it started, with what
//! became of each, and the mechanics of reaping and stopping them.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use rig_node::child;

use super::ProcessReport;
use super::spawn::{Proc, ProcState};
use crate::set::ProcessSpec;

pub(super) struct ProcessTable {
    pub procs: Vec<Proc>,
    /// The set's log directory (a session's per-run processes log in their
    /// run's).
    pub logs: PathBuf,
}

impl ProcessTable {
    pub fn new(logs: PathBuf) -> Self {
        ProcessTable {
            procs: Vec::new(),
            logs,
        }
    }

    /// The tick owner's index.
    pub fn owner(&self) -> Option<usize> {
        self.procs.iter().position(|p| p.spec.role.owns_tick())
    }

    /// Each process as it stands: exit status, restarts, real-time settings.
    pub fn reports(&self) -> BTreeMap<String, ProcessReport> {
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
                        restarts: p.restart.count,
                        realtime_requested: p.spec.realtime.clone(),
                        realtime_granted: p.grant.clone(),
                        realtime_problems: p.grant_problems.clone(),
                    },
                )
            })
            .collect()
    }

    /// Takes the exit status of every process `of` keeps that has exited.
    pub fn reap(&mut self, of: impl Fn(&ProcessSpec) -> bool) -> std::io::Result<()> {
        for p in self
            .procs
            .iter_mut()
            .filter(|p| of(&p.spec) && p.state.alive())
        {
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

    /// Terminates what still runs of the processes `of` keeps: SIGTERM to
    /// all at once, then SIGKILL to those still running after a grace
    /// period ([`rig_node::child`]). None is restarted after.
    pub fn stop(&mut self, of: impl Fn(&ProcessSpec) -> bool) {
        let mut stopping: Vec<&mut Proc> = self.procs.iter_mut().filter(|p| of(&p.spec)).collect();
        for p in stopping.iter_mut() {
            p.restart.due = None;
            if let Some(c) = p.child.as_ref() {
                // One that has exited (not reaped yet) is only reaped below.
                let _ = child::terminate(c);
            }
        }
        let deadline = Instant::now() + STOP_GRACE;
        for p in stopping.iter_mut() {
            if let Some(c) = p.child.as_mut() {
                let exit = match child::wait_until(c, deadline, STOP_POLL) {
                    Ok(Some(status)) => Some(status),
                    _ => child::kill(c),
                };
                if let Some(s) = exit {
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

/// How often the stop looks for the exits meanwhile.
const STOP_POLL: Duration = Duration::from_millis(10);

/// How long a process gets to end on SIGTERM before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(3);
