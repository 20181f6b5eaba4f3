//! How often a process that died may start again, and after how long.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::set::RestartPolicy;

/// Whether a process that died may start again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RestartDecision {
    /// Yes, after this backoff.
    After(Duration),
    /// No: it already restarted this often within the window.
    Refused { restarts_in_window: usize },
}

/// A process's recent restarts: at most `max_restarts` within `window_s`,
/// the first after `backoff_initial_ms`, each further one within the window
/// after twice the previous backoff, up to `backoff_max_ms`.
#[derive(Debug, Clone, Default)]
pub struct RestartWindow {
    times: VecDeque<Instant>,
}

impl RestartWindow {
    /// Decides on a restart for a death at `now`, counting it if allowed.
    pub fn decide(&mut self, now: Instant, policy: &RestartPolicy) -> RestartDecision {
        let window = Duration::try_from_secs_f64(policy.window_s).unwrap_or(Duration::MAX);
        while self
            .times
            .front()
            .is_some_and(|t| now.duration_since(*t) > window)
        {
            self.times.pop_front();
        }
        let recent = self.times.len();
        if u32::try_from(recent).map_or(true, |n| n >= policy.max_restarts) {
            return RestartDecision::Refused {
                restarts_in_window: recent,
            };
        }
        let doublings = recent.min(16) as u32;
        let backoff_ms = policy
            .backoff_initial_ms
            .saturating_mul(1u64 << doublings)
            .min(policy.backoff_max_ms);
        self.times.push_back(now);
        RestartDecision::After(Duration::from_millis(backoff_ms))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const POLICY: RestartPolicy = RestartPolicy {
        max_restarts: 3,
        window_s: 60.0,
        backoff_initial_ms: 20,
        backoff_max_ms: 50,
    };

    fn after_ms(ms: u64) -> RestartDecision {
        RestartDecision::After(Duration::from_millis(ms))
    }

    #[test]
    fn each_restart_within_the_window_waits_twice_as_long_up_to_the_cap() {
        let start = Instant::now();
        let mut window = RestartWindow::default();
        let at = |s: u64| start + Duration::from_secs(s);
        assert_eq!(window.decide(at(0), &POLICY), after_ms(20));
        assert_eq!(window.decide(at(1), &POLICY), after_ms(40));
        assert_eq!(window.decide(at(2), &POLICY), after_ms(50), "capped");
    }

    #[test]
    fn a_death_past_the_restart_limit_within_the_window_is_not_restarted() {
        let start = Instant::now();
        let mut window = RestartWindow::default();
        for s in 0..3 {
            assert!(matches!(
                window.decide(start + Duration::from_secs(s), &POLICY),
                RestartDecision::After(_)
            ));
        }
        assert_eq!(
            window.decide(start + Duration::from_secs(3), &POLICY),
            RestartDecision::Refused {
                restarts_in_window: 3
            }
        );
        // A refusal is not a restart: the count stays.
        assert_eq!(
            window.decide(start + Duration::from_secs(4), &POLICY),
            RestartDecision::Refused {
                restarts_in_window: 3
            }
        );
    }

    #[test]
    fn restarts_older_than_the_window_no_longer_count_nor_lengthen_the_backoff() {
        let start = Instant::now();
        let mut window = RestartWindow::default();
        for s in 0..3 {
            window.decide(start + Duration::from_secs(s), &POLICY);
        }
        // 61 s after the first: that one has left the window, the others not.
        assert_eq!(
            window.decide(start + Duration::from_secs(61), &POLICY),
            after_ms(50)
        );
        // Long after all of them: a fresh start.
        let mut window = RestartWindow::default();
        window.decide(start, &POLICY);
        window.decide(start + Duration::from_secs(1), &POLICY);
        assert_eq!(
            window.decide(start + Duration::from_secs(200), &POLICY),
            after_ms(20)
        );
    }

    #[test]
    fn a_policy_without_restarts_refuses_the_first() {
        let mut window = RestartWindow::default();
        let none = RestartPolicy {
            max_restarts: 0,
            ..POLICY
        };
        assert_eq!(
            window.decide(Instant::now(), &none),
            RestartDecision::Refused {
                restarts_in_window: 0
            }
        );
    }
}
