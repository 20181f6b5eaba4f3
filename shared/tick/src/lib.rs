//! The tick loop of the process that owns the tick: the simulated plant
//! offline, the hardware I/O process on the rig. Both run this loop around
//! a [`RigBackend`], so the rest of the set cannot tell them apart.
//! The run protocol it drives is described once, in the book:
//! `docs/src/architecture.md`, "The run protocol".
//!
//! Per tick k: sample the rig, publish frame k, collect the tick's
//! commands, arbitrate (the brake command of the slot the watchdog names),
//! apply, and beat; `tick.rs` reads in that order. Its parts:
//!
//! | file | what |
//! |---|---|
//! | `pacing.rs` | lockstep waiting and the logger window; realtime deadlines |
//! | `safe_state.rs` | trips, the realtime [`FailSafe`], SAFE_STOP |
//! | `run_control.rs` | ready until START, STOP, SAFE_STOP |
//! | `hold.rs` | lockstep: the supervisor's HOLD, SHADOW, RELEASE (a swap) |
//! | `latency.rs` | [`LatencyMeter`], the tick-to-command timing |
//! | `inputs.rs` | the newest of each input, drained from the topics |
//! | `session.rs` | `--session-runs`: the idle between runs, PREPARE, START |
//! | `view.rs` | the run's own view (ticks, stop, safe state), sent at its end |
//!
//! Brake slots: the owner applies the slot the watchdog's newest
//! `SafetyState` names and picks none itself
//! ([`rig_arbiter::command_to_apply`]; the book's "Brake slots and hot
//! swap").

use core::time::Duration;

use rig_config::RigConfig;
use rig_config::scenario::{Scenario, ScenarioError};
use rig_msgs::{ActuatorCommand, BrakeCommand, SensorFrame};
use rig_node::ipc::IpcError;
use rig_node::session::Corner;

mod hold;
mod inputs;
mod latency;
mod pacing;
mod run_control;
mod safe_state;
mod session;
mod stretch;
mod tick;
mod view;

pub use latency::{LATENCY_LINE_MARKER, LatencyMeter, LatencySummary};
pub use safe_state::{FailSafe, SafeStateCause};
pub use tick::run;

/// How long a lockstep owner waits for a tick's commands before it treats
/// the set as broken and falls back to its safe state on its own. Longer
/// than the watchdog's own lockstep wait, so the watchdog names a dead peer
/// before the owner gives up on the watchdog.
pub const SAFETY_TIMEOUT: Duration = Duration::from_secs(5);
/// How long it waits for a lagging logger before it goes on without it.
pub const LOGGER_TIMEOUT: Duration = Duration::from_secs(2);

/// What the tick owner drives: the simulated plant or the rig's hardware.
pub trait RigBackend {
    type Error: std::error::Error + Send + Sync + 'static;
    /// Starts tick `tick` (at `time_s` of the tick clock) and returns its
    /// sensor frame, with status bits such as `DEGRADED` set.
    fn sample(&mut self, tick: u64, time_s: f64) -> Result<SensorFrame, Self::Error>;
    /// Applies the commands chosen for the tick just sampled.
    fn apply(
        &mut self,
        actuator: &ActuatorCommand,
        brake: &BrakeCommand,
    ) -> Result<(), Self::Error>;
    /// Holds the actuator (velocity reference to zero, within the drive's
    /// limits), releases the brake and raises the e-stop output.
    fn enter_safe_state(&mut self) -> Result<(), Self::Error>;
    /// Leaves the safe state after the watchdog cleared its trip.
    fn leave_safe_state(&mut self) -> Result<(), Self::Error>;
    fn in_safe_state(&self) -> bool;
    /// A session's run begins (before its tick 0): the rig takes what the
    /// run's scenario sets at a start (the simulated plant: speeds, road,
    /// counters) and keeps the rest; with [`Corner::Reset`] (only asked of
    /// a rig that [`resets_corner`](Self::resets_corner)) it starts from
    /// the scenario's initial state instead. Outside a session it is never
    /// called.
    fn start_run(
        &mut self,
        _config: &RigConfig,
        _scenario: &Scenario,
        _corner: Corner,
    ) -> Result<(), Self::Error> {
        Ok(())
    }
    /// Whether the rig can put its corner back to a scenario's initial
    /// state for a session's `corner = "reset"` run: a simulated plant can,
    /// a physical corner cannot (the owner refuses such a run at PREPARE).
    fn resets_corner(&self) -> bool {
        false
    }
    /// A session's run is over (after its run-complete frame); idle follows.
    fn end_run(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TickOwnerError<E: std::error::Error + 'static> {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("rig backend")]
    Backend(#[source] E),
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OwnerStats {
    pub ticks: u64,
    /// Ticks advanced without an actuator command computed from their frame.
    pub deadline_misses: u64,
    /// Ticks with no usable brake command at all (brake released).
    pub brake_released: u64,
    pub safety_timeouts: u64,
    pub logger_timeouts: u64,
    pub safe_state_at: Option<u64>,
    pub safe_state_cause: Option<SafeStateCause>,
    /// Realtime: tick-to-command latency percentiles.
    pub command_latency: Option<LatencySummary>,
    /// A session's realtime idle ticks without an actuator command computed
    /// from their frame, over the whole session (apart from the runs').
    pub idle_deadline_misses: u64,
    /// The session's runs done.
    pub runs: u64,
}

/// The time of tick `tick` on the tick clock.
pub(crate) fn tick_time_s(tick: u64, rate_hz: f64) -> f64 {
    tick as f64 / rate_hz
}
