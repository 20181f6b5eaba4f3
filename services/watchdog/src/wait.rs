//! Lockstep: the wait for a tick's inputs, and which inputs it has given
//! up on.

use core::time::Duration;
use std::time::Instant;

use rig_msgs::process_state;
use rig_node::ipc::IpcError;
use rig_node::process::{Heartbeats, StopFlag};

use crate::ports::{DUE, INPUTS, Input, Ports};

/// Lockstep: how long (wall) the watchdog waits for a tick's actuator
/// command, emulator state and brake command after its frame. Lockstep is
/// offline, and a loaded 2-vCPU machine can stall a process for hundreds of
/// milliseconds, so this is generous: it only delays finding a dead peer.
pub const LOCKSTEP_WAIT_TIMEOUT: Duration = Duration::from_secs(1);
/// Lockstep: how long the active slot may be late while the standby slot
/// has the tick's command, before the standby takes over.
pub const LOCKSTEP_FALLBACK_WAIT: Duration = Duration::from_millis(200);
/// The longest single wait in a run, so that a stop signal is seen soon;
/// also how often a watchdog waiting in a run beats its last tick. Not the
/// idle beat period (`rig_node::session::IDLE_BEAT_PERIOD`, 10 ms): it
/// paces a wait, and a run's waiting beat needs only to be well inside the
/// supervisor's hang limit.
pub(crate) const STOP_CHECK_PERIOD: Duration = Duration::from_millis(50);

/// A wait that a signal interrupted is a wake-up like any other; the caller
/// checks the stop flag next. `IpcError` only carries iceoryx2's message, so
/// the interruption is recognised by its name.
pub(crate) fn wait_result(
    result: Result<bool, IpcError>,
    stop: &StopFlag,
) -> Result<bool, IpcError> {
    match result {
        Ok(woke) => Ok(woke),
        Err(_) if stop.raised() => Ok(false),
        Err(IpcError::Port { detail, .. }) if detail.contains("InterruptSignal") => Ok(false),
        Err(e) => Err(e),
    }
}

/// What a waiting watchdog beats: its last tick handled and its counts.
pub(crate) struct WaitingBeat {
    pub(crate) tick: u64,
    pub(crate) rate_hz: f64,
    pub(crate) lost_frames: u64,
    pub(crate) deadline_misses: u64,
}

/// The inputs a run's lockstep ticks have stopped waiting for: one that
/// timed out is not waited for again until it is back, so a dead process
/// costs one timeout, not one per tick.
#[derive(Debug, Default)]
pub(crate) struct LockstepWait {
    given_up: [bool; INPUTS.len()],
}

impl LockstepWait {
    /// Whether the wait for the active slot's command is over (the
    /// arbiter's lockstep deadline).
    pub(crate) fn brake_given_up(&self) -> bool {
        self.given_up[Input::Brake.index()]
    }

    /// The standby took over: its commands are the brake's from now on,
    /// and they are in.
    pub(crate) fn fell_back(&mut self) {
        self.given_up[Input::Brake.index()] = false;
    }

    /// Waits (event-driven) until tick `tick`'s actuator command, emulator
    /// state and brake command (and the standby's, if there is one) are in,
    /// or [`LOCKSTEP_WAIT_TIMEOUT`] has passed, beating `waiting` every
    /// [`STOP_CHECK_PERIOD`] meanwhile (so the supervisor sees it waiting,
    /// not hung). Returns false if a stop was requested meanwhile.
    pub(crate) fn await_tick(
        &mut self,
        ports: &mut Ports,
        tick: u64,
        stop: &StopFlag,
        beats: &mut Heartbeats,
        waiting: WaitingBeat,
    ) -> Result<bool, IpcError> {
        let started = Instant::now();
        let mut last_beat = started;
        loop {
            ports.drain()?;
            ports.arbiter.at_tick(tick);
            let deadline = started + deadline_after(ports, tick);
            let Some(missing) = self.missing(ports, tick) else {
                return Ok(true);
            };
            if stop.raised() {
                return Ok(false);
            }
            let now = Instant::now();
            if now >= deadline {
                self.give_up(ports, tick);
                return Ok(true);
            }
            if now.saturating_duration_since(last_beat) >= STOP_CHECK_PERIOD {
                last_beat = now;
                waiting.beat(beats)?;
            }
            let timeout = (deadline - now).min(STOP_CHECK_PERIOD);
            wait_result(ports.wait(missing, timeout), stop)?;
        }
    }

    /// The first input still waited for: not in, and not given up (an
    /// input that is in again is waited for again).
    fn missing(&mut self, ports: &Ports, tick: u64) -> Option<Input> {
        for input in INPUTS {
            if ports.has(input, tick) {
                self.given_up[input.index()] = false;
            }
        }
        INPUTS
            .into_iter()
            .find(|&i| !self.given_up[i.index()] && !ports.has(i, tick))
    }

    /// The wait is over: what is not in is not waited for again.
    fn give_up(&mut self, ports: &Ports, tick: u64) {
        for input in INPUTS {
            if !ports.has(input, tick) {
                self.given_up[input.index()] = true;
                tracing::warn!(tick, input = ?input, "input not in within the lockstep timeout");
            }
        }
    }
}

/// How long a tick's wait lasts: with the standby's command in hand and
/// only the active slot's missing, the active slot gets only the fallback
/// wait.
fn deadline_after(ports: &Ports, tick: u64) -> Duration {
    let only_brake_missing = DUE.iter().all(|&i| i == Input::Brake || ports.has(i, tick));
    if only_brake_missing && ports.arbiter.standby_has(&ports.newest.brake, tick) {
        LOCKSTEP_FALLBACK_WAIT
    } else {
        LOCKSTEP_WAIT_TIMEOUT
    }
}

impl WaitingBeat {
    fn beat(&self, beats: &mut Heartbeats) -> Result<(), IpcError> {
        let time_s = self.tick as f64 / self.rate_hz;
        let state = process_state::RUNNING;
        beats.beat(
            self.tick,
            time_s,
            state,
            self.lost_frames,
            self.deadline_misses,
        )
    }
}
