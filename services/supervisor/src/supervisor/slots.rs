//! The supervisor's side of the brake-slot conversation with the watchdog:
//! it asks for a slot with a `BrakeSelect`, and learns which slot is active,
//! which stands by and what changed only from the watchdog's `SafetyState`
//! (slot 0 active and no standby before the first one). The swap state
//! machine ([`super::swap`]) decides what each state means for a swap.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Result, bail};
use rig_msgs::{BrakeSelect, RunControl, SafetyState, process_state, run_command, slot};
use rig_node::process::Clock;

use super::Supervisor;
use super::spawn::ProcState;
use super::swap::{
    Candidate, HoldRequest, RunView, SHADOW_TICKS, Selections, SlotNews, Swap, SwapAction,
    SwapPlan, Swaps,
};
use crate::set::{OnDeath, ProcessSpec, Role};

/// The supervisor's side of the brake slots: the selections it has
/// published, the swaps in progress and done, the joining swap's candidate
/// and the standby offered. Fresh for each run.
#[derive(Default)]
pub(super) struct Slots {
    pub selections: Selections,
    pub swaps: Swaps,
    /// Lockstep: the joining swap's candidate and its slot, started once
    /// the tick owner holds for it.
    pub pending_candidate: Option<(ProcessSpec, u8)>,
    /// The pid of the controller last offered as the standby (or killed
    /// for missing its deadline): not offered again.
    pub standby_offered: Option<u32>,
}

impl Supervisor<'_> {
    /// The active slot by the watchdog's newest state.
    pub(super) fn active_slot(&self) -> u8 {
        self.link.latest_safety.map_or(0, |s| s.active_slot)
    }

    /// The standby slot by the watchdog's newest state ([`slot::NONE`]:
    /// none).
    pub(super) fn standby_slot(&self) -> u8 {
        self.link
            .latest_safety
            .map_or(slot::NONE, |s| s.standby_slot)
    }

    fn publish(&mut self, select: BrakeSelect) -> Result<()> {
        self.link.ports.select.send(select)?;
        tracing::info!(
            sequence = select.sequence,
            from_tick = select.from_tick,
            active = select.active_slot,
            standby = select.standby_slot,
            "brake slot selection"
        );
        Ok(())
    }

    /// `active` from the next tick on, with no standby.
    fn select_alone(&mut self, active: u8) -> Result<()> {
        let select = self.slots.selections.next(0, active, slot::NONE);
        self.publish(select)
    }

    /// One tick's state from the watchdog: its decision may complete a
    /// swap or show a fallback, whose failed controller is then retired and
    /// the watchdog's choice confirmed with no standby.
    pub(super) fn on_safety(&mut self, s: SafetyState) -> Result<()> {
        self.link.latest_safety = Some(s);
        match self.slots.swaps.on_safety(&s, Instant::now()) {
            SlotNews::Nothing => Ok(()),
            SlotNews::FellBack { failed } => {
                self.fail_slot(failed);
                self.select_alone(s.active_slot)
            }
        }
    }

    /// The controller in `failed` missed its deadline and the standby took
    /// over: a swap candidate is retired; a member of the set is killed and
    /// its death policy restarts it (it then stands by, see
    /// [`Self::restore_standby`]).
    fn fail_slot(&mut self, failed: u8) {
        let member = self
            .table
            .procs
            .iter_mut()
            .find(|p| p.slot == Some(failed) && p.state.alive() && !p.swap_candidate);
        match member {
            Some(p) => {
                tracing::warn!(process = %p.spec.name, pid = p.pid, "controller missed its deadline: killed, to restart");
                if let Some(child) = p.child.as_mut() {
                    let _ = child.kill();
                }
                // Not to be offered as the standby while its death is on
                // the way: its restart is.
                self.slots.standby_offered = p.pid;
            }
            None => self.retire_slot(failed),
        }
    }

    /// A set with a standby: the selection before the run, slot 0 active
    /// and slot 1 standing by from tick 0.
    pub(super) fn select_initial_standby(&mut self) -> Result<()> {
        if !self.request.set.has_standby() {
            return Ok(());
        }
        self.slots.standby_offered = self
            .table
            .procs
            .iter()
            .find(|p| p.slot == Some(1) && !p.swap_candidate)
            .and_then(|p| p.pid);
        let select = self.slots.selections.next(0, 0, 1);
        self.publish(select)
    }

    /// A set with a standby that has none now (the standby took over): the
    /// set's controller in the free slot, restarted and running, becomes
    /// the standby. Not while a swap or a change of the active slot is under
    /// way, nor once the run is ending.
    pub(super) fn restore_standby(&mut self) -> Result<()> {
        if !self.request.set.has_standby()
            || self.health.safe_stop.is_some()
            || self.link.latest_safety.is_none()
            || self.standby_slot() != slot::NONE
            || self.slots.swaps.in_progress().is_some()
            || self
                .slots
                .selections
                .pending_change(self.link.latest_safety.as_ref())
                .is_some()
        {
            return Ok(());
        }
        let active = self.active_slot();
        let free = slot::other(active);
        let Some(pid) = self
            .table
            .procs
            .iter()
            .find(|p| p.slot == Some(free) && !p.swap_candidate && p.state == ProcState::Running)
            .and_then(|p| p.pid)
        else {
            return Ok(());
        };
        if self.slots.standby_offered == Some(pid) {
            return Ok(());
        }
        self.slots.standby_offered = Some(pid);
        tracing::warn!(slot = free, pid, "restarted controller stands by");
        let select = self.slots.selections.next(0, active, free);
        self.publish(select)
    }

    /// The controller in `dead_slot` died: if it was the active one and a
    /// standby runs, hand over now rather than after the watchdog's wait.
    pub(super) fn hand_over_from(&mut self, dead_slot: u8) -> Result<()> {
        let standby = self.standby_slot();
        if dead_slot == self.active_slot() && standby != slot::NONE {
            self.select_alone(standby)?;
        }
        Ok(())
    }

    /// Whether the run is over: the tick owner is done with it (a session's
    /// stays up) or has exited for good.
    pub(super) fn run_over(&self) -> bool {
        let run = self.session.run_id();
        self.table
            .procs
            .iter()
            .filter(|p| p.spec.role.owns_tick())
            .any(|p| {
                let gone = !p.state.alive() && p.restart.due.is_none();
                // A session's tick owner stays up: DONE (then IDLE) for the
                // run is its end.
                let done = p.last_beat.is_some_and(|b| {
                    b.run == run && matches!(b.state, process_state::DONE | process_state::IDLE)
                });
                gone || done
            })
    }

    /// Lockstep: the tick before which the tick owner holds, by its newest
    /// beat (HELD).
    fn owner_held_before(&self) -> Option<u64> {
        self.table
            .procs
            .iter()
            .find(|p| p.spec.role.owns_tick())
            .and_then(|p| p.last_beat)
            .filter(|b| b.state == process_state::HELD)
            .map(|b| b.tick + 1)
    }

    /// Asks the lockstep tick owner for `request` (HOLD, SHADOW, RELEASE).
    fn send_hold(&mut self, request: HoldRequest) -> Result<()> {
        let run = self.session.run_id();
        self.link.send_control_with(|sequence| match request {
            HoldRequest::Hold { before_tick } => RunControl::hold(sequence, run, before_tick),
            HoldRequest::Shadow { slot, from_tick } => {
                RunControl::shadow(sequence, run, slot, from_tick)
            }
            HoldRequest::Release => RunControl::new(sequence, run_command::RELEASE, run),
        })?;
        tracing::debug!(?request, "lockstep hold");
        Ok(())
    }

    /// Moves each swap on (shadow done, candidate dead, timeout, the hold
    /// of the ticks); once the run is over, ends the swaps still in
    /// progress.
    pub(super) fn step_swaps(&mut self) -> Result<()> {
        let now = Instant::now();
        let run = RunView {
            newest_tick: self.current_tick(),
            held_before: self.owner_held_before(),
        };
        let over = self.run_over();
        let mut actions = Vec::new();
        for (i, swap) in self.slots.swaps.iter_mut().enumerate() {
            if !swap.phase().in_progress() {
                continue;
            }
            if over {
                actions.extend(swap.end_of_run().map(|a| (i, a)));
                continue;
            }
            let candidate = match swap.proc_index.and_then(|i| self.table.procs.get(i)) {
                None => Candidate::NotStarted,
                Some(p) => match p.state {
                    ProcState::Starting => Candidate::Starting,
                    s if s.alive() => Candidate::Alive,
                    _ => Candidate::Dead(p.exit.map_or("no status".to_owned(), |s| s.to_string())),
                },
            };
            let step = swap.step(now, run, &candidate, &mut self.slots.selections);
            actions.extend(step.into_iter().map(|a| (i, a)));
        }
        for (i, action) in actions {
            match action {
                SwapAction::Retire(s) => self.retire_slot(s),
                SwapAction::Publish(select) => self.publish(select)?,
                SwapAction::Hold(request) => self.send_hold(request)?,
                SwapAction::Start => self.start_candidate(i)?,
            }
        }
        Ok(())
    }

    /// Lockstep: starts swap `i`'s candidate, the owner holding the ticks;
    /// one that cannot be started fails the swap, and the ticks go on.
    fn start_candidate(&mut self, i: usize) -> Result<()> {
        let Some((spec, slot)) = self.slots.pending_candidate.take() else {
            return Ok(());
        };
        let started = self.add_proc(spec, Some(slot), true);
        let Some(swap) = self.slots.swaps.iter_mut().nth(i) else {
            return Ok(());
        };
        match started {
            Ok(proc_index) => {
                swap.started(proc_index, Instant::now());
                Ok(())
            }
            Err(e) => match swap.could_not_start(&format!("{e:#}")) {
                Some(release) => self.send_hold(release),
                None => Ok(()),
            },
        }
    }

    /// A swap that could not start: on record as failed, and the error
    /// `rig ctl swap-abs` answers with; the active controller stays.
    fn not_started(&mut self, plan: SwapPlan, why: String) -> anyhow::Error {
        let id = plan.id;
        let settings = self.request.set.swap;
        self.slots.swaps.begin(Swap::not_started(
            plan,
            settings,
            why.clone(),
            Instant::now(),
        ));
        SwapFailed(format!(
            "swap {id}: could not start {why}; the active controller stays"
        ))
        .into()
    }

    /// Starts a swap to `binary` (with `args`), named `label`: the candidate
    /// runs in the free slot, in shadow; the switch follows at `at_tick` or
    /// as soon as the shadow has been compared and passed the gate. In
    /// lockstep the ticks are held for it ([`super::swap::LockstepHold`]),
    /// so the switch is at `at_tick` however slow the machine; in realtime
    /// at `at_tick` or, if the shadow is not done in time, later. Refused
    /// (Err, nothing on record) while a swap is in progress or a selection
    /// that changes the active slot has not taken effect yet. A candidate
    /// that cannot be started fails its swap (Err, on record as failed);
    /// one that is not executable is found before the standby makes room.
    pub(super) fn begin_swap(
        &mut self,
        label: String,
        binary: String,
        args: Vec<String>,
        at_tick: Option<u64>,
    ) -> Result<String> {
        if let Some(s) = self.slots.swaps.in_progress() {
            bail!("swap {} is still in progress", s.record.plan.id);
        }
        if let Some(next) = self
            .slots
            .selections
            .pending_change(self.link.latest_safety.as_ref())
        {
            bail!("the hand-over to slot {next} has not taken effect yet; try again");
        }
        let active = self.active_slot();
        let target = slot::other(active);
        let id = self.slots.swaps.next_id();
        let settings = self.request.set.swap;
        let plan = SwapPlan {
            id,
            controller: label.clone(),
            slot: target,
            previous_slot: active,
            requested_at_tick: self.current_tick(),
            requested_switch_tick: at_tick,
        };
        let resolved = crate::binaries::resolve(&self.request.launcher, &binary);
        if let Err(why) = executable(&resolved) {
            return Err(self.not_started(plan, format!("{label}: {why}")));
        }
        // The standby (if any) makes room: it is no fallback for the new one.
        if self.standby_slot() != slot::NONE {
            self.select_alone(active)?;
        }
        self.retire_slot(target);
        let spec = ProcessSpec {
            name: format!("brake-swap{id}"),
            binary,
            args,
            role: Role::Brake,
            critical: false,
            on_death: OnDeath::Ignore,
            after: Vec::new(),
            restart: None,
            realtime: self
                .request
                .set
                .processes
                .iter()
                .find(|p| p.role == Role::Brake)
                .map(|p| p.realtime.clone())
                .unwrap_or_default(),
            process_args: true,
            hang: None,
            standby: false,
        };
        let gates = format!(
            "READY within {} s, shadow for {SHADOW_TICKS} ticks with sequence agreement >= {} and valve agreement >= {}",
            settings.ready_timeout_s, settings.min_sequence_agreement, settings.min_valve_agreement,
        );
        tracing::info!(swap = id, controller = %label, slot = target, at_tick, "swap requested");
        if self.request.process.clock == Clock::Lockstep {
            // The candidate starts once the owner holds for it.
            let reach = self.slots.swaps.hold_reach();
            let (swap, hold) = Swap::lockstep(plan, settings, reach, Instant::now());
            let join_tick = match hold {
                HoldRequest::Hold { before_tick } => before_tick,
                _ => 0,
            };
            self.slots.pending_candidate = Some((spec, target));
            self.slots.swaps.begin(swap);
            self.send_hold(hold)?;
            return Ok(format!(
                "swap {id}: holding the ticks before tick {join_tick} to start {label} in slot {target} ({gates}, then the switch{}); see `rig ctl status`",
                at_tick.map_or_else(String::new, |t| format!(" at tick {t}"))
            ));
        }
        let proc_index = match self.add_proc(spec, Some(target), true) {
            Ok(i) => i,
            Err(e) => return Err(self.not_started(plan, format!("{e:#}"))),
        };
        self.slots
            .swaps
            .begin(Swap::new(plan, proc_index, settings, Instant::now()));
        Ok(format!(
            "swap {id}: starting {label} in slot {target} ({gates}, then the switch{}); see `rig ctl status`",
            at_tick.map_or_else(String::new, |t| format!(" at tick {t} or later"))
        ))
    }
}

/// A swap that was tried and failed at once (it is on record), as opposed
/// to one refused before anything was done.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(super) struct SwapFailed(pub String);

/// Whether `path` names a file this process may execute; Err says why not.
/// A bare name (not found beside `rig`) is looked up on `PATH`, as the
/// spawn would.
fn executable(path: &Path) -> Result<(), String> {
    let found: Option<PathBuf> = if path.components().count() > 1 {
        path.exists().then(|| path.to_owned())
    } else {
        std::env::var_os("PATH").and_then(|dirs| {
            std::env::split_paths(&dirs)
                .map(|d| d.join(path))
                .find(|p| p.is_file())
        })
    };
    let Some(found) = found else {
        let where_ = if path.components().count() > 1 {
            ""
        } else {
            " beside rig nor on PATH"
        };
        return Err(format!("{} not found{where_}", path.display()));
    };
    if !found.is_file() {
        return Err(format!("{} is not a file", found.display()));
    }
    // The mode bits only: a file executable by its owner alone still fails
    // at the spawn, which fails the swap too.
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(&found)
        .map_err(|e| format!("{}: {e}", found.display()))?
        .permissions()
        .mode();
    if mode & 0o111 == 0 {
        return Err(format!(
            "{} is not executable (mode {:o})",
            found.display(),
            mode & 0o7777
        ));
    }
    Ok(())
}
