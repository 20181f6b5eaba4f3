//! Decoding: every received frame classified as a rig message or a fault.

use super::canopen::{Node, SYNC_COUNTER_OVERFLOW, drive_mode};
use super::fault::BusFault;
use super::map::{Msg, RigCanMap};
use super::messages::{
    DaqDistance, DaqDrumBrake, DaqForceWheel, DriveCommand, DrivePosition, DriveVelocity,
    RigMessage, ValveCommand,
};
use crate::{CanFrame, FrameKind, error_class};
use rig_msgs::ValveState;

impl RigCanMap {
    /// Classifies and decodes any received frame.
    pub fn decode(&self, frame: &CanFrame) -> Result<RigMessage, BusFault> {
        match frame.kind {
            FrameKind::Error => {
                let class = frame.id & error_class::MASK;
                return Err(if class & error_class::BUS_OFF != 0 {
                    BusFault::BusOff { class }
                } else {
                    BusFault::ErrorFrame { class }
                });
            }
            FrameKind::Remote => return Err(BusFault::Remote { id: frame.id }),
            FrameKind::Data => {}
        }
        let is = |m: &Msg| m.id == frame.id && m.extended == frame.extended;
        let msg = [
            &self.sync,
            &self.drive_tpdo1,
            &self.drive_tpdo2,
            &self.daq1,
            &self.daq2,
            &self.daq3,
            &self.drive_rpdo,
            &self.valves,
            &self.nmt,
            &self.nmt_ec[0],
            &self.nmt_ec[1],
            &self.nmt_ec[2],
        ]
        .into_iter()
        .find(|m| is(m))
        .copied()
        .ok_or(BusFault::UnknownId {
            id: frame.id,
            extended: frame.extended,
        })?;
        let spec = &self.table.messages()[msg.index];
        if frame.dlc != spec.dlc {
            return Err(BusFault::WrongDlc {
                id: frame.id,
                expected: spec.dlc,
                got: frame.dlc,
            });
        }
        let get = |signal: usize| -> Result<f64, BusFault> {
            spec.decode_signal(frame, signal)
                .map_err(|_| BusFault::OutOfRange {
                    id: frame.id,
                    signal: signal as u8,
                    value: spec.signals[signal].value(&frame.data),
                })
        };
        let counter = |signal: usize| -> Result<u8, BusFault> {
            let v = get(signal)?;
            if !(1.0..=f64::from(SYNC_COUNTER_OVERFLOW)).contains(&v) {
                return Err(BusFault::InvalidValue {
                    id: frame.id,
                    signal: signal as u8,
                    value: v,
                });
            }
            Ok(v as u8)
        };
        let flag = |signal: usize| -> Result<bool, BusFault> { Ok(get(signal)? != 0.0) };
        let s = &self.s;
        let id = msg.index;
        Ok(if id == self.sync.index {
            RigMessage::Sync {
                counter: counter(s.sync_counter)?,
            }
        } else if id == self.drive_tpdo1.index {
            RigMessage::DrivePosition(DrivePosition {
                statusword: get(s.statusword)? as u16,
                position_m: get(s.position)?,
                sync_counter: counter(s.tpdo1_counter)?,
            })
        } else if id == self.drive_tpdo2.index {
            RigMessage::DriveVelocity(DriveVelocity {
                velocity_m_per_s: get(s.velocity)?,
                sync_counter: counter(s.tpdo2_counter)?,
            })
        } else if id == self.daq1.index {
            RigMessage::DaqForceWheel(DaqForceWheel {
                load_cell_force_n: get(s.force)?,
                wheel_speed_rad_per_s: get(s.wheel)?,
                sync_counter: counter(s.daq1_counter)?,
            })
        } else if id == self.daq2.index {
            RigMessage::DaqDrumBrake(DaqDrumBrake {
                drum_speed_m_per_s: get(s.drum_speed)?,
                brake_pressure_bar: get(s.pressure)?,
                sync_counter: counter(s.daq2_counter)?,
            })
        } else if id == self.daq3.index {
            RigMessage::DaqDistance(DaqDistance {
                drum_distance_m: get(s.distance)?,
                sync_counter: counter(s.daq3_counter)?,
            })
        } else if id == self.drive_rpdo.index {
            let mode = get(s.modes)?;
            let target = match mode as u8 {
                drive_mode::CYCLIC_SYNC_POSITION => get(s.target_position)?,
                drive_mode::CYCLIC_SYNC_VELOCITY => get(s.target_velocity)?,
                _ => {
                    return Err(BusFault::InvalidValue {
                        id: frame.id,
                        signal: s.modes as u8,
                        value: mode,
                    });
                }
            };
            RigMessage::DriveCommand(DriveCommand {
                controlword: get(s.controlword)? as u16,
                mode: mode as u8,
                target,
                sync_counter: counter(s.rpdo_counter)?,
            })
        } else if id == self.valves.index {
            let valves = match (flag(s.inlet)?, flag(s.outlet)?) {
                (false, false) => ValveState::Build,
                (true, false) => ValveState::Hold,
                (true, true) => ValveState::Dump,
                // Both paths open would vent the supply: not a valid command.
                (false, true) => {
                    return Err(BusFault::InvalidValue {
                        id: frame.id,
                        signal: s.outlet as u8,
                        value: 1.0,
                    });
                }
            };
            RigMessage::Valves(ValveCommand {
                valves,
                estop: flag(s.estop)?,
                dyno_inertia: flag(s.dyno)?,
                supply_pressure_bar: get(s.supply)?,
                pressure_demand_bar: if flag(s.demand_valid)? {
                    Some(get(s.demand)?)
                } else {
                    None
                },
                sync_counter: counter(s.valves_counter)?,
            })
        } else if id == self.nmt.index {
            RigMessage::Nmt {
                command: get(s.nmt_command)? as u8,
                node_id: get(s.nmt_node)? as u8,
            }
        } else {
            let which = self.nmt_ec.iter().position(|m| m.index == id).unwrap_or(0);
            RigMessage::NmtState {
                node: Node::ALL[which],
                state: get(s.nmt_state[which])? as u8,
            }
        })
    }
}
