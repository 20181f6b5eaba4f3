//! Deaths: seen as a child's exit or as a dead iceoryx2 node, whichever
//! comes first; each then gets its process's policy (restart within the
//! restart window, safe stop, or nothing).

use std::time::Instant;

use anyhow::Result;
use rig_msgs::run_command;
use rig_node::ipc;
use serde::Serialize;

use super::restart::RestartDecision;
use super::spawn::ProcState;
use super::{DEAD_NODE_SCAN, Supervisor};
use crate::set::OnDeath;

/// What detects a hang (`hangs.rs`), in death records (`detected_by`).
pub const DETECTED_BY_HEARTBEAT: &str = "heartbeat";

/// The action recorded for a process that exited with
/// [`rig_node::process::DISK_FULL`]: it is not restarted.
pub const DISK_FULL_ACTION: &str = "not restarted: its disk is full";

/// A death as the supervisor saw it.
#[derive(Debug, Clone, Serialize)]
pub struct DeathRecord {
    pub process: String,
    pub pid: Option<u32>,
    pub status: String,
    /// Which detector saw it first: `child_exit`, `dead_node` or
    /// `heartbeat` (hung: see `hangs.rs`).
    pub detected_by: &'static str,
    /// The tick the set had reached.
    pub tick: u64,
    pub action: String,
}

impl Supervisor<'_> {
    /// Child exits and dead iceoryx2 nodes; each death gets its policy, and
    /// restarts that are due start.
    pub(super) fn watch_deaths(&mut self) -> Result<()> {
        // Hangs first: a hung process is killed and handled as a death here.
        self.watch_hangs()?;
        let mut died: Vec<(usize, &'static str)> = Vec::new();
        for (i, p) in self.table.procs.iter_mut().enumerate() {
            if !p.state.alive() {
                continue;
            }
            if let Some(child) = p.child.as_mut()
                && let Some(status) = child.try_wait()?
            {
                p.exit = Some(status);
                if status.success() {
                    p.state = ProcState::Done;
                } else {
                    died.push((i, "child_exit"));
                }
            }
        }
        if self.health.last_dead_node_scan.elapsed() >= DEAD_NODE_SCAN {
            self.health.last_dead_node_scan = Instant::now();
            // Listed only: on_death removes the dead node's resources after
            // the death is on record.
            for dead in ipc::list_dead_nodes(&self.link.settings)? {
                if let Some(i) = self
                    .table
                    .procs
                    .iter()
                    .position(|p| p.state.alive() && dead.pid.is_some() && p.pid == dead.pid)
                    && !died.iter().any(|(j, _)| *j == i)
                {
                    died.push((i, "dead_node"));
                }
            }
        }
        for (i, detected_by) in died {
            self.on_death(i, detected_by)?;
        }
        let now = Instant::now();
        let due: Vec<usize> = self
            .table
            .procs
            .iter()
            .enumerate()
            .filter(|(_, p)| p.restart.due.is_some_and(|t| t <= now))
            .map(|(i, _)| i)
            .collect();
        for i in due {
            self.table.procs[i].restart.due = None;
            self.table.procs[i].restart.count += 1;
            self.spawn(i)?;
        }
        // A restarted controller stands by again once it runs.
        self.restore_standby()
    }

    pub(super) fn on_death(&mut self, i: usize, detected_by: &'static str) -> Result<()> {
        // Reap it, and clean its iceoryx2 resources so a restart gets its
        // ports back. A dead node can show while its process is still in
        // exit (its lock is gone before waitpid reports it), so the exit
        // status decides: a clean exit is no death.
        {
            let p = &mut self.table.procs[i];
            if p.exit.is_none()
                && let Some(child) = p.child.as_mut()
            {
                p.exit = child.wait().ok();
            }
            if p.exit.is_some_and(|s| s.success()) {
                p.state = ProcState::Done;
                let _ = ipc::reap_dead_nodes(&self.link.settings)?;
                return Ok(());
            }
            tracing::warn!(process = %p.spec.name, detected_by, "death detected");
            p.state = ProcState::Dead;
        }
        let cleaned = ipc::reap_dead_nodes(&self.link.settings)?;
        for node in &cleaned {
            tracing::warn!(node = %node.name, pid = node.pid, "dead iceoryx2 node cleaned up");
        }
        let tick = self.current_tick();
        let p = &self.table.procs[i];
        let status = p.exit.map_or("unknown".to_owned(), |s| s.to_string());
        let name = p.spec.name.clone();
        tracing::error!(
            process = %name,
            pid = p.pid,
            %status,
            detected_by,
            tick,
            cleaned_nodes = cleaned.len(),
            "process died"
        );
        let action = if p.swap_candidate {
            "swap candidate: the swap handles it".to_owned()
        } else {
            match p.spec.on_death {
                OnDeath::Ignore => "ignored".to_owned(),
                OnDeath::SafeStop => {
                    if self.health.safe_stop.is_none() {
                        self.health.safe_stop = Some(name.clone());
                        let hung = detected_by == DETECTED_BY_HEARTBEAT;
                        self.health.safe_stop_cause =
                            Some(if hung { "hung" } else { "died" }.to_owned());
                        self.send_control(run_command::SAFE_STOP)?;
                    }
                    "safe state and stop".to_owned()
                }
                // A full disk: the next start would fail the same way, and
                // each restart costs a recording gap; the run goes on.
                OnDeath::Restart
                    if p.exit.and_then(|s| s.code())
                        == Some(i32::from(rig_node::process::DISK_FULL)) =>
                {
                    DISK_FULL_ACTION.to_owned()
                }
                // Its address is taken: the next start would fail the
                // same way (the viewer); the run goes on without it.
                OnDeath::Restart
                    if p.exit.and_then(|s| s.code())
                        == Some(i32::from(rig_node::process::ADDRESS_IN_USE)) =>
                {
                    "not restarted: its listening address is in use".to_owned()
                }
                OnDeath::Restart => self.schedule_restart(i),
            }
        };
        if let Some(s) = self.table.procs[i].slot {
            self.hand_over_from(s)?;
        }
        self.health.deaths.push(DeathRecord {
            process: name,
            pid: self.table.procs[i].pid,
            status,
            detected_by,
            tick,
            action,
        });
        Ok(())
    }

    fn schedule_restart(&mut self, i: usize) -> String {
        let policy = self.request.set.restart_policy(&self.table.procs[i].spec);
        let now = Instant::now();
        let p = &mut self.table.procs[i];
        match p.restart.window.decide(now, &policy) {
            RestartDecision::Refused { restarts_in_window } => format!(
                "not restarted: {restarts_in_window} restarts within {} s already",
                policy.window_s
            ),
            RestartDecision::After(backoff) => {
                p.restart.due = Some(now + backoff);
                p.state = ProcState::Restarting;
                format!("restart in {} ms", backoff.as_millis())
            }
        }
    }

    /// Kills whatever runs in `slot` (a failed or replaced controller).
    pub(super) fn retire_slot(&mut self, retired: u8) {
        for p in self
            .table
            .procs
            .iter_mut()
            .filter(|p| p.slot == Some(retired) && p.state.alive())
        {
            tracing::warn!(process = %p.spec.name, pid = p.pid, "retiring controller");
            if let Some(child) = p.child.as_mut() {
                let _ = child.kill();
                p.exit = child.wait().ok();
            }
            p.state = ProcState::Retired;
        }
    }
}
