//! A lockstep swap's hold of the ticks, so that it switches at the tick
//! asked for however slow the machine, and the run stays bit-reproducible
//! (the owner's side: `rig_tick`'s `hold.rs`; the protocol:
//! `services/README.md`, "Brake slots and hot swap").
//!
//! 1. At the request the owner is asked to HOLD before the join tick, the
//!    switch tick less [`JOIN_LEAD_TICKS`] (no switch tick: at once). The
//!    candidate is started only once the owner beats HELD there, so its
//!    first frame is that tick whatever its start costs in wall time.
//! 2. Once the candidate is READY: SHADOW from the tick after (its first
//!    command, `rig_brake`'s join), and HOLD before the switch tick, which
//!    is at least [`SHADOW_TICKS`] compared ticks on.
//! 3. Held there, every shadow command is in: the gate is judged on them,
//!    and a switch is published for that very tick before RELEASE. A gate
//!    not passed yet moves the judgement [`SHADOW_TICKS`] on.
//!
//! The supervisor renews the hold in force every [`HOLD_RENEW`]; the owner
//! lets one lapse that is not renewed for its tick timeout. Whatever ends
//! the swap (the ready timeout, the candidate's death, a refusal, the
//! switch) sends RELEASE.

use std::time::{Duration, Instant};

use super::{SHADOW_TICKS, SWITCH_LEAD_TICKS};

/// How far ahead of the switch tick the candidate's first frame is: its
/// [`SHADOW_TICKS`] and the [`SWITCH_LEAD_TICKS`] a realtime switch has
/// too, which here is the margin for a hold that reaches the owner late.
pub const JOIN_LEAD_TICKS: u64 = SHADOW_TICKS + SWITCH_LEAD_TICKS;
/// How often the hold in force is sent again: well inside the owner's tick
/// timeout (5 s), after which an unrenewed hold lapses.
pub const HOLD_RENEW: Duration = Duration::from_secs(1);

/// What the supervisor asks the lockstep tick owner for
/// (`rig_msgs::run_command`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldRequest {
    /// Publish no frame of this tick or later.
    Hold {
        before_tick: u64,
    },
    /// Wait for this slot's brake command too, from this tick on.
    Shadow {
        slot: u8,
        from_tick: u64,
    },
    Release,
}

/// A lockstep swap's hold, as the supervisor keeps it.
#[derive(Debug, Clone)]
pub struct LockstepHold {
    /// The tick the owner is asked to hold before while the candidate
    /// starts.
    join_tick: u64,
    /// A HELD beat before this tick is an earlier hold's.
    earliest: u64,
    /// The latest tick asked to hold before.
    latest_asked: u64,
    requested_switch_tick: Option<u64>,
    /// Where the owner held for the start: the candidate's first frame.
    held_at: Option<u64>,
    /// The tick boundary the switch is judged at, once `held_at` is known.
    switch_tick: u64,
    shadow_asked: bool,
    /// The hold in force, for renewals (None: none).
    holding: Option<u64>,
    sent_at: Instant,
}

impl LockstepHold {
    /// A swap asked for at `requested_at_tick` (the newest tick seen) to
    /// switch at `requested_switch_tick` (None: as soon as it can), after
    /// earlier swaps whose holds went up to `earlier_holds` ([`Self::reach`];
    /// 0: none), at `now`; returns the first request (the join hold).
    ///
    /// That hold is for a later tick than any the owner was held at before,
    /// so a HELD beat is told from an earlier hold's by its tick alone (the
    /// owner may not have taken the earlier RELEASE yet, or its last HELD
    /// beat may still be the newest the supervisor has).
    pub fn new(
        requested_at_tick: u64,
        earlier_holds: u64,
        requested_switch_tick: Option<u64>,
        now: Instant,
    ) -> (LockstepHold, HoldRequest) {
        let asked = requested_switch_tick.map_or(0, |t| t.saturating_sub(JOIN_LEAD_TICKS));
        // No earlier than the tick after the newest seen: at once, if the
        // tick asked for has passed.
        let join_tick = asked.max(requested_at_tick + 1).max(earlier_holds + 1);
        let mut hold = LockstepHold {
            join_tick,
            earliest: join_tick,
            latest_asked: join_tick,
            requested_switch_tick,
            held_at: None,
            switch_tick: 0,
            shadow_asked: false,
            holding: None,
            sent_at: now,
        };
        let request = hold.hold(join_tick, now);
        (hold, request)
    }

    fn hold(&mut self, before_tick: u64, now: Instant) -> HoldRequest {
        self.holding = Some(before_tick);
        self.latest_asked = self.latest_asked.max(before_tick);
        self.sent_at = now;
        HoldRequest::Hold { before_tick }
    }

    /// The latest tick this swap's holds may have held the owner before:
    /// the next swap holds later than that.
    pub fn reach(&self) -> u64 {
        self.latest_asked.max(self.held_at.unwrap_or(0))
    }

    /// The tick asked to hold before for the start.
    pub fn join_tick(&self) -> u64 {
        self.join_tick
    }

    /// Where the owner held for the start (the candidate's first frame).
    pub fn held_at(&self) -> Option<u64> {
        self.held_at
    }

    /// The switch tick, once the owner held for the start.
    pub fn switch_tick(&self) -> Option<u64> {
        self.held_at.map(|_| self.switch_tick)
    }

    /// While the candidate is to start: whether the owner holding before
    /// `held_before` (its HELD beat) is this swap's hold, the candidate's
    /// first frame. The hold reached the owner after the join tick if it
    /// holds later: the switch is then as late as the shadow needs.
    pub fn joined(&mut self, held_before: Option<u64>) -> bool {
        let Some(at) = held_before.filter(|&t| t >= self.earliest) else {
            return false;
        };
        self.held_at = Some(at);
        // The candidate's first command is at `at + 1` (it joins at the
        // second frame: `rig_brake`).
        self.switch_tick = self
            .requested_switch_tick
            .unwrap_or(0)
            .max(at + 1 + SHADOW_TICKS);
        true
    }

    /// The candidate in `slot` is READY: SHADOW from its first command,
    /// then the hold moves on to the switch tick. Once.
    pub fn candidate_ready(&mut self, slot: u8, now: Instant) -> Vec<HoldRequest> {
        let Some(at) = self.held_at.filter(|_| !self.shadow_asked) else {
            return Vec::new();
        };
        self.shadow_asked = true;
        vec![
            HoldRequest::Shadow {
                slot,
                from_tick: at + 1,
            },
            self.hold(self.switch_tick, now),
        ]
    }

    /// Whether the owner holds before the switch tick, the shadow's
    /// commands all in: the time to judge the gate.
    pub fn at_switch(&self, held_before: Option<u64>) -> bool {
        self.shadow_asked && held_before.is_some_and(|t| t == self.switch_tick)
    }

    /// The gate is not passed yet: judged again [`SHADOW_TICKS`] on.
    pub fn judge_later(&mut self, now: Instant) -> HoldRequest {
        self.switch_tick += SHADOW_TICKS;
        self.hold(self.switch_tick, now)
    }

    /// The swap needs the ticks no more; None if nothing was asked of the
    /// owner.
    pub fn release(&mut self) -> Option<HoldRequest> {
        let asked = self.holding.take().is_some() || self.shadow_asked;
        self.shadow_asked = false;
        asked.then_some(HoldRequest::Release)
    }

    /// The hold in force again, if it is due for renewal at `now`.
    pub fn renewal(&mut self, now: Instant) -> Option<HoldRequest> {
        let before_tick = self.holding?;
        (now.saturating_duration_since(self.sent_at) >= HOLD_RENEW)
            .then(|| self.hold(before_tick, now))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_swap_at_tick_n_holds_the_owner_before_n_less_the_join_lead_and_switches_at_n() {
        let now = Instant::now();
        let (mut hold, first) = LockstepHold::new(40, 0, Some(1800), now);
        assert_eq!(
            first,
            HoldRequest::Hold {
                before_tick: 1800 - JOIN_LEAD_TICKS
            }
        );
        assert!(!hold.joined(None), "not there yet");
        assert!(!hold.joined(Some(30)), "an earlier hold's beat");
        assert!(hold.joined(Some(1650)));
        assert_eq!(hold.held_at(), Some(1650));
        assert_eq!(hold.switch_tick(), Some(1800));
        assert_eq!(
            hold.candidate_ready(1, now),
            vec![
                HoldRequest::Shadow {
                    slot: 1,
                    from_tick: 1651
                },
                HoldRequest::Hold { before_tick: 1800 }
            ]
        );
        assert_eq!(hold.candidate_ready(1, now), vec![], "once");
        assert!(!hold.at_switch(Some(1650)), "still held for the start");
        assert!(hold.at_switch(Some(1800)));
        assert_eq!(hold.release(), Some(HoldRequest::Release));
        assert_eq!(hold.release(), None, "once");
        assert_eq!(hold.renewal(now + HOLD_RENEW), None, "nothing in force");
    }

    #[test]
    fn a_hold_that_reached_the_owner_late_switches_at_n_if_the_shadow_still_fits_else_once_it_has()
    {
        let now = Instant::now();
        let (mut hold, _) = LockstepHold::new(40, 0, Some(1800), now);
        assert!(hold.joined(Some(1699)));
        assert_eq!(
            hold.switch_tick(),
            Some(1800),
            "1700..1799: the shadow fits"
        );
        let (mut hold, _) = LockstepHold::new(40, 0, Some(1800), now);
        assert!(hold.joined(Some(1750)));
        assert_eq!(hold.switch_tick(), Some(1751 + SHADOW_TICKS));
    }

    #[test]
    fn a_swap_without_a_switch_tick_holds_at_once_and_switches_after_the_shadow() {
        let now = Instant::now();
        let (mut hold, first) = LockstepHold::new(600, 0, None, now);
        assert_eq!(
            first,
            HoldRequest::Hold { before_tick: 601 },
            "the tick after the newest: at once"
        );
        assert!(
            !hold.joined(Some(600)),
            "the beat of a hold before the request"
        );
        assert!(hold.joined(Some(612)));
        assert_eq!(hold.switch_tick(), Some(613 + SHADOW_TICKS));
        // A switch tick already passed at the request: the same.
        let (mut hold, _) = LockstepHold::new(600, 0, Some(500), now);
        assert!(hold.joined(Some(601)));
        assert_eq!(hold.switch_tick(), Some(602 + SHADOW_TICKS));
    }

    #[test]
    fn a_gate_not_passed_yet_is_judged_again_a_shadow_later_and_the_hold_in_force_is_renewed() {
        let now = Instant::now();
        let (mut hold, _) = LockstepHold::new(40, 0, Some(1800), now);
        assert_eq!(hold.renewal(now), None, "just sent");
        assert_eq!(
            hold.renewal(now + HOLD_RENEW),
            Some(HoldRequest::Hold { before_tick: 1650 })
        );
        hold.joined(Some(1650));
        hold.candidate_ready(1, now);
        assert_eq!(
            hold.judge_later(now),
            HoldRequest::Hold {
                before_tick: 1800 + SHADOW_TICKS
            }
        );
        assert!(!hold.at_switch(Some(1800)));
        assert!(hold.at_switch(Some(1800 + SHADOW_TICKS)));
        assert_eq!(
            hold.renewal(now + HOLD_RENEW),
            Some(HoldRequest::Hold {
                before_tick: 1800 + SHADOW_TICKS
            })
        );
    }

    #[test]
    fn a_swap_after_another_holds_past_the_earlier_holds_so_a_stale_held_beat_is_no_join() {
        let now = Instant::now();
        // The earlier swap held the owner before 1800, and failed there.
        let (mut earlier, _) = LockstepHold::new(40, 0, Some(1800), now);
        earlier.joined(Some(1650));
        earlier.candidate_ready(1, now);
        assert_eq!(earlier.reach(), 1800);
        // Asked for at once while the newest state is still tick 1799 and
        // the owner's newest beat still says HELD before 1800.
        let (mut hold, first) = LockstepHold::new(1799, earlier.reach(), None, now);
        assert_eq!(first, HoldRequest::Hold { before_tick: 1801 });
        assert!(!hold.joined(Some(1800)), "the earlier hold's beat");
        assert!(hold.joined(Some(1801)));
        assert_eq!(hold.switch_tick(), Some(1802 + SHADOW_TICKS));
    }
}
