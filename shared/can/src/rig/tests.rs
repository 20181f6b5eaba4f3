//! The map against `config/rig.dbc`: round trips, saturation, every fault.

use super::*;
use crate::{CanFrame, error_class};
use rig_msgs::ValveState;

fn map() -> RigCanMap {
    RigCanMap::from_dbc_str(include_str!("../../../../config/rig.dbc")).expect("rig.dbc loads")
}

#[test]
fn sync_counters_run_from_1_to_240_and_wrap() {
    assert_eq!(sync_counter(0), 1);
    assert_eq!(sync_counter(239), 240);
    assert_eq!(sync_counter(240), 1);
    let m = map();
    assert_eq!(
        m.decode(&m.encode_sync(239)),
        Ok(RigMessage::Sync { counter: 240 })
    );
}

#[test]
fn drive_commands_round_trip_in_both_modes_within_half_an_lsb() {
    let m = map();
    for (mode, value) in [
        (drive_mode::CYCLIC_SYNC_VELOCITY, -0.123_456_78),
        (drive_mode::CYCLIC_SYNC_POSITION, -0.109_876_54),
    ] {
        let cmd = DriveCommand {
            controlword: controlword::ENABLE_OPERATION,
            mode,
            target: value,
            sync_counter: 17,
        };
        let e = m.encode_drive_rpdo(&cmd).expect("encodes");
        assert_eq!(e.saturated, 0);
        let Ok(RigMessage::DriveCommand(back)) = m.decode(&e.frame) else {
            panic!("not a drive command");
        };
        assert_eq!(back.mode, mode);
        assert!((back.target - value).abs() <= 0.5e-7 + 1e-15);
        assert_eq!(back.sync_counter, 17);
    }
}

#[test]
fn valve_states_map_to_the_two_coils_and_back() {
    let m = map();
    for valves in [ValveState::Build, ValveState::Hold, ValveState::Dump] {
        let cmd = ValveCommand {
            valves,
            estop: valves == ValveState::Dump,
            dyno_inertia: true,
            supply_pressure_bar: 120.0,
            pressure_demand_bar: Some(42.42),
            sync_counter: 3,
        };
        let frame = m.encode_valves(&cmd).expect("encodes").frame;
        assert_eq!(m.decode(&frame), Ok(RigMessage::Valves(cmd)));
    }
    let none = ValveCommand {
        valves: ValveState::Build,
        estop: false,
        dyno_inertia: false,
        supply_pressure_bar: 0.0,
        pressure_demand_bar: None,
        sync_counter: 1,
    };
    let frame = m.encode_valves(&none).expect("encodes").frame;
    assert_eq!(m.decode(&frame), Ok(RigMessage::Valves(none)));
}

#[test]
fn out_of_range_commands_are_saturated_and_counted() {
    let m = map();
    let cmd = ValveCommand {
        valves: ValveState::Build,
        estop: false,
        dyno_inertia: false,
        supply_pressure_bar: 300.0,
        pressure_demand_bar: None,
        sync_counter: 1,
    };
    let e = m.encode_valves(&cmd).expect("encodes");
    assert_eq!(e.saturated, 1);
    let Ok(RigMessage::Valves(back)) = m.decode(&e.frame) else {
        panic!("valves");
    };
    assert!((back.supply_pressure_bar - 250.0).abs() < 1e-9);
    let nan = DriveCommand {
        target: f64::NAN,
        ..DriveCommand::from_actuator(0, 0.0, 1)
    };
    assert!(m.encode_drive_rpdo(&nan).is_err());
}

#[test]
fn each_kind_of_bad_frame_is_its_own_fault() {
    let m = map();
    let unknown = CanFrame::data_frame(0x6FF, &[0; 8]).expect("frame");
    assert_eq!(
        m.decode(&unknown).map_err(|f| f.kind()),
        Err(BusFaultKind::UnknownId)
    );
    let mut short = m.encode_sync(0);
    short.dlc = 0;
    assert_eq!(
        m.decode(&short).map_err(|f| f.kind()),
        Err(BusFaultKind::WrongDlc)
    );
    let v = DaqDrumBrake {
        drum_speed_m_per_s: 10.0,
        brake_pressure_bar: 50.0,
        sync_counter: 4,
    };
    let wild = m.daq_drum_brake_with_raw_pressure(&v, 0xFFFF);
    let fault = m.decode(&wild).expect_err("out of range");
    assert_eq!(fault.kind(), BusFaultKind::OutOfRange);
    assert!(
        m.describe(&fault).contains("DAQ_TPDO2.BrakePressure"),
        "{}",
        m.describe(&fault)
    );
    let err = CanFrame::error(error_class::PROTOCOL, [0; 8]);
    assert_eq!(
        m.decode(&err).map_err(|f| f.kind()),
        Err(BusFaultKind::ErrorFrame)
    );
    let off = CanFrame::error(error_class::BUS_OFF | error_class::CONTROLLER, [0; 8]);
    assert_eq!(
        m.decode(&off).map_err(|f| f.kind()),
        Err(BusFaultKind::BusOff)
    );
    let mut bad_valves = m
        .encode_valves(&ValveCommand {
            valves: ValveState::Build,
            estop: false,
            dyno_inertia: false,
            supply_pressure_bar: 1.0,
            pressure_demand_bar: None,
            sync_counter: 1,
        })
        .expect("encodes")
        .frame;
    bad_valves.data[0] |= 0b10; // outlet open with the inlet open
    assert_eq!(
        m.decode(&bad_valves).map_err(|f| f.kind()),
        Err(BusFaultKind::InvalidValue)
    );
}

#[test]
fn a_dbc_without_a_needed_signal_is_refused_naming_it() {
    let text = include_str!("../../../../config/rig.dbc").replace("VelocityActual", "Velocity");
    let err = RigCanMap::from_dbc_str(&text).expect_err("lacks VelocityActual");
    assert_eq!(
        err.to_string(),
        "DBC message DRIVE_TPDO2 lacks signal VelocityActual, which the rig needs"
    );
    let text = include_str!("../../../../config/rig.dbc").replace("DAQ_TPDO3", "DAQ_EXTRA");
    let err = RigCanMap::from_dbc_str(&text).expect_err("lacks DAQ_TPDO3");
    assert!(
        err.to_string().starts_with("DBC lacks message DAQ_TPDO3"),
        "{err}"
    );
}

#[test]
fn nmt_and_boot_up_frames_use_the_canopen_identifiers() {
    let m = map();
    let start = m.encode_nmt(nmt::START, nmt::ALL_NODES);
    assert_eq!((start.id, start.payload()), (0x000, &[1u8, 0][..]));
    let boot = m.encode_nmt_state(Node::Valves, nmt::state::BOOT_UP);
    assert_eq!((boot.id, boot.payload()), (0x703, &[0u8][..]));
    assert_eq!(
        m.decode(&boot),
        Ok(RigMessage::NmtState {
            node: Node::Valves,
            state: 0
        })
    );
}
