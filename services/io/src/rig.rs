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
//! can be left (after a drive fault, once the drive is back in Operation
//! Enabled).

//!
//! # The drive
//!
//! Before the run, [`CanRig::enable_drive`] walks the drive's CiA 402 power
//! state machine to Operation Enabled and [`CanRig::approach`] tares the load
//! cell and brings the plate down onto the corner; after it,
//! [`CanRig::disable_drive`] takes the drive down. A drive fault in the run
//! marks the frames `DRIVE_FAULT`; once the trip it causes is cleared,
//! [`RigBackend::leave_safe_state`] walks the drive back (fault reset first)
//! before the safe state is left. `services/io/README.md` has the steps.
//!
//! By concern: `options` (what the backend is told, what it names),
//! `stats` (what it counts), `nmt` (boot and shutdown), `prerun` (a cycle
//! outside the run), `drive` (the power state machine), `approach` (tare and
//! plate approach), `intake` (the received frames, held values),
//! `fail_safe` (its own safe state); this file has the backend itself and
//! its per-tick cycle.

mod approach;
mod drive;
mod fail_safe;
mod intake;
mod nmt;
mod options;
mod prerun;
mod stats;

use std::time::{Duration, Instant};

use rig_can::rig::{
    DriveCommand, DriveState, ValveCommand, describe_statusword, statusword, sync_counter,
};
use rig_can::{BusError, CanBus, CanFrame, RigCanMap};
use rig_config::RigConfig;
use rig_config::scenario::Scenario;
use rig_msgs::Phase;
use rig_msgs::ValveState;
use rig_msgs::{
    ActuatorCommand, BrakeCommand, SensorFrame, is_idle_tick, phase_from_code, reference_mode,
    status, valves_from_code,
};
use rig_node::session::Corner;
use rig_tick::{LatencyMeter, RigBackend};

pub use approach::{ApproachPlan, ApproachReport};
use drive::Recovery;
use intake::Held;
use options::ALL_FEEDBACK;
pub use options::{Feedback, IoOptions, LinkCause};
pub use prerun::CycleSample;
use stats::Stretch;
pub use stats::{IoStats, TickCounts, cpu_time};

#[derive(Debug, thiserror::Error)]
pub enum CanRigError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("{count} CAN transmissions failed in a row; last: {last}")]
    SendFailing { count: u32, last: BusError },
    #[error("nodes did not boot within {timeout:?}: {missing}")]
    Boot { timeout: Duration, missing: String },
    #[error("drive stayed in {state} for {timeout:?} after {after}")]
    DriveStuck {
        state: String,
        timeout: Duration,
        after: &'static str,
    },
    #[error("plate approach refused: {what}")]
    Approach { what: String },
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
    /// The counts; `sync_to_frame` is filled from the meters by [`CanRig::stats`].
    stats: IoStats,
    /// From SYNC sent to the sensor frame ready, in the run's ticks and in
    /// the idle ticks (allocated once, here).
    run_sync_to_frame: LatencyMeter,
    idle_sync_to_frame: LatencyMeter,
    /// The current tick is an idle tick (or the owner idles between runs):
    /// what the cycle counts goes to `stats.idle`.
    idle: bool,
    /// The ticks of one kind being timed, since their first.
    stretch: Option<Stretch>,
    /// The SYNC tick of the next cycle outside the run.
    cycle_tick: u64,
    last_cycle_at: Option<Instant>,
    /// The drive's position in the last cycle outside the run, m.
    measured_position_m: f64,
    /// The load cell's last reading outside the run, untared, N.
    last_raw_force_n: Option<f64>,
    /// The load cell's zero offset, counts (None: not tared).
    tare_counts: Option<i64>,
    approach_report: Option<ApproachReport>,
    /// The drive's state when last checked outside the run.
    drive_state: Option<DriveState>,
    /// The drive being walked back after a fault (in the safe state).
    recovery: Option<Recovery>,
    /// The current drive fault was logged.
    drive_fault_logged: bool,
    /// In the bring-up, approach or shutdown: what is sent is counted apart.
    outside_run: bool,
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
            run_sync_to_frame: LatencyMeter::new(),
            idle_sync_to_frame: LatencyMeter::new(),
            idle: false,
            stretch: None,
            cycle_tick: 0,
            last_cycle_at: None,
            measured_position_m: 0.0,
            last_raw_force_n: None,
            tare_counts: None,
            approach_report: None,
            drive_state: None,
            recovery: None,
            drive_fault_logged: false,
            outside_run: false,
        }
    }

    /// What the plate approach did (None before it).
    pub fn approach_report(&self) -> Option<ApproachReport> {
        self.approach_report
    }

    /// The drive's state when last checked outside the run (bring-up,
    /// shutdown).
    pub fn drive_state(&self) -> Option<DriveState> {
        self.drive_state
    }

    /// The drive's state in the newest statusword the run received.
    pub fn drive_state_in_run(&self) -> Option<DriveState> {
        self.held.statusword.and_then(DriveState::from_statusword)
    }

    /// The drive is being walked back to Operation Enabled after a fault.
    pub fn recovering_drive(&self) -> bool {
        self.recovery.is_some()
    }

    /// What the backend saw so far, with the SYNC-to-frame percentiles
    /// (the wall and CPU times of the ticks up to their last end: a run's
    /// end, or [`CanRig::end_ticks`]).
    pub fn stats(&self) -> IoStats {
        let mut stats = self.stats.clone();
        stats.run.sync_to_frame = self.run_sync_to_frame.summary();
        stats.idle.sync_to_frame = self.idle_sync_to_frame.summary();
        stats
    }

    /// The ticks are over (the tick owner has returned): the last ones'
    /// wall and CPU time go on record.
    pub fn end_ticks(&mut self) {
        if let Some(stretch) = self.stretch.take() {
            stretch.end(self.counts_of(stretch.idle));
        }
    }

    /// Tick `tick` begins: its counts go to the run's or the idle ticks';
    /// the first of a kind after the other starts timing them.
    fn begin_tick(&mut self, tick: u64) {
        let idle = is_idle_tick(tick);
        if self.stretch.is_none_or(|s| s.idle != idle) {
            self.end_ticks();
            self.stretch = Some(Stretch::start(idle));
        }
        self.idle = idle;
    }

    /// A tick has been sampled (bring-up done, the cycle runs).
    fn ticked(&self) -> bool {
        self.stats.run.ticks + self.stats.idle.ticks > 0
    }

    fn counts_of(&mut self, idle: bool) -> &mut TickCounts {
        if idle {
            &mut self.stats.idle
        } else {
            &mut self.stats.run
        }
    }

    /// The counts of the current tick's kind.
    fn counts(&mut self) -> &mut TickCounts {
        self.counts_of(self.idle)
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
                if self.outside_run {
                    self.stats.frames_sent_outside_run += 1;
                } else {
                    self.counts().frames_sent += 1;
                }
                self.tx_failures = 0;
                Ok(())
            }
            Err(BusError::Closed) => Err(BusError::Closed.into()),
            Err(e) => {
                // A full transmit queue or a bus error: this frame is lost,
                // the tick goes on; only a persistent failure ends the run.
                let failures = {
                    let counts = self.counts();
                    counts.send_failures += 1;
                    counts.send_failures
                };
                self.tx_failures += 1;
                if self.tx_failures >= self.opts.max_tx_failures {
                    return Err(CanRigError::SendFailing {
                        count: self.tx_failures,
                        last: e,
                    });
                }
                if failures.is_power_of_two() {
                    tracing::warn!(error = %e, failures, "CAN send failed");
                }
                Ok(())
            }
        }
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
                    self.counts().saturated_commands += u64::from(e.saturated);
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
        self.begin_tick(tick);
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
                self.counts().missing[i] += 1;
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
                bits |= status::DRIVE_FAULT;
                self.counts().drive_fault_ticks += 1;
                if !self.drive_fault_logged {
                    self.drive_fault_logged = true;
                    self.counts().drive_faults += 1;
                    // Once per fault, not per tick.
                    tracing::error!(
                        tick,
                        drive = describe_statusword(word),
                        "drive fault: the drive has stopped following its reference; it stays \
                         faulted until the trip is reset (rig ctl reset)"
                    );
                }
            } else {
                self.drive_fault_logged = false;
            }
        }
        if self.safe {
            bits |= status::SAFE_STATE;
        }
        if degraded {
            bits |= status::DEGRADED;
            self.counts().degraded_ticks += 1;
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
        self.counts().ticks += 1;
        let meter = if self.idle {
            &mut self.idle_sync_to_frame
        } else {
            &mut self.run_sync_to_frame
        };
        meter.record(sent_at.elapsed());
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
            safe_state_cause: 0,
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
        // Walking the drive back after a fault: this tick's step, or, once
        // it is back in Operation Enabled, the run's commands again.
        let recovering = if self.safe && self.recovery.is_some() {
            self.recovery_step()
        } else {
            None
        };
        let (drive, valves) = if self.safe {
            let (mut drive, valves) = self.safe_commands();
            if let Some(word) = recovering {
                drive.controlword = word;
            }
            (drive, valves)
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
        if self.recovery.is_some() {
            // Already walking the drive back: asked again, nothing new.
            return Ok(());
        }
        let state = self.held.statusword.and_then(DriveState::from_statusword);
        if state.is_some_and(|s| s != DriveState::OperationEnabled) {
            // A faulted (or otherwise disabled) drive is walked back first;
            // the safe state holds until it is in Operation Enabled.
            self.start_recovery();
            return Ok(());
        }
        self.safe = false;
        Ok(())
    }

    fn in_safe_state(&self) -> bool {
        self.safe
    }

    /// A session's run begins: its counts start afresh (the owner's do
    /// too); the idle ticks' go on over the session. The rig keeps its
    /// corner (it cannot reset it).
    fn start_run(
        &mut self,
        _config: &RigConfig,
        _scenario: &Scenario,
        _corner: Corner,
    ) -> Result<(), CanRigError> {
        self.stats.run = TickCounts::default();
        self.run_sync_to_frame.reset();
        self.stats.idle_ticks_before_run = self.stats.idle.ticks;
        Ok(())
    }

    /// A session's run is over: its ticks' time goes on record, and what
    /// is sent until the next run (a safe stop while idle) is the idle's.
    fn end_run(&mut self) -> Result<(), CanRigError> {
        self.end_ticks();
        self.idle = true;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
