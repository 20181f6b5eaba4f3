//! Thinning the 1 kHz topics by tick time.
//!
//! A message is taken when its tick reaches the next multiple of the step:
//! ticks 0, 10, 20, ... for a step of 10. By tick, not wall time, so the
//! spacing is even and the same on every machine and clock (a lockstep run
//! that goes faster than real time gives the same ticks). When the tick on
//! a multiple never arrived (it was lost), the first one after it stands
//! in, and the next due tick is the multiple after that one: the grid
//! stays put, so the live view and the gateway take the same ticks.

/// The next tick due, per key (a braking-controller slot, a process's
/// heartbeat and state), for one topic.
#[derive(Debug, Clone)]
pub struct Decimator {
    step_ticks: u64,
    /// (key, next tick due), a handful at most.
    due: Vec<(u64, u64)>,
}

impl Decimator {
    /// Every `step_ticks`-th tick (at least every tick).
    pub fn new(step_ticks: u64) -> Self {
        Decimator {
            step_ticks: step_ticks.max(1),
            due: Vec::new(),
        }
    }

    pub fn step_ticks(&self) -> u64 {
        self.step_ticks
    }

    /// Whether the message of `key` at `tick` is taken; if it is, the next
    /// one due is the multiple of the step after it. A key's first message
    /// is taken.
    pub fn take(&mut self, key: u64, tick: u64) -> bool {
        let next = (tick / self.step_ticks)
            .saturating_add(1)
            .saturating_mul(self.step_ticks);
        match self.due.iter_mut().find(|(k, _)| *k == key) {
            Some((_, due)) if tick < *due => false,
            Some((_, due)) => {
                *due = next;
                true
            }
            None => {
                self.due.push((key, next));
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_tenth_tick_is_taken_on_the_grid_of_multiples() {
        let mut d = Decimator::new(10);
        let taken: Vec<u64> = (0..35).filter(|&t| d.take(0, t)).collect();
        assert_eq!(taken, [0, 10, 20, 30]);
    }

    #[test]
    fn a_lost_multiple_is_stood_in_for_by_the_next_tick_and_the_grid_stays() {
        let mut d = Decimator::new(10);
        let ticks = [0, 1, 9, 12, 13, 19, 20, 41, 42, 50];
        let taken: Vec<u64> = ticks.into_iter().filter(|&t| d.take(0, t)).collect();
        assert_eq!(taken, [0, 12, 20, 41, 50]);
    }

    #[test]
    fn each_key_has_its_own_grid_and_the_first_message_of_a_key_is_taken() {
        let mut d = Decimator::new(10);
        assert!(d.take(0, 5), "first of slot 0");
        assert!(d.take(1, 7), "first of slot 1");
        assert!(!d.take(0, 9));
        assert!(d.take(1, 10));
        assert!(d.take(0, 10));
        assert!(!d.take(1, 19));
    }

    #[test]
    fn a_step_of_zero_or_one_takes_every_tick() {
        let mut d = Decimator::new(0);
        assert_eq!(d.step_ticks(), 1);
        assert!((0..5).all(|t| d.take(0, t)));
        let mut d = Decimator::new(1);
        assert!((0..5).all(|t| d.take(0, t)));
    }

    #[test]
    fn a_tick_near_the_end_of_the_range_neither_panics_nor_wraps() {
        let mut d = Decimator::new(10);
        assert!(d.take(0, u64::MAX - 3));
        // The next multiple is past the range: the grid ends at its last
        // tick rather than wrapping to 0 (which would take every tick).
        assert!(!d.take(0, u64::MAX - 1));
        assert!(d.take(0, u64::MAX));
    }
}
