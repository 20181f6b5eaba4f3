//! Which heartbeats the logger records: every beat that says something new
//! (the process's state, run, loss, miss or log-drop counts changed, or its
//! ticks went back: a restart or a new run), and otherwise one every
//! [`HEARTBEAT_RECORD_INTERVAL_TICKS`] per process. A beat per process per
//! tick was 45% of a recording's messages and said nothing new; the
//! decimated record keeps liveness to that resolution, and the closing
//! record counts the beats left out (`unrecorded`).

use rig_msgs::Heartbeat;
use rig_recording::HEARTBEAT_RECORD_INTERVAL_TICKS;

/// The last recorded beat of each process (by pid and role).
#[derive(Debug, Default)]
pub(crate) struct BeatFilter {
    last: Vec<Heartbeat>,
}

impl BeatFilter {
    /// Whether to record `beat`; remembers it if so.
    pub(crate) fn keep(&mut self, beat: &Heartbeat) -> bool {
        let same_process = |b: &&mut Heartbeat| b.pid == beat.pid && b.role == beat.role;
        let Some(last) = self.last.iter_mut().find(same_process) else {
            self.last.push(*beat);
            return true;
        };
        let changed = (
            last.state,
            last.run,
            last.lost_samples,
            last.deadline_misses,
            last.log_drops,
        ) != (
            beat.state,
            beat.run,
            beat.lost_samples,
            beat.deadline_misses,
            beat.log_drops,
        );
        let due = beat.tick < last.tick
            || beat.tick >= last.tick.saturating_add(HEARTBEAT_RECORD_INTERVAL_TICKS);
        if changed || due {
            *last = *beat;
        }
        changed || due
    }
}

#[cfg(test)]
mod tests {
    use rig_msgs::{process_state, role};

    use super::*;

    fn beat(pid: u32, tick: u64, state: u8) -> Heartbeat {
        Heartbeat {
            tick,
            pid,
            role: role::PLANT,
            state,
            ..Heartbeat::default()
        }
    }

    #[test]
    fn a_steady_process_is_recorded_every_hundred_ticks_and_every_change_at_once() {
        let mut filter = BeatFilter::default();
        let kept: Vec<u64> = (0..=350)
            .map(|tick| beat(7, tick, process_state::RUNNING))
            .filter(|b| filter.keep(b))
            .map(|b| b.tick)
            .collect();
        assert_eq!(kept, [0, 100, 200, 300]);
        assert!(
            filter.keep(&beat(7, 351, process_state::DONE)),
            "state change"
        );
        let lossy = Heartbeat {
            lost_samples: 1,
            ..beat(7, 352, process_state::DONE)
        };
        assert!(filter.keep(&lossy), "a loss");
        assert!(!filter.keep(&Heartbeat { tick: 353, ..lossy }));
        assert!(
            filter.keep(&beat(7, 5, process_state::DONE)),
            "ticks went back"
        );
    }

    #[test]
    fn each_process_has_its_own_interval() {
        let mut filter = BeatFilter::default();
        assert!(filter.keep(&beat(7, 10, process_state::RUNNING)));
        assert!(
            filter.keep(&beat(8, 50, process_state::RUNNING)),
            "another pid"
        );
        assert!(!filter.keep(&beat(7, 109, process_state::RUNNING)));
        assert!(filter.keep(&beat(7, 110, process_state::RUNNING)));
        assert!(!filter.keep(&beat(8, 149, process_state::RUNNING)));
        let emulator = Heartbeat {
            role: role::EMULATOR,
            ..beat(7, 111, process_state::RUNNING)
        };
        assert!(filter.keep(&emulator), "another role");
    }
}
