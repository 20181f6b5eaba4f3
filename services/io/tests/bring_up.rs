//! The drive's CiA 402 bring-up, a drive fault in the run and its reset,
//! and the plate approach, on an in-memory bus against the simulated nodes
//! in the same thread (deterministic, no iceoryx2). Where the tick owner
//! would act (a watchdog trip entering the safe state, a cleared trip
//! leaving it), the test calls the same backend hooks the owner does.

use std::time::Duration;

use rig_can::RigCanMap;
use rig_can::rig::DriveState::{self, *};
use rig_can_peer::{CanPeer, InlinePeerBus, PeerFaults};
use rig_config::ConfigSource;
use rig_config::RigConfig;
use rig_config::scenario::Scenario;
use rig_io::{ApproachPlan, CanRig, CanRigError, IoOptions};
use rig_model::cores::{BrakeCore, EmulatorCore, PlantCore};
use rig_msgs::{SensorFrame, status};
use rig_tick::RigBackend;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

fn load() -> (RigConfig, Scenario) {
    let scenario =
        Scenario::load(format!("{ROOT}/config/scenarios/abs-stop.toml")).expect("scenario");
    let source = ConfigSource::read(format!("{ROOT}/config/rig.toml")).expect("config");
    let config = scenario.rig_config(&source, &[]).expect("valid");
    (config, scenario)
}

fn map() -> RigCanMap {
    RigCanMap::from_dbc_file(format!("{ROOT}/config/rig.dbc").as_ref()).expect("rig.dbc")
}

/// A booted rig (NMT started), the drive not yet enabled.
fn booted(config: &RigConfig, scenario: &Scenario, faults: PeerFaults) -> CanRig<InlinePeerBus> {
    let map = map();
    let peer = CanPeer::new(map.clone(), config, scenario, faults);
    let bus = InlinePeerBus::new(peer).expect("peer boots");
    let opts = IoOptions::new(config.sample_period_s(), Duration::from_secs(1));
    let mut rig = CanRig::new(map, bus, opts);
    rig.boot(Duration::from_secs(5)).expect("nodes boot");
    rig
}

fn plan(config: &RigConfig) -> ApproachPlan {
    let g = config.physics.gravity_m_per_s2;
    ApproachPlan {
        plate_weight_n: config.corner.adapter_plate_mass_kg * g,
        static_load_n: config.emulation.sprung_mass_kg * g,
        approach_speed_m_per_s: 0.02,
        creep_speed_m_per_s: 0.0005,
        tare_cycles: 200,
        contact_load_n: 15.0,
        timeout: Duration::from_secs(60),
        max_travel_m: 0.2,
    }
}

fn history(rig: &CanRig<InlinePeerBus>) -> Vec<DriveState> {
    rig.bus().peer.drive().history().to_vec()
}

#[test]
fn the_bring_up_walks_the_drive_through_shutdown_and_switch_on_to_operation_enabled() {
    let (config, scenario) = load();
    let mut rig = booted(&config, &scenario, PeerFaults::none());
    assert_eq!(
        history(&rig),
        [SwitchOnDisabled],
        "the drive powers up there"
    );
    rig.enable_drive(Duration::from_secs(2))
        .expect("drive enabled");
    assert_eq!(
        history(&rig),
        [
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled
        ]
    );
    assert_eq!(rig.drive_state(), Some(OperationEnabled));
    // The end: quick stop, then disable voltage.
    rig.disable_drive(Duration::from_secs(2))
        .expect("drive disabled");
    assert_eq!(history(&rig)[4..], [QuickStopActive, SwitchOnDisabled]);
    assert_eq!(rig.drive_state(), Some(SwitchOnDisabled));
}

#[test]
fn a_drive_that_never_leaves_switch_on_disabled_is_refused_naming_that_state() {
    let (config, scenario) = load();
    let faults = PeerFaults {
        stuck_switch_on_disabled: true,
        ..PeerFaults::none()
    };
    let mut rig = booted(&config, &scenario, faults);
    let err = rig
        .enable_drive(Duration::from_millis(300))
        .expect_err("the drive never gets ready");
    assert!(matches!(err, CanRigError::DriveStuck { .. }), "{err}");
    assert_eq!(
        err.to_string(),
        "drive stayed in Switch On Disabled (0x0040) for 300ms after shutdown (0x0006)"
    );
    assert_eq!(history(&rig), [SwitchOnDisabled]);
}

#[test]
fn a_drive_in_fault_at_start_is_reset_by_the_bring_up_and_enabled() {
    let (config, scenario) = load();
    let mut rig = booted(&config, &scenario, PeerFaults::none());
    rig.bus_mut().peer.inject_drive_fault();
    rig.enable_drive(Duration::from_secs(2))
        .expect("drive enabled");
    assert_eq!(rig.bus().peer.drive().fault_resets(), 1);
    assert_eq!(
        history(&rig),
        [
            SwitchOnDisabled,
            FaultReactionActive,
            Fault,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled
        ]
    );
}

/// The lockstep loop from tick 0 with the emulator and the braking
/// controller; `owner` plays the tick owner's part after each sample.
fn run_ticks(
    config: &RigConfig,
    scenario: &Scenario,
    rig: &mut CanRig<InlinePeerBus>,
    ticks: u64,
    mut owner: impl FnMut(&SensorFrame, &mut CanRig<InlinePeerBus>),
) -> Vec<SensorFrame> {
    let rate = config.emulation.rate_hz;
    let mut frame = rig.sample(0, 0.0).expect("tick 0");
    let mut emulator = EmulatorCore::new(config, &frame);
    let mut brake = BrakeCore::new(config, scenario);
    let mut frames = Vec::new();
    for k in 0..ticks {
        if k > 0 {
            frame = rig.sample(k, k as f64 / rate).expect("sample");
        }
        owner(&frame, rig);
        let (actuator, _) = emulator.step(&frame);
        let (b, _) = brake.step(&frame);
        rig.apply(&actuator, &b).expect("apply");
        frames.push(frame);
    }
    frames
}

#[test]
fn a_drive_fault_in_the_run_holds_the_safe_state_until_the_explicit_reset_then_the_drive_is_back_in_operation_enabled()
 {
    let (config, scenario) = load();
    let faults = PeerFaults {
        drive_fault_at: Some(300),
        ..PeerFaults::none()
    };
    let mut rig = booted(&config, &scenario, faults);
    rig.enable_drive(Duration::from_secs(2))
        .expect("drive enabled");
    rig.approach(&plan(&config)).expect("plate on the corner");
    let reset_at = 1500;
    let mut tripped_at = None;
    let frames = run_ticks(&config, &scenario, &mut rig, 2500, |frame, rig| {
        // The watchdog's part: a drive fault outside the safe state trips
        // (the change this needs in the watchdog: see the report); the
        // owner then enters the safe state.
        if frame.status & status::DRIVE_FAULT != 0
            && frame.status & status::SAFE_STATE == 0
            && tripped_at.is_none()
        {
            tripped_at = Some(frame.tick);
            rig.enter_safe_state().expect("safe state");
        }
        // The operator's `rig ctl reset`: the watchdog clears the trip,
        // the owner leaves the safe state.
        if frame.tick >= reset_at && rig.in_safe_state() {
            // Asked on every tick until the drive is back (an owner that
            // keeps its cause until the backend has left does so).
            rig.leave_safe_state().expect("leave");
        }
    });
    // The fault's first tick shows it, and trips.
    assert_eq!(frames[299].status & status::DRIVE_FAULT, 0);
    assert_ne!(frames[300].status & status::DRIVE_FAULT, 0);
    assert_ne!(frames[300].status & status::DEGRADED, 0);
    assert_eq!(tripped_at, Some(300));
    // Nothing resets it on its own: the safe state and the fault hold to
    // the reset.
    for f in &frames[301..=reset_at as usize] {
        assert_ne!(f.status & status::SAFE_STATE, 0, "tick {}", f.tick);
        assert_ne!(f.status & status::DRIVE_FAULT, 0, "tick {}", f.tick);
    }
    let h = history(&rig);
    let fault = h.iter().position(|s| *s == Fault).expect("a fault");
    // After the reset: one fault-reset edge, the walk, and the run goes on.
    assert_eq!(
        h[fault..],
        [
            Fault,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled
        ]
    );
    assert_eq!(rig.bus().peer.stats().drive_fault_resets, 1);
    let back = frames
        .iter()
        .skip(reset_at as usize)
        .position(|f| f.status & status::SAFE_STATE == 0)
        .expect("the safe state is left");
    // Fault reset, shutdown, switch on, enable: a tick each, and a tick
    // each for the drive's answer.
    assert!(back <= 12, "{back} ticks after the reset");
    assert!(!rig.recovering_drive());
    assert_eq!(rig.drive_state_in_run(), Some(OperationEnabled));
    assert!(
        frames[reset_at as usize + back..]
            .iter()
            .all(|f| f.status & (status::SAFE_STATE | status::DRIVE_FAULT) == 0)
    );
    // The end: the drive goes down, and no node ran a tick on a stale
    // command, in the run or after it.
    rig.disable_drive(Duration::from_secs(2))
        .expect("drive disabled");
    assert_eq!(rig.drive_state(), Some(SwitchOnDisabled));
    let peer = rig.bus().peer.stats();
    assert_eq!(
        (peer.stale_drive_commands, peer.stale_valve_commands),
        (0, 0)
    );
}

#[test]
fn the_plate_is_tared_off_the_corner_touches_down_where_expected_and_the_emulation_takes_over_without_a_jump()
 {
    let (config, scenario) = load();
    let mut rig = booted(&config, &scenario, PeerFaults::none());
    rig.enable_drive(Duration::from_secs(2))
        .expect("drive enabled");
    let plan = plan(&config);
    let report = rig.approach(&plan).expect("plate on the corner");
    // The tare is the cell's own offset (12.345 N, the peer's default),
    // measured with the plate hanging: exact, in counts.
    assert!(
        (report.tare_offset_n - 12.345).abs() < 1e-9,
        "{}",
        report.tare_offset_n
    );
    // Contact: the corner (K_S, K_T in series) carries M_sprung g at the
    // plant's starting position, so it is first touched M_sprung g / k
    // above it; the move counts contact at 15 N of load, 15 N / k lower,
    // within one approach step (20 um).
    let c = &config.corner;
    let k = c.suspension_stiffness_n_per_m * c.tire_stiffness_n_per_m
        / (c.suspension_stiffness_n_per_m + c.tire_stiffness_n_per_m);
    let g = config.physics.gravity_m_per_s2;
    let start = PlantCore::new(&config, &scenario).sensors();
    let touch_m = start.actuator_position_m + config.emulation.sprung_mass_kg * g / k;
    let expected_contact_m = touch_m - 15.0 / k;
    assert!(
        (report.contact_position_m - expected_contact_m).abs() <= 20e-6 + 1e-7,
        "contact at {} m, expected {expected_contact_m} m",
        report.contact_position_m
    );
    assert!(
        report.start_position_m > touch_m,
        "the plate starts off the corner"
    );
    assert!(report.handover_load_n >= plan.static_load_n);
    // The run: tick 0 is the plant's start; it follows the approach's end
    // within a creep step (0.5 um) and its load (k x 0.5 um = 7 mN).
    let frame0 = rig.sample(0, 0.0).expect("tick 0");
    assert!(
        (frame0.actuator_position_m - report.handover_position_m).abs() <= 1e-6,
        "position {} after {}",
        frame0.actuator_position_m,
        report.handover_position_m
    );
    assert!(
        (frame0.load_cell_force_n - report.handover_load_cell_n).abs() <= 0.02,
        "load {} N after {} N",
        frame0.load_cell_force_n,
        report.handover_load_cell_n
    );
    // And the tared force is the plant's own, bit for bit: the tare took
    // off exactly the offset.
    let map = map();
    let offset_free = map
        .encode_daq_force_wheel(&rig_can::rig::DaqForceWheel {
            load_cell_force_n: start.load_cell_force_n,
            wheel_speed_rad_per_s: 0.0,
            sync_counter: 1,
        })
        .expect("encode");
    let Ok(rig_can::RigMessage::DaqForceWheel(plain)) = map.decode(&offset_free.frame) else {
        panic!("DAQ TPDO1 decodes");
    };
    assert_eq!(frame0.load_cell_force_n, plain.load_cell_force_n);
    // The plate was creeping at the end and the emulation starts at rest
    // from frame 0: its first velocity reference is within 1 mm/s of the
    // plate's last approach velocity (no jump in the reference).
    assert!(report.last_velocity_m_per_s.abs() <= plan.creep_speed_m_per_s + 1e-6);
    let (cmd, _) = EmulatorCore::new(&config, &frame0).step(&frame0);
    eprintln!(
        "approach: tare {} N; contact at {} m (expected {expected_contact_m} m); handover at {} m, \
         load cell {} N, last velocity {} m/s, {} cycles; tick 0 at {} m, {} N; first reference {} m/s",
        report.tare_offset_n,
        report.contact_position_m,
        report.handover_position_m,
        report.handover_load_cell_n,
        report.last_velocity_m_per_s,
        report.move_cycles,
        frame0.actuator_position_m,
        frame0.load_cell_force_n,
        cmd.value
    );
    assert!(
        (cmd.value - report.last_velocity_m_per_s).abs() <= 1e-3,
        "first reference {} m/s after {} m/s",
        cmd.value,
        report.last_velocity_m_per_s
    );
}

#[test]
fn an_approach_that_finds_no_corner_within_its_travel_is_refused_saying_so() {
    let (config, scenario) = load();
    let map = map();
    // The plate 0.3 m above the corner: more than the 0.2 m of travel.
    let plate = rig_can_peer::PlateSetup {
        plate_clearance_m: 0.3,
        ..rig_can_peer::PlateSetup::default()
    };
    let peer = CanPeer::new(map.clone(), &config, &scenario, PeerFaults::none())
        .with_plate(&config, &plate);
    let bus = InlinePeerBus::new(peer).expect("peer boots");
    let opts = IoOptions::new(config.sample_period_s(), Duration::from_secs(1));
    let mut rig = CanRig::new(map, bus, opts);
    rig.boot(Duration::from_secs(5)).expect("nodes boot");
    rig.enable_drive(Duration::from_secs(2))
        .expect("drive enabled");
    let start = rig.bus().peer.approach().position_m;
    let err = rig
        .approach(&plan(&config))
        .expect_err("no corner in reach");
    let text = err.to_string();
    assert!(
        text.starts_with(
            "plate approach refused: the static load was not reached within 0.2 m of travel"
        ) && text.contains("contact never"),
        "{text}"
    );
    // It stopped there: the plate went no further than the limit and a
    // step (20 um).
    let travel = start - rig.bus().peer.approach().position_m;
    assert!((0.2..=0.2 + 25e-6).contains(&travel), "{travel} m");
}
