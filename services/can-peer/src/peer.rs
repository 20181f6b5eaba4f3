//! The simulated nodes themselves: [`CanPeer`], its fault script and its
//! counts.

use std::time::Duration;

use rig_can::rig::{
    DaqDistance, DaqDrumBrake, DaqForceWheel, DriveCommand, DrivePosition, DriveVelocity, Encoded,
    Node, SYNC_COUNTER_OVERFLOW, ValveCommand, controlword, nmt, statusword, sync_counter,
};
use rig_can::signal::EncodeError;
use rig_can::{BusError, BusFaultCounts, CanBus, CanFrame, RigCanMap, RigMessage, error_class};
use rig_config::RigConfig;
use rig_config::scenario::Scenario;
use rig_model::cores::PlantCore;
use rig_msgs::Phase;
use rig_msgs::{ActuatorCommand, BrakeCommand, status, valves_code};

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
}

impl CanPeer {
    pub fn new(
        map: RigCanMap,
        config: &RigConfig,
        scenario: &Scenario,
        faults: PeerFaults,
    ) -> Self {
        CanPeer {
            map,
            plant: PlantCore::new(config, scenario),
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
                    self.on_sync(counter, bus)?;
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
        let actuator = self
            .drive
            .map_or_else(ActuatorCommand::default, |d| ActuatorCommand {
                tick,
                time_s,
                value: d.target,
                mode: d.reference_mode(),
                padding: [0; 7],
            });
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
        let estop = self.valves.is_some_and(|v| v.estop)
            || self
                .drive
                .is_some_and(|d| controlword::is_quick_stop(d.controlword));
        if estop && !self.plant.in_safe_state() {
            self.plant.enter_safe_state();
        } else if !estop && self.plant.in_safe_state() {
            self.plant.leave_safe_state();
        }
        self.plant.advance(&actuator, &brake);
        self.stats.advances += 1;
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
            let mut word = if self.plant.in_safe_state() {
                statusword::QUICK_STOP_ACTIVE
            } else {
                statusword::OPERATING
            };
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
                load_cell_force_n: s.load_cell_force_n,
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
        io.send(&map.encode_nmt(nmt::START, nmt::ALL_NODES))
            .expect("send");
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
        io.send(&map.encode_nmt(nmt::START, nmt::ALL_NODES))
            .expect("send");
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
