//! The one lost-sample rule of the observers.
//!
//! A sample is missing when its sequence has a gap. The sequence is, per
//! topic and per key:
//! - on a heartbeat, its process's beat counter (`Heartbeat::counter`, by
//!   role and pid: `Stamped::publisher_count`), which numbers the beats
//!   sent;
//! - on a tick topic, its ticks, per braking-controller slot on the
//!   controllers' topics (each slot's controller publishes every tick, and
//!   one queue holds both: a dropped sample of one slot is lost even when
//!   the other slot's of the same tick came);
//! - commands carry none: every one is taken, none counted.
//!
//! Counting starts at a key's first sample (a process beats before the
//! observer comes up; a restarted observer begins mid-run), and a repeat
//! or an older number counts nothing (a second publisher, a restart).
//!
//! A gap is the observer's own loss only when its queue overflowed:
//! iceoryx2's safe overflow drops the oldest sample of a *full* queue, so a
//! drain that found its queue full ([`Losses::end_drain`]) lost what its
//! gaps say. Any other gap is upstream, never published: a controller
//! swapped in on a slot, restarted, or a tick its publisher missed. Those
//! are counted apart ([`Losses::upstream_gaps`]); the recording accounts
//! for them, and they are no reason to call an observer slow.

use crate::topic::Observed;

/// The newest sequence number seen per key, and the numbers missing
/// before each new one.
#[derive(Debug, Clone, Default)]
pub struct Sequences {
    /// (key, newest number seen), a handful at most.
    newest: Vec<(u64, u64)>,
}

impl Sequences {
    /// How many numbers of `key`'s sequence are missing before `seq`: none
    /// for the key's first, for a repeat and for an older number.
    pub fn missing_before(&mut self, key: u64, seq: u64) -> u64 {
        match self.newest.iter_mut().find(|(k, _)| *k == key) {
            Some((_, newest)) => {
                let missing = seq.saturating_sub(newest.saturating_add(1));
                *newest = (*newest).max(seq);
                missing
            }
            None => {
                self.newest.push((key, seq));
                0
            }
        }
    }
}

/// The sequence `message` is counted in and its number there (None: a
/// command, not counted).
pub fn sequence_of<T: Observed>(message: &T) -> Option<(u64, u64)> {
    match message.publisher_count() {
        Some(key_and_count) => Some(key_and_count),
        None if T::SPEC.per_tick() => message.stamp().map(|(tick, _)| (message.key(), tick)),
        None => None,
    }
}

/// One topic's losses by the rule of this module.
#[derive(Debug, Clone, Default)]
pub struct Losses {
    sequences: Sequences,
    /// Missing samples seen in the drain under way.
    pending: u64,
    /// Samples the observer's own queue dropped.
    pub lost: u64,
    /// Samples missing upstream: never published.
    pub upstream_gaps: u64,
}

impl Losses {
    /// Notes sequence number `seq` of `key`.
    pub fn note(&mut self, key: u64, seq: u64) {
        self.pending += self.sequences.missing_before(key, seq);
    }

    /// Ends a drain that took `drained` samples (idle ones too: they fill
    /// the queue as well) from a queue of `capacity`: its gaps were the
    /// observer's loss if it found the queue full.
    pub fn end_drain(&mut self, drained: usize, capacity: usize) {
        if drained >= capacity {
            self.lost += self.pending;
        } else {
            self.upstream_gaps += self.pending;
        }
        self.pending = 0;
    }
}

#[cfg(test)]
mod tests {
    use rig_msgs::{BrakeCommand, Heartbeat, RunControl, SensorFrame, role};

    use super::*;

    /// Notes `seqs` of `key` and ends the drain with `drained` of `capacity`.
    fn drain(losses: &mut Losses, notes: &[(u64, u64)], drained: usize, capacity: usize) {
        for &(key, seq) in notes {
            losses.note(key, seq);
        }
        losses.end_drain(drained, capacity);
    }

    #[test]
    fn the_numbers_missing_before_a_sample_are_counted_after_its_keys_first() {
        let mut s = Sequences::default();
        assert_eq!(s.missing_before(0, 40), 0, "the first sample of a key");
        assert_eq!(s.missing_before(0, 41), 0);
        assert_eq!(s.missing_before(0, 45), 3);
        assert_eq!(s.missing_before(1, 7), 0, "another key starts late");
        assert_eq!(s.missing_before(1, 9), 1);
    }

    #[test]
    fn a_repeat_or_an_older_number_counts_nothing_and_the_newest_stays() {
        let mut s = Sequences::default();
        s.missing_before(0, 10);
        assert_eq!(s.missing_before(0, 10), 0, "a repeat");
        assert_eq!(s.missing_before(0, 3), 0, "an older number");
        assert_eq!(s.missing_before(0, 11), 0, "the newest is still 10");
        assert_eq!(s.missing_before(0, u64::MAX), u64::MAX - 12, "no overflow");
    }

    #[test]
    fn gaps_found_in_a_drain_of_a_full_queue_are_the_observers_loss() {
        let mut l = Losses::default();
        drain(&mut l, &[(0, 0), (0, 1)], 2, 8);
        // Stopped a while: the queue filled and dropped ticks 2..=9.
        drain(&mut l, &[(0, 10), (0, 11), (0, 12)], 8, 8);
        assert_eq!((l.lost, l.upstream_gaps), (8, 0));
    }

    #[test]
    fn gaps_found_in_a_drain_that_did_not_fill_the_queue_are_upstream() {
        let mut l = Losses::default();
        // Key 0 misses 2 and 3, never published (a swapped-in controller).
        drain(&mut l, &[(0, 0), (0, 1), (0, 4), (1, 10)], 4, 8);
        assert_eq!((l.lost, l.upstream_gaps), (0, 2));
        // A later full drain counts only its own gaps as lost.
        drain(&mut l, &[(0, 5), (1, 20), (0, 6)], 8, 8);
        assert_eq!((l.lost, l.upstream_gaps), (9, 2));
    }

    #[test]
    fn a_controllers_sample_is_counted_in_its_slots_ticks_and_a_heartbeat_by_its_beat_counter() {
        let brake = |slot, tick| BrakeCommand {
            slot,
            tick,
            ..BrakeCommand::default()
        };
        assert_eq!(sequence_of(&brake(1, 70)), Some((1, 70)));
        assert_eq!(sequence_of(&brake(0, 70)), Some((0, 70)));
        // Slot 1 dropped tick 71 while slot 0's came: a sample lost.
        let mut l = Losses::default();
        for message in [brake(0, 70), brake(1, 70), brake(0, 71), brake(1, 72)] {
            let (key, seq) = sequence_of(&message).expect("a tick topic");
            l.note(key, seq);
        }
        l.end_drain(4, 4);
        assert_eq!(l.lost, 1);

        let beat = Heartbeat {
            role: role::PLANT,
            pid: 42,
            tick: 900,
            counter: 17,
            ..Heartbeat::default()
        };
        let (key, seq) = sequence_of(&beat).expect("a counted beat");
        assert_eq!(seq, 17, "by counter, not tick");
        let other = Heartbeat { pid: 43, ..beat };
        assert_ne!(
            sequence_of(&other).map(|(k, _)| k),
            Some(key),
            "per process"
        );
        let frame = SensorFrame {
            tick: 5,
            ..SensorFrame::default()
        };
        assert_eq!(sequence_of(&frame), Some((0, 5)));
        assert_eq!(
            sequence_of(&RunControl::default()),
            None,
            "commands are not counted"
        );
    }
}
