//! Lockstep holds: the supervisor's HOLD, SHADOW and RELEASE
//! (`rig_msgs::run_command`), with which a swap switches at the tick asked
//! for however slow the machine, and the run stays bit-reproducible.
//!
//! - **HOLD(t)**: frame `t` (at least tick 1; `t` already passed: the next
//!   frame) is not published until a HOLD of a later tick or RELEASE. The
//!   owner beats HELD with its last completed tick meanwhile, every
//!   [`IDLE_BEAT_PERIOD`], so the supervisor learns where it holds and the
//!   watchdog excuses the silence. The supervisor renews the hold by sending
//!   it again; one not renewed for [`SAFETY_TIMEOUT`] lapses (a supervisor
//!   that stopped talking never holds the run for good). STOP, SAFE_STOP and
//!   a stop signal end a hold: a STOP ends the run there (`tick.rs`), the
//!   others take their course in the tick.
//! - **SHADOW(slot, t)**: from tick `t` on, the owner also waits for that
//!   slot's brake command of each tick, at most [`SAFETY_TIMEOUT`] (past it,
//!   not again until the next SHADOW), so a swap's candidate in shadow sees
//!   every frame as the active controller does.
//! - **RELEASE** ends both.
//!
//! A realtime owner takes none of them: realtime is never held.
//!
//! [`Holds`] is the pure state; [`await_release`] and [`await_shadow`]
//! carry it out on the IPC inputs.

use core::time::Duration;
use std::time::Instant;

use rig_msgs::{RunControl, process_state, run_command, slot};
use rig_node::ipc::{IpcError, LOCKSTEP_SPIN};
use rig_node::process::{Heartbeats, StopFlag};
use rig_node::session::IDLE_BEAT_PERIOD;

use crate::SAFETY_TIMEOUT;
use crate::inputs::Inputs;
use crate::pacing::WaitBeat;
use crate::run_control::Ending;

/// The longest single wait while held, so that run control and signals are
/// seen soon.
const POLL: Duration = Duration::from_millis(2);
/// Between two looks for a late shadow command, once the yielding spin
/// ([`LOCKSTEP_SPIN`]) is over: a candidate starved on a loaded machine
/// costs the owner no CPU.
const SHADOW_POLL: Duration = Duration::from_micros(200);

/// The supervisor's hold and shadow, as the owner has them.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Holds {
    /// No frame of this tick or later goes out.
    before: Option<u64>,
    /// When the newest HOLD came in: the hold lapses [`SAFETY_TIMEOUT`]
    /// after it (or after the hold began, if later).
    renewed: Option<Instant>,
    shadow: Option<Shadow>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Shadow {
    slot: u8,
    from_tick: u64,
    /// A command of it missed [`SAFETY_TIMEOUT`]: not waited for again.
    lost: bool,
}

/// The next step of a hold before a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum HoldStep {
    /// Not held (or no longer): publish the frame.
    Go,
    Wait,
    /// Not renewed for [`SAFETY_TIMEOUT`]: given up, the frame goes out.
    Lapsed,
}

/// The next step of waiting for the shadow's command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ShadowStep {
    Go,
    Poll,
    /// [`SAFETY_TIMEOUT`] is over: the tick goes on, and the shadow is not
    /// waited for again.
    GiveUp,
}

impl Holds {
    /// Takes HOLD, SHADOW or RELEASE, received at `now`; other commands are
    /// not a hold's.
    pub(crate) fn take(&mut self, c: &RunControl, now: Instant) {
        match c.command {
            run_command::HOLD => {
                self.before = Some(c.tick);
                self.renewed = Some(now);
            }
            run_command::SHADOW if usize::from(c.slot) < slot::COUNT => {
                self.shadow = Some(Shadow {
                    slot: c.slot,
                    from_tick: c.tick,
                    lost: false,
                });
            }
            run_command::RELEASE => *self = Holds::default(),
            _ => {}
        }
    }

    /// Whether frame `tick` is held back. Never tick 0: a swap needs a
    /// running sequence, and tick 0's HELD beat could not name a completed
    /// tick.
    pub(crate) fn holds(&self, tick: u64) -> bool {
        tick >= 1 && self.before.is_some_and(|before| tick >= before)
    }

    /// At `now`, holding frame `tick` since `since`: go on, wait, or lapse.
    pub(crate) fn next(
        &mut self,
        tick: u64,
        ending: bool,
        since: Instant,
        now: Instant,
    ) -> HoldStep {
        if !self.holds(tick) || ending {
            return HoldStep::Go;
        }
        let from = self.renewed.map_or(since, |r| r.max(since));
        if now.saturating_duration_since(from) >= SAFETY_TIMEOUT {
            self.before = None;
            self.renewed = None;
            return HoldStep::Lapsed;
        }
        HoldStep::Wait
    }

    /// The slot whose brake command tick `tick` waits for, if any.
    pub(crate) fn shadow_due(&self, tick: u64) -> Option<u8> {
        self.shadow
            .filter(|s| !s.lost && tick >= s.from_tick)
            .map(|s| s.slot)
    }

    /// Whether the shadow's command is `in` by `deadline`, at `now`.
    pub(crate) fn shadow_step(
        &mut self,
        is_in: bool,
        now: Instant,
        deadline: Instant,
    ) -> ShadowStep {
        if is_in || self.shadow.is_none_or(|s| s.lost) {
            ShadowStep::Go
        } else if now >= deadline {
            if let Some(s) = self.shadow.as_mut() {
                s.lost = true;
            }
            ShadowStep::GiveUp
        } else {
            ShadowStep::Poll
        }
    }
}

/// Lockstep, before frame `tick`: waits while the supervisor holds it,
/// beating HELD (`misses`: the deadline misses so far); see [`Holds`].
pub(crate) fn await_release(
    tick: u64,
    period_s: f64,
    misses: u64,
    inputs: &mut Inputs,
    heartbeats: &mut Heartbeats,
    stop: &StopFlag,
) -> Result<(), IpcError> {
    // Run control alone: the tick's other inputs come after its frame.
    inputs.drain_control()?;
    if !inputs.requests.hold.holds(tick) {
        return Ok(());
    }
    let since = Instant::now();
    let last = tick - 1;
    let time_s = last as f64 * period_s;
    heartbeats.beat(last, time_s, process_state::HELD, 0, misses)?;
    let mut beat_at = since;
    tracing::info!(tick, "held for the supervisor");
    loop {
        let ending = inputs.requests.ending(stop.raised()) != Ending::No;
        let now = Instant::now();
        match inputs.requests.hold.next(tick, ending, since, now) {
            HoldStep::Go => break,
            HoldStep::Lapsed => {
                tracing::warn!(
                    tick,
                    timeout_s = SAFETY_TIMEOUT.as_secs_f64(),
                    "the supervisor's hold was not renewed: going on"
                );
                break;
            }
            HoldStep::Wait => {}
        }
        if now.saturating_duration_since(beat_at) >= IDLE_BEAT_PERIOD {
            beat_at = now;
            heartbeats.beat(last, time_s, process_state::HELD, 0, misses)?;
        }
        inputs.control.wait(POLL)?;
        inputs.drain()?;
    }
    tracing::info!(tick, held_s = since.elapsed().as_secs_f64(), "hold over");
    Ok(())
}

/// Lockstep, once tick `tick`'s own inputs are in: waits for the shadow
/// slot's command of the tick, if SHADOW asks for it (see [`Holds`]).
/// Nothing notifies the owner of brake commands, so it polls: yielding for
/// [`LOCKSTEP_SPIN`], then in short sleeps.
pub(crate) fn await_shadow(
    tick: u64,
    inputs: &mut Inputs,
    stop: &StopFlag,
    beat: &mut WaitBeat<'_>,
) -> Result<(), IpcError> {
    let Some(shadow) = inputs.requests.hold.shadow_due(tick) else {
        return Ok(());
    };
    let started = Instant::now();
    let deadline = started + SAFETY_TIMEOUT;
    loop {
        if inputs.requests.ending(stop.raised()) != Ending::No {
            return Ok(());
        }
        let is_in = inputs.brake_in(shadow, tick);
        let now = Instant::now();
        match inputs.requests.hold.shadow_step(is_in, now, deadline) {
            ShadowStep::Go => return Ok(()),
            ShadowStep::GiveUp => {
                tracing::warn!(
                    tick,
                    slot = shadow,
                    "the shadow's brake command did not come: not waited for again"
                );
                return Ok(());
            }
            ShadowStep::Poll => {
                if now.saturating_duration_since(started) < LOCKSTEP_SPIN {
                    std::thread::yield_now();
                } else {
                    std::thread::sleep(SHADOW_POLL);
                }
            }
        }
        beat.due()?;
        inputs.drain()?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    fn command(command: u8, slot: u8, tick: u64) -> RunControl {
        RunControl {
            command,
            slot,
            tick,
            ..RunControl::default()
        }
    }

    #[test]
    fn a_hold_holds_back_its_tick_and_every_later_one_but_never_tick_0() {
        let mut holds = Holds::default();
        assert!(!holds.holds(5), "nothing asked");
        holds.take(&RunControl::hold(1, 0, 5), Instant::now());
        assert!(!holds.holds(4));
        assert!(holds.holds(5));
        assert!(holds.holds(900), "a hold that came late holds at once");
        holds.take(&RunControl::hold(2, 0, 0), Instant::now());
        assert!(!holds.holds(0), "tick 0 goes out");
        assert!(holds.holds(1));
    }

    #[test]
    fn a_later_hold_lets_the_ticks_on_to_it_and_release_ends_hold_and_shadow() {
        let t0 = Instant::now();
        let mut holds = Holds::default();
        holds.take(&RunControl::hold(1, 0, 100), t0);
        holds.take(&RunControl::shadow(2, 0, 1, 101), t0);
        assert_eq!(holds.next(100, false, t0, t0), HoldStep::Wait);
        holds.take(&RunControl::hold(3, 0, 250), t0);
        assert_eq!(holds.next(100, false, t0, t0), HoldStep::Go);
        assert_eq!(
            holds.shadow_due(100),
            None,
            "before the shadow's first tick"
        );
        assert_eq!(holds.shadow_due(101), Some(1));
        assert_eq!(holds.next(250, false, t0, t0), HoldStep::Wait);
        holds.take(&command(run_command::RELEASE, 0, 0), t0);
        assert_eq!(holds.next(250, false, t0, t0), HoldStep::Go);
        assert_eq!(holds.shadow_due(251), None);
        assert_eq!(holds, Holds::default());
    }

    #[test]
    fn the_run_ending_ends_a_hold_and_other_commands_leave_it_alone() {
        let t0 = Instant::now();
        let mut holds = Holds::default();
        holds.take(&RunControl::hold(1, 0, 10), t0);
        for other in [run_command::START, run_command::STOP, run_command::RESET] {
            holds.take(&command(other, 0, 99), t0);
        }
        assert_eq!(holds.next(10, false, t0, t0), HoldStep::Wait);
        assert_eq!(
            holds.next(10, true, t0, t0),
            HoldStep::Go,
            "STOP or SAFE_STOP"
        );
        // A SHADOW naming no slot is no shadow.
        holds.take(&command(run_command::SHADOW, slot::NONE, 3), t0);
        assert_eq!(holds.shadow_due(5), None);
    }

    #[test]
    fn a_hold_lapses_when_not_renewed_within_the_tick_timeout_counted_from_when_it_began() {
        let t0 = Instant::now();
        let mut holds = Holds::default();
        // Asked for long before the owner got there: the run-up does not count.
        holds.take(&RunControl::hold(1, 0, 10), t0);
        let since = t0 + 10 * SAFETY_TIMEOUT;
        assert_eq!(
            holds.next(10, false, since, since + SAFETY_TIMEOUT - MS),
            HoldStep::Wait
        );
        // Renewed: counts from the renewal.
        holds.take(&RunControl::hold(2, 0, 10), since + SAFETY_TIMEOUT - MS);
        let late = since + 2 * SAFETY_TIMEOUT - 2 * MS;
        assert_eq!(holds.next(10, false, since, late), HoldStep::Wait);
        assert_eq!(holds.next(10, false, since, late + MS), HoldStep::Lapsed);
        assert!(!holds.holds(10), "given up");
        assert_eq!(holds.next(10, false, since, late + MS), HoldStep::Go);
    }

    #[test]
    fn a_shadow_command_past_the_tick_timeout_is_given_up_until_the_next_shadow() {
        let t0 = Instant::now();
        let deadline = t0 + SAFETY_TIMEOUT;
        let mut holds = Holds::default();
        holds.take(&RunControl::shadow(1, 0, 1, 20), t0);
        assert_eq!(holds.shadow_step(false, t0, deadline), ShadowStep::Poll);
        assert_eq!(holds.shadow_step(true, t0, deadline), ShadowStep::Go);
        assert_eq!(
            holds.shadow_step(false, deadline, deadline),
            ShadowStep::GiveUp
        );
        assert_eq!(holds.shadow_due(21), None, "not waited for again");
        holds.take(&RunControl::shadow(2, 0, 1, 30), t0);
        assert_eq!(holds.shadow_due(30), Some(1), "a new SHADOW waits again");
    }
}
