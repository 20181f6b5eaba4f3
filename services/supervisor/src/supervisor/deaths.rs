//! Deaths: seen as a child's exit or as a dead iceoryx2 node, whichever
//! comes first; each then gets its process's policy (restart within the
//! restart window, safe stop, or nothing).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use anyhow::Result;
use rig_msgs::run_command;
use rig_node::ipc;
use serde::Serialize;

use super::spawn::ProcState;
use super::{DEAD_NODE_SCAN, Supervisor};
use crate::set::{OnDeath, RestartPolicy};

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

/// Whether a process that died may start again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RestartDecision {
    /// Yes, after this backoff.
    After(Duration),
    /// No: it already restarted this often within the window.
    Refused { restarts_in_window: usize },
}

/// A process's recent restarts: at most `max_restarts` within `window_s`,
/// the first after `backoff_initial_ms`, each further one within the window
/// after twice the previous backoff, up to `backoff_max_ms`.
#[derive(Debug, Clone, Default)]
pub struct RestartWindow {
    times: VecDeque<Instant>,
}

impl RestartWindow {
    /// Decides on a restart for a death at `now`, counting it if allowed.
    pub fn decide(&mut self, now: Instant, policy: &RestartPolicy) -> RestartDecision {
        let window = Duration::try_from_secs_f64(policy.window_s).unwrap_or(Duration::MAX);
        while self
            .times
            .front()
            .is_some_and(|t| now.duration_since(*t) > window)
        {
            self.times.pop_front();
        }
        let recent = self.times.len();
        if u32::try_from(recent).map_or(true, |n| n >= policy.max_restarts) {
            return RestartDecision::Refused {
                restarts_in_window: recent,
            };
        }
        let doublings = recent.min(16) as u32;
        let backoff_ms = policy
            .backoff_initial_ms
            .saturating_mul(1u64 << doublings)
            .min(policy.backoff_max_ms);
        self.times.push_back(now);
        RestartDecision::After(Duration::from_millis(backoff_ms))
    }
}

impl Supervisor<'_> {
    /// Child exits and dead iceoryx2 nodes; each death gets its policy, and
    /// restarts that are due start.
    pub(super) fn watch_deaths(&mut self) -> Result<()> {
        // Hangs first: a hung process is killed and handled as a death here.
        self.watch_hangs()?;
        let mut died: Vec<(usize, &'static str)> = Vec::new();
        for (i, p) in self.procs.iter_mut().enumerate() {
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
        if self.last_dead_node_scan.elapsed() >= DEAD_NODE_SCAN {
            self.last_dead_node_scan = Instant::now();
            // Listed only: on_death removes the dead node's resources after
            // the death is on record.
            for dead in ipc::list_dead_nodes(&self.settings)? {
                if let Some(i) = self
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
            .procs
            .iter()
            .enumerate()
            .filter(|(_, p)| p.restart_due.is_some_and(|t| t <= now))
            .map(|(i, _)| i)
            .collect();
        for i in due {
            self.procs[i].restart_due = None;
            self.procs[i].restarts += 1;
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
            let p = &mut self.procs[i];
            if p.exit.is_none()
                && let Some(child) = p.child.as_mut()
            {
                p.exit = child.wait().ok();
            }
            if p.exit.is_some_and(|s| s.success()) {
                p.state = ProcState::Done;
                let _ = ipc::reap_dead_nodes(&self.settings)?;
                return Ok(());
            }
            tracing::warn!(process = %p.spec.name, detected_by, "death detected");
            p.state = ProcState::Dead;
        }
        let cleaned = ipc::reap_dead_nodes(&self.settings)?;
        for node in &cleaned {
            tracing::warn!(node = %node.name, pid = node.pid, "dead iceoryx2 node cleaned up");
        }
        let tick = self.current_tick();
        let p = &self.procs[i];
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
                    if self.safe_stop.is_none() {
                        self.safe_stop = Some(name.clone());
                        let hung = detected_by == super::hangs::DETECTED_BY_HEARTBEAT;
                        self.safe_stop_cause = Some(if hung { "hung" } else { "died" }.to_owned());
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
        if let Some(s) = self.procs[i].slot {
            self.hand_over_from(s)?;
        }
        self.deaths.push(DeathRecord {
            process: name,
            pid: self.procs[i].pid,
            status,
            detected_by,
            tick,
            action,
        });
        Ok(())
    }

    fn schedule_restart(&mut self, i: usize) -> String {
        let policy = self.request.set.restart_policy(&self.procs[i].spec);
        let now = Instant::now();
        let p = &mut self.procs[i];
        match p.restart_window.decide(now, &policy) {
            RestartDecision::Refused { restarts_in_window } => format!(
                "not restarted: {restarts_in_window} restarts within {} s already",
                policy.window_s
            ),
            RestartDecision::After(backoff) => {
                p.restart_due = Some(now + backoff);
                p.state = ProcState::Restarting;
                format!("restart in {} ms", backoff.as_millis())
            }
        }
    }

    /// Kills whatever runs in `slot` (a failed or replaced controller).
    pub(super) fn retire_slot(&mut self, retired: u8) {
        for p in self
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

#[cfg(test)]
mod tests {
    use super::*;

    const POLICY: RestartPolicy = RestartPolicy {
        max_restarts: 3,
        window_s: 60.0,
        backoff_initial_ms: 20,
        backoff_max_ms: 50,
    };

    fn after_ms(ms: u64) -> RestartDecision {
        RestartDecision::After(Duration::from_millis(ms))
    }

    #[test]
    fn each_restart_within_the_window_waits_twice_as_long_up_to_the_cap() {
        let start = Instant::now();
        let mut window = RestartWindow::default();
        let at = |s: u64| start + Duration::from_secs(s);
        assert_eq!(window.decide(at(0), &POLICY), after_ms(20));
        assert_eq!(window.decide(at(1), &POLICY), after_ms(40));
        assert_eq!(window.decide(at(2), &POLICY), after_ms(50), "capped");
    }

    #[test]
    fn a_death_past_the_restart_limit_within_the_window_is_not_restarted() {
        let start = Instant::now();
        let mut window = RestartWindow::default();
        for s in 0..3 {
            assert!(matches!(
                window.decide(start + Duration::from_secs(s), &POLICY),
                RestartDecision::After(_)
            ));
        }
        assert_eq!(
            window.decide(start + Duration::from_secs(3), &POLICY),
            RestartDecision::Refused {
                restarts_in_window: 3
            }
        );
        // A refusal is not a restart: the count stays.
        assert_eq!(
            window.decide(start + Duration::from_secs(4), &POLICY),
            RestartDecision::Refused {
                restarts_in_window: 3
            }
        );
    }

    #[test]
    fn restarts_older_than_the_window_no_longer_count_nor_lengthen_the_backoff() {
        let start = Instant::now();
        let mut window = RestartWindow::default();
        for s in 0..3 {
            window.decide(start + Duration::from_secs(s), &POLICY);
        }
        // 61 s after the first: that one has left the window, the others not.
        assert_eq!(
            window.decide(start + Duration::from_secs(61), &POLICY),
            after_ms(50)
        );
        // Long after all of them: a fresh start.
        let mut window = RestartWindow::default();
        window.decide(start, &POLICY);
        window.decide(start + Duration::from_secs(1), &POLICY);
        assert_eq!(
            window.decide(start + Duration::from_secs(200), &POLICY),
            after_ms(20)
        );
    }

    #[test]
    fn a_policy_without_restarts_refuses_the_first() {
        let mut window = RestartWindow::default();
        let none = RestartPolicy {
            max_restarts: 0,
            ..POLICY
        };
        assert_eq!(
            window.decide(Instant::now(), &none),
            RestartDecision::Refused {
                restarts_in_window: 0
            }
        );
    }
}
