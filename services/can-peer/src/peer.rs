//! The simulated nodes themselves: [`CanPeer`], its fault script and its
//! counts.

use std::time::Duration;

use rig_can::rig::{
    DaqDistance, DaqDrumBrake, DaqForceWheel, DriveCommand, DrivePosition, DriveVelocity, Encoded,
    Node, SYNC_COUNTER_OVERFLOW, ValveCommand, drive_mode, nmt, statusword, sync_counter,
};
use rig_can::signal::EncodeError;
use rig_can::{BusError, BusFaultCounts, CanBus, CanFrame, RigCanMap, RigMessage, error_class};
use rig_config::RigConfig;
use rig_config::scenario::Scenario;
use rig_model::cores::PlantCore;
use rig_msgs::Phase;
use rig_msgs::{ActuatorCommand, BrakeCommand, SensorFrame, reference_mode, status, valves_code};

use crate::drive::Drive402;
use crate::plate::{PlateApproach, PlateSetup};

/// An identifier the rig's map does not use (the unknown-id fault).
pub const UNKNOWN_ID: u16 = 0x5FF;

/// Faults the peer injects, by tick.
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct PeerFaults {
    /// The DAQ misses every Nth SYNC (ticks N, 2N, ...): none of its three
    /// TPDOs goes out.
    #[arg(long, value_name = "N")]
    pub drop_daq_every: Option<u64>,
    /// An error frame (protocol violation) after tick K's TPDOs.
    #[arg(long = "error-frame-at-tick", value_name = "K")]
    pub error_frame_at: Vec<u64>,
    /// A bus-off error frame after tick K's TPDOs.
    #[arg(long = "bus-off-at-tick", value_name = "K")]
    pub bus_off_at: Vec<u64>,
    /// Tick K's DAQ TPDO2 goes out one byte short.
    #[arg(long = "wrong-dlc-at-tick", value_name = "K")]
    pub wrong_dlc_at: Vec<u64>,
    /// Tick K's DAQ TPDO2 carries a brake pressure beyond its range.
    #[arg(long = "out-of-range-at-tick", value_name = "K")]
    pub out_of_range_at: Vec<u64>,
    /// A frame with an identifier the map does not know after tick K.
    #[arg(long = "unknown-id-at-tick", value_name = "K")]
    pub unknown_id_at: Vec<u64>,
    /// The drive sends no TPDOs from tick K on.
    #[arg(long, value_name = "K")]
    pub drive_silent_from: Option<u64>,
    /// The drive faults at run tick K (Fault Reaction Active, then Fault,
    /// latched until a fault-reset edge).
    #[arg(long = "drive-fault-at-tick", value_name = "K")]
    pub drive_fault_at: Option<u64>,
    /// The drive never leaves Switch On Disabled (it ignores Shutdown).
    #[arg(long)]
    pub stuck_switch_on_disabled: bool,
}

impl PeerFaults {
    pub fn none() -> Self {
        Self::default()
    }
}

/// What the peer did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct PeerStats {
    /// SYNCs answered (plant ticks reported).
    pub syncs: u64,
    /// Plant ticks advanced.
    pub advances: u64,
    /// Ticks a SYNC counter skipped.
    pub skipped_ticks: u64,
    /// SYNCs ignored while not operational.
    pub syncs_ignored: u64,
    /// Ticks advanced with an RPDO older than the previous SYNC (or none).
    pub stale_drive_commands: u64,
    pub stale_valve_commands: u64,
    /// Sensor values saturated to their signal's range.
    pub saturated: u64,
    /// Frames not sent because a sensor value was not finite.
    pub unencodable: u64,
    /// Frames held back or mangled by the fault script.
    pub faults_injected: u64,
    pub send_failures: u64,
    pub bus_faults: BusFaultCounts,
    /// SYNCs answered before the run (bring-up and plate approach).
    pub pre_run_syncs: u64,
    /// Fault-reset edges that took the drive out of Fault.
    pub drive_fault_resets: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum NmtMode {
    PreOperational,
    Operational,
    Stopped,
}

/// The simulated drive, DAQ and valve driver.
pub struct CanPeer {
    map: RigCanMap,
    plant: PlantCore,
    faults: PeerFaults,
    mode: NmtMode,
    /// The tick of the last SYNC answered and its counter.
    last_sync: Option<(u64, u8)>,
    drive: Option<DriveCommand>,
    valves: Option<ValveCommand>,
    period_s: f64,
    finished: bool,
    stats: PeerStats,
    drive402: Drive402,
    /// The plate before the run.
    approach: PlateApproach,
    /// The plant's first frame: what the DAQ reads of drum, wheel and
    /// brake before the run.
    initial: SensorFrame,
    /// The load cell's zero offset, ADC counts.
    load_cell_offset_counts: i64,
    /// The run's first SYNC has come (the drive enabled in velocity mode):
    /// SYNCs advance the plant from here on.
    run_started: bool,
    /// Where the plate was when the plant took over.
    handover: Option<PlateApproach>,
    /// The plant runs in position mode (`emulation.reference_mode`).
    position_mode: bool,
}

impl CanPeer {
    pub fn new(
        map: RigCanMap,
        config: &RigConfig,
        scenario: &Scenario,
        faults: PeerFaults,
    ) -> Self {
        let plant = PlantCore::new(config, scenario);
        let initial = plant.sensors();
        let setup = PlateSetup::default();
        CanPeer {
            drive402: Drive402::new(faults.stuck_switch_on_disabled),
            approach: PlateApproach::new(config, &initial, &setup),
            load_cell_offset_counts: map.load_cell_counts(setup.load_cell_offset_n),
            initial,
            run_started: false,
            handover: None,
            position_mode: config.emulation.reference_mode == rig_config::ReferenceMode::Position,
            map,
            plant,
            faults,
            mode: NmtMode::PreOperational,
            last_sync: None,
            drive: None,
            valves: None,
            period_s: config.sample_period_s(),
            finished: false,
            stats: PeerStats::default(),
        }
    }

    /// The same peer with the plate set up as `setup` says.
    pub fn with_plate(mut self, config: &RigConfig, setup: &PlateSetup) -> Self {
        self.approach = PlateApproach::new(config, &self.initial, setup);
        self.load_cell_offset_counts = self.map.load_cell_counts(setup.load_cell_offset_n);
        self
    }

    /// A drive fault now (the in-process hook for `--drive-fault-at-tick`):
    /// Fault Reaction Active, then Fault at the next SYNC.
    pub fn inject_drive_fault(&mut self) {
        self.drive402.fault();
    }

    /// The drive's power state machine.
    pub fn drive(&self) -> &Drive402 {
        &self.drive402
    }

    /// The plate before the run (at the handover once the run started).
    pub fn approach(&self) -> &PlateApproach {
        &self.approach
    }

    /// The plate as it was when the plant took over (None before the run).
    pub fn handover(&self) -> Option<&PlateApproach> {
        self.handover.as_ref()
    }

    /// The load cell's zero offset, N.
    pub fn load_cell_offset_n(&self) -> f64 {
        self.map
            .load_cell_force_from_counts(self.load_cell_offset_counts)
    }

    /// A force as the DAQ reads it: whole counts plus the offset's, so a
    /// tare in counts takes it off exactly.
    fn with_offset(&self, force_n: f64) -> f64 {
        if !force_n.is_finite() {
            return force_n;
        }
        let counts = self.map.load_cell_counts(force_n) + self.load_cell_offset_counts;
        self.map.load_cell_force_from_counts(counts)
    }

    pub fn plant(&self) -> &PlantCore {
        &self.plant
    }

    pub fn stats(&self) -> &PeerStats {
        &self.stats
    }

    /// NMT stop received: the run is over.
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// The last valve RPDO received.
    pub fn last_valves(&self) -> Option<ValveCommand> {
        self.valves
    }

    /// The last drive RPDO received.
    pub fn last_drive(&self) -> Option<DriveCommand> {
        self.drive
    }

    fn send(&mut self, bus: &mut impl CanBus, frame: &CanFrame) -> Result<(), BusError> {
        match bus.send(frame) {
            Ok(()) => Ok(()),
            Err(BusError::Closed) => Err(BusError::Closed),
            Err(e) => {
                // A real node drops what its controller cannot send.
                self.stats.send_failures += 1;
                if self.stats.send_failures.is_power_of_two() {
                    tracing::warn!(error = %e, "peer: send failed");
                }
                Ok(())
            }
        }
    }

    fn send_encoded(
        &mut self,
        bus: &mut impl CanBus,
        encoded: Result<Encoded, EncodeError>,
    ) -> Result<(), BusError> {
        match encoded {
            Ok(e) => {
                self.stats.saturated += u64::from(e.saturated);
                self.send(bus, &e.frame)
            }
            Err(_) => {
                self.stats.unencodable += 1;
                Ok(())
            }
        }
    }

    /// Announces the three nodes (NMT boot-up) and waits pre-operational.
    pub fn boot(&mut self, bus: &mut impl CanBus) -> Result<(), BusError> {
        self.mode = NmtMode::PreOperational;
        for node in Node::ALL {
            let f = self.map.encode_nmt_state(node, nmt::state::BOOT_UP);
            self.send(bus, &f)?;
        }
        Ok(())
    }

    /// Handles one received frame.
    pub fn handle(&mut self, frame: &CanFrame, bus: &mut impl CanBus) -> Result<(), BusError> {
        match self.map.decode(frame) {
            Ok(RigMessage::Nmt { command, node_id }) => {
                let ours =
                    node_id == nmt::ALL_NODES || Node::ALL.iter().any(|n| n.node_id() == node_id);
                if !ours {
                    return Ok(());
                }
                match command {
                    nmt::START => self.mode = NmtMode::Operational,
                    nmt::STOP => {
                        self.mode = NmtMode::Stopped;
                        self.finished = true;
                    }
                    nmt::ENTER_PRE_OPERATIONAL => self.mode = NmtMode::PreOperational,
                    nmt::RESET_NODE | nmt::RESET_COMMUNICATION => self.boot(bus)?,
                    _ => {}
                }
            }
            Ok(RigMessage::Sync { counter }) => {
                if self.mode == NmtMode::Operational {
                    // A synchronous RPDO's controlword takes effect at SYNC.
                    self.drive402.on_sync(self.drive.map(|d| d.controlword));
                    self.stats.drive_fault_resets = self.drive402.fault_resets();
                    if !self.run_started
                        && self.drive402.operating()
                        && self
                            .drive
                            .is_some_and(|d| d.mode == drive_mode::CYCLIC_SYNC_VELOCITY)
                    {
                        // Enabled in velocity mode: the emulation's run
                        // begins, and the plant takes the plate over.
                        self.run_started = true;
                        self.handover = Some(self.approach);
                    }
                    if self.run_started {
                        self.on_sync(counter, bus)?;
                    } else {
                        self.on_pre_run_sync(counter, bus)?;
                    }
                } else {
                    self.stats.syncs_ignored += 1;
                }
            }
            Ok(RigMessage::DriveCommand(c)) => self.drive = Some(c),
            Ok(RigMessage::Valves(v)) => self.valves = Some(v),
            // Other nodes' frames (there are none but us on a test bus).
            Ok(_) => {}
            Err(fault) => self.stats.bus_faults.count(&fault),
        }
        Ok(())
    }

    /// Handles every frame already waiting; returns how many.
    pub fn service(&mut self, bus: &mut impl CanBus) -> Result<usize, BusError> {
        let mut n = 0;
        while let Some(frame) = bus.recv_timeout(Duration::ZERO)? {
            self.handle(&frame, bus)?;
            n += 1;
        }
        Ok(n)
    }

    /// Advances the plant one tick under the last RPDOs.
    fn advance(&mut self) {
        let tick = self.plant.tick();
        let time_s = tick as f64 * self.period_s;
        let fresh_counter = self.last_sync.map(|(_, c)| c);
        if self
            .drive
            .is_none_or(|d| Some(d.sync_counter) != fresh_counter)
        {
            self.stats.stale_drive_commands += 1;
        }
        if self
            .valves
            .is_none_or(|v| Some(v.sync_counter) != fresh_counter)
        {
            self.stats.stale_valve_commands += 1;
        }
        let actuator = match self.drive {
            Some(d) if self.drive402.operating() => ActuatorCommand {
                tick,
                time_s,
                value: d.target,
                mode: d.reference_mode(),
                padding: [0; 7],
            },
            // Outside Operation Enabled the drive ignores its target and
            // holds the plate where it is.
            _ => self.hold_command(tick, time_s),
        };
        let brake = self
            .valves
            .map_or_else(BrakeCommand::default, |v| BrakeCommand {
                tick,
                time_s,
                supply_pressure_bar: v.supply_pressure_bar,
                pressure_demand_bar: v.pressure_demand_bar.unwrap_or(f64::NAN),
                controller: 0,
                valves: valves_code(v.valves),
                // The dyno's mode input is all the plant reads of the phase.
                phase: if v.dyno_inertia {
                    Phase::Apply as u8
                } else {
                    Phase::HoldSpeed as u8
                },
                slot: 0,
                padding: 0,
            });
        let estop = self.valves.is_some_and(|v| v.estop);
        if estop && !self.plant.in_safe_state() {
            self.plant.enter_safe_state();
        } else if !estop && self.plant.in_safe_state() {
            self.plant.leave_safe_state();
        }
        self.plant.advance(&actuator, &brake);
        self.stats.advances += 1;
    }

    /// The actuator command of a drive holding still: zero velocity, or in
    /// position mode the plate's position.
    fn hold_command(&self, tick: u64, time_s: f64) -> ActuatorCommand {
        let (mode, value) = if self.position_mode {
            let position = self.plant.vertical().mechanics().plate_position_m;
            (reference_mode::POSITION, position)
        } else {
            (reference_mode::VELOCITY, 0.0)
        };
        ActuatorCommand {
            tick,
            time_s,
            value,
            mode,
            padding: [0; 7],
        }
    }

    /// A SYNC before the run: the plate moves as the drive is told (only
    /// in Operation Enabled), and the nodes report it and the load cell.
    fn on_pre_run_sync(&mut self, counter: u8, bus: &mut impl CanBus) -> Result<(), BusError> {
        self.approach
            .step(self.drive.as_ref(), self.drive402.operating());
        let a = self.approach;
        let s = self.initial;
        let e = self.map.encode_drive_position(&DrivePosition {
            statusword: self.drive402.state().statusword(),
            position_m: a.position_m,
            sync_counter: counter,
        });
        self.send_encoded(bus, e)?;
        let e = self.map.encode_drive_velocity(&DriveVelocity {
            velocity_m_per_s: a.velocity_m_per_s,
            sync_counter: counter,
        });
        self.send_encoded(bus, e)?;
        let e = self.map.encode_daq_force_wheel(&DaqForceWheel {
            load_cell_force_n: self.with_offset(a.load_cell_force_n()),
            wheel_speed_rad_per_s: s.wheel_speed_rad_per_s,
            sync_counter: counter,
        });
        self.send_encoded(bus, e)?;
        let e = self.map.encode_daq_drum_brake(&DaqDrumBrake {
            drum_speed_m_per_s: s.drum_speed_m_per_s,
            brake_pressure_bar: s.brake_pressure_bar,
            sync_counter: counter,
        });
        self.send_encoded(bus, e)?;
        let e = self.map.encode_daq_distance(&DaqDistance {
            drum_distance_m: s.drum_distance_m,
            sync_counter: counter,
        });
        self.send_encoded(bus, e)?;
        self.stats.pre_run_syncs += 1;
        Ok(())
    }

    fn on_sync(&mut self, counter: u8, bus: &mut impl CanBus) -> Result<(), BusError> {
        let tick = match self.last_sync {
            // The first SYNC after start is the run's tick counter - 1.
            None => u64::from(counter) - 1,
            Some((last_tick, last_counter)) => {
                let overflow = u64::from(SYNC_COUNTER_OVERFLOW);
                let gap = (u64::from(counter) + overflow - u64::from(last_counter)) % overflow;
                if gap == 0 {
                    // The same SYNC twice: answer nothing new.
                    return Ok(());
                }
                self.stats.skipped_ticks += gap - 1;
                last_tick + gap
            }
        };
        while self.plant.tick() < tick {
            self.advance();
        }
        if self.faults.drive_fault_at == Some(tick) {
            tracing::warn!(tick, "peer: drive fault injected");
            self.drive402.fault();
        }
        self.last_sync = Some((tick, counter));
        self.report(tick, counter, bus)?;
        self.stats.syncs += 1;
        Ok(())
    }

    /// The drive's and the DAQ's TPDOs for `tick`, with the script's faults.
    fn report(&mut self, tick: u64, counter: u8, bus: &mut impl CanBus) -> Result<(), BusError> {
        debug_assert_eq!(sync_counter(tick), counter);
        let s = self.plant.sensors();
        let f = self.faults.clone();
        let at = |ticks: &[u64]| ticks.contains(&tick);
        if f.drive_silent_from.is_none_or(|k| tick < k) {
            let mut word = self.drive402.state().statusword();
            if s.status & status::FORCE_SATURATED != 0 {
                word |= statusword::INTERNAL_LIMIT;
            }
            if s.status & status::END_STOP != 0 {
                word |= statusword::END_STOP;
            }
            let e = self.map.encode_drive_position(&DrivePosition {
                statusword: word,
                position_m: s.actuator_position_m,
                sync_counter: counter,
            });
            self.send_encoded(bus, e)?;
            let e = self.map.encode_drive_velocity(&DriveVelocity {
                velocity_m_per_s: s.actuator_velocity_m_per_s,
                sync_counter: counter,
            });
            self.send_encoded(bus, e)?;
        } else {
            self.stats.faults_injected += 2;
        }
        if f.drop_daq_every
            .is_some_and(|n| n > 0 && tick > 0 && tick.is_multiple_of(n))
        {
            self.stats.faults_injected += 3;
        } else {
            let e = self.map.encode_daq_force_wheel(&DaqForceWheel {
                load_cell_force_n: self.with_offset(s.load_cell_force_n),
                wheel_speed_rad_per_s: s.wheel_speed_rad_per_s,
                sync_counter: counter,
            });
            self.send_encoded(bus, e)?;
            let drum = DaqDrumBrake {
                drum_speed_m_per_s: s.drum_speed_m_per_s,
                brake_pressure_bar: s.brake_pressure_bar,
                sync_counter: counter,
            };
            if at(&f.out_of_range_at) {
                self.stats.faults_injected += 1;
                let frame = self.map.daq_drum_brake_with_raw_pressure(&drum, 0xFFFF);
                self.send(bus, &frame)?;
            } else if at(&f.wrong_dlc_at) {
                self.stats.faults_injected += 1;
                let e = self.map.encode_daq_drum_brake(&drum);
                if let Ok(e) = e {
                    let short = CanFrame::with_dlc(
                        e.frame.id,
                        e.frame.extended,
                        e.frame.dlc.saturating_sub(1),
                        e.frame.data,
                    );
                    self.send(bus, &short)?;
                }
            } else {
                let e = self.map.encode_daq_drum_brake(&drum);
                self.send_encoded(bus, e)?;
            }
            let e = self.map.encode_daq_distance(&DaqDistance {
                drum_distance_m: s.drum_distance_m,
                sync_counter: counter,
            });
            self.send_encoded(bus, e)?;
        }
        if at(&f.error_frame_at) {
            self.stats.faults_injected += 1;
            let e = CanFrame::error(error_class::PROTOCOL | error_class::BUS_ERROR, [0; 8]);
            self.send(bus, &e)?;
        }
        if at(&f.bus_off_at) {
            self.stats.faults_injected += 1;
            let e = CanFrame::error(error_class::BUS_OFF, [0; 8]);
            self.send(bus, &e)?;
        }
        if at(&f.unknown_id_at) {
            self.stats.faults_injected += 1;
            if let Some(u) = CanFrame::data_frame(UNKNOWN_ID, &[0xDE, 0xAD]) {
                self.send(bus, &u)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_can::MemoryBus;
    use rig_can::rig::DriveState;
    use rig_config::ConfigSource;

    const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

    fn peer(faults: PeerFaults) -> (CanPeer, RigCanMap) {
        let scenario =
            Scenario::load(format!("{ROOT}/config/scenarios/abs-stop.toml")).expect("scenario");
        let source = ConfigSource::read(format!("{ROOT}/config/rig.toml")).expect("config");
        let config = scenario.rig_config(&source, &[]).expect("valid");
        let map =
            RigCanMap::from_dbc_file(format!("{ROOT}/config/rig.dbc").as_ref()).expect("rig.dbc");
        (CanPeer::new(map.clone(), &config, &scenario, faults), map)
    }

    fn drain(bus: &mut MemoryBus) -> Vec<CanFrame> {
        let mut out = Vec::new();
        while let Some(f) = bus.recv_timeout(Duration::ZERO).expect("bus") {
            out.push(f);
        }
        out
    }

    fn drive_command(word: u16, mode: u8, target: f64) -> DriveCommand {
        DriveCommand {
            controlword: word,
            mode,
            target,
            sync_counter: 1,
        }
    }

    /// One cycle before the run: `cmd`, then SYNC; the drive's statusword.
    fn pre_run_cycle(
        peer: &mut CanPeer,
        map: &RigCanMap,
        io: &mut MemoryBus,
        end: &mut MemoryBus,
        cmd: DriveCommand,
    ) -> u16 {
        io.send(&map.encode_drive_rpdo(&cmd).expect("encode").frame)
            .expect("send");
        io.send(&map.encode_sync(0)).expect("send");
        peer.service(end).expect("service");
        drain(io)
            .iter()
            .find_map(|f| match map.decode(f) {
                Ok(RigMessage::DrivePosition(p)) => Some(p.statusword),
                _ => None,
            })
            .expect("the drive's TPDO1")
    }

    /// Starts the nodes, walks the drive to Operation Enabled in position
    /// mode holding the plate, and hands over to velocity mode: the next
    /// SYNC is the run's first.
    fn start_run(peer: &mut CanPeer, map: &RigCanMap, io: &mut MemoryBus, end: &mut MemoryBus) {
        io.send(&map.encode_nmt(nmt::START, nmt::ALL_NODES))
            .expect("send");
        let hold = peer.approach().position_m;
        for word in [0x0006, 0x0007, 0x000F] {
            let cmd = drive_command(word, drive_mode::CYCLIC_SYNC_POSITION, hold);
            pre_run_cycle(peer, map, io, end, cmd);
        }
        assert!(peer.drive().operating());
        let handover = drive_command(0x000F, drive_mode::CYCLIC_SYNC_VELOCITY, 0.0);
        io.send(&map.encode_drive_rpdo(&handover).expect("encode").frame)
            .expect("send");
    }

    #[test]
    fn outside_operation_enabled_the_drive_ignores_its_target_and_the_plate_stays() {
        let (mut peer, map) = peer(PeerFaults::none());
        let (mut io, mut end) = MemoryBus::pair();
        io.send(&map.encode_nmt(nmt::START, nmt::ALL_NODES))
            .expect("send");
        let start = peer.approach().position_m;
        // Today's first-cycle enable: ignored in Switch On Disabled.
        let down = drive_command(0x000F, drive_mode::CYCLIC_SYNC_POSITION, start - 0.01);
        let word = pre_run_cycle(&mut peer, &map, &mut io, &mut end, down);
        assert_eq!(
            DriveState::from_statusword(word),
            Some(DriveState::SwitchOnDisabled)
        );
        assert_eq!(peer.approach().position_m, start);
        assert_eq!(peer.approach().velocity_m_per_s, 0.0);
        assert_eq!(peer.stats().advances, 0, "no run before velocity mode");
        // Enabled, it follows (within its velocity limit: 2 mm per cycle).
        for word in [0x0006, 0x0007, 0x000F, 0x000F] {
            let cmd = drive_command(word, drive_mode::CYCLIC_SYNC_POSITION, start - 0.001);
            pre_run_cycle(&mut peer, &map, &mut io, &mut end, cmd);
        }
        // The target travels in 0.1 um steps.
        assert!((peer.approach().position_m - (start - 0.001)).abs() <= 0.5e-7);
    }

    #[test]
    fn off_the_corner_the_load_cell_reads_its_offset_less_the_plates_weight() {
        let (mut peer, map) = peer(PeerFaults::none());
        let (mut io, mut end) = MemoryBus::pair();
        io.send(&map.encode_nmt(nmt::START, nmt::ALL_NODES))
            .expect("send");
        io.send(&map.encode_sync(0)).expect("send");
        peer.service(&mut end).expect("service");
        let force = drain(&mut io)
            .iter()
            .find_map(|f| match map.decode(f) {
                Ok(RigMessage::DaqForceWheel(d)) => Some(d.load_cell_force_n),
                _ => None,
            })
            .expect("DAQ TPDO1");
        // 12.345 N offset (the default), 90 kg at 9.81 m/s^2 hanging on it.
        assert!((force - (12.345 - 882.9)).abs() < 1e-9, "{force}");
    }

    #[test]
    fn it_answers_sync_only_once_started_and_stops_on_nmt_stop() {
        let (mut peer, map) = peer(PeerFaults::none());
        let (mut io, mut end) = MemoryBus::pair();
        peer.boot(&mut end).expect("boot");
        assert_eq!(drain(&mut io).len(), 3, "three boot-ups");
        io.send(&map.encode_sync(0)).expect("send");
        peer.service(&mut end).expect("service");
        assert!(drain(&mut io).is_empty(), "pre-operational: no TPDOs");
        assert_eq!(peer.stats().syncs_ignored, 1);
        io.send(&map.encode_nmt(nmt::START, nmt::ALL_NODES))
            .expect("send");
        io.send(&map.encode_sync(0)).expect("send");
        peer.service(&mut end).expect("service");
        let frames = drain(&mut io);
        assert_eq!(frames.len(), 5, "two drive and three DAQ TPDOs");
        assert!(frames.iter().all(|f| map.decode(f).is_ok()));
        io.send(&map.encode_nmt(nmt::STOP, nmt::ALL_NODES))
            .expect("send");
        peer.service(&mut end).expect("service");
        assert!(peer.finished());
    }

    #[test]
    fn a_sync_counter_that_skips_ticks_advances_the_plant_once_per_tick() {
        let (mut peer, map) = peer(PeerFaults::none());
        let (mut io, mut end) = MemoryBus::pair();
        start_run(&mut peer, &map, &mut io, &mut end);
        io.send(&map.encode_sync(0)).expect("send");
        io.send(&map.encode_sync(3)).expect("send");
        peer.service(&mut end).expect("service");
        assert_eq!(peer.plant().tick(), 3);
        assert_eq!(peer.stats().skipped_ticks, 2);
        // Across the counter's wrap as well: tick 239 (240) to tick 241 (2).
        for k in [239u64, 241] {
            io.send(&map.encode_sync(k)).expect("send");
        }
        peer.service(&mut end).expect("service");
        assert_eq!(peer.plant().tick(), 241);
    }

    #[test]
    fn the_e_stop_puts_the_plant_in_its_safe_state_and_lowering_it_leaves() {
        let (mut peer, map) = peer(PeerFaults::none());
        let (mut io, mut end) = MemoryBus::pair();
        let valves = |estop| ValveCommand {
            valves: rig_msgs::ValveState::Dump,
            estop,
            dyno_inertia: false,
            supply_pressure_bar: 0.0,
            pressure_demand_bar: None,
            sync_counter: 1,
        };
        start_run(&mut peer, &map, &mut io, &mut end);
        io.send(&map.encode_sync(0)).expect("send");
        io.send(&map.encode_valves(&valves(true)).expect("encode").frame)
            .expect("send");
        io.send(&map.encode_sync(1)).expect("send");
        peer.service(&mut end).expect("service");
        assert!(peer.plant().in_safe_state());
        io.send(&map.encode_valves(&valves(false)).expect("encode").frame)
            .expect("send");
        io.send(&map.encode_sync(2)).expect("send");
        peer.service(&mut end).expect("service");
        assert!(!peer.plant().in_safe_state());
    }
}
