//! The hot swap of the ABS controller as a pure state machine: no processes,
//! no ports, no clock of its own (the caller passes `now`).
//!
//! ```text
//! Starting --first compared tick--> Shadow --SHADOW_TICKS compared--> Switching
//!    |                                 |                                 |
//!    +--candidate dies / timeout-------+--> Over (Failed)                |
//!                                                                        |
//! Switching --watchdog: our selection in effect, our slot active--> Active
//! Switching --watchdog: FELL_BACK (or our selection in effect, the
//!             other slot active) / candidate dies--> Over (FellBack)
//! Active --watchdog: FELL_BACK from our slot--> Over (FellBack)
//! Active --a later swap becomes active--> Over (stays Active in the record)
//! ```
//!
//! The supervisor asks for the switch with a `BrakeSelect` and learns what
//! happened only from the watchdog's `SafetyState` (its arbiter's decision):
//! it never works out the applied slot itself.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use rig_msgs::{BrakeCommand, BrakeSelect, SafetyState, slot, slot_event};
use serde::Serialize;

/// Ticks a new controller runs in shadow, compared, before the switch.
pub const SHADOW_TICKS: u64 = 100;
/// The switch tick is at least this far ahead of the newest tick seen, so
/// the selection reaches the watchdog before its boundary.
pub const SWITCH_LEAD_TICKS: u64 = 50;
/// A swap whose candidate has produced no shadow output in this long has
/// failed.
pub const SWAP_TIMEOUT: Duration = Duration::from_secs(30);
/// Brake commands kept for pairing, ticks behind the newest.
const SHADOW_PAIRING_TICKS: u64 = 256;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SwapOutcome {
    InProgress,
    Active,
    /// Failed before the switch: the previous controller never stopped.
    Failed,
    /// Switched, then fell back to the previous controller.
    FellBack,
}

/// One `swap-abs`, for the summary and `rig ctl status`.
#[derive(Debug, Clone, Serialize)]
pub struct SwapRecord {
    pub id: u32,
    pub controller: String,
    pub slot: u8,
    pub previous_slot: u8,
    pub requested_at_tick: u64,
    pub requested_switch_tick: Option<u64>,
    pub switch_tick: Option<u64>,
    /// Wall seconds from the request until the watchdog applied the new slot.
    pub request_to_active_s: Option<f64>,
    pub shadow_ticks_compared: u64,
    pub shadow_valve_agreement: Option<f64>,
    pub outcome: SwapOutcome,
    pub message: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SwapPhase {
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
            SwapPhase::Starting | SwapPhase::Shadow | SwapPhase::Switching { .. }
        )
    }
}

/// The candidate process as the supervisor sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Candidate {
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

/// The sequence numbers of the supervisor's selections: the watchdog takes
/// only one newer than the one in effect.
#[derive(Debug, Clone, Copy, Default)]
pub struct Selections {
    last: Option<BrakeSelect>,
}

impl Selections {
    /// The next selection: `active` from the `from_tick` boundary (0: the
    /// next tick), `standby` as its fallback ([`slot::NONE`]: none).
    pub fn next(&mut self, from_tick: u64, active: u8, standby: u8) -> BrakeSelect {
        let select = BrakeSelect {
            sequence: self.last.map_or(0, |s| s.sequence) + 1,
            from_tick,
            active_slot: active,
            standby_slot: standby,
            padding: [0; 6],
        };
        self.last = Some(select);
        select
    }

    /// The slot the newest selection makes active while the watchdog's
    /// newest state (`watchdog`) does not show it in effect yet and names
    /// another active slot; None when nothing is about to change.
    pub fn pending_change(&self, watchdog: Option<&SafetyState>) -> Option<u8> {
        let last = self.last?;
        let (in_effect, active) = watchdog.map_or((0, 0), |s| (s.select_sequence, s.active_slot));
        (last.sequence > in_effect && last.active_slot != active).then_some(last.active_slot)
    }
}

/// Pairs the two slots' brake commands by tick, for the shadow comparison.
#[derive(Debug, Default)]
pub struct ShadowCompare {
    by_tick: BTreeMap<u64, [Option<BrakeCommand>; slot::COUNT]>,
}

impl ShadowCompare {
    pub fn record(&mut self, command: BrakeCommand) {
        if let Some(entry) = self
            .by_tick
            .entry(command.tick)
            .or_default()
            .get_mut(usize::from(command.slot))
        {
            *entry = Some(command);
        }
    }

    /// Ticks both slots commanded since the last call, and how many of them
    /// with the same valve states. A tick only one slot commanded is kept
    /// for a while in case the other's command is late.
    pub fn take(&mut self) -> (u64, u64) {
        let newest = self.by_tick.keys().next_back().copied().unwrap_or(0);
        let mut compared = 0;
        let mut agreed = 0;
        self.by_tick.retain(|&tick, both| {
            if let [Some(a), Some(b)] = both {
                compared += 1;
                if a.valves == b.valves {
                    agreed += 1;
                }
                return false;
            }
            tick + SHADOW_PAIRING_TICKS > newest
        });
        (compared, agreed)
    }
}

/// What a swap is asked to do.
#[derive(Debug, Clone)]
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
    /// The candidate's index among the supervisor's processes.
    pub proc_index: usize,
    phase: SwapPhase,
    requested: Instant,
    compared: u64,
    agreed: u64,
}

impl Swap {
    /// A swap as asked for, its candidate (`proc_index`) just started.
    pub fn new(plan: SwapPlan, proc_index: usize, now: Instant) -> Swap {
        Swap {
            record: SwapRecord {
                id: plan.id,
                controller: plan.controller,
                slot: plan.slot,
                previous_slot: plan.previous_slot,
                requested_at_tick: plan.requested_at_tick,
                requested_switch_tick: plan.requested_switch_tick,
                switch_tick: None,
                request_to_active_s: None,
                shadow_ticks_compared: 0,
                shadow_valve_agreement: None,
                outcome: SwapOutcome::InProgress,
                message: "starting".to_owned(),
            },
            proc_index,
            phase: SwapPhase::Starting,
            requested: now,
            compared: 0,
            agreed: 0,
        }
    }

    pub fn phase(&self) -> SwapPhase {
        self.phase
    }

    /// Counts `compared` ticks of shadow output (`agreed` of them with the
    /// active controller's valve states); the first moves it into shadow.
    fn on_shadow(&mut self, compared: u64, agreed: u64) {
        if !matches!(self.phase, SwapPhase::Starting | SwapPhase::Shadow) {
            return;
        }
        if self.phase == SwapPhase::Starting {
            self.phase = SwapPhase::Shadow;
            tracing::info!(swap = self.record.id, "swap: new controller in shadow");
        }
        self.compared += compared;
        self.agreed += agreed;
        self.record.shadow_ticks_compared = self.compared;
        self.record.shadow_valve_agreement = Some(self.agreed as f64 / self.compared as f64);
    }

    /// Moves on by time and by the candidate's fate: fails on its death or
    /// on [`SWAP_TIMEOUT`] without shadow output, and picks the switch tick
    /// once [`SHADOW_TICKS`] are compared (the requested tick, but no
    /// earlier than [`SWITCH_LEAD_TICKS`] past `newest_tick`).
    pub fn step(
        &mut self,
        now: Instant,
        newest_tick: u64,
        candidate: &Candidate,
        selections: &mut Selections,
    ) -> Option<SwapAction> {
        match (self.phase, candidate) {
            (phase, Candidate::Dead(status)) if phase.in_progress() => {
                self.record.outcome = if matches!(phase, SwapPhase::Switching { .. }) {
                    SwapOutcome::FellBack
                } else {
                    SwapOutcome::Failed
                };
                self.record.message =
                    format!("controller process died ({status}); the previous one stays active");
                tracing::error!(swap = self.record.id, %status, "swap failed");
                self.phase = SwapPhase::Over;
                // Also replaces a switch the watchdog has not reached yet.
                Some(SwapAction::Publish(selections.next(
                    0,
                    self.record.previous_slot,
                    slot::NONE,
                )))
            }
            (SwapPhase::Starting | SwapPhase::Shadow, _)
                if now.duration_since(self.requested) > SWAP_TIMEOUT =>
            {
                self.record.outcome = SwapOutcome::Failed;
                self.record.message =
                    format!("no shadow output within {SWAP_TIMEOUT:?}; swap abandoned");
                self.phase = SwapPhase::Over;
                Some(SwapAction::Retire(self.record.slot))
            }
            (SwapPhase::Shadow, _) if self.compared >= SHADOW_TICKS => {
                let earliest = newest_tick + SWITCH_LEAD_TICKS;
                let requested = self.record.requested_switch_tick;
                let from_tick = requested.map_or(earliest, |t| t.max(earliest));
                if requested.is_some_and(|t| t < from_tick) {
                    tracing::warn!(
                        requested,
                        from_tick,
                        "requested switch tick passed before the shadow was ready"
                    );
                }
                let select =
                    selections.next(from_tick, self.record.slot, self.record.previous_slot);
                self.phase = SwapPhase::Switching {
                    from_tick,
                    sequence: select.sequence,
                };
                tracing::info!(
                    swap = self.record.id,
                    from_tick,
                    agreement = self.record.shadow_valve_agreement,
                    "swap: switching"
                );
                Some(SwapAction::Publish(select))
            }
            _ => None,
        }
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
            swap = self.record.id,
            tick,
            seconds = self.record.request_to_active_s,
            controller = %self.record.controller,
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
        tracing::error!(swap = self.record.id, tick, "swap: fell back");
    }
}

/// Every swap of the run, at most one in progress.
#[derive(Debug, Default)]
pub struct Swaps {
    list: Vec<Swap>,
    shadow: ShadowCompare,
}

impl Swaps {
    pub fn in_progress(&self) -> Option<&Swap> {
        self.list.iter().find(|s| s.phase.in_progress())
    }

    /// The id the next swap gets (1 for the first).
    pub fn next_id(&self) -> u32 {
        u32::try_from(self.list.len()).map_or(u32::MAX, |n| n.saturating_add(1))
    }

    pub fn begin(&mut self, swap: Swap) {
        self.list.push(swap);
    }

    pub fn iter(&self) -> impl Iterator<Item = &Swap> {
        self.list.iter()
    }

    pub fn iter_mut(&mut self) -> impl Iterator<Item = &mut Swap> {
        self.list.iter_mut()
    }

    pub fn last(&self) -> Option<&SwapRecord> {
        self.list.last().map(|s| &s.record)
    }

    pub fn into_records(self) -> Vec<SwapRecord> {
        self.list.into_iter().map(|s| s.record).collect()
    }

    /// A brake command of either slot, for the shadow comparison.
    pub fn on_brake(&mut self, command: BrakeCommand) {
        self.shadow.record(command);
    }

    /// Hands the newly paired ticks to the swaps in shadow.
    pub fn compare_shadow(&mut self) {
        let (compared, agreed) = self.shadow.take();
        if compared == 0 {
            return;
        }
        for swap in &mut self.list {
            swap.on_shadow(compared, agreed);
        }
    }

    /// Reads one tick's brake-slot decision from the watchdog: a switch in
    /// effect completes its swap; a fallback ends the swap whose controller
    /// failed.
    pub fn on_safety(&mut self, s: &SafetyState, now: Instant) -> SlotNews {
        if s.slot_event == slot_event::FELL_BACK {
            let failed = slot::other(s.active_slot);
            tracing::error!(
                tick = s.tick,
                failed_slot = failed,
                now_active = s.active_slot,
                "controller missed its deadline; the watchdog fell back"
            );
            for swap in self.list.iter_mut().filter(|w| {
                w.record.slot == failed
                    && matches!(w.phase, SwapPhase::Active | SwapPhase::Switching { .. })
            }) {
                swap.fall_back(s.tick, s.active_slot);
            }
            return SlotNews::FellBack { failed };
        }
        let Some(i) = self.list.iter().position(|w| {
            matches!(w.phase, SwapPhase::Switching { sequence, .. } if s.select_sequence >= sequence)
        }) else {
            return SlotNews::Nothing;
        };
        let swap = &mut self.list[i];
        if s.active_slot != swap.record.slot {
            // In effect, yet the other slot active: it fell back on a tick
            // whose state we did not see.
            let failed = swap.record.slot;
            swap.fall_back(s.tick, s.active_slot);
            return SlotNews::FellBack { failed };
        }
        swap.activate(s.tick, now);
        // Earlier swaps are history now: a later fallback is not theirs.
        for (j, earlier) in self.list.iter_mut().enumerate() {
            if j != i && earlier.phase == SwapPhase::Active {
                earlier.phase = SwapPhase::Over;
            }
        }
        SlotNews::Nothing
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NEW: u8 = 1;
    const OLD: u8 = 0;

    fn swap(id: u32, slot: u8, previous: u8, at_tick: Option<u64>, now: Instant) -> Swap {
        let plan = SwapPlan {
            id,
            controller: "slip_regulator".into(),
            slot,
            previous_slot: previous,
            requested_at_tick: 10,
            requested_switch_tick: at_tick,
        };
        Swap::new(plan, 7, now)
    }

    fn state(tick: u64, sequence: u64, active: u8, standby: u8, event: u8) -> SafetyState {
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
            .and_then(|s| s.step(now, 1000, &Candidate::Alive, selections));
        let Some(SwapAction::Publish(select)) = action else {
            panic!("no switch asked for: {action:?}");
        };
        select
    }

    #[test]
    fn selections_carry_increasing_sequences() {
        let mut selections = Selections::default();
        let a = selections.next(0, 0, slot::NONE);
        let b = selections.next(5, 1, 0);
        assert_eq!((a.sequence, b.sequence), (1, 2));
        assert_eq!((b.from_tick, b.active_slot, b.standby_slot), (5, 1, 0));
    }

    #[test]
    fn a_selection_changing_the_active_slot_is_pending_until_the_watchdog_shows_it() {
        let mut selections = Selections::default();
        assert_eq!(selections.pending_change(None), None, "nothing asked");
        let handover = selections.next(0, 1, slot::NONE);
        let before = state(50, 0, 0, 1, slot_event::NONE);
        assert_eq!(selections.pending_change(None), Some(1));
        assert_eq!(selections.pending_change(Some(&before)), Some(1));
        let after = state(51, handover.sequence, 1, slot::NONE, slot_event::SWITCHED);
        assert_eq!(selections.pending_change(Some(&after)), None);
        // Confirming the active slot changes nothing.
        selections.next(0, 1, slot::NONE);
        assert_eq!(selections.pending_change(Some(&after)), None);
    }

    #[test]
    fn the_shadow_comparison_counts_ticks_both_slots_commanded_and_their_valve_agreement() {
        let mut shadow = ShadowCompare::default();
        shadow.record(brake(1, OLD, 3));
        shadow.record(brake(1, NEW, 3));
        shadow.record(brake(2, OLD, 3));
        shadow.record(brake(2, NEW, 1));
        shadow.record(brake(3, OLD, 3));
        assert_eq!(shadow.take(), (2, 1));
        assert_eq!(shadow.take(), (0, 0), "each pair counts once");
        // The late half of tick 3 still pairs.
        shadow.record(brake(3, NEW, 3));
        assert_eq!(shadow.take(), (1, 1));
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
        assert_eq!(s.step(now, 6, &Candidate::Alive, &mut selections), None);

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
        assert_eq!(s.record.shadow_valve_agreement, Some(0.0));
        let action = s.step(now, 1000, &Candidate::Alive, &mut selections);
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
        let action = s.step(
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
        let action = s.step(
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
    fn a_candidate_without_shadow_output_is_abandoned_after_the_swap_timeout() {
        let now = Instant::now();
        let mut selections = Selections::default();
        let mut s = swap(1, NEW, OLD, None, now);
        assert_eq!(
            s.step(now + SWAP_TIMEOUT, 40, &Candidate::Alive, &mut selections),
            None
        );
        let late = now + SWAP_TIMEOUT + Duration::from_millis(1);
        assert_eq!(
            s.step(late, 40, &Candidate::Alive, &mut selections),
            Some(SwapAction::Retire(NEW))
        );
        assert_eq!(s.record.outcome, SwapOutcome::Failed);
        assert_eq!(s.step(late, 40, &Candidate::Alive, &mut selections), None);
    }
}
