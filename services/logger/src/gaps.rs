//! The ticks a recording lacks: the tick gaps of the per-tick topics, which
//! the logger writes as gap records (the counter gaps of heartbeats are the
//! observers' rule, [`rig_observe::Sequences`]).

/// Finds the ticks of a tick topic that never arrived. Counting starts
/// after the first tick seen. A missing tick is declared lost once the
/// newest tick is more than `window` ticks past it (0: at once); until
/// then an older sample (a lagging second publisher) may fill it.
#[derive(Debug, Default)]
pub(crate) struct TickGaps {
    window: u64,
    /// The tick after the newest seen.
    next: Option<u64>,
    /// Missing ranges (inclusive, ascending) not yet declared lost.
    pending: Vec<(u64, u64)>,
}

impl TickGaps {
    pub(crate) fn new(window: u64) -> Self {
        TickGaps {
            window,
            ..TickGaps::default()
        }
    }

    /// Takes `tick` in; appends the ranges now declared lost to `lost`.
    pub(crate) fn observe(&mut self, tick: u64, lost: &mut Vec<(u64, u64)>) {
        match self.next {
            None => self.next = Some(tick.saturating_add(1)),
            Some(next) if tick >= next => {
                if tick > next {
                    self.pending.push((next, tick - 1));
                }
                self.next = Some(tick.saturating_add(1));
            }
            // An older tick: a repeat, or a late one filling a pending gap.
            Some(_) => {
                if let Some(i) = self
                    .pending
                    .iter()
                    .position(|&(first, last)| (first..=last).contains(&tick))
                {
                    let (first, last) = self.pending[i];
                    let mut rest = Vec::with_capacity(2);
                    if first < tick {
                        rest.push((first, tick - 1));
                    }
                    if tick < last {
                        rest.push((tick + 1, last));
                    }
                    self.pending.splice(i..=i, rest);
                }
            }
        }
        let newest = self.next.map_or(0, |n| n - 1);
        let due = self
            .pending
            .iter()
            .take_while(|&&(_, last)| last.saturating_add(self.window) < newest)
            .count();
        lost.extend(self.pending.drain(..due));
    }

    /// Declares every pending range lost (the file is closing).
    pub(crate) fn finish(&mut self, lost: &mut Vec<(u64, u64)>) {
        lost.append(&mut self.pending);
    }
}

#[cfg(test)]
mod tests {
    use super::TickGaps;

    fn observe_all(gaps: &mut TickGaps, ticks: impl IntoIterator<Item = u64>) -> Vec<(u64, u64)> {
        let mut lost = Vec::new();
        for tick in ticks {
            gaps.observe(tick, &mut lost);
        }
        lost
    }

    #[test]
    fn tick_gaps_report_missing_tick_ranges_at_once_without_a_window() {
        let mut gaps = TickGaps::new(0);
        assert_eq!(
            observe_all(&mut gaps, [500, 501, 504, 504, 502, 505, 510]),
            vec![(502, 503), (506, 509)],
            "counting starts at the first tick seen; repeats and older ticks count nothing"
        );
        let mut rest = Vec::new();
        gaps.finish(&mut rest);
        assert!(rest.is_empty());
    }

    #[test]
    fn tick_gaps_with_a_window_let_a_lagging_slot_fill_a_gap_before_it_counts() {
        let mut gaps = TickGaps::new(4);
        // Slot 1 runs three ticks ahead of slot 0, which catches up.
        assert!(observe_all(&mut gaps, [0, 1, 4, 2, 3, 5, 6, 7, 8, 9, 10]).is_empty());
        // Tick 12 never comes from either slot: lost once 17 is in.
        let lost = observe_all(&mut gaps, [11, 13, 14, 15, 16]);
        assert!(lost.is_empty(), "still within the window: {lost:?}");
        assert_eq!(observe_all(&mut gaps, [17]), vec![(12, 12)]);
        // A gap still pending when the file closes counts then.
        assert!(observe_all(&mut gaps, [20]).is_empty());
        let mut rest = Vec::new();
        gaps.finish(&mut rest);
        assert_eq!(rest, vec![(18, 19)]);
    }

    #[test]
    fn a_late_tick_splits_a_pending_gap() {
        let mut gaps = TickGaps::new(100);
        assert!(observe_all(&mut gaps, [0, 10, 5]).is_empty());
        let mut rest = Vec::new();
        gaps.finish(&mut rest);
        assert_eq!(rest, vec![(1, 4), (6, 9)]);
    }
}
