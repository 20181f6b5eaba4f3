//! The watchdog process: staleness and limit checks on every tick; the first
//! trip is latched and reported in every [`SafetyState`](rig_msgs::SafetyState) from then on.
//!
//! The checks live in [`SafetyMonitor`], a pure, allocation-free core that
//! sees one tick's messages at a time and reads no clock (heartbeat ages are
//! handed in). [`run`] is the process around it: it opens the ports, waits
//! for each frame and, in lockstep, for the tick's commands, and publishes.
//!
//! Its place in the run protocol (what it waits for, what it publishes when):
//! the book's `docs/src/architecture.md`, "The run protocol".
//!
//! # Thresholds
//!
//! All limits come from the run's [`RigConfig`](rig_config::RigConfig) (see [`Limits::new`]):
//!
//! | check | trips when | trip value |
//! |---|---|---|
//! | `NON_FINITE` | any `f64` of the frame, command, emulator state or brake command is NaN or infinite (the brake's `pressure_demand_bar` may be NaN, meaning "no demand", but not infinite) | the value |
//! | `STROKE_LIMIT` | \|x - z_sp\| > [`STROKE_MARGIN`] x `drive.stroke_limit_m`, z_sp the static equilibrium | x - z_sp, m |
//! | `ACTUATOR_VELOCITY` | \|x'\| > [`VELOCITY_MARGIN`] x `drive.velocity_limit_m_per_s` | x', m/s |
//! | `LOAD_CELL_FORCE` | \|F_LC\| > [`FORCE_MARGIN`] x `drive.force_limit_n`, or the frame has `FORCE_SATURATED` or `END_STOP` | F_LC, N |
//! | `BRAKE_PRESSURE` | p > `brake.max_pressure_bar` | p, bar |
//! | `EMULATION_DIVERGED` | \|Z* - x\| > the stroke margin, or \|Z*'\| > `drive.velocity_limit_m_per_s` | Z* - x, m, or Z*', m/s |
//! | `STALE_ACTUATOR_COMMAND` | the newest actuator command (or emulator state) is more than `max_command_age_ticks` older than the frame | age, ticks |
//! | `STALE_BRAKE_COMMAND` | the same for the active slot's brake command | age, ticks |
//! | `STALE_HEARTBEAT` | a monitored role's last beat is older than `heartbeat_timeout` (the logger is not monitored) | age, s |
//! | `STALE_SENSOR_FRAME` | between frames, on the watchdog's own clock: no frame for longer than `heartbeat_timeout` (the tick owner is silent) | silence, s |
//!
//! Staleness depends on the clock. In lockstep the tick does not advance
//! while the plant waits, so a tick's own commands must be there (age 0); the
//! process waits up to [`LOCKSTEP_WAIT_TIMEOUT`] of wall time for them, and
//! heartbeats may be [`LOCKSTEP_HEARTBEAT_TIMEOUT`] old. In realtime nothing
//! waits: commands may be [`REALTIME_COMMAND_TIMEOUT`] worth of ticks old and
//! heartbeats [`REALTIME_HEARTBEAT_TIMEOUT`].
//!
//! When several checks fail in the same tick, the first in the table wins.
//!
//! # The process
//!
//! What it waits for on frame k and what it publishes is the run
//! protocol's (above). Its own part of it:
//!
//! - In lockstep it waits on the listeners of the topics still missing, for
//!   the standby's brake command too if there is one (so a standby never
//!   falls behind and takes over bit for bit), at most
//!   [`LOCKSTEP_WAIT_TIMEOUT`]; an input that timed out is not waited for
//!   again until it is back, so a dead peer costs one timeout, not one per
//!   tick. In realtime it answers at once with the newest it has.
//! - Brake slots: it runs the one brake-slot arbiter ([`rig_arbiter::Arbiter`])
//!   on every tick and publishes its decision in the `SafetyState`
//!   (`brake_slot`, `active_slot`, `standby_slot`, `select_sequence`,
//!   `slot_event`). In lockstep the active slot's deadline is over once the
//!   wait for its command is: [`LOCKSTEP_WAIT_TIMEOUT`], or only
//!   [`LOCKSTEP_FALLBACK_WAIT`] while the standby has the tick's command.
//! - `RunControl { RESET }`: the watchdog re-arms: a fresh monitor checks the
//!   current tick; if every check passes the trip is cleared, otherwise the
//!   current failure is latched instead.
//! - Heartbeats are timed by their arrival here; a role is monitored from
//!   its first beat until it beats DONE (so a plant and an I/O process need
//!   no configuration, and a finished peer is not stale). The logger is
//!   never monitored: it is not critical, and a dead or stopped logger is
//!   the supervisor's to restart (a recording gap), never a trip.
//! - Its own clock: a wait that times out with no frame since the last one
//!   judges the silence ([`SafetyMonitor::check_silence`]), so a stopped or
//!   hung tick owner is named as the tick owner (`STALE_SENSOR_FRAME`), not
//!   as whichever peer looks stale once frames resume. A lockstep owner
//!   that the supervisor holds (a swap) beats HELD: while that beat is
//!   fresh, no frame is no silence. While it waits
//!   (between frames, and in lockstep for a tick's inputs) it beats its last
//!   tick every 50 ms, so the supervisor sees it waiting and
//!   not hung.
//! - The run-complete frame gets no state.

mod checks;
mod heartbeat;
mod monitor;
mod ports;
mod process;
mod session;
mod wait;

pub use heartbeat::{HeartbeatAges, HeartbeatTracker};
pub use monitor::{
    FORCE_MARGIN, LOCKSTEP_HEARTBEAT_TIMEOUT, Limits, REALTIME_COMMAND_TIMEOUT,
    REALTIME_HEARTBEAT_TIMEOUT, STROKE_MARGIN, SafetyMonitor, Trip, VELOCITY_MARGIN,
};
pub use ports::RECEIVE_BUFFER;
pub use process::{WatchdogError, WatchdogStats, run};
pub use wait::{LOCKSTEP_FALLBACK_WAIT, LOCKSTEP_WAIT_TIMEOUT};
