//! A session (`rig up`): the set's persistent processes (the tick owner,
//! the emulator, the watchdog and any peer) stay up across runs, holding
//! the corner; each `rig ctl run` starts the per-run processes (braking
//! controllers and logger), prepares and starts the run, and collects it
//! as `rig test` does. The protocol between the processes is in the book:
//! `docs/src/architecture.md`, "Sessions".
//!
//! One run at a time: a `run` while one goes on is refused with the run
//! that goes on (not queued: a queued test would start on a rig the
//! operator is not looking at). A run is refused while the watchdog's trip
//! is latched (`rig ctl trip-reset` first) and once a persistent process
//! is gone (the session must come down and up again).
//!
//! The parts: `state` (the session's state: the run asked for and the one
//! going, the runs over), `run` (one run, from its spec to its report),
//! `requests` (the session's `rig ctl` requests).

use std::collections::BTreeMap;
use std::time::Instant;

use anyhow::{Result, bail};
use rig_msgs::run_command;
use rig_node::process::{ProcessArgs, StopFlag};

use super::spawn::Proc;
use super::{EXIT_TIMEOUT, POLL, Supervisor, SupervisorReport};

mod requests;
mod run;
mod state;
pub use run::{RunEnded, RunStop, StopBy};
pub use state::{RunPlan, Runs, SessionState, SpecDir};

/// What `down` leaves: each process's end, and whether the set came down
/// cleanly.
pub struct Down {
    pub processes: BTreeMap<String, super::ProcessReport>,
    pub result: Result<()>,
}

impl Supervisor<'_> {
    /// The persistent processes, in the set's order, each once the ones it
    /// starts after (that are persistent) are ready.
    pub(super) fn start_persistent(&mut self, stop: &StopFlag) -> Result<()> {
        let started = Instant::now();
        let members = self.set_members(|spec| !spec.per_run())?;
        self.start_members(members, stop)?;
        self.session.up_wall_s = Some(started.elapsed().as_secs_f64());
        tracing::info!("set up: it idles until a run starts");
        Ok(())
    }

    /// `rig up`: idles until `down` (or a signal), running each run `rig
    /// ctl run` asks for and handing it to `on_run` when it is over.
    pub fn serve(
        &mut self,
        stop: &StopFlag,
        mut on_run: impl FnMut(&mut SessionState, RunEnded),
    ) -> Result<()> {
        loop {
            if let Some(signal) = stop.take() {
                tracing::info!(signal, "going down");
                self.session.down = true;
            }
            if self.session.down {
                return Ok(());
            }
            std::thread::sleep(POLL);
            self.poll_inputs()?;
            self.watch_deaths()?;
            self.note_broken();
            self.serve_ctl();
            if let Some(plan) = self.session.queue.pending.take() {
                let ended = self.run_one(plan, stop);
                on_run(&mut self.session, ended);
            }
        }
    }

    /// Step 4 of the [lifecycle](crate::lifecycle): STOP to the idle set
    /// (each persistent process ends; the tick owner leaves the rig in its
    /// safe state), the exits, what still runs stopped, the prefix
    /// released.
    pub fn down(mut self) -> Down {
        let result = self.bring_down();
        let report = self.take_down();
        Down {
            processes: report.processes,
            result,
        }
    }

    /// Whatever still runs stopped, the prefix released; what the
    /// supervisor knew, reported.
    pub(super) fn take_down(mut self) -> SupervisorReport {
        // Those that take run control first, the peers once they are down
        // (as in `bring_down`): the tick owner takes the drive down over
        // the bus, whose nodes a peer may be (rig-can-peer); with the peer
        // gone too, rig-io waits out its window per cycle on a dead bus
        // and is killed at the grace's end before its stats are written.
        self.table.stop(|s| s.role.code().is_some());
        self.table.stop(|_| true);
        let report = self.run_report(None);
        let namespace = self.namespace.take();
        // The ports, the node and the socket go before the prefix's files do.
        drop(self);
        if let Some(namespace) = namespace {
            let removed = namespace.release();
            tracing::debug!(%removed, "iceoryx2 namespace released");
        }
        report
    }

    /// A persistent process that died ends the session's runs.
    fn note_broken(&mut self) {
        if self.session.broken.is_some() {
            return;
        }
        let gone = self
            .table
            .procs
            .iter()
            .find(|p| !p.spec.per_run() && !p.state.alive() && p.restart.due.is_none())
            .map(|p| format!("{} is gone ({})", p.spec.name, p.state.as_str()));
        if let Some(why) = gone.or_else(|| {
            self.health
                .safe_stop
                .clone()
                .map(|w| format!("{w} stopped"))
        }) {
            if self.session.runs == Runs::Many {
                tracing::error!(
                    why,
                    "the session can run no more tests: `rig ctl down`, then `rig up`"
                );
            }
            self.session.broken = Some(format!(
                "{why}; the session can run no more tests: `rig ctl down`, then `rig up`"
            ));
        }
    }

    /// `down`: STOP to the idle set (each persistent process ends: the tick
    /// owner leaves the rig in its safe state), then the exits. A peer does
    /// not take run control: it is stopped once the rest is down.
    fn bring_down(&mut self) -> Result<()> {
        if let Some(why) = &self.session.broken {
            // A set missing a process (a safe stop) cannot be trusted to
            // answer STOP(0) (a lockstep watchdog waits for a dead
            // emulator's frame): what runs gets SIGTERM from the shutdown,
            // the tick owner ending in its safe state.
            tracing::info!(why, "down: the set is broken; stopping what runs");
            return Ok(());
        }
        tracing::info!("down: stopping the set");
        // Run 0: the session, not a run.
        self.send_control_for(run_command::STOP, 0)?;
        let deadline = Instant::now() + EXIT_TIMEOUT;
        let controlled = |p: &Proc| p.spec.role.code().is_some();
        // What died before is on record as a death: the down is judged by
        // those that were up when it began.
        let up: Vec<bool> = self
            .table
            .procs
            .iter()
            .map(|p| controlled(p) && p.state.alive())
            .collect();
        while self
            .table
            .procs
            .iter()
            .any(|p| controlled(p) && p.state.alive())
            && Instant::now() < deadline
        {
            self.table.reap(|_| true)?;
            std::thread::sleep(POLL);
        }
        let failed: Vec<String> = self
            .table
            .procs
            .iter()
            .zip(up)
            .filter(|(_, up)| *up)
            .filter_map(|(p, _)| match p.exit {
                Some(s) if !s.success() => Some(format!("{} {s}", p.spec.name)),
                None if p.state.alive() => Some(format!("{} still running", p.spec.name)),
                _ => None,
            })
            .collect();
        if failed.is_empty() {
            Ok(())
        } else {
            bail!("the set did not come down cleanly: {}", failed.join(", "))
        }
    }

    /// The current run's arguments, in a run.
    pub(super) fn run_process(&self) -> Option<&ProcessArgs> {
        self.session.queue.current.as_ref().map(|c| &c.plan.process)
    }

    /// The current run's directory, in a run.
    pub(super) fn run_dir(&self) -> Option<&std::path::Path> {
        self.session
            .queue
            .current
            .as_ref()
            .map(|c| c.plan.dir.as_path())
    }
}
