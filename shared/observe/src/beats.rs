//! An observer's heartbeat: READY until the run's first frame, then
//! RUNNING with the newest tick it saw, every
//! [`IDLE_BEAT_PERIOD`] of wall time; DONE after the run, FAILED on an
//! error. Each beat carries the observer's lost samples.

use std::time::Instant;

use rig_msgs::process_state;
use rig_node::ipc::{IpcError, IpcNode};
use rig_node::process::Heartbeats;
use rig_node::session::IDLE_BEAT_PERIOD;

/// The heartbeat of an observer and when it last beat.
pub struct ObserverBeats {
    heartbeats: Heartbeats,
    last: Option<Instant>,
    /// Whether a RUNNING beat wakes the readers blocked on heartbeats.
    wake: bool,
}

impl ObserverBeats {
    pub fn open(node: &IpcNode, role: u8) -> Result<Self, IpcError> {
        Ok(ObserverBeats {
            heartbeats: Heartbeats::open(node, role)?,
            last: None,
            wake: false,
        })
    }

    /// RUNNING beats wake the readers blocked on heartbeats: the logger's,
    /// on which a lockstep plant waits when it runs too far ahead.
    #[must_use]
    pub fn waking(mut self) -> Self {
        self.wake = true;
        self
    }

    /// Beats now: READY before the run's first frame (`newest` None), then
    /// RUNNING at the newest tick and its time.
    pub fn beat(&mut self, newest: Option<(u64, f64)>, lost: u64) -> Result<(), IpcError> {
        self.last = Some(Instant::now());
        match newest {
            None => self.heartbeats.beat(0, 0.0, process_state::READY, lost, 0),
            Some((tick, time_s)) if self.wake => {
                self.heartbeats
                    .beat_and_notify(tick, time_s, process_state::RUNNING, lost, 0)
            }
            Some((tick, time_s)) => {
                self.heartbeats
                    .beat(tick, time_s, process_state::RUNNING, lost, 0)
            }
        }
    }

    /// Beats if [`IDLE_BEAT_PERIOD`] has passed since the last beat (or
    /// none was sent yet); returns whether it did.
    pub fn beat_when_due(
        &mut self,
        newest: Option<(u64, f64)>,
        lost: u64,
    ) -> Result<bool, IpcError> {
        let due = self.last.is_none_or(|t| t.elapsed() >= IDLE_BEAT_PERIOD);
        if due {
            self.beat(newest, lost)?;
        }
        Ok(due)
    }

    /// The last beat: DONE at the newest tick if the observer's run ended
    /// well, else FAILED, best effort (the error being reported matters
    /// more than a failure to say so).
    pub fn end(&mut self, ok: bool, newest: Option<(u64, f64)>, lost: u64) -> Result<(), IpcError> {
        let (tick, time_s) = newest.unwrap_or((0, 0.0));
        if ok {
            self.heartbeats
                .beat(tick, time_s, process_state::DONE, lost, 0)
        } else {
            let _ = self
                .heartbeats
                .beat(tick, time_s, process_state::FAILED, lost, 0);
            Ok(())
        }
    }
}
