//! Every swap of the run: the shadow comparison they share, and the
//! watchdog's brake-slot decisions read for them.

use std::time::Instant;

use rig_msgs::{BrakeCommand, SafetyState, slot, slot_event};

use super::{LockstepHold, ShadowCompare, SlotNews, Swap, SwapPhase, SwapRecord};

/// Every swap of the run, at most one in progress.
#[derive(Debug, Default)]
pub struct Swaps {
    list: Vec<Swap>,
    shadow: ShadowCompare,
}

impl Swaps {
    /// The latest tick the run's lockstep swaps held (or asked to hold)
    /// the owner before; 0: none.
    pub fn hold_reach(&self) -> u64 {
        self.list
            .iter()
            .filter_map(|s| s.lockstep.as_ref())
            .map(LockstepHold::reach)
            .max()
            .unwrap_or(0)
    }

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
        let batch = self.shadow.take();
        for swap in &mut self.list {
            swap.on_shadow(&batch);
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
                w.record.plan.slot == failed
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
        if s.active_slot != swap.record.plan.slot {
            // In effect, yet the other slot active: it fell back on a tick
            // whose state we did not see.
            let failed = swap.record.plan.slot;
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
