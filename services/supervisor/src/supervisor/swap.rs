//! The hot swap of the ABS controller as a pure state machine: no processes,
//! no ports, no clock of its own (the caller passes `now`).
//!
//! ```text
//! (cannot start) --> Over (Failed)
//! lockstep: Joining --the owner holds for the start--> Starting (the candidate starts)
//! Starting --first compared tick--> Shadow --newest SHADOW_TICKS pass the gate--> Switching
//!    |                                 |--not passed by GATE_LIMIT_TICKS--> Over (Refused) |
//!    +--candidate dies / ready timeout-+--dies / output stalls / run ends--> Over (Failed)
//!                                                                        |
//! Switching --watchdog: our selection in effect, our slot active--> Active
//! Switching --watchdog: FELL_BACK (or our selection in effect, the
//!             other slot active) / candidate dies--> Over (FellBack)
//! Active --watchdog: FELL_BACK from our slot--> Over (FellBack)
//! Active --a later swap becomes active--> Over (stays Active in the record)
//! ```
//!
//! In lockstep the swap holds the ticks ([`LockstepHold`]): the candidate
//! starts while the tick owner waits before the join tick, shadows in step
//! with the set, and the gate is judged with the owner waiting before the
//! switch tick; so the switch is at the tick asked for however slow the
//! machine, and the run is bit-reproducible. A realtime swap is never held: the
//! switch is at the tick asked for or, if the shadow is not done
//! [`SWITCH_LEAD_TICKS`] before it, as soon after as it is.
//!
//! The supervisor asks for the switch with a `BrakeSelect` and learns what
//! happened only from the watchdog's `SafetyState` (its arbiter's decision):
//! it never works out the applied slot itself.
//!
//! The gate: the shadow is compared with the active controller on two
//! counts, over its newest [`SHADOW_TICKS`] compared ticks. The sequence
//! (phase and supply pressure) must agree: every controller resumes the one
//! running test, so one that disagrees runs another test. One that joined
//! without the running sequence ramps up afresh and then agrees: the gate
//! waits for that, up to [`GATE_LIMIT_TICKS`]. The valve states agree on few
//! ticks even between two sound controllers (their cycles are out of step),
//! so that gate is off unless the set asks for it ([`SwapSettings`]).

use std::time::Instant;

use rig_msgs::{BrakeSelect, slot};
use serde::Serialize;

use crate::set::SwapSettings;

mod gate;
mod hold;
mod record;
mod selections;
mod shadow;
mod swaps;
use gate::Gate;
pub use hold::{HOLD_RENEW, HoldRequest, JOIN_LEAD_TICKS, LockstepHold};
pub use record::{GateWindow, SwapOutcome, SwapRecord};
pub use selections::Selections;
pub use shadow::{ShadowCompare, ShadowCounts, TickAgreement};
pub use swaps::Swaps;

/// Ticks a new controller runs in shadow, compared, before the switch.
pub const SHADOW_TICKS: u64 = 100;
/// A shadow whose newest [`SHADOW_TICKS`] have not passed the gate by this
/// many compared ticks is refused: time enough for one that joined without
/// the running sequence to ramp up to it (120 bar at 2000 bar/s: 60 ticks).
pub const GATE_LIMIT_TICKS: u64 = 5 * SHADOW_TICKS;
/// The switch tick is at least this far ahead of the newest tick seen, so
/// the selection reaches the watchdog before its boundary.
pub const SWITCH_LEAD_TICKS: u64 = 50;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SwapPhase {
    /// Lockstep: the owner is asked to hold before the join tick; the
    /// candidate starts once it does.
    Joining,
    /// The candidate runs; none of its output has been compared yet.
    Starting,
    /// Its output is compared with the active controller's.
    Shadow,
    /// The selection naming it (`sequence`) is out, for the `from_tick`
    /// boundary.
    Switching { from_tick: u64, sequence: u64 },
    /// The watchdog applies it; the previous controller stands by.
    Active,
    /// Failed, fell back, or a later swap took over.
    Over,
}

impl SwapPhase {
    pub fn in_progress(self) -> bool {
        matches!(
            self,
            SwapPhase::Joining
                | SwapPhase::Starting
                | SwapPhase::Shadow
                | SwapPhase::Switching { .. }
        )
    }
}

/// The candidate process as the supervisor sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Candidate {
    /// Lockstep: not started yet (the swap is joining).
    NotStarted,
    /// Running, not READY yet.
    Starting,
    /// Running and READY (or beyond).
    Alive,
    /// Gone, with its exit status described.
    Dead(String),
}

/// What a step asks the supervisor to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SwapAction {
    /// Publish this selection.
    Publish(BrakeSelect),
    /// Kill whatever runs in this slot.
    Retire(u8),
    /// Lockstep: start the candidate now.
    Start,
    /// Lockstep: ask the tick owner for this.
    Hold(HoldRequest),
}

/// What a step knows of the run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunView {
    /// The newest tick the watchdog's state showed.
    pub newest_tick: u64,
    /// Lockstep: the tick owner holds before this tick (its HELD beat).
    pub held_before: Option<u64>,
}

/// What one tick's `SafetyState` means for the controllers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SlotNews {
    Nothing,
    /// The controller in `failed` missed its deadline and the watchdog now
    /// applies the other slot for good: retire it and confirm the watchdog's
    /// choice with a selection without standby.
    FellBack {
        failed: u8,
    },
}

/// What a swap is asked to do.
#[derive(Debug, Clone, Serialize)]
pub struct SwapPlan {
    pub id: u32,
    /// The controller's name in the set, or the binary's path.
    pub controller: String,
    /// The free slot the candidate runs in.
    pub slot: u8,
    /// The active controller's slot, the standby after the switch.
    pub previous_slot: u8,
    pub requested_at_tick: u64,
    pub requested_switch_tick: Option<u64>,
}

/// One swap under way or done.
#[derive(Debug, Clone)]
pub struct Swap {
    pub record: SwapRecord,
    /// The candidate's index among the supervisor's processes (None: it
    /// could not be started).
    pub proc_index: Option<usize>,
    phase: SwapPhase,
    settings: SwapSettings,
    requested: Instant,
    /// When a step last saw the request or new compared shadow ticks: the
    /// ready timeout runs from here.
    last_progress: Instant,
    /// Compared ticks as that step saw them.
    compared_at_progress: u64,
    /// Every compared tick.
    counts: ShadowCounts,
    /// The newest [`SHADOW_TICKS`] compared ticks, which the gate judges.
    window: std::collections::VecDeque<TickAgreement>,
    /// Lockstep: the hold of the ticks (None: realtime, never held).
    lockstep: Option<LockstepHold>,
}

impl Swap {
    /// A swap as asked for, its candidate (`proc_index`) just started.
    pub fn new(plan: SwapPlan, proc_index: usize, settings: SwapSettings, now: Instant) -> Swap {
        Swap {
            record: SwapRecord {
                plan,
                join_tick: None,
                switch_tick: None,
                request_to_active_s: None,
                shadow_ticks_compared: 0,
                whole_shadow_valve_agreement: None,
                whole_shadow_sequence_agreement: None,
                gate_window: None,
                min_sequence_agreement: settings.min_sequence_agreement,
                min_valve_agreement: settings.min_valve_agreement,
                outcome: SwapOutcome::InProgress,
                message: "starting".to_owned(),
            },
            proc_index: Some(proc_index),
            phase: SwapPhase::Starting,
            settings,
            requested: now,
            last_progress: now,
            compared_at_progress: 0,
            counts: ShadowCounts::default(),
            window: std::collections::VecDeque::new(),
            lockstep: None,
        }
    }

    /// A lockstep swap as asked for, after earlier swaps whose holds went
    /// up to `earlier_holds` ([`Swaps::hold_reach`]): joining, its
    /// candidate not started yet. Returns it and what to ask the tick owner
    /// for first.
    pub fn lockstep(
        plan: SwapPlan,
        settings: SwapSettings,
        earlier_holds: u64,
        now: Instant,
    ) -> (Swap, HoldRequest) {
        let (hold, request) = LockstepHold::new(
            plan.requested_at_tick,
            earlier_holds,
            plan.requested_switch_tick,
            now,
        );
        let mut swap = Swap::new(plan, 0, settings, now);
        swap.proc_index = None;
        swap.phase = SwapPhase::Joining;
        swap.record.message = format!(
            "holding the ticks before tick {} to start the controller",
            hold.join_tick()
        );
        swap.lockstep = Some(hold);
        (swap, request)
    }

    /// Lockstep: the candidate was started (`proc_index`) at `now`, the
    /// owner holding; the ready timeout runs from here.
    pub fn started(&mut self, proc_index: usize, now: Instant) {
        self.proc_index = Some(proc_index);
        self.phase = SwapPhase::Starting;
        self.last_progress = now;
        self.record.message = "starting".to_owned();
    }

    /// Lockstep: the candidate could not be started (`why`): failed, and
    /// the ticks go on (what to ask the owner for).
    pub fn could_not_start(&mut self, why: &str) -> Option<HoldRequest> {
        self.phase = SwapPhase::Over;
        self.record.outcome = SwapOutcome::Failed;
        self.record.message =
            format!("could not start: {why}; the previous controller stays active");
        tracing::error!(swap = self.record.plan.id, %why, "swap failed: the controller could not start");
        self.lockstep.as_mut().and_then(LockstepHold::release)
    }

    /// What ends the swap's hold of the ticks, if it holds any.
    fn release(&mut self) -> Option<SwapAction> {
        self.lockstep
            .as_mut()
            .and_then(LockstepHold::release)
            .map(SwapAction::Hold)
    }

    /// A swap whose candidate could not be started (`why`): failed, on
    /// record, with nothing to retire.
    pub fn not_started(plan: SwapPlan, settings: SwapSettings, why: String, now: Instant) -> Swap {
        let mut swap = Swap::new(plan, 0, settings, now);
        swap.proc_index = None;
        swap.phase = SwapPhase::Over;
        swap.record.outcome = SwapOutcome::Failed;
        swap.record.message =
            format!("could not start: {why}; the previous controller stays active");
        tracing::error!(swap = swap.record.plan.id, %why, "swap failed: the controller could not start");
        swap
    }

    pub fn phase(&self) -> SwapPhase {
        self.phase
    }

    /// The run ended with this swap in progress: it failed, and a candidate
    /// that is not switching is retired (one that never became READY would
    /// not exit on the run's end).
    pub fn end_of_run(&mut self) -> Option<SwapAction> {
        if !self.phase.in_progress() {
            return None;
        }
        let phase = self.phase;
        self.phase = SwapPhase::Over;
        self.record.outcome = SwapOutcome::Failed;
        self.record.message = format!(
            "the run ended before the switch ({} compared ticks); the previous controller stayed active",
            self.counts.compared
        );
        tracing::warn!(
            swap = self.record.plan.id,
            "swap: the run ended before the switch"
        );
        (!matches!(phase, SwapPhase::Switching { .. } | SwapPhase::Joining))
            .then_some(SwapAction::Retire(self.record.plan.slot))
    }

    /// Moves on by time and by the candidate's fate: fails on its death, or
    /// when it has not produced shadow output within the ready timeout of
    /// its start or of its last compared tick; judges the gate
    /// and asks for the switch. Realtime: once [`SHADOW_TICKS`] are
    /// compared, at the requested tick but no earlier than
    /// [`SWITCH_LEAD_TICKS`] past the newest tick. Lockstep: as the hold
    /// goes ([`LockstepHold`]), at the switch tick with the owner held before it.
    pub fn step(
        &mut self,
        now: Instant,
        run: RunView,
        candidate: &Candidate,
        selections: &mut Selections,
    ) -> Vec<SwapAction> {
        if self.counts.compared > self.compared_at_progress {
            self.compared_at_progress = self.counts.compared;
            self.last_progress = now;
        }
        let mut actions = self.advance(now, run, candidate, selections);
        if matches!(self.phase, SwapPhase::Over | SwapPhase::Switching { .. }) {
            // The switch is out (before this), or the swap is over.
            actions.extend(self.release());
        } else if let Some(renewal) = self.lockstep.as_mut().and_then(|h| h.renewal(now)) {
            actions.push(SwapAction::Hold(renewal));
        }
        actions
    }

    /// The step's move by phase and the candidate's fate: its start
    /// (lockstep), its death, the ready timeout, its readiness, the gate.
    fn advance(
        &mut self,
        now: Instant,
        run: RunView,
        candidate: &Candidate,
        selections: &mut Selections,
    ) -> Vec<SwapAction> {
        match (self.phase, candidate) {
            (SwapPhase::Joining, _) => self.join(run).into_iter().collect(),
            (phase, Candidate::Dead(status)) if phase.in_progress() => {
                vec![self.candidate_died(phase, status, selections)]
            }
            (phase @ (SwapPhase::Starting | SwapPhase::Shadow), _)
                if now.duration_since(self.last_progress) > self.settings.ready_timeout() =>
            {
                vec![self.time_out(phase, candidate)]
            }
            (SwapPhase::Starting, Candidate::Alive) => self.candidate_ready(now),
            (SwapPhase::Shadow, _) if self.lockstep.is_some() => {
                self.judge_held(now, run, selections).into_iter().collect()
            }
            (SwapPhase::Shadow, _) if self.counts.compared >= SHADOW_TICKS => {
                self.judge(run, selections).into_iter().collect()
            }
            _ => Vec::new(),
        }
    }

    /// Lockstep: once the owner holds before the join tick, the candidate
    /// starts.
    fn join(&mut self, run: RunView) -> Option<SwapAction> {
        let hold = self.lockstep.as_mut()?;
        if !hold.joined(run.held_before) {
            return None;
        }
        self.record.join_tick = hold.held_at();
        tracing::info!(
            swap = self.record.plan.id,
            join_tick = self.record.join_tick,
            switch_tick = hold.switch_tick(),
            "swap: the ticks are held, starting the controller"
        );
        Some(SwapAction::Start)
    }

    /// The candidate died in `phase` (`status`): the previous controller is
    /// confirmed active.
    fn candidate_died(
        &mut self,
        phase: SwapPhase,
        status: &str,
        selections: &mut Selections,
    ) -> SwapAction {
        self.record.outcome = if matches!(phase, SwapPhase::Switching { .. }) {
            SwapOutcome::FellBack
        } else {
            SwapOutcome::Failed
        };
        self.record.message =
            format!("controller process died ({status}); the previous one stays active");
        tracing::error!(swap = self.record.plan.id, %status, "swap failed");
        self.phase = SwapPhase::Over;
        // Also replaces a switch the watchdog has not reached yet.
        SwapAction::Publish(selections.next(0, self.record.plan.previous_slot, slot::NONE))
    }

    /// No shadow output within the ready timeout (in `phase`, the
    /// candidate as it is): failed, retired.
    fn time_out(&mut self, phase: SwapPhase, candidate: &Candidate) -> SwapAction {
        let limit = self.settings.ready_timeout_s;
        self.record.outcome = SwapOutcome::Failed;
        self.record.message = match (phase, candidate) {
            (SwapPhase::Starting, Candidate::Starting) => format!(
                "not READY within the ready timeout of {limit} s; retired, the previous controller stays active"
            ),
            (SwapPhase::Starting, _) => format!(
                "READY but no shadow command within the ready timeout of {limit} s; retired, the previous controller stays active"
            ),
            _ => format!(
                "shadow output stopped for the ready timeout of {limit} s after {} compared ticks; retired, the previous controller stays active",
                self.counts.compared
            ),
        };
        tracing::error!(swap = self.record.plan.id, message = %self.record.message, "swap failed");
        self.phase = SwapPhase::Over;
        SwapAction::Retire(self.record.plan.slot)
    }

    /// The candidate is READY: lockstep, what to ask the owner for (its
    /// shadow, the hold before the switch tick); realtime, nothing.
    fn candidate_ready(&mut self, now: Instant) -> Vec<SwapAction> {
        match self.lockstep.as_mut() {
            Some(hold) => hold
                .candidate_ready(self.record.plan.slot, now)
                .into_iter()
                .map(SwapAction::Hold)
                .collect(),
            None => Vec::new(),
        }
    }

    /// Lockstep: with the owner held before the switch tick, the gate
    /// judges the shadow: the switch at that tick, a refusal, or a
    /// judgement a shadow later.
    fn judge_held(
        &mut self,
        now: Instant,
        run: RunView,
        selections: &mut Selections,
    ) -> Option<SwapAction> {
        let hold = self.lockstep.as_ref()?;
        if !hold.at_switch(run.held_before) {
            return None;
        }
        let from_tick = hold.switch_tick();
        match (self.gate(), from_tick) {
            (Gate::Pass, Some(from_tick)) => Some(self.switch(from_tick, selections)),
            (Gate::Refuse(why), _) => Some(self.refuse(&why)),
            _ => self
                .lockstep
                .as_mut()
                .map(|h| SwapAction::Hold(h.judge_later(now))),
        }
    }

    /// Realtime: once the gate passes, the switch at the requested tick but
    /// no earlier than [`SWITCH_LEAD_TICKS`] past the newest tick.
    fn judge(&mut self, run: RunView, selections: &mut Selections) -> Option<SwapAction> {
        match self.gate() {
            Gate::Pass => {
                let earliest = run.newest_tick + SWITCH_LEAD_TICKS;
                let requested = self.record.plan.requested_switch_tick;
                let from_tick = requested.map_or(earliest, |t| t.max(earliest));
                if requested.is_some_and(|t| t < from_tick) {
                    tracing::warn!(
                        requested,
                        from_tick,
                        "requested switch tick passed before the shadow was ready"
                    );
                }
                Some(self.switch(from_tick, selections))
            }
            Gate::NotYet => None,
            Gate::Refuse(why) => Some(self.refuse(&why)),
        }
    }

    /// The shadow failed the gate for good (`why`): not switched, retired.
    fn refuse(&mut self, why: &str) -> SwapAction {
        self.record.outcome = SwapOutcome::Refused;
        self.record.message =
            format!("{why}; not switched, retired, the previous controller stays active");
        tracing::error!(swap = self.record.plan.id, message = %self.record.message, "swap refused by the shadow gate");
        self.phase = SwapPhase::Over;
        SwapAction::Retire(self.record.plan.slot)
    }

    /// Asks for the switch at the `from_tick` boundary, the previous
    /// controller as the standby.
    fn switch(&mut self, from_tick: u64, selections: &mut Selections) -> SwapAction {
        let select = selections.next(
            from_tick,
            self.record.plan.slot,
            self.record.plan.previous_slot,
        );
        self.phase = SwapPhase::Switching {
            from_tick,
            sequence: select.sequence,
        };
        tracing::info!(
            swap = self.record.plan.id,
            from_tick,
            gate_window = ?self.record.gate_window,
            "swap: switching"
        );
        SwapAction::Publish(select)
    }

    /// The switch took effect: the watchdog's state of `tick` shows the
    /// selection in effect with this swap's slot active.
    fn activate(&mut self, tick: u64, now: Instant) {
        self.phase = SwapPhase::Active;
        self.record.outcome = SwapOutcome::Active;
        self.record.switch_tick = Some(tick);
        self.record.request_to_active_s = Some(now.duration_since(self.requested).as_secs_f64());
        self.record.message = format!("active from tick {tick}");
        tracing::info!(
            swap = self.record.plan.id,
            tick,
            seconds = self.record.request_to_active_s,
            controller = %self.record.plan.controller,
            "swap: new controller active"
        );
    }

    /// The watchdog applies `now_active` at `tick` because this swap's
    /// controller missed its deadline (at the switch tick itself, or later).
    fn fall_back(&mut self, tick: u64, now_active: u8) {
        self.record.message = if matches!(self.phase, SwapPhase::Switching { .. }) {
            format!("missed its deadline at the switch tick {tick}; slot {now_active} stays active")
        } else {
            format!("missed its deadline at tick {tick}; fell back to slot {now_active}")
        };
        self.phase = SwapPhase::Over;
        self.record.outcome = SwapOutcome::FellBack;
        self.record.switch_tick.get_or_insert(tick);
        tracing::error!(swap = self.record.plan.id, tick, "swap: fell back");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::set::SWAP_TIMEOUT;
    use rig_msgs::{BrakeCommand, SafetyState, slot_event};
    use std::time::Duration;

    const NEW: u8 = 1;
    const OLD: u8 = 0;

    /// A realtime swap's step: at most one action.
    trait StepOne {
        fn step1(
            &mut self,
            now: Instant,
            newest_tick: u64,
            candidate: &Candidate,
            selections: &mut Selections,
        ) -> Option<SwapAction>;
    }

    impl StepOne for Swap {
        fn step1(
            &mut self,
            now: Instant,
            newest_tick: u64,
            candidate: &Candidate,
            selections: &mut Selections,
        ) -> Option<SwapAction> {
            let run = RunView {
                newest_tick,
                held_before: None,
            };
            let mut actions = self.step(now, run, candidate, selections);
            assert!(actions.len() <= 1, "{actions:?}");
            actions.pop()
        }
    }

    fn swap(id: u32, slot: u8, previous: u8, at_tick: Option<u64>, now: Instant) -> Swap {
        let plan = SwapPlan {
            id,
            controller: "slip_regulator".into(),
            slot,
            previous_slot: previous,
            requested_at_tick: 10,
            requested_switch_tick: at_tick,
        };
        Swap::new(plan, 7, SwapSettings::default(), now)
    }

    fn brake_in(tick: u64, slot: u8, valves: u8, supply_bar: f64) -> BrakeCommand {
        BrakeCommand {
            supply_pressure_bar: supply_bar,
            ..brake(tick, slot, valves)
        }
    }

    /// A swap with `settings` whose shadow has been compared for `ticks`,
    /// the candidate at `candidate_supply_bar` against 120 bar, with valves
    /// always different; returns its step's action.
    fn shadowed(
        settings: SwapSettings,
        candidate_supply_bar: f64,
        ticks: u64,
    ) -> (Swaps, Option<SwapAction>) {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        let plan = SwapPlan {
            id: 1,
            controller: "held".into(),
            slot: NEW,
            previous_slot: OLD,
            requested_at_tick: 600,
            requested_switch_tick: None,
        };
        swaps.begin(Swap::new(plan, 7, settings, now));
        for tick in 600..600 + ticks {
            swaps.on_brake(brake_in(tick, OLD, 2, 120.0));
            swaps.on_brake(brake_in(tick, NEW, 1, candidate_supply_bar));
        }
        swaps.compare_shadow();
        let action = swaps
            .iter_mut()
            .next()
            .and_then(|s| s.step1(now, 700, &Candidate::Alive, &mut selections));
        (swaps, action)
    }

    /// The watchdog's state at `tick` (also the selections' tests').
    pub(super) fn state(
        tick: u64,
        sequence: u64,
        active: u8,
        standby: u8,
        event: u8,
    ) -> SafetyState {
        SafetyState {
            tick,
            select_sequence: sequence,
            brake_slot: active,
            active_slot: active,
            standby_slot: standby,
            slot_event: event,
            ..SafetyState::default()
        }
    }

    fn brake(tick: u64, slot: u8, valves: u8) -> BrakeCommand {
        BrakeCommand {
            tick,
            slot,
            valves,
            ..BrakeCommand::default()
        }
    }

    /// A swap that has compared its shadow ticks and asked for the switch;
    /// returns the switch's selection.
    fn switching(swaps: &mut Swaps, selections: &mut Selections, now: Instant) -> BrakeSelect {
        swaps.begin(swap(1, NEW, OLD, Some(2000), now));
        for tick in 0..SHADOW_TICKS {
            swaps.on_brake(brake(tick, OLD, 1));
            swaps.on_brake(brake(tick, NEW, 1));
        }
        swaps.compare_shadow();
        let action = swaps
            .iter_mut()
            .next()
            .and_then(|s| s.step1(now, 1000, &Candidate::Alive, selections));
        let Some(SwapAction::Publish(select)) = action else {
            panic!("no switch asked for: {action:?}");
        };
        select
    }

    #[test]
    fn the_shadow_comparison_counts_ticks_both_slots_commanded_and_their_valve_agreement() {
        let mut shadow = ShadowCompare::default();
        shadow.record(brake(1, OLD, 3));
        shadow.record(brake(1, NEW, 3));
        shadow.record(brake(2, OLD, 3));
        shadow.record(brake(2, NEW, 1));
        shadow.record(brake(3, OLD, 3));
        shadow.record(brake_in(4, OLD, 3, 120.0));
        shadow.record(brake_in(4, NEW, 3, 60.0));
        let agreed = |tick, valves, sequence| TickAgreement {
            tick,
            valves,
            sequence,
        };
        assert_eq!(
            shadow.take(),
            [
                agreed(1, true, true),
                agreed(2, false, true),
                agreed(4, true, false)
            ]
        );
        assert_eq!(shadow.take(), [], "each pair counts once");
        // The late half of tick 3 still pairs.
        shadow.record(brake(3, NEW, 3));
        assert_eq!(shadow.take(), [agreed(3, true, true)]);
    }

    #[test]
    fn a_candidate_enters_shadow_on_its_first_compared_tick_and_switches_after_the_shadow_ticks() {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        swaps.begin(swap(1, NEW, OLD, Some(2000), now));
        assert_eq!(swaps.next_id(), 2);
        swaps.on_brake(brake(5, OLD, 1));
        swaps.on_brake(brake(5, NEW, 1));
        swaps.compare_shadow();
        let s = swaps.iter_mut().next().expect("swap");
        assert_eq!(s.phase(), SwapPhase::Shadow);
        assert_eq!(s.record.shadow_ticks_compared, 1);
        assert_eq!(s.step1(now, 6, &Candidate::Alive, &mut selections), None);

        let select = switching(&mut Swaps::default(), &mut selections, now);
        assert_eq!(
            (select.from_tick, select.active_slot, select.standby_slot),
            (2000, NEW, OLD),
            "at the requested tick, the previous controller as the standby"
        );
    }

    #[test]
    fn a_switch_is_never_asked_for_less_than_the_lead_ahead_of_the_newest_tick() {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        swaps.begin(swap(1, NEW, OLD, Some(900), now));
        for tick in 0..SHADOW_TICKS {
            swaps.on_brake(brake(tick, OLD, 1));
            swaps.on_brake(brake(tick, NEW, 0));
        }
        swaps.compare_shadow();
        let s = swaps.iter_mut().next().expect("swap");
        assert_eq!(s.record.whole_shadow_valve_agreement, Some(0.0));
        let action = s.step1(now, 1000, &Candidate::Alive, &mut selections);
        let Some(SwapAction::Publish(select)) = action else {
            panic!("{action:?}");
        };
        assert_eq!(select.from_tick, 1000 + SWITCH_LEAD_TICKS);
        assert_eq!(
            s.phase(),
            SwapPhase::Switching {
                from_tick: 1000 + SWITCH_LEAD_TICKS,
                sequence: select.sequence
            }
        );
    }

    #[test]
    fn a_swap_is_active_once_the_watchdog_shows_its_selection_in_effect_with_its_slot() {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        let select = switching(&mut swaps, &mut selections, now);
        // Before the boundary the watchdog still runs the old selection.
        let early = state(1999, select.sequence - 1, OLD, slot::NONE, slot_event::NONE);
        assert_eq!(swaps.on_safety(&early, now), SlotNews::Nothing);
        assert_eq!(
            swaps.last().map(|r| r.outcome),
            Some(SwapOutcome::InProgress)
        );
        let switched = state(2000, select.sequence, NEW, OLD, slot_event::SWITCHED);
        assert_eq!(
            swaps.on_safety(&switched, now + Duration::from_millis(250)),
            SlotNews::Nothing
        );
        let record = swaps.last().expect("record");
        assert_eq!(record.outcome, SwapOutcome::Active);
        assert_eq!(record.switch_tick, Some(2000));
        assert_eq!(record.request_to_active_s, Some(0.25));
        assert!(swaps.in_progress().is_none());
    }

    #[test]
    fn a_fallback_at_the_switch_tick_ends_the_swap_and_names_the_new_slot_as_failed() {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        let select = switching(&mut swaps, &mut selections, now);
        let fell_back = state(
            2000,
            select.sequence,
            OLD,
            slot::NONE,
            slot_event::FELL_BACK,
        );
        assert_eq!(
            swaps.on_safety(&fell_back, now),
            SlotNews::FellBack { failed: NEW }
        );
        let record = swaps.last().expect("record");
        assert_eq!(record.outcome, SwapOutcome::FellBack);
        assert_eq!(record.switch_tick, Some(2000));
        assert!(
            record.message.contains("switch tick 2000"),
            "{}",
            record.message
        );
    }

    #[test]
    fn a_fallback_after_the_switch_ends_the_active_swap() {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        let select = switching(&mut swaps, &mut selections, now);
        swaps.on_safety(
            &state(2000, select.sequence, NEW, OLD, slot_event::SWITCHED),
            now,
        );
        let fell_back = state(
            2400,
            select.sequence,
            OLD,
            slot::NONE,
            slot_event::FELL_BACK,
        );
        assert_eq!(
            swaps.on_safety(&fell_back, now),
            SlotNews::FellBack { failed: NEW }
        );
        let record = swaps.last().expect("record");
        assert_eq!(record.outcome, SwapOutcome::FellBack);
        assert_eq!(record.switch_tick, Some(2000), "the switch tick stays");
        assert!(record.message.contains("tick 2400"), "{}", record.message);
    }

    #[test]
    fn a_fallback_with_no_swap_of_that_slot_still_names_the_failed_slot() {
        let mut swaps = Swaps::default();
        let s = state(300, 4, 1, slot::NONE, slot_event::FELL_BACK);
        assert_eq!(
            swaps.on_safety(&s, Instant::now()),
            SlotNews::FellBack { failed: 0 }
        );
    }

    #[test]
    fn a_switch_in_effect_with_the_other_slot_active_counts_as_fallen_back() {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        let select = switching(&mut swaps, &mut selections, now);
        // The FELL_BACK tick's state was not seen; a later one shows it.
        let later = state(2003, select.sequence, OLD, slot::NONE, slot_event::NONE);
        assert_eq!(
            swaps.on_safety(&later, now),
            SlotNews::FellBack { failed: NEW }
        );
        assert_eq!(swaps.last().map(|r| r.outcome), Some(SwapOutcome::FellBack));
    }

    #[test]
    fn a_later_active_swap_leaves_the_earlier_one_out_of_a_fallback() {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        let first = switching(&mut swaps, &mut selections, now);
        swaps.on_safety(
            &state(2000, first.sequence, NEW, OLD, slot_event::SWITCHED),
            now,
        );
        // The second swap goes back to slot 0, with slot 1 as standby.
        swaps.begin(swap(2, OLD, NEW, None, now));
        let select = selections.next(3000, OLD, NEW);
        if let Some(s) = swaps.iter_mut().nth(1) {
            s.phase = SwapPhase::Switching {
                from_tick: 3000,
                sequence: select.sequence,
            };
        }
        swaps.on_safety(
            &state(3000, select.sequence, OLD, NEW, slot_event::SWITCHED),
            now,
        );
        // Slot 0 fails: the fallback is the second swap's, not the first's.
        let news = swaps.on_safety(
            &state(
                3100,
                select.sequence,
                NEW,
                slot::NONE,
                slot_event::FELL_BACK,
            ),
            now,
        );
        assert_eq!(news, SlotNews::FellBack { failed: OLD });
        let outcomes: Vec<SwapOutcome> = swaps.iter().map(|s| s.record.outcome).collect();
        assert_eq!(outcomes, vec![SwapOutcome::Active, SwapOutcome::FellBack]);
    }

    #[test]
    fn a_candidate_that_dies_fails_its_swap_and_the_previous_slot_is_confirmed() {
        let now = Instant::now();
        let mut selections = Selections::default();
        let mut s = swap(1, NEW, OLD, None, now);
        let action = s.step1(
            now,
            40,
            &Candidate::Dead("signal: 6 (SIGABRT)".into()),
            &mut selections,
        );
        let Some(SwapAction::Publish(select)) = action else {
            panic!("{action:?}");
        };
        assert_eq!((select.active_slot, select.standby_slot), (OLD, slot::NONE));
        assert_eq!(s.record.outcome, SwapOutcome::Failed);
        assert!(s.record.message.contains("SIGABRT"), "{}", s.record.message);
        assert!(!s.phase().in_progress());

        // Dying while switching: the switch is replaced and counts as a fallback.
        let mut swaps = Swaps::default();
        let switch = switching(&mut swaps, &mut selections, now);
        let s = swaps.iter_mut().next().expect("swap");
        let action = s.step1(
            now,
            1500,
            &Candidate::Dead("exit status: 1".into()),
            &mut selections,
        );
        let Some(SwapAction::Publish(select)) = action else {
            panic!("{action:?}");
        };
        assert!(select.sequence > switch.sequence);
        assert_eq!(select.active_slot, OLD);
        assert_eq!(s.record.outcome, SwapOutcome::FellBack);
    }

    #[test]
    fn a_candidate_not_ready_within_the_ready_timeout_is_retired_and_its_swap_failed() {
        let now = Instant::now();
        let mut selections = Selections::default();
        let mut s = swap(1, NEW, OLD, None, now);
        assert_eq!(
            s.step1(
                now + SWAP_TIMEOUT,
                40,
                &Candidate::Starting,
                &mut selections
            ),
            None
        );
        let late = now + SWAP_TIMEOUT + Duration::from_millis(1);
        assert_eq!(
            s.step1(late, 40, &Candidate::Starting, &mut selections),
            Some(SwapAction::Retire(NEW))
        );
        assert_eq!(s.record.outcome, SwapOutcome::Failed);
        assert!(
            s.record.message.contains("not READY"),
            "{}",
            s.record.message
        );
        assert!(
            !s.phase().in_progress(),
            "the slot is free for the next swap"
        );
        assert_eq!(s.step1(late, 40, &Candidate::Alive, &mut selections), None);
    }

    #[test]
    fn a_shadow_whose_output_stops_is_retired_after_the_ready_timeout() {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        swaps.begin(swap(1, NEW, OLD, None, now));
        for tick in 0..10 {
            swaps.on_brake(brake(tick, OLD, 1));
            swaps.on_brake(brake(tick, NEW, 1));
        }
        swaps.compare_shadow();
        let s = swaps.iter_mut().next().expect("swap");
        let later = now + SWAP_TIMEOUT;
        // Output up to here: the timeout runs from this step.
        assert_eq!(s.step1(later, 10, &Candidate::Alive, &mut selections), None);
        let stalled = later + SWAP_TIMEOUT + Duration::from_millis(1);
        assert_eq!(
            s.step1(stalled, 10, &Candidate::Alive, &mut selections),
            Some(SwapAction::Retire(NEW))
        );
        assert!(s.record.message.contains("stopped"), "{}", s.record.message);
    }

    #[test]
    fn a_shadow_running_another_sequence_is_refused_with_its_agreement_and_retired() {
        let (_, action) = shadowed(SwapSettings::default(), 60.0, SHADOW_TICKS);
        assert_eq!(action, None, "still judged: it may come round");
        let (swaps, action) = shadowed(SwapSettings::default(), 60.0, GATE_LIMIT_TICKS);
        assert_eq!(action, Some(SwapAction::Retire(NEW)));
        let record = swaps.last().expect("record");
        assert_eq!(record.outcome, SwapOutcome::Refused);
        assert_eq!(record.whole_shadow_sequence_agreement, Some(0.0));
        let window = record.gate_window.expect("judged");
        assert_eq!(window.sequence_agreement, 0.0);
        assert_eq!(
            (window.first_tick, window.last_tick, window.ticks),
            (
                600 + GATE_LIMIT_TICKS - SHADOW_TICKS,
                600 + GATE_LIMIT_TICKS - 1,
                SHADOW_TICKS
            ),
            "the newest ticks"
        );
        assert!(
            record
                .message
                .contains("agreement 0.000 over the newest 100 of 500"),
            "{}",
            record.message
        );
        assert!(swaps.in_progress().is_none());
    }

    #[test]
    fn the_valve_gate_is_off_by_default_and_refuses_when_the_set_asks_for_it() {
        let (_, action) = shadowed(SwapSettings::default(), 120.0, SHADOW_TICKS);
        assert!(
            matches!(action, Some(SwapAction::Publish(_))),
            "valves always different, same sequence: switches by default: {action:?}"
        );
        let gated = SwapSettings {
            min_valve_agreement: 0.5,
            ..SwapSettings::default()
        };
        let (swaps, action) = shadowed(gated, 120.0, GATE_LIMIT_TICKS);
        assert_eq!(action, Some(SwapAction::Retire(NEW)));
        let record = swaps.last().expect("record");
        assert_eq!(record.outcome, SwapOutcome::Refused);
        assert_eq!(record.whole_shadow_valve_agreement, Some(0.0));
        assert_eq!(record.gate_window.map(|w| w.valve_agreement), Some(0.0));
        let off = SwapSettings {
            min_sequence_agreement: 0.0,
            ..SwapSettings::default()
        };
        let (_, action) = shadowed(off, 60.0, SHADOW_TICKS);
        assert!(
            matches!(action, Some(SwapAction::Publish(_))),
            "the sequence gate off: switches: {action:?}"
        );
    }

    #[test]
    fn a_shadow_that_joined_without_the_sequence_switches_once_its_newest_ticks_agree() {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        swaps.begin(swap(1, NEW, OLD, None, now));
        // 60 ticks of its own ramp, then the running sequence.
        for tick in 0..60 {
            swaps.on_brake(brake_in(tick, OLD, 1, 120.0));
            swaps.on_brake(brake_in(tick, NEW, 1, 2.0 * tick as f64));
        }
        for tick in 60..60 + SHADOW_TICKS {
            swaps.on_brake(brake_in(tick, OLD, 1, 120.0));
            swaps.on_brake(brake_in(tick, NEW, 1, 120.0));
        }
        swaps.compare_shadow();
        let s = swaps.iter_mut().next().expect("swap");
        let action = s.step1(now, 200, &Candidate::Alive, &mut selections);
        assert!(matches!(action, Some(SwapAction::Publish(_))), "{action:?}");
        assert_eq!(
            s.record.whole_shadow_sequence_agreement,
            Some(100.0 / 160.0)
        );
        assert_eq!(
            s.record.gate_window,
            Some(GateWindow {
                first_tick: 60,
                last_tick: 60 + SHADOW_TICKS - 1,
                ticks: SHADOW_TICKS,
                sequence_agreement: 1.0,
                valve_agreement: 1.0,
            }),
            "the record shows the window the gate passed, not only the whole shadow's 0.625"
        );
    }

    #[test]
    fn the_record_holds_the_window_the_gate_judged_last_and_the_figure_its_refusal_names() {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        swaps.begin(swap(1, NEW, OLD, None, now));
        let s = swaps.iter_mut().next().expect("swap");
        assert_eq!(s.record.gate_window, None, "not judged before its shadow");
        // The running sequence on 98 of its first 100 ticks (below the
        // gate's 0.99), another one after: the whole shadow agrees on
        // 98/500, the newest 100 on none.
        let candidate_supply = |tick: u64| if tick < 98 { 120.0 } else { 60.0 };
        let mut step_at = |swaps: &mut Swaps, ticks: std::ops::Range<u64>| {
            for tick in ticks.clone() {
                swaps.on_brake(brake_in(tick, OLD, 1, 120.0));
                swaps.on_brake(brake_in(tick, NEW, 1, candidate_supply(tick)));
            }
            swaps.compare_shadow();
            let s = swaps.iter_mut().next().expect("swap");
            let action = s.step1(now, ticks.end, &Candidate::Alive, &mut selections);
            (action, s.record.clone())
        };
        let (action, record) = step_at(&mut swaps, 0..SHADOW_TICKS);
        assert_eq!(action, None, "not through the gate yet");
        let first = record.gate_window.expect("judged at 100 compared ticks");
        assert_eq!(
            (first.first_tick, first.last_tick, first.ticks),
            (0, 99, 100)
        );
        assert_eq!(first.sequence_agreement, 0.98);
        let (action, record) = step_at(&mut swaps, SHADOW_TICKS..GATE_LIMIT_TICKS);
        assert_eq!(action, Some(SwapAction::Retire(NEW)));
        assert_eq!(record.outcome, SwapOutcome::Refused);
        assert_eq!(record.whole_shadow_sequence_agreement, Some(98.0 / 500.0));
        let last = record.gate_window.expect("judged");
        assert_eq!(
            (last.first_tick, last.last_tick, last.ticks),
            (400, 499, 100)
        );
        assert_eq!(last.sequence_agreement, 0.0);
        assert!(
            record.message.contains(&format!(
                "sequence agreement {:.3} over the newest {} of 500",
                last.sequence_agreement, last.ticks
            )),
            "the refusal names the recorded figure: {}",
            record.message
        );
    }

    #[test]
    fn a_swap_in_progress_at_the_end_of_the_run_fails_and_a_starting_candidate_is_retired() {
        let now = Instant::now();
        let mut s = swap(1, NEW, OLD, None, now);
        assert_eq!(s.end_of_run(), Some(SwapAction::Retire(NEW)));
        assert_eq!(s.record.outcome, SwapOutcome::Failed);
        assert_eq!(s.end_of_run(), None, "once");
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        switching(&mut swaps, &mut selections, now);
        let s = swaps.iter_mut().next().expect("swap");
        assert_eq!(
            s.end_of_run(),
            None,
            "a switching candidate exits on its own"
        );
        assert_eq!(s.record.outcome, SwapOutcome::Failed);
    }

    #[test]
    fn a_swap_that_could_not_start_is_on_record_as_failed_and_not_in_progress() {
        let plan = SwapPlan {
            id: 3,
            controller: "missing".into(),
            slot: NEW,
            previous_slot: OLD,
            requested_at_tick: 900,
            requested_switch_tick: None,
        };
        let s = Swap::not_started(
            plan,
            SwapSettings::default(),
            "rig-missing not found".into(),
            Instant::now(),
        );
        assert_eq!(s.record.outcome, SwapOutcome::Failed);
        assert!(
            s.record.message.contains("not found"),
            "{}",
            s.record.message
        );
        assert!(!s.phase().in_progress());
        assert_eq!(s.proc_index, None);
    }

    /// A lockstep swap to switch at `at` (asked at tick 40) and what it
    /// asks the owner for first.
    fn lockstep_swap(at: Option<u64>, now: Instant) -> (Swap, HoldRequest) {
        let plan = SwapPlan {
            id: 1,
            controller: "slip_regulator".into(),
            slot: NEW,
            previous_slot: OLD,
            requested_at_tick: 40,
            requested_switch_tick: at,
        };
        Swap::lockstep(plan, SwapSettings::default(), 0, now)
    }

    fn held(before: Option<u64>) -> RunView {
        RunView {
            newest_tick: before.map_or(40, |t| t - 1),
            held_before: before,
        }
    }

    /// A lockstep swap to tick 2000 whose owner held at its join tick and
    /// whose candidate is READY and asked to shadow.
    fn shadowing(swaps: &mut Swaps, selections: &mut Selections, now: Instant) {
        let (swap, _) = lockstep_swap(Some(2000), now);
        swaps.begin(swap);
        let s = swaps.iter_mut().next().expect("swap");
        assert_eq!(
            s.step(now, held(Some(1850)), &Candidate::NotStarted, selections),
            vec![SwapAction::Start]
        );
        s.started(7, now);
        s.step(now, held(Some(1850)), &Candidate::Alive, selections);
    }

    #[test]
    fn a_lockstep_swap_starts_its_candidate_only_once_the_owner_holds_at_the_join_tick() {
        let now = Instant::now();
        let mut selections = Selections::default();
        let (mut s, first) = lockstep_swap(Some(1800), now);
        assert_eq!(first, HoldRequest::Hold { before_tick: 1650 });
        assert_eq!(s.phase(), SwapPhase::Joining);
        assert!(s.phase().in_progress(), "no other swap meanwhile");
        assert_eq!(s.proc_index, None);
        let view = held(None);
        assert_eq!(
            s.step(now, view, &Candidate::NotStarted, &mut selections),
            vec![]
        );
        // Long on the way to the join tick: the hold is renewed, nothing fails.
        let later = now + 10 * SWAP_TIMEOUT;
        assert_eq!(
            s.step(later, view, &Candidate::NotStarted, &mut selections),
            vec![SwapAction::Hold(HoldRequest::Hold { before_tick: 1650 })]
        );
        let view = held(Some(1650));
        assert_eq!(
            s.step(later, view, &Candidate::NotStarted, &mut selections),
            vec![SwapAction::Start]
        );
        assert_eq!(s.record.join_tick, Some(1650));
        s.started(7, later);
        assert_eq!((s.phase(), s.proc_index), (SwapPhase::Starting, Some(7)));
        assert_eq!(
            s.step(later, view, &Candidate::Starting, &mut selections),
            vec![]
        );
        assert_eq!(
            s.step(later, view, &Candidate::Alive, &mut selections),
            vec![
                SwapAction::Hold(HoldRequest::Shadow {
                    slot: NEW,
                    from_tick: 1651
                }),
                SwapAction::Hold(HoldRequest::Hold { before_tick: 1800 })
            ],
            "its first command (tick 1651) on, in step; held again at the switch tick"
        );
    }

    #[test]
    fn a_lockstep_swap_judges_its_shadow_only_with_the_owner_held_at_the_switch_tick_and_switches_there()
     {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        shadowing(&mut swaps, &mut selections, now);
        for tick in 1851..2000 {
            swaps.on_brake(brake(tick, OLD, 1));
            swaps.on_brake(brake(tick, NEW, 1));
        }
        swaps.compare_shadow();
        let s = swaps.iter_mut().next().expect("swap");
        assert_eq!(s.record.shadow_ticks_compared, 149);
        assert_eq!(
            s.step(now, held(None), &Candidate::Alive, &mut selections),
            vec![],
            "the owner not held at the switch tick yet: not judged"
        );
        let actions = s.step(now, held(Some(2000)), &Candidate::Alive, &mut selections);
        let [
            SwapAction::Publish(select),
            SwapAction::Hold(HoldRequest::Release),
        ] = actions[..]
        else {
            panic!("{actions:?}");
        };
        assert_eq!(
            (select.from_tick, select.active_slot, select.standby_slot),
            (2000, NEW, OLD),
            "at the requested tick, published before the ticks go on"
        );
        assert!(matches!(
            s.phase(),
            SwapPhase::Switching {
                from_tick: 2000,
                ..
            }
        ));
        assert_eq!(
            s.step(
                now + HOLD_RENEW,
                held(None),
                &Candidate::Alive,
                &mut selections
            ),
            vec![],
            "released once"
        );
    }

    #[test]
    fn a_lockstep_shadow_not_through_the_gate_is_judged_a_shadow_later_and_refused_at_the_limit() {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        shadowing(&mut swaps, &mut selections, now);
        let mut judge_at = 2000;
        let mut tick = 1851;
        loop {
            while tick < judge_at {
                swaps.on_brake(brake_in(tick, OLD, 1, 120.0));
                swaps.on_brake(brake_in(tick, NEW, 1, 60.0));
                tick += 1;
            }
            swaps.compare_shadow();
            let s = swaps.iter_mut().next().expect("swap");
            let actions = s.step(
                now,
                held(Some(judge_at)),
                &Candidate::Alive,
                &mut selections,
            );
            if s.record.shadow_ticks_compared < GATE_LIMIT_TICKS {
                judge_at += SHADOW_TICKS;
                assert_eq!(
                    actions,
                    vec![SwapAction::Hold(HoldRequest::Hold {
                        before_tick: judge_at
                    })]
                );
                continue;
            }
            assert_eq!(
                actions,
                vec![
                    SwapAction::Retire(NEW),
                    SwapAction::Hold(HoldRequest::Release)
                ]
            );
            assert_eq!(s.record.outcome, SwapOutcome::Refused);
            break;
        }
        assert_eq!(judge_at, 2400, "judged at 2000, 2100, 2200, 2300, 2400");
    }

    #[test]
    fn a_lockstep_candidate_not_ready_within_the_ready_timeout_is_retired_and_the_ticks_go_on() {
        let now = Instant::now();
        let mut selections = Selections::default();
        let (mut s, _) = lockstep_swap(None, now);
        let view = held(Some(612));
        assert_eq!(
            s.step(now, view, &Candidate::NotStarted, &mut selections),
            vec![SwapAction::Start]
        );
        // The candidate's start is what the ready timeout counts from.
        let started = now + Duration::from_secs(2);
        s.started(7, started);
        let renewal = SwapAction::Hold(HoldRequest::Hold { before_tick: 41 });
        assert_eq!(
            s.step(
                started + SWAP_TIMEOUT,
                view,
                &Candidate::Starting,
                &mut selections
            ),
            vec![renewal]
        );
        let late = started + SWAP_TIMEOUT + Duration::from_millis(1);
        assert_eq!(
            s.step(late, view, &Candidate::Starting, &mut selections),
            vec![
                SwapAction::Retire(NEW),
                SwapAction::Hold(HoldRequest::Release)
            ]
        );
        assert_eq!(s.record.outcome, SwapOutcome::Failed);
        assert!(
            s.record.message.contains("not READY"),
            "{}",
            s.record.message
        );
    }

    #[test]
    fn a_lockstep_candidate_that_dies_while_the_ticks_are_held_fails_and_releases_them() {
        let now = Instant::now();
        let mut swaps = Swaps::default();
        let mut selections = Selections::default();
        shadowing(&mut swaps, &mut selections, now);
        let s = swaps.iter_mut().next().expect("swap");
        let actions = s.step(
            now,
            held(Some(1850)),
            &Candidate::Dead("signal: 6 (SIGABRT)".into()),
            &mut selections,
        );
        let [
            SwapAction::Publish(select),
            SwapAction::Hold(HoldRequest::Release),
        ] = actions[..]
        else {
            panic!("{actions:?}");
        };
        assert_eq!((select.active_slot, select.standby_slot), (OLD, slot::NONE));
        assert_eq!(s.record.outcome, SwapOutcome::Failed);
    }

    #[test]
    fn a_lockstep_candidate_that_cannot_start_fails_and_releases_the_ticks() {
        let now = Instant::now();
        let mut selections = Selections::default();
        let (mut s, _) = lockstep_swap(Some(1800), now);
        s.step(
            now,
            held(Some(1650)),
            &Candidate::NotStarted,
            &mut selections,
        );
        assert_eq!(
            s.could_not_start("fork: out of memory"),
            Some(HoldRequest::Release)
        );
        assert_eq!(s.record.outcome, SwapOutcome::Failed);
        assert!(
            s.record.message.contains("out of memory"),
            "{}",
            s.record.message
        );
        assert!(!s.phase().in_progress());
    }

    #[test]
    fn a_lockstep_swap_still_joining_when_the_run_ends_fails_with_nothing_to_retire() {
        let (mut s, _) = lockstep_swap(Some(9000), Instant::now());
        assert_eq!(s.end_of_run(), None);
        assert_eq!(s.record.outcome, SwapOutcome::Failed);
        assert!(!s.phase().in_progress());
    }
}
