//! Messages between the processes, as iceoryx2 zero-copy payloads.
//!
//! Every payload is `#[repr(C)]` with a stable type name (a reader that
//! declares another name is refused with `IncompatibleTypes`), starts with the
//! tick number and its time, and has its layout written out below, so that a
//! Python iceoryx2 client (same version) can declare the same struct with
//! ctypes. All integers and floats are little-endian native types; `f64` is
//! IEEE 754 double; padding is explicit and zero. Time is the I/O (or plant)
//! process's tick clock: `time_s = tick / rate_hz`, never the wall clock.

use iceoryx2_bb_derive_macros::ZeroCopySend;
/// The marker trait of iceoryx2 payloads, for crates that hold messages
/// without linking iceoryx2 itself.
pub use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use serde::{Deserialize, Serialize};

pub mod codes;
pub mod topics;

pub use codes::{
    ControllerKind, Phase, ValveState, controller_from_code, phase_from_code, valves_code,
    valves_from_code,
};

/// Sensor frame status bits.
pub mod status {
    /// The actuator is beyond its usable stroke (end-stop switch).
    pub const END_STOP: u32 = 1 << 0;
    /// The drive is limiting its force.
    pub const FORCE_SATURATED: u32 = 1 << 1;
    /// The I/O side is in its safe state (actuator held, brake released).
    pub const SAFE_STATE: u32 = 1 << 2;
    /// The test run is over; this is the last frame.
    pub const RUN_COMPLETE: u32 = 1 << 3;
    /// Some of this tick's data is missing or out of range.
    pub const DEGRADED: u32 = 1 << 4;
    /// Produced by the simulated plant, not the rig.
    pub const SIMULATED: u32 = 1 << 5;
    /// A session's idle frame, between runs (realtime only): its tick is in
    /// the idle space ([`IDLE_TICK_BASE`](crate::IDLE_TICK_BASE)` + n`).
    pub const IDLE: u32 = 1 << 6;
    /// The drive reports a fault (CiA 402 Fault or Fault Reaction Active):
    /// it has stopped following its reference. Set by `rig-io` on every
    /// frame whose statusword shows it (the frame is `DEGRADED` too).
    pub const DRIVE_FAULT: u32 = 1 << 7;
}

/// Where a session's idle ticks start: between runs a realtime tick owner
/// keeps ticking (the drive needs SYNC and a live reference) with frames
/// `tick = IDLE_TICK_BASE + n`, `n` counting on over the session, so that
/// every message computed from an idle frame (the emulator's, the
/// watchdog's) is known for one by its tick alone. Runs count from 0 and
/// never reach it (2^62 ticks at 1 kHz are 146 million years).
pub const IDLE_TICK_BASE: u64 = 1 << 62;

/// Whether `tick` is a session's idle tick, not a run's.
pub const fn is_idle_tick(tick: u64) -> bool {
    tick >= IDLE_TICK_BASE
}

/// From the I/O process or the plant, once per tick. 80 bytes:
/// `u64 tick @0, f64 time_s @8, f64 load_cell_force_n @16 (compression +),
/// f64 actuator_position_m @24, f64 actuator_velocity_m_per_s @32,
/// f64 drum_speed_m_per_s @40, f64 drum_distance_m @48,
/// f64 wheel_speed_rad_per_s @56, f64 brake_pressure_bar @64,
/// u32 status @72 (bits in [`status`]), u32 safe_state_cause @76 (while
/// `SAFE_STATE` is set: why the tick owner entered it, a
/// [`safe_state_cause`] code; else 0)`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rigstack::SensorFrame/1")]
#[repr(C)]
pub struct SensorFrame {
    pub tick: u64,
    pub time_s: f64,
    pub load_cell_force_n: f64,
    pub actuator_position_m: f64,
    pub actuator_velocity_m_per_s: f64,
    pub drum_speed_m_per_s: f64,
    pub drum_distance_m: f64,
    pub wheel_speed_rad_per_s: f64,
    pub brake_pressure_bar: f64,
    pub status: u32,
    /// Was `reserved` (always 0) before the cause was recorded: recordings
    /// of then read as "no cause".
    #[serde(alias = "reserved", default)]
    pub safe_state_cause: u32,
}

/// Why the tick owner is in its safe state (`SensorFrame::safe_state_cause`).
pub mod safe_state_cause {
    /// Not in the safe state.
    pub const NONE: u32 = 0;
    /// The watchdog's latched trip.
    pub const WATCHDOG_TRIP: u32 = 1;
    /// Lockstep: no command or safety state within the tick owner's
    /// `SAFETY_TIMEOUT` (its own fail-safe).
    pub const SAFETY_TIMEOUT: u32 = 2;
    /// Realtime: the actuator command went stale (its own fail-safe).
    pub const STALE_ACTUATOR_COMMAND: u32 = 3;
    /// Realtime: the watchdog's state went stale (its own fail-safe).
    pub const WATCHDOG_LOST: u32 = 4;
    /// The supervisor's SAFE_STOP: a critical process died or hung.
    pub const SAFE_STOP: u32 = 5;
    /// The rig's I/O entered it on its own (bus-off, a silent drive).
    pub const BACKEND: u32 = 6;
    /// The run was stopped (`rig ctl stop`, a signal of `rig test`): no
    /// fault; a session's next run starts out of it.
    pub const STOPPED: u32 = 7;

    pub fn name(code: u32) -> &'static str {
        match code {
            NONE => "none",
            WATCHDOG_TRIP => "watchdog_trip",
            SAFETY_TIMEOUT => "safety_timeout",
            STALE_ACTUATOR_COMMAND => "stale_actuator_command",
            WATCHDOG_LOST => "watchdog_lost",
            SAFE_STOP => "safe_stop",
            BACKEND => "backend",
            STOPPED => "stopped",
            _ => "unknown",
        }
    }

    /// Whether the tick owner went to its safe state on its own (no trip,
    /// no supervisor): its local fail-safe. A stop is none.
    pub fn is_fail_safe(code: u32) -> bool {
        matches!(
            code,
            SAFETY_TIMEOUT | STALE_ACTUATOR_COMMAND | WATCHDOG_LOST | BACKEND
        )
    }
}

/// Reference mode on the wire.
pub mod reference_mode {
    pub const VELOCITY: u8 = 0;
    pub const POSITION: u8 = 1;
}

/// From the emulator only (`max_publishers(1)`). 32 bytes:
/// `u64 tick @0, f64 time_s @8, f64 value @16 (m/s or m), u8 mode @24
/// (0 velocity, 1 position), u8[7] padding @25`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rigstack::ActuatorCommand/1")]
#[repr(C)]
pub struct ActuatorCommand {
    pub tick: u64,
    pub time_s: f64,
    pub value: f64,
    pub mode: u8,
    pub padding: [u8; 7],
}

/// The emulated sprung mass. 48 bytes:
/// `u64 tick @0, f64 time_s @8, f64 position_m @16 (Z*), f64 velocity_m_per_s @24
/// (Z*'), f64 load_transfer_n @32 (W_T), f64 drum_decel_m_per_s2 @40`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rigstack::EmulatorState/1")]
#[repr(C)]
pub struct EmulatorState {
    pub tick: u64,
    pub time_s: f64,
    pub position_m: f64,
    pub velocity_m_per_s: f64,
    pub load_transfer_n: f64,
    pub drum_decel_m_per_s2: f64,
}

/// From each braking controller, on its own slot. 40 bytes:
/// `u64 tick @0, f64 time_s @8, f64 supply_pressure_bar @16,
/// f64 pressure_demand_bar @24 (NaN: none), u8 controller @32
/// ([`ControllerKind`]), u8 valves @33 (0 build, 1 hold, 2 dump), u8 phase @34
/// ([`Phase`]), u8 slot @35 (the publisher's slot, 0 or 1; which one is
/// applied is [`SafetyState::brake_slot`]), u32 padding @36`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rigstack::BrakeCommand/1")]
#[repr(C)]
pub struct BrakeCommand {
    pub tick: u64,
    pub time_s: f64,
    pub supply_pressure_bar: f64,
    pub pressure_demand_bar: f64,
    pub controller: u8,
    pub valves: u8,
    pub phase: u8,
    pub slot: u8,
    pub padding: u32,
}

impl BrakeCommand {
    /// No controller: supply off, inlet open so the cylinder drains.
    pub fn released(tick: u64, time_s: f64) -> Self {
        BrakeCommand {
            tick,
            time_s,
            pressure_demand_bar: f64::NAN,
            slot: slot::NONE,
            ..BrakeCommand::default()
        }
    }
}

/// The test sequence, from each braking-controller process (a controller
/// that starts in shadow mid-run resumes the sequence from the active
/// slot's). 40 bytes: `u64 tick @0, f64 time_s @8,
/// f64 supply_pressure_bar @16, f64 phase_start_s @24 (when the phase
/// began), u8 phase @32, u8 slot @33 (publisher's slot), u8[6] padding @34`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rigstack::SequenceState/2")]
#[repr(C)]
pub struct SequenceState {
    pub tick: u64,
    pub time_s: f64,
    pub supply_pressure_bar: f64,
    pub phase_start_s: f64,
    pub phase: u8,
    pub slot: u8,
    pub padding: [u8; 6],
}

/// Why the watchdog tripped.
pub mod trip {
    pub const NONE: u32 = 0;
    pub const STALE_HEARTBEAT: u32 = 1;
    pub const STALE_ACTUATOR_COMMAND: u32 = 2;
    pub const STALE_BRAKE_COMMAND: u32 = 3;
    pub const STROKE_LIMIT: u32 = 4;
    pub const ACTUATOR_VELOCITY: u32 = 5;
    pub const LOAD_CELL_FORCE: u32 = 6;
    pub const BRAKE_PRESSURE: u32 = 7;
    pub const NON_FINITE: u32 = 8;
    pub const EMULATION_DIVERGED: u32 = 9;
    /// No sensor frame for longer than the heartbeat limit, judged on the
    /// watchdog's own clock: the tick owner is silent.
    pub const STALE_SENSOR_FRAME: u32 = 10;
    /// The drive reports a fault (`status::DRIVE_FAULT`) outside the safe
    /// state. (For the watchdog; it does not check it yet.)
    pub const DRIVE_FAULT: u32 = 11;

    pub fn name(code: u32) -> &'static str {
        match code {
            NONE => "none",
            STALE_HEARTBEAT => "stale_heartbeat",
            STALE_ACTUATOR_COMMAND => "stale_actuator_command",
            STALE_BRAKE_COMMAND => "stale_brake_command",
            STROKE_LIMIT => "stroke_limit",
            ACTUATOR_VELOCITY => "actuator_velocity",
            LOAD_CELL_FORCE => "load_cell_force",
            BRAKE_PRESSURE => "brake_pressure",
            NON_FINITE => "non_finite",
            EMULATION_DIVERGED => "emulation_diverged",
            STALE_SENSOR_FRAME => "stale_sensor_frame",
            DRIVE_FAULT => "drive_fault",
            _ => "unknown",
        }
    }
}

/// From the watchdog, once per tick: the latched trip and the brake-slot
/// decision of `rig_arbiter` for the tick. The decision is the one place
/// that says which controller applies; the tick owner, the supervisor and
/// the recording read it and never work it out again. 56 bytes:
/// `u64 tick @0, f64 time_s @8, u64 trip_tick @16 (tick of the latched
/// trip), f64 trip_value @24 (the offending value), u64 select_sequence @32
/// (the newest `BrakeSelect::sequence` in effect, 0 for none),
/// u32 trip_reason @40 ([`trip`]), u8 tripped @44 (latched), u8 brake_slot
/// @45 (the slot whose command applies to this tick; [`slot::NONE`]: none,
/// release the brake), u8 active_slot @46 and u8 standby_slot @47 (the
/// arbiter's slots from this tick on; standby [`slot::NONE`] if none),
/// u8 slot_event @48 ([`slot_event`]: what changed at this tick),
/// u8[7] padding @49`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rigstack::SafetyState/3")]
#[repr(C)]
pub struct SafetyState {
    pub tick: u64,
    pub time_s: f64,
    pub trip_tick: u64,
    pub trip_value: f64,
    pub select_sequence: u64,
    pub trip_reason: u32,
    pub tripped: u8,
    pub brake_slot: u8,
    pub active_slot: u8,
    pub standby_slot: u8,
    pub slot_event: u8,
    pub padding: [u8; 7],
}

/// What the brake-slot decision of a tick changed (`SafetyState::slot_event`).
pub mod slot_event {
    /// The active slot applies, as on the tick before.
    pub const NONE: u8 = 0;
    /// A supervisor's selection took effect at this tick boundary.
    pub const SWITCHED: u8 = 1;
    /// The active slot missed its deadline and the standby took over at
    /// this tick, for good.
    pub const FELL_BACK: u8 = 2;
    /// The active slot missed its deadline with no standby: no slot applies
    /// (the stale-command check trips).
    pub const STALE: u8 = 3;

    pub fn name(code: u8) -> &'static str {
        match code {
            NONE => "none",
            SWITCHED => "switched",
            FELL_BACK => "fell_back",
            STALE => "stale",
            _ => "unknown",
        }
    }
}

/// Braking-controller slots: two processes may publish brake commands, one
/// active and one in shadow (or standing by after a swap).
pub mod slot {
    /// The slots are 0 and 1.
    pub const COUNT: usize = 2;
    /// No slot: no controller, the brake is released.
    pub const NONE: u8 = 0xFF;

    /// The other slot.
    pub fn other(slot: u8) -> u8 {
        if slot == 0 { 1 } else { 0 }
    }
}

/// Supervisor to watchdog and I/O (or plant): which controller slot is
/// active from which tick on. 24 bytes: `u64 sequence @0 (increases with each
/// selection), u64 from_tick @8 (the tick boundary of the switch),
/// u8 active_slot @16, u8 standby_slot @17 (the fallback, [`slot::NONE`]
/// if none), u8[6] padding @18`. Before any selection, slot 0 is active
/// and there is no standby.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rigstack::BrakeSelect/1")]
#[repr(C)]
pub struct BrakeSelect {
    pub sequence: u64,
    pub from_tick: u64,
    pub active_slot: u8,
    pub standby_slot: u8,
    pub padding: [u8; 6],
}

/// Process roles.
pub mod role {
    pub const PLANT: u8 = 0;
    pub const IO: u8 = 1;
    pub const EMULATOR: u8 = 2;
    pub const BRAKE: u8 = 3;
    pub const WATCHDOG: u8 = 4;
    pub const LOGGER: u8 = 5;
    /// The roles of the run, `0..COUNT`, which the watchdog and the
    /// summaries index by. [`VIEWER`] is beyond on purpose: an observer
    /// that no process waits for and the watchdog does not watch.
    pub const COUNT: usize = 6;
    /// The live view (`rig-viewer`): beats like every process, for the
    /// supervisor's hang check only.
    pub const VIEWER: u8 = 6;

    pub fn name(role: u8) -> &'static str {
        match role {
            PLANT => "plant",
            IO => "io",
            EMULATOR => "emulator",
            BRAKE => "brake",
            WATCHDOG => "watchdog",
            LOGGER => "logger",
            VIEWER => "viewer",
            _ => "unknown",
        }
    }
}

/// Process states in a heartbeat.
pub mod process_state {
    pub const STARTING: u8 = 0;
    pub const READY: u8 = 1;
    pub const RUNNING: u8 = 2;
    pub const DONE: u8 = 3;
    pub const FAILED: u8 = 4;
    /// A session's persistent process between runs (`--session-runs`).
    pub const IDLE: u8 = 5;
    /// The lockstep tick owner holds the ticks for the supervisor
    /// ([`run_command::HOLD`](crate::run_command::HOLD)): the beat's tick is
    /// the last one it completed, and its next frame is that tick + 1.
    pub const HELD: u8 = 6;
}

/// From every process, every tick it handles (and while idle). 56 bytes:
/// `u64 tick @0 (last tick handled), f64 time_s @8, u64 counter @16 (beats
/// sent), u64 lost_samples @24, u64 deadline_misses @32, u32 pid @40,
/// u8 role @44, u8 state @45, u16 run @46 (a session's run the beat is
/// about: the one prepared, running, done or failed; 0 outside a session),
/// u64 log_drops @48` (log lines the process could not write, so they show
/// without its stderr; `rig_node::log`; in a session, since the beat's
/// `run` was prepared). A beat's counts are those of the run it names. Version 2 added `log_drops`,
/// version 3 `run` (in place of two padding bytes).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rigstack::Heartbeat/3")]
#[repr(C)]
pub struct Heartbeat {
    pub tick: u64,
    pub time_s: f64,
    pub counter: u64,
    pub lost_samples: u64,
    pub deadline_misses: u64,
    pub pid: u32,
    pub role: u8,
    pub state: u8,
    pub run: u16,
    pub log_drops: u64,
}

/// The tick owner's own view of a run, sent once at its end (before the
/// run-complete frame) to the supervisor on [`topics::RUN_RESULT`]: what
/// happened whatever the recording kept. 56 bytes: `u64 tick @0 (the
/// run-complete frame's tick: the ticks the run ran), f64 time_s @8 (its
/// time), f64 stopping_distance_m @16 and f64 stop_time_s @24 (NaN: no
/// stop), u64 stop_tick @32 (the tick the stop was made at; 0: none),
/// u64 safe_state_tick @40 (the first frame in the safe state; 0: none),
/// u32 safe_state_cause @48 ([`safe_state_cause`] of that frame),
/// u16 run @52 (a session's run; 0 outside a session), u8 stop_made @54,
/// u8 safe_state @55 (1: a frame of the run was in the safe state)`. The
/// stop is measured as the summary measures it from a recording
/// (`rig_analysis::summary::Summary::from_records`): from the first tick
/// whose applied brake command's phase is not `HoldSpeed` to the first
/// one from there in `Stopped`, `Release` or `Done`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rigstack::RunResult/1")]
#[repr(C)]
pub struct RunResult {
    pub tick: u64,
    pub time_s: f64,
    pub stopping_distance_m: f64,
    pub stop_time_s: f64,
    pub stop_tick: u64,
    pub safe_state_tick: u64,
    pub safe_state_cause: u32,
    pub run: u16,
    pub stop_made: u8,
    pub safe_state: u8,
}

impl RunResult {
    /// The stop's distance and time, if it was made.
    pub fn stop(&self) -> Option<(f64, f64)> {
        (self.stop_made != 0).then_some((self.stopping_distance_m, self.stop_time_s))
    }

    /// The first tick in the safe state and its cause, if the run was in it.
    pub fn safe_state_entry(&self) -> Option<(u64, u32)> {
        (self.safe_state != 0).then_some((self.safe_state_tick, self.safe_state_cause))
    }
}

/// Supervisor to the set: prepare, start or stop a run, force the safe
/// state, ask the watchdog to clear a latched trip, or (lockstep) hold the
/// ticks for a swap. 24 bytes: `u64 sequence @0, u8 command @8
/// ([`run_command`]), u8 slot @9 (SHADOW's braking-controller slot; 0
/// otherwise), u16 run @10 (the session's run that PREPARE and START are
/// about; 0 in a `rig test`), u8[4] padding @12, u64 tick @16 (the tick HOLD
/// and SHADOW are about; 0 otherwise)`. Version 2 added `run`, version 3
/// `slot` and `tick` (in place of a padding byte, and after the end).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("rigstack::RunControl/3")]
#[repr(C)]
pub struct RunControl {
    pub sequence: u64,
    pub command: u8,
    pub slot: u8,
    pub run: u16,
    /// Always 0.
    pub padding: [u8; 4],
    pub tick: u64,
}

impl RunControl {
    /// Command `command` about run `run`, the `sequence`th the sender sent.
    pub fn new(sequence: u64, command: u8, run: u16) -> Self {
        RunControl {
            sequence,
            command,
            run,
            ..RunControl::default()
        }
    }

    /// [`run_command::HOLD`] before `tick`.
    pub fn hold(sequence: u64, run: u16, tick: u64) -> Self {
        RunControl {
            tick,
            ..RunControl::new(sequence, run_command::HOLD, run)
        }
    }

    /// [`run_command::SHADOW`]: `slot`'s brake commands from `tick` on.
    pub fn shadow(sequence: u64, run: u16, slot: u8, tick: u64) -> Self {
        RunControl {
            slot,
            tick,
            ..RunControl::new(sequence, run_command::SHADOW, run)
        }
    }
}

pub mod run_command {
    pub const START: u8 = 1;
    pub const STOP: u8 = 2;
    /// A critical process died: the I/O (or plant) enters its safe state now
    /// and ends the run.
    pub const SAFE_STOP: u8 = 3;
    /// The operator asks the watchdog to clear its latched trip; it does so
    /// only if every check passes on the current data.
    pub const RESET: u8 = 4;
    /// A session's next run (`RunControl::run`): each persistent process
    /// loads its spec and beats READY (or FAILED) with that run.
    pub const PREPARE: u8 = 5;
    /// Lockstep (a swap's, so that it switches at the tick asked for
    /// however slow the machine): the tick owner publishes no frame of
    /// `RunControl::tick` or later (at least tick 1) until a HOLD of a later
    /// tick or RELEASE, and beats [`HELD`](crate::process_state::HELD)
    /// meanwhile. Each HOLD renews the hold; one not renewed for the owner's
    /// tick timeout lapses. A realtime owner ignores it: realtime is never
    /// held.
    pub const HOLD: u8 = 6;
    /// Lockstep: from `RunControl::tick` on, the tick owner also waits for
    /// the brake command of slot `RunControl::slot` (a swap's shadow) at
    /// every tick, at most its tick timeout, until RELEASE; so the shadow
    /// sees every frame, as the active controller does. Realtime: ignored.
    pub const SHADOW: u8 = 7;
    /// Ends HOLD and SHADOW.
    pub const RELEASE: u8 = 8;
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{offset_of, size_of};

    #[test]
    fn wire_layouts_are_the_documented_ones() {
        assert_eq!(size_of::<SensorFrame>(), 80);
        assert_eq!(offset_of!(SensorFrame, brake_pressure_bar), 64);
        assert_eq!(offset_of!(SensorFrame, status), 72);
        assert_eq!(offset_of!(SensorFrame, safe_state_cause), 76);
        assert_eq!(size_of::<ActuatorCommand>(), 32);
        assert_eq!(offset_of!(ActuatorCommand, mode), 24);
        assert_eq!(size_of::<EmulatorState>(), 48);
        assert_eq!(size_of::<BrakeCommand>(), 40);
        assert_eq!(offset_of!(BrakeCommand, slot), 35);
        assert_eq!(size_of::<SequenceState>(), 40);
        assert_eq!(offset_of!(SequenceState, slot), 33);
        assert_eq!(size_of::<SafetyState>(), 56);
        assert_eq!(offset_of!(SafetyState, select_sequence), 32);
        assert_eq!(offset_of!(SafetyState, trip_reason), 40);
        assert_eq!(offset_of!(SafetyState, tripped), 44);
        assert_eq!(offset_of!(SafetyState, brake_slot), 45);
        assert_eq!(offset_of!(SafetyState, active_slot), 46);
        assert_eq!(offset_of!(SafetyState, standby_slot), 47);
        assert_eq!(offset_of!(SafetyState, slot_event), 48);
        assert_eq!(size_of::<BrakeSelect>(), 24);
        assert_eq!(offset_of!(BrakeSelect, standby_slot), 17);
        assert_eq!(size_of::<Heartbeat>(), 56);
        assert_eq!(offset_of!(Heartbeat, role), 44);
        assert_eq!(offset_of!(Heartbeat, log_drops), 48);
        assert_eq!(offset_of!(Heartbeat, state), 45);
        assert_eq!(offset_of!(Heartbeat, run), 46);
        assert_eq!(size_of::<RunResult>(), 56);
        assert_eq!(offset_of!(RunResult, safe_state_cause), 48);
        assert_eq!(offset_of!(RunResult, run), 52);
        assert_eq!(offset_of!(RunResult, safe_state), 55);
        assert_eq!(size_of::<RunControl>(), 24);
        assert_eq!(offset_of!(RunControl, command), 8);
        assert_eq!(offset_of!(RunControl, slot), 9);
        assert_eq!(offset_of!(RunControl, run), 10);
        assert_eq!(offset_of!(RunControl, padding), 12);
        assert_eq!(offset_of!(RunControl, tick), 16);
    }

    #[test]
    fn the_session_versions_carry_their_type_names() {
        use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend as _;
        // SAFETY: type_name only returns the derive's constant string.
        let names = unsafe { (Heartbeat::type_name(), RunControl::type_name()) };
        assert_eq!(names, ("rigstack::Heartbeat/3", "rigstack::RunControl/3"));
    }

    #[test]
    fn idle_ticks_are_told_from_run_ticks_by_the_tick_alone() {
        assert!(!is_idle_tick(0));
        assert!(!is_idle_tick(IDLE_TICK_BASE - 1));
        assert!(is_idle_tick(IDLE_TICK_BASE));
        assert!(is_idle_tick(IDLE_TICK_BASE + 12_345));
        assert_eq!(IDLE_TICK_BASE, 4_611_686_018_427_387_904);
    }

    #[test]
    fn enum_codes_round_trip() {
        for v in ValveState::ALL {
            assert_eq!(valves_from_code(valves_code(v)), Some(v));
        }
        for p in Phase::ALL {
            assert_eq!(phase_from_code(p as u8), Some(p));
        }
        for c in ControllerKind::ALL {
            assert_eq!(controller_from_code(c as u8), Some(c));
            assert_eq!(ControllerKind::from_name(c.as_str()), Some(c));
        }
        assert_eq!(valves_from_code(9), None);
    }

    #[test]
    fn a_stop_is_a_safe_state_cause_of_its_own_and_no_fail_safe() {
        use safe_state_cause::*;
        assert_eq!(name(STOPPED), "stopped");
        let codes = [
            NONE,
            WATCHDOG_TRIP,
            SAFETY_TIMEOUT,
            STALE_ACTUATOR_COMMAND,
            WATCHDOG_LOST,
            SAFE_STOP,
            BACKEND,
            STOPPED,
        ];
        let names: std::collections::BTreeSet<_> = codes.iter().map(|&c| name(c)).collect();
        assert_eq!(names.len(), codes.len(), "every code its own name");
        assert!(!names.contains("unknown"));
        assert!(!is_fail_safe(STOPPED), "a stop is no fault of the owner's");
        assert!(!is_fail_safe(SAFE_STOP) && !is_fail_safe(WATCHDOG_TRIP));
        assert!(is_fail_safe(WATCHDOG_LOST) && is_fail_safe(BACKEND));
    }
}
