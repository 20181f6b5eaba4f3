//! The sequence numbers of the supervisor's brake-slot selections.

use rig_msgs::{BrakeSelect, SafetyState};

/// The sequence numbers of the supervisor's selections: the watchdog takes
/// only one newer than the one in effect.
#[derive(Debug, Clone, Copy, Default)]
pub struct Selections {
    last: Option<BrakeSelect>,
}

impl Selections {
    /// The next selection: `active` from the `from_tick` boundary (0: the
    /// next tick), `standby` as its fallback
    /// ([`slot::NONE`](rig_msgs::slot::NONE): none).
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::supervisor::swap::tests::state;
    use rig_msgs::{slot, slot_event};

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
}
