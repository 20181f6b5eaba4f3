//! The rig over CAN as a tick owner's backend: [`CanRig`].
//!
//! Per tick k, [`CanRig::sample`] sends SYNC (counter `k mod 240 + 1`),
//! collects the tick's five feedback frames (drive TPDO1 and TPDO2, DAQ
//! TPDO1..3), each matched to the tick by the SYNC counter it carries, until
//! all are in or the tick's window has closed, and returns the tick's
//! [`SensorFrame`]. [`CanRig::apply`] then sends the tick's commands as the
//! drive's and the valve driver's synchronous RPDOs, which the nodes apply
//! at the next SYNC.
//!
//! # Missing data
//!
//! A field whose frame did not come (or came bad) keeps its **last good
//! value**, and the frame is marked `DEGRADED` and the miss counted per
//! message. That is the zero-order hold a sampled controller applies to a
//! lost sample anyway, flagged so the watchdog and the recording know;
//! NaN instead would trip the watchdog's `NON_FINITE` on a single lost DAQ
//! frame. Nothing is extrapolated. Before a field's first good value there
//! is nothing to hold: it is NaN (and the watchdog trips). A frame that is
//! late (it answers an earlier SYNC) is counted and not used.
//!
//! # Local fail-safe
//!
//! Besides the tick owner's own checks (stale command, lost watchdog,
//! trip), the backend enters its safe state by itself when the rig's side
//! fails: any feedback message missing for more than
//! [`IoOptions::max_silent_ticks`] ticks in a row, the controller going
//! bus-off, or a non-finite actuator command. Safe state: velocity mode,
//! the reference ramped from the last commanded (or, in position mode,
//! measured) velocity to zero at [`IoOptions::fail_safe_decel_m_per_s2`];
//! supply pressure 0 and the valves dumping; the e-stop output raised.
//! Those causes are latched for the run: only a watchdog trip's safe state
//! can be left.

use std::time::{Duration, Instant};

use rig_can::rig::{
    DaqDistance, DaqDrumBrake, DaqForceWheel, DriveCommand, DrivePosition, DriveVelocity, Node,
    ValveCommand, controlword, drive_mode, nmt, statusword, sync_counter,
};
use rig_can::{BusError, BusFault, BusFaultCounts, CanBus, CanFrame, RigCanMap, RigMessage};
use rig_msgs::Phase;
use rig_msgs::ValveState;
use rig_msgs::{
    ActuatorCommand, BrakeCommand, SensorFrame, phase_from_code, reference_mode, status,
    valves_from_code,
};
use rig_tick::RigBackend;

/// The feedback messages of a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feedback {
    DrivePosition = 0,
    DriveVelocity = 1,
    DaqForceWheel = 2,
    DaqDrumBrake = 3,
    DaqDistance = 4,
}

impl Feedback {
    pub const ALL: [Feedback; 5] = [
        Feedback::DrivePosition,
        Feedback::DriveVelocity,
        Feedback::DaqForceWheel,
        Feedback::DaqDrumBrake,
        Feedback::DaqDistance,
    ];
    pub const COUNT: usize = 5;

    pub fn name(self) -> &'static str {
        match self {
            Feedback::DrivePosition => "drive_tpdo1",
            Feedback::DriveVelocity => "drive_tpdo2",
            Feedback::DaqForceWheel => "daq_tpdo1",
            Feedback::DaqDrumBrake => "daq_tpdo2",
            Feedback::DaqDistance => "daq_tpdo3",
        }
    }

    fn bit(self) -> u8 {
        1 << (self as u8)
    }
}

const ALL_FEEDBACK: u8 = 0b1_1111;

/// After the last boot-up, how long the bus must be quiet before the nodes
/// are started.
const BOOT_SETTLE: Duration = Duration::from_millis(50);

/// Why the backend went to its safe state by itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkCause {
    /// A feedback message was missing for too many ticks in a row.
    FeedbackLost,
    /// The CAN controller reported bus-off.
    BusOff,
    /// The actuator command was not finite.
    InvalidCommand,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IoOptions {
    /// Tick period, s.
    pub period_s: f64,
    /// How long after SYNC the tick's frames may arrive.
    pub window: Duration,
    /// Deceleration of the fail-safe velocity ramp, m/s^2.
    pub fail_safe_decel_m_per_s2: f64,
    /// Consecutive ticks a feedback message may be missing before the
    /// backend enters its safe state on its own.
    pub max_silent_ticks: u32,
    /// How many consecutive failed transmissions end the run with an error
    /// (the interface is gone; the drive's own SYNC watchdog takes over).
    pub max_tx_failures: u32,
}

impl IoOptions {
    /// Defaults for a tick period: the fail-safe ramps at 10 m/s^2 (a fifth
    /// of what the 5 kN drive can give the 90 kg plate, so the ramp itself
    /// never saturates it), and 20 ticks without a feedback message or 100
    /// failed sends in a row are the limits.
    pub fn new(period_s: f64, window: Duration) -> Self {
        IoOptions {
            period_s,
            window,
            fail_safe_decel_m_per_s2: 10.0,
            max_silent_ticks: 20,
            max_tx_failures: 100,
        }
    }
}

/// SYNC-to-frame times, 1 us buckets up to 65.5 ms, allocated once.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    buckets: Box<[u32]>,
    overflow: u64,
    count: u64,
    max_ns: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            buckets: vec![0; 65_536].into_boxed_slice(),
            overflow: 0,
            count: 0,
            max_ns: 0,
        }
    }
}

impl LatencyHistogram {
    pub fn record(&mut self, d: Duration) {
        let ns = d.as_nanos().min(u128::from(u64::MAX)) as u64;
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
        match self.buckets.get_mut((ns / 1000) as usize) {
            Some(b) => *b = b.saturating_add(1),
            None => self.overflow += 1,
        }
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// The q-quantile (0..=1), us, at 1 us resolution; None when empty.
    pub fn quantile_us(&self, q: f64) -> Option<f64> {
        if self.count == 0 {
            return None;
        }
        let target = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, b) in self.buckets.iter().enumerate() {
            seen += u64::from(*b);
            if seen >= target {
                return Some(i as f64 + 1.0);
            }
        }
        Some(self.max_ns as f64 / 1000.0)
    }

    pub fn max_us(&self) -> f64 {
        self.max_ns as f64 / 1000.0
    }
}

/// What the backend saw over a run.
#[derive(Debug, Clone, Default)]
pub struct IoStats {
    pub ticks: u64,
    /// Ticks published with `DEGRADED`.
    pub degraded_ticks: u64,
    /// Ticks each feedback message was missing (in [`Feedback`] order).
    pub missing: [u64; Feedback::COUNT],
    /// Feedback frames that answered an earlier SYNC.
    pub late_frames: u64,
    /// A second copy of a tick's feedback frame.
    pub duplicate_frames: u64,
    /// Boot-up frames during the run (a node reset).
    pub node_resets: u64,
    /// SYNC, RPDO or NMT frames from someone else (a second master).
    pub foreign_frames: u64,
    /// Ticks the drive's statusword showed a fault.
    pub drive_fault_ticks: u64,
    pub faults: BusFaultCounts,
    pub frames_received: u64,
    pub frames_sent: u64,
    pub send_failures: u64,
    /// Command values saturated to their signal's range.
    pub saturated_commands: u64,
    pub link_cause: Option<LinkCause>,
    pub safe_state_at: Option<u64>,
    /// From SYNC sent to the sensor frame ready.
    pub sync_to_frame: LatencyHistogram,
}

impl IoStats {
    /// The report as JSON (counts and latency percentiles, us).
    pub fn to_json(&self) -> serde_json::Value {
        let missing: serde_json::Map<String, serde_json::Value> = Feedback::ALL
            .iter()
            .map(|f| (f.name().to_owned(), self.missing[*f as usize].into()))
            .collect();
        serde_json::json!({
            "ticks": self.ticks,
            "degraded_ticks": self.degraded_ticks,
            "missing": missing,
            "late_frames": self.late_frames,
            "duplicate_frames": self.duplicate_frames,
            "node_resets": self.node_resets,
            "foreign_frames": self.foreign_frames,
            "drive_fault_ticks": self.drive_fault_ticks,
            "bus_faults": self.faults,
            "frames_received": self.frames_received,
            "frames_sent": self.frames_sent,
            "send_failures": self.send_failures,
            "saturated_commands": self.saturated_commands,
            "link_cause": self.link_cause,
            "safe_state_at": self.safe_state_at,
            "sync_to_frame_us": {
                "count": self.sync_to_frame.count(),
                "p50": self.sync_to_frame.quantile_us(0.5),
                "p99": self.sync_to_frame.quantile_us(0.99),
                "max": self.sync_to_frame.max_us(),
            },
        })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CanRigError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("{count} CAN transmissions failed in a row; last: {last}")]
    SendFailing { count: u32, last: BusError },
    #[error("nodes did not boot within {timeout:?}: {missing}")]
    Boot { timeout: Duration, missing: String },
}

/// The last good value of each sensor field (NaN before the first).
#[derive(Debug, Clone, Copy)]
struct Held {
    statusword: Option<u16>,
    position_m: f64,
    velocity_m_per_s: f64,
    force_n: f64,
    wheel_rad_per_s: f64,
    drum_speed_m_per_s: f64,
    pressure_bar: f64,
    distance_m: f64,
}

impl Default for Held {
    fn default() -> Self {
        Held {
            statusword: None,
            position_m: f64::NAN,
            velocity_m_per_s: f64::NAN,
            force_n: f64::NAN,
            wheel_rad_per_s: f64::NAN,
            drum_speed_m_per_s: f64::NAN,
            pressure_bar: f64::NAN,
            distance_m: f64::NAN,
        }
    }
}

/// The rig over CAN.
pub struct CanRig<B: CanBus> {
    map: RigCanMap,
    bus: B,
    opts: IoOptions,
    tick: u64,
    counter: u8,
    held: Held,
    silent_ticks: [u32; Feedback::COUNT],
    safe: bool,
    /// Velocity the fail-safe ramp starts from / has reached, m/s.
    ramp_velocity_m_per_s: f64,
    /// The tick the ramp last stepped in: one step per tick, however many
    /// times the safe commands go out in it.
    ramp_stepped_at: Option<u64>,
    /// The last commanded velocity (velocity mode) or measured one.
    last_velocity_m_per_s: f64,
    /// The last actuator command was a position reference.
    position_mode: bool,
    dyno_inertia: bool,
    tx_failures: u32,
    stats: IoStats,
}

impl<B: CanBus> CanRig<B> {
    pub fn new(map: RigCanMap, bus: B, opts: IoOptions) -> Self {
        CanRig {
            map,
            bus,
            opts,
            tick: 0,
            counter: sync_counter(0),
            held: Held::default(),
            silent_ticks: [0; Feedback::COUNT],
            safe: false,
            ramp_velocity_m_per_s: 0.0,
            ramp_stepped_at: None,
            last_velocity_m_per_s: 0.0,
            position_mode: false,
            dyno_inertia: false,
            tx_failures: 0,
            stats: IoStats::default(),
        }
    }

    pub fn stats(&self) -> &IoStats {
        &self.stats
    }

    pub fn bus(&self) -> &B {
        &self.bus
    }

    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    pub fn map(&self) -> &RigCanMap {
        &self.map
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), CanRigError> {
        match self.bus.send(frame) {
            Ok(()) => {
                self.stats.frames_sent += 1;
                self.tx_failures = 0;
                Ok(())
            }
            Err(BusError::Closed) => Err(BusError::Closed.into()),
            Err(e) => {
                // A full transmit queue or a bus error: this frame is lost,
                // the tick goes on; only a persistent failure ends the run.
                self.stats.send_failures += 1;
                self.tx_failures += 1;
                if self.tx_failures >= self.opts.max_tx_failures {
                    return Err(CanRigError::SendFailing {
                        count: self.tx_failures,
                        last: e,
                    });
                }
                if self.stats.send_failures.is_power_of_two() {
                    tracing::warn!(error = %e, failures = self.stats.send_failures, "CAN send failed");
                }
                Ok(())
            }
        }
    }

    /// Resets the nodes' communication (so every node announces itself,
    /// whenever it was started), waits for the three boot-up frames, lets
    /// the bus settle, then starts all nodes (NMT operational). Frames from
    /// before the reset, and any others meanwhile, are discarded.
    pub fn boot(&mut self, timeout: Duration) -> Result<(), CanRigError> {
        // What was queued before the reset (an earlier boot-up) says nothing.
        for _ in 0..4096 {
            if self.bus.recv_timeout(Duration::ZERO)?.is_none() {
                break;
            }
        }
        let started = Instant::now();
        let mut booted = [false; 3];
        let mut last_reset: Option<Instant> = None;
        while booted.iter().any(|b| !b) {
            let now = Instant::now();
            if now.duration_since(started) >= timeout {
                let missing: Vec<&str> = Node::ALL
                    .iter()
                    .zip(booted)
                    .filter(|(_, b)| !b)
                    .map(|(n, _)| n.name())
                    .collect();
                return Err(CanRigError::Boot {
                    timeout,
                    missing: missing.join(", "),
                });
            }
            // Asked again every second: a node started later hears it.
            if last_reset.is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1)) {
                let reset = self
                    .map
                    .encode_nmt(nmt::RESET_COMMUNICATION, nmt::ALL_NODES);
                self.send(&reset)?;
                last_reset = Some(now);
            }
            if let Some(frame) = self.bus.recv_timeout(Duration::from_millis(20))?
                && let Ok(RigMessage::NmtState {
                    node,
                    state: nmt::state::BOOT_UP,
                }) = self.map.decode(&frame)
            {
                let i = Node::ALL.iter().position(|n| *n == node).unwrap_or(0);
                if !booted[i] {
                    tracing::info!(node = node.name(), "node booted");
                }
                booted[i] = true;
            }
        }
        // A node that booted on its own just before the reset announces
        // itself twice: let the second boot-up pass before the run.
        let settle = Instant::now() + BOOT_SETTLE;
        loop {
            let wait = settle.saturating_duration_since(Instant::now());
            if wait.is_zero() || self.bus.recv_timeout(wait)?.is_none() {
                break;
            }
        }
        let start = self.map.encode_nmt(nmt::START, nmt::ALL_NODES);
        self.send(&start)?;
        Ok(())
    }

    /// Stops every node (NMT stopped): the end of the run.
    pub fn shutdown(&mut self) -> Result<(), CanRigError> {
        let stop = self.map.encode_nmt(nmt::STOP, nmt::ALL_NODES);
        self.send(&stop)
    }

    fn note_fault(&mut self, fault: &BusFault) {
        self.stats.faults.count(fault);
        let n = self.stats.faults.get(fault.kind());
        // First few, then every power of two: a fault storm must not
        // become a log storm at 1 kHz.
        if n <= 4 || n.is_power_of_two() {
            tracing::warn!(
                tick = self.tick,
                count = n,
                "CAN fault: {}",
                self.map.describe(fault)
            );
        }
        if matches!(fault, BusFault::BusOff { .. }) {
            self.enter_link_safe_state(LinkCause::BusOff);
        }
    }

    fn enter_link_safe_state(&mut self, cause: LinkCause) {
        if self.stats.link_cause.is_none() {
            tracing::error!(tick = self.tick, ?cause, "I/O fail-safe: safe state");
            self.stats.link_cause = Some(cause);
        }
        self.latch_safe();
    }

    fn latch_safe(&mut self) {
        if !self.safe {
            self.safe = true;
            self.ramp_velocity_m_per_s = self.last_velocity_m_per_s;
            self.stats.safe_state_at.get_or_insert(self.tick);
        }
    }

    /// Handles one received frame of the current tick: sets the feedback
    /// bit it filled in `got`, and `bad` when it was a fault.
    fn take(&mut self, frame: &CanFrame, got: &mut u8, bad: &mut bool) {
        self.stats.frames_received += 1;
        let counter = self.counter;
        let mut fill = |f: Feedback, c: u8, stats: &mut IoStats| -> bool {
            if c != counter {
                stats.late_frames += 1;
                false
            } else if *got & f.bit() != 0 {
                stats.duplicate_frames += 1;
                false
            } else {
                *got |= f.bit();
                true
            }
        };
        match self.map.decode(frame) {
            Ok(RigMessage::DrivePosition(DrivePosition {
                statusword,
                position_m,
                sync_counter,
            })) => {
                if fill(Feedback::DrivePosition, sync_counter, &mut self.stats) {
                    self.held.statusword = Some(statusword);
                    self.held.position_m = position_m;
                }
            }
            Ok(RigMessage::DriveVelocity(DriveVelocity {
                velocity_m_per_s,
                sync_counter,
            })) => {
                if fill(Feedback::DriveVelocity, sync_counter, &mut self.stats) {
                    self.held.velocity_m_per_s = velocity_m_per_s;
                }
            }
            Ok(RigMessage::DaqForceWheel(DaqForceWheel {
                load_cell_force_n,
                wheel_speed_rad_per_s,
                sync_counter,
            })) => {
                if fill(Feedback::DaqForceWheel, sync_counter, &mut self.stats) {
                    self.held.force_n = load_cell_force_n;
                    self.held.wheel_rad_per_s = wheel_speed_rad_per_s;
                }
            }
            Ok(RigMessage::DaqDrumBrake(DaqDrumBrake {
                drum_speed_m_per_s,
                brake_pressure_bar,
                sync_counter,
            })) => {
                if fill(Feedback::DaqDrumBrake, sync_counter, &mut self.stats) {
                    self.held.drum_speed_m_per_s = drum_speed_m_per_s;
                    self.held.pressure_bar = brake_pressure_bar;
                }
            }
            Ok(RigMessage::DaqDistance(DaqDistance {
                drum_distance_m,
                sync_counter,
            })) => {
                if fill(Feedback::DaqDistance, sync_counter, &mut self.stats) {
                    self.held.distance_m = drum_distance_m;
                }
            }
            Ok(RigMessage::NmtState { node, state }) => {
                if state == nmt::state::BOOT_UP {
                    // A node reset itself mid-run: it is pre-operational now
                    // and sends nothing until started again.
                    self.stats.node_resets += 1;
                    *bad = true;
                    tracing::error!(
                        tick = self.tick,
                        node = node.name(),
                        "node reset during the run: restarting it"
                    );
                    let start = self.map.encode_nmt(nmt::START, node.node_id());
                    // A failed send is counted; the miss shows next tick.
                    let _ = self.send(&start);
                }
            }
            Ok(
                RigMessage::Sync { .. }
                | RigMessage::DriveCommand(_)
                | RigMessage::Valves(_)
                | RigMessage::Nmt { .. },
            ) => {
                self.stats.foreign_frames += 1;
                *bad = true;
                if self.stats.foreign_frames <= 4 || self.stats.foreign_frames.is_power_of_two() {
                    tracing::error!(
                        tick = self.tick,
                        id = frame.id,
                        "a master's frame from someone else on the bus"
                    );
                }
            }
            Err(fault) => {
                *bad = true;
                self.note_fault(&fault);
            }
        }
    }

    /// The RPDOs of the safe state, one ramp step further.
    fn safe_commands(&mut self) -> (DriveCommand, ValveCommand) {
        let step = if self.ramp_stepped_at == Some(self.tick) {
            0.0
        } else {
            self.opts.fail_safe_decel_m_per_s2 * self.opts.period_s
        };
        self.ramp_stepped_at = Some(self.tick);
        let v = self.ramp_velocity_m_per_s;
        let v = if v.is_finite() {
            v - v.signum() * v.abs().min(step)
        } else {
            0.0
        };
        self.ramp_velocity_m_per_s = v;
        self.last_velocity_m_per_s = v;
        (
            DriveCommand {
                controlword: controlword::ENABLE_OPERATION,
                mode: drive_mode::CYCLIC_SYNC_VELOCITY,
                target: v,
                sync_counter: self.counter,
            },
            ValveCommand {
                valves: ValveState::Dump,
                estop: true,
                dyno_inertia: self.dyno_inertia,
                supply_pressure_bar: 0.0,
                pressure_demand_bar: None,
                sync_counter: self.counter,
            },
        )
    }

    fn send_commands(
        &mut self,
        drive: &DriveCommand,
        valves: &ValveCommand,
    ) -> Result<(), CanRigError> {
        // Encoding fails only on a non-finite value, which callers filter.
        let frames = [
            self.map.encode_drive_rpdo(drive),
            self.map.encode_valves(valves),
        ];
        for encoded in frames {
            match encoded {
                Ok(e) => {
                    self.stats.saturated_commands += u64::from(e.saturated);
                    self.send(&e.frame)?;
                }
                Err(e) => tracing::error!(tick = self.tick, error = %e, "command not encodable"),
            }
        }
        Ok(())
    }
}

impl<B: CanBus> RigBackend for CanRig<B> {
    type Error = CanRigError;

    fn sample(&mut self, tick: u64, time_s: f64) -> Result<SensorFrame, CanRigError> {
        self.tick = tick;
        self.counter = sync_counter(tick);
        let sync = self.map.encode_sync(tick);
        let sent_at = Instant::now();
        self.send(&sync)?;
        let mut got = 0u8;
        let mut bad = false;
        let deadline = sent_at + self.opts.window;
        while got != ALL_FEEDBACK {
            let now = Instant::now();
            let wait = deadline.saturating_duration_since(now);
            match self.bus.recv_timeout(wait)? {
                Some(frame) => self.take(&frame, &mut got, &mut bad),
                None => break,
            }
        }
        // Frames already queued when the window closed were on time.
        if got != ALL_FEEDBACK {
            for _ in 0..64 {
                match self.bus.recv_timeout(Duration::ZERO)? {
                    Some(frame) => self.take(&frame, &mut got, &mut bad),
                    None => break,
                }
                if got == ALL_FEEDBACK {
                    break;
                }
            }
        }
        let mut degraded = bad;
        for f in Feedback::ALL {
            let i = f as usize;
            if got & f.bit() == 0 {
                degraded = true;
                self.stats.missing[i] += 1;
                self.silent_ticks[i] += 1;
                if self.silent_ticks[i] > self.opts.max_silent_ticks {
                    self.enter_link_safe_state(LinkCause::FeedbackLost);
                }
            } else {
                self.silent_ticks[i] = 0;
            }
        }
        let h = self.held;
        let mut bits = 0;
        if let Some(word) = h.statusword {
            if word & statusword::INTERNAL_LIMIT != 0 {
                bits |= status::FORCE_SATURATED;
            }
            if word & statusword::END_STOP != 0 {
                bits |= status::END_STOP;
            }
            if word & statusword::FAULT != 0 {
                degraded = true;
                self.stats.drive_fault_ticks += 1;
            }
        }
        if self.safe {
            bits |= status::SAFE_STATE;
        }
        if degraded {
            bits |= status::DEGRADED;
            self.stats.degraded_ticks += 1;
        }
        if got & Feedback::DriveVelocity.bit() != 0
            && !self.safe
            && self.position_mode
            && h.velocity_m_per_s.is_finite()
        {
            // In position mode the ramp starts from the measured motion
            // (velocity mode tracks the commanded reference instead).
            self.last_velocity_m_per_s = h.velocity_m_per_s;
        }
        self.stats.ticks += 1;
        self.stats.sync_to_frame.record(sent_at.elapsed());
        Ok(SensorFrame {
            tick,
            time_s,
            load_cell_force_n: h.force_n,
            actuator_position_m: h.position_m,
            actuator_velocity_m_per_s: h.velocity_m_per_s,
            drum_speed_m_per_s: h.drum_speed_m_per_s,
            drum_distance_m: h.distance_m,
            wheel_speed_rad_per_s: h.wheel_rad_per_s,
            brake_pressure_bar: h.pressure_bar,
            status: bits,
            reserved: 0,
        })
    }

    fn apply(
        &mut self,
        actuator: &ActuatorCommand,
        brake: &BrakeCommand,
    ) -> Result<(), CanRigError> {
        if phase_from_code(brake.phase).is_some_and(Phase::braking) {
            // The dyno emulates the vehicle's inertia from the brake
            // application on, for the rest of the run (as the plant does).
            self.dyno_inertia = true;
        }
        if !self.safe && !actuator.value.is_finite() {
            self.enter_link_safe_state(LinkCause::InvalidCommand);
        }
        let (drive, valves) = if self.safe {
            self.safe_commands()
        } else {
            self.position_mode = actuator.mode == reference_mode::POSITION;
            if !self.position_mode {
                self.last_velocity_m_per_s = actuator.value;
            }
            let demand = brake.pressure_demand_bar;
            (
                DriveCommand::from_actuator(actuator.mode, actuator.value, self.counter),
                ValveCommand {
                    // An unknown valve code dumps: never build on garbage.
                    valves: valves_from_code(brake.valves).unwrap_or(ValveState::Dump),
                    estop: false,
                    dyno_inertia: self.dyno_inertia,
                    supply_pressure_bar: if brake.supply_pressure_bar.is_finite() {
                        brake.supply_pressure_bar
                    } else {
                        0.0
                    },
                    pressure_demand_bar: demand.is_finite().then_some(demand),
                    sync_counter: self.counter,
                },
            )
        };
        self.send_commands(&drive, &valves)
    }

    fn enter_safe_state(&mut self) -> Result<(), CanRigError> {
        self.latch_safe();
        // Out at once, so the valves dump and the e-stop is raised even if
        // no further tick comes; the next apply sends the next ramp step.
        let (drive, valves) = self.safe_commands();
        self.send_commands(&drive, &valves)
    }

    fn leave_safe_state(&mut self) -> Result<(), CanRigError> {
        if let Some(cause) = self.stats.link_cause {
            tracing::warn!(?cause, "the I/O's own fail-safe stays latched for the run");
            return Ok(());
        }
        self.safe = false;
        Ok(())
    }

    fn in_safe_state(&self) -> bool {
        self.safe
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_quantiles_come_from_the_histogram_at_microsecond_resolution() {
        let mut h = LatencyHistogram::default();
        assert_eq!(h.quantile_us(0.5), None);
        for us in 1..=100u64 {
            h.record(Duration::from_micros(us) - Duration::from_nanos(500));
        }
        h.record(Duration::from_secs(1));
        assert_eq!(h.count(), 101);
        assert_eq!(h.quantile_us(0.5), Some(51.0));
        assert_eq!(h.quantile_us(0.99), Some(100.0));
        assert_eq!(
            h.max_us(),
            1e6,
            "beyond the buckets still counts as the max"
        );
    }

    #[test]
    fn every_feedback_message_has_its_own_bit_and_name() {
        let bits = Feedback::ALL.iter().fold(0u8, |acc, f| {
            assert_eq!(acc & f.bit(), 0);
            acc | f.bit()
        });
        assert_eq!(bits, ALL_FEEDBACK);
        assert_eq!(Feedback::ALL.len(), Feedback::COUNT);
    }
}
