//! Sets of ticks as inclusive ranges: what the merge knows of each topic.

use std::collections::BTreeMap;

/// Ticks as a set of inclusive ranges.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub(crate) struct TickRanges(BTreeMap<u64, u64>);

impl TickRanges {
    pub(crate) fn insert(&mut self, tick: u64) {
        self.insert_range(tick, tick);
    }

    pub(crate) fn insert_range(&mut self, mut first: u64, mut last: u64) {
        if first > last {
            return;
        }
        if let Some((&start, &end)) = self.0.range(..=first).next_back()
            && end.saturating_add(1) >= first
        {
            first = start;
            last = last.max(end);
        }
        while let Some((&start, &end)) = self.0.range(first..).next() {
            if start > last.saturating_add(1) {
                break;
            }
            self.0.remove(&start);
            last = last.max(end);
        }
        self.0.insert(first, last);
    }

    pub(crate) fn union(&mut self, other: &TickRanges) {
        for (&first, &last) in &other.0 {
            self.insert_range(first, last);
        }
    }

    pub(crate) fn contains(&self, tick: u64) -> bool {
        self.0
            .range(..=tick)
            .next_back()
            .is_some_and(|(_, &end)| tick <= end)
    }

    pub(crate) fn first(&self) -> Option<u64> {
        self.0.keys().next().copied()
    }

    pub(crate) fn last(&self) -> Option<u64> {
        self.0.values().next_back().copied()
    }

    /// The runs of `first..=last` that are not in the set.
    pub(crate) fn missing(&self, first: u64, last: u64) -> Vec<(u64, u64)> {
        let mut out = Vec::new();
        if first > last {
            return out;
        }
        let from = self
            .0
            .range(..=first)
            .next_back()
            .map_or(first, |(&start, _)| start);
        let mut next = first;
        for (&start, &end) in self.0.range(from..) {
            if start > last {
                break;
            }
            if end < next {
                continue;
            }
            if start > next {
                out.push((next, start - 1));
            }
            if end >= last {
                return out;
            }
            next = end + 1;
        }
        out.push((next, last));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_ranges_merge_neighbours_and_list_what_is_missing() {
        let mut r = TickRanges::default();
        for t in [5, 7, 6, 1, 2, 10, 20, 19] {
            r.insert(t);
        }
        assert_eq!(r.0, BTreeMap::from([(1, 2), (5, 7), (10, 10), (19, 20)]));
        assert_eq!(
            r.missing(0, 25),
            vec![(0, 0), (3, 4), (8, 9), (11, 18), (21, 25)]
        );
        assert_eq!(r.missing(6, 7), vec![]);
        assert_eq!(r.missing(6, 12), vec![(8, 9), (11, 12)]);
        r.insert_range(3, 18);
        assert_eq!(r.0, BTreeMap::from([(1, 20)]));
        assert_eq!((r.first(), r.last()), (Some(1), Some(20)));
    }
}
