//! When each process last beat, as the watchdog saw it.

use core::time::Duration;
use std::time::Instant;

use rig_msgs::{Heartbeat, process_state, role};

/// The age of each role's last heartbeat, indexed by [`role`] code. `None`
/// means "not monitored": never seen, already DONE, the watchdog itself, or
/// the logger.
pub type HeartbeatAges = [Option<Duration>; role::COUNT];

/// Whether a silent `role` trips the watchdog. Not the logger: it is not
/// critical (a dead or stopped logger costs a recording gap, never the
/// test), and its liveness is the supervisor's business, which restarts it.
/// Not the watchdog itself.
pub fn monitored(role: u8) -> bool {
    !matches!(role, role::WATCHDOG | role::LOGGER)
}

/// When each role last beat, as seen here (wall clock of receipt).
#[derive(Debug, Clone, Default)]
pub struct HeartbeatTracker {
    last_seen: [Option<Instant>; role::COUNT],
    /// The tick owner (plant or I/O) whose newest beat says HELD: the
    /// supervisor holds the lockstep ticks (a swap).
    held_owner: Option<u8>,
}

impl HeartbeatTracker {
    /// Records a beat received at `now`. A DONE beat ends the monitoring of
    /// that role; the watchdog's own beats, the logger's and unknown roles
    /// are ignored.
    pub fn record(&mut self, beat: &Heartbeat, now: Instant) {
        let code = usize::from(beat.role);
        if !monitored(beat.role) || code >= role::COUNT {
            return;
        }
        self.last_seen[code] = if beat.state == process_state::DONE {
            None
        } else {
            Some(now)
        };
        if matches!(beat.role, role::PLANT | role::IO) {
            self.held_owner = (beat.state == process_state::HELD).then_some(beat.role);
        }
    }

    /// Whether the tick owner is held by the supervisor, by its newest beat,
    /// and that beat is at most `limit` old at `now`: a silence of the
    /// frames is then the hold's, not a stopped owner's. A held owner that
    /// stops beating is silent again once its beat is older than `limit`.
    pub fn tick_owner_held(&self, now: Instant, limit: Duration) -> bool {
        self.held_owner.is_some_and(|r| {
            self.last_seen[usize::from(r)]
                .is_some_and(|t| now.saturating_duration_since(t) <= limit)
        })
    }

    /// The run starts at `now`: every monitored role's age counts from here
    /// at the latest. Idle processes beat every 10 ms, but the switch into
    /// the run can cost a loaded machine more than the realtime limit, and a
    /// beat from before the run says nothing about the run.
    pub fn start_run(&mut self, now: Instant) {
        for seen in self.last_seen.iter_mut().flatten() {
            *seen = (*seen).max(now);
        }
    }

    pub fn ages(&self, now: Instant) -> HeartbeatAges {
        self.last_seen
            .map(|seen| seen.map(|t| now.saturating_duration_since(t)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heartbeat_ages_count_from_the_start_of_the_run_at_the_latest() {
        let t0 = Instant::now();
        let mut tracker = HeartbeatTracker::default();
        tracker.record(
            &Heartbeat {
                role: role::EMULATOR,
                state: process_state::READY,
                ..Heartbeat::default()
            },
            t0,
        );
        let later = t0 + Duration::from_millis(300);
        let age = |t: &HeartbeatTracker| t.ages(later)[usize::from(role::EMULATOR)];
        assert_eq!(age(&tracker), Some(Duration::from_millis(300)));
        tracker.start_run(t0 + Duration::from_millis(250));
        assert_eq!(age(&tracker), Some(Duration::from_millis(50)));
        // Roles never seen stay unmonitored.
        assert_eq!(tracker.ages(later)[usize::from(role::BRAKE)], None);
    }

    #[test]
    fn a_tick_owner_beating_held_is_held_while_its_beat_is_fresh_and_until_it_beats_otherwise() {
        let t0 = Instant::now();
        let limit = Duration::from_secs(3);
        let mut tracker = HeartbeatTracker::default();
        let beat = |role, state| Heartbeat {
            role,
            state,
            ..Heartbeat::default()
        };
        assert!(!tracker.tick_owner_held(t0, limit));
        tracker.record(&beat(role::PLANT, process_state::HELD), t0);
        assert!(tracker.tick_owner_held(t0 + limit, limit));
        assert!(
            !tracker.tick_owner_held(t0 + limit + Duration::from_millis(1), limit),
            "a held owner that stopped beating is silent"
        );
        // Another role's beats say nothing about the owner.
        tracker.record(&beat(role::BRAKE, process_state::RUNNING), t0);
        assert!(tracker.tick_owner_held(t0, limit));
        tracker.record(&beat(role::PLANT, process_state::RUNNING), t0);
        assert!(!tracker.tick_owner_held(t0, limit), "released");
        tracker.record(&beat(role::IO, process_state::HELD), t0);
        assert!(
            tracker.tick_owner_held(t0, limit),
            "the I/O owns the tick on the rig"
        );
    }

    #[test]
    fn a_done_heartbeat_ends_monitoring_of_that_role_and_the_logger_is_never_monitored() {
        let mut tracker = HeartbeatTracker::default();
        let t0 = Instant::now();
        let beat = |role, state| Heartbeat {
            role,
            state,
            ..Heartbeat::default()
        };
        tracker.record(&beat(role::BRAKE, process_state::RUNNING), t0);
        tracker.record(&beat(role::WATCHDOG, process_state::RUNNING), t0);
        tracker.record(&beat(200, process_state::RUNNING), t0);
        tracker.record(&beat(role::LOGGER, process_state::RUNNING), t0);
        let later = t0 + Duration::from_millis(30);
        let ages = tracker.ages(later);
        assert_eq!(
            ages[usize::from(role::BRAKE)],
            Some(Duration::from_millis(30))
        );
        assert_eq!(ages[usize::from(role::WATCHDOG)], None);
        assert_eq!(ages.iter().flatten().count(), 1);
        tracker.record(&beat(role::BRAKE, process_state::DONE), later);
        assert_eq!(tracker.ages(later).iter().flatten().count(), 0);
    }
}
