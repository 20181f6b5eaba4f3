//! Encoding: the frames the I/O process and the simulated nodes send.

use super::canopen::{Node, drive_mode, sync_counter};
use super::map::{Msg, RigCanMap};
use super::messages::{
    DaqDistance, DaqDrumBrake, DaqForceWheel, DriveCommand, DrivePosition, DriveVelocity, Encoded,
    ValveCommand,
};
use crate::CanFrame;
use crate::signal::EncodeError;
use rig_msgs::ValveState;

impl RigCanMap {
    /// Writes one signal; a finite value beyond the signal's range is
    /// saturated to it and counted.
    fn put(
        &self,
        msg: Msg,
        signal: usize,
        data: &mut [u8; 8],
        value: f64,
        saturated: &mut u8,
    ) -> Result<(), EncodeError> {
        let spec = &self.table.messages()[msg.index].signals[signal];
        let mut v = value;
        if !v.is_finite() {
            return Err(EncodeError::NotFinite { value });
        }
        if spec.has_range() && (v < spec.min || v > spec.max) {
            v = v.clamp(spec.min, spec.max);
            *saturated += 1;
        }
        spec.encode_into(data, v)
    }

    fn frame(&self, msg: Msg, data: [u8; 8]) -> CanFrame {
        let dlc = self.table.messages()[msg.index].dlc;
        CanFrame::with_dlc(msg.id, msg.extended, dlc, data)
    }

    fn encoded(&self, msg: Msg, data: [u8; 8], saturated: u8) -> Encoded {
        Encoded {
            frame: self.frame(msg, data),
            saturated,
        }
    }

    /// SYNC for tick `tick`.
    pub fn encode_sync(&self, tick: u64) -> CanFrame {
        let mut data = [0u8; 8];
        let spec = &self.table.messages()[self.sync.index].signals[self.s.sync_counter];
        spec.insert(&mut data, u64::from(sync_counter(tick)));
        self.frame(self.sync, data)
    }

    /// An NMT command to `node_id` (0: all nodes).
    pub fn encode_nmt(&self, command: u8, node_id: u8) -> CanFrame {
        let m = &self.table.messages()[self.nmt.index];
        let mut data = [0u8; 8];
        m.signals[self.s.nmt_command].insert(&mut data, u64::from(command));
        m.signals[self.s.nmt_node].insert(&mut data, u64::from(node_id));
        self.frame(self.nmt, data)
    }

    /// A node's NMT error-control frame (boot-up: state 0).
    pub fn encode_nmt_state(&self, node: Node, state: u8) -> CanFrame {
        let which = Node::ALL.iter().position(|n| *n == node).unwrap_or(0);
        let msg = self.nmt_ec[which];
        let mut data = [0u8; 8];
        self.table.messages()[msg.index].signals[self.s.nmt_state[which]]
            .insert(&mut data, u64::from(state));
        self.frame(msg, data)
    }

    fn put_counter(&self, msg: Msg, signal: usize, data: &mut [u8; 8], counter: u8) {
        self.table.messages()[msg.index].signals[signal].insert(data, u64::from(counter));
    }

    pub fn encode_drive_rpdo(&self, cmd: &DriveCommand) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.drive_rpdo, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        let spec = &self.table.messages()[m.index].signals;
        spec[s.controlword].insert(&mut data, u64::from(cmd.controlword));
        spec[s.modes].insert(&mut data, u64::from(cmd.mode));
        let target = if cmd.mode == drive_mode::CYCLIC_SYNC_POSITION {
            s.target_position
        } else {
            s.target_velocity
        };
        self.put(m, target, &mut data, cmd.target, &mut sat)?;
        self.put_counter(m, s.rpdo_counter, &mut data, cmd.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    pub fn encode_drive_position(&self, v: &DrivePosition) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.drive_tpdo1, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        self.table.messages()[m.index].signals[s.statusword]
            .insert(&mut data, u64::from(v.statusword));
        self.put(m, s.position, &mut data, v.position_m, &mut sat)?;
        self.put_counter(m, s.tpdo1_counter, &mut data, v.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    pub fn encode_drive_velocity(&self, v: &DriveVelocity) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.drive_tpdo2, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        self.put(m, s.velocity, &mut data, v.velocity_m_per_s, &mut sat)?;
        self.put_counter(m, s.tpdo2_counter, &mut data, v.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    pub fn encode_daq_force_wheel(&self, v: &DaqForceWheel) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.daq1, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        self.put(m, s.force, &mut data, v.load_cell_force_n, &mut sat)?;
        self.put(m, s.wheel, &mut data, v.wheel_speed_rad_per_s, &mut sat)?;
        self.put_counter(m, s.daq1_counter, &mut data, v.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    pub fn encode_daq_drum_brake(&self, v: &DaqDrumBrake) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.daq2, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        self.put(m, s.drum_speed, &mut data, v.drum_speed_m_per_s, &mut sat)?;
        self.put(m, s.pressure, &mut data, v.brake_pressure_bar, &mut sat)?;
        self.put_counter(m, s.daq2_counter, &mut data, v.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    pub fn encode_daq_distance(&self, v: &DaqDistance) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.daq3, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        self.put(m, s.distance, &mut data, v.drum_distance_m, &mut sat)?;
        self.put_counter(m, s.daq3_counter, &mut data, v.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    pub fn encode_valves(&self, v: &ValveCommand) -> Result<Encoded, EncodeError> {
        let (m, s) = (self.valves, &self.s);
        let mut data = [0u8; 8];
        let mut sat = 0;
        let signals = &self.table.messages()[m.index].signals;
        let (inlet_closed, outlet_open) = match v.valves {
            ValveState::Build => (false, false),
            ValveState::Hold => (true, false),
            ValveState::Dump => (true, true),
        };
        let bit = |b: bool| u64::from(b);
        signals[s.inlet].insert(&mut data, bit(inlet_closed));
        signals[s.outlet].insert(&mut data, bit(outlet_open));
        signals[s.estop].insert(&mut data, bit(v.estop));
        signals[s.dyno].insert(&mut data, bit(v.dyno_inertia));
        self.put(m, s.supply, &mut data, v.supply_pressure_bar, &mut sat)?;
        match v.pressure_demand_bar {
            Some(p) if p.is_finite() => {
                signals[s.demand_valid].insert(&mut data, 1);
                self.put(m, s.demand, &mut data, p, &mut sat)?;
            }
            _ => {
                signals[s.demand_valid].insert(&mut data, 0);
                self.put(m, s.demand, &mut data, 0.0, &mut sat)?;
            }
        }
        self.put_counter(m, s.valves_counter, &mut data, v.sync_counter);
        Ok(self.encoded(m, data, sat))
    }

    /// The load cell's ADC counts of a force, N: the raw value the DAQ
    /// would send (rounded as encoding rounds). A tare is kept in counts so
    /// that subtracting it is exact: [`Self::load_cell_force_from_counts`]
    /// of `counts - tare` is bit for bit what decoding a frame with those
    /// counts gives.
    pub fn load_cell_counts(&self, force_n: f64) -> i64 {
        let spec = &self.table.messages()[self.daq1.index].signals[self.s.force];
        ((force_n - spec.offset) / spec.factor).round() as i64
    }

    /// The force of a number of load-cell counts, N (as decoding computes it).
    pub fn load_cell_force_from_counts(&self, counts: i64) -> f64 {
        let spec = &self.table.messages()[self.daq1.index].signals[self.s.force];
        counts as f64 * spec.factor + spec.offset
    }

    // ----- for fault injection -----

    /// A well-formed DAQ TPDO2 whose brake pressure carries `raw`, bypassing
    /// the range (a peer's out-of-range fault).
    pub fn daq_drum_brake_with_raw_pressure(&self, v: &DaqDrumBrake, raw: u64) -> CanFrame {
        let mut frame = match self.encode_daq_drum_brake(v) {
            Ok(e) => e.frame,
            Err(_) => self.frame(self.daq2, [0; 8]),
        };
        self.table.messages()[self.daq2.index].signals[self.s.pressure]
            .insert(&mut frame.data, raw);
        frame
    }

    /// The identifier of the DAQ TPDO2 (a peer's wrong-DLC fault uses it).
    pub fn daq_drum_brake_id(&self) -> u32 {
        self.daq2.id
    }
}
