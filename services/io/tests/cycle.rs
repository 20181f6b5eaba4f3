//! The I/O backend's cycle on an in-memory bus, against the CAN peer (the
//! plant models behind the CAN map) in the same thread: deterministic, no
//! iceoryx2, no wall clock. The loop below is the lockstep tick owner's
//! order: sample tick k, the emulator and the braking controller answer
//! frame k, apply.

use std::time::Duration;

use rig_analysis::sim::Simulation;
use rig_analysis::summary::Summary;
use rig_can::RigCanMap;
use rig_can_peer::{CanPeer, InlinePeerBus, PeerFaults};
use rig_config::ConfigSource;
use rig_config::RigConfig;
use rig_config::scenario::Scenario;
use rig_io::{ApproachPlan, CanRig, Feedback, IoOptions, LinkCause};
use rig_model::cores::{BrakeCore, EmulatorCore, max_ticks, run_complete};
use rig_model::record::{PlantInternals, TickRecord, tick_record};
use rig_msgs::ValveState;
use rig_msgs::{ActuatorCommand, BrakeCommand, IDLE_TICK_BASE, SensorFrame, status};
use rig_node::session::Corner;
use rig_tick::{FailSafe, RigBackend, SafeStateCause};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

fn load(name: &str) -> (RigConfig, Scenario) {
    let scenario =
        Scenario::load(format!("{ROOT}/config/scenarios/{name}.toml")).expect("scenario");
    let source = ConfigSource::read(format!("{ROOT}/config/rig.toml")).expect("config");
    let config = scenario.rig_config(&source, &[]).expect("valid");
    (config, scenario)
}

fn map() -> RigCanMap {
    RigCanMap::from_dbc_file(format!("{ROOT}/config/rig.dbc").as_ref()).expect("rig.dbc")
}

fn rig(config: &RigConfig, scenario: &Scenario, faults: PeerFaults) -> CanRig<InlinePeerBus> {
    let map = map();
    let peer = CanPeer::new(map.clone(), config, scenario, faults);
    let bus = InlinePeerBus::new(peer).expect("peer boots");
    // The inline bus closes a tick's window as soon as the peer is quiet.
    let opts = IoOptions::new(config.sample_period_s(), Duration::from_secs(1));
    let mut rig = CanRig::new(map, bus, opts);
    rig.boot(Duration::from_secs(5)).expect("nodes boot");
    rig.enable_drive(Duration::from_secs(2))
        .expect("drive enabled");
    rig.approach(&plan(config)).expect("plate on the corner");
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

/// What one tick of the loop saw and sent.
struct Tick {
    frame: SensorFrame,
    record: TickRecord,
}

/// Runs the lockstep loop to the end of the run; `tamper` may change the
/// tick's commands (a dead emulator) and enter the safe state.
fn run(
    config: &RigConfig,
    scenario: &Scenario,
    rig: &mut CanRig<InlinePeerBus>,
    mut tamper: impl FnMut(u64, &mut CanRig<InlinePeerBus>, &mut ActuatorCommand, &mut BrakeCommand),
) -> Vec<Tick> {
    let rate = config.emulation.rate_hz;
    let max = max_ticks(config, scenario);
    let first = rig.sample(0, 0.0).expect("tick 0");
    let mut emulator = EmulatorCore::new(config, &first);
    let mut brake_core = BrakeCore::new(config, scenario);
    let mut out = Vec::new();
    let mut frame = first;
    loop {
        let (mut actuator, emulated) = emulator.step(&frame);
        let (mut brake, _) = brake_core.step(&frame);
        tamper(frame.tick, rig, &mut actuator, &mut brake);
        rig.apply(&actuator, &brake).expect("apply");
        let record = tick_record(
            config,
            &frame,
            &emulated,
            &actuator,
            &brake,
            PlantInternals::UNKNOWN,
        );
        out.push(Tick { frame, record });
        if run_complete(&frame, &brake, max) {
            return out;
        }
        let k = frame.tick + 1;
        frame = rig.sample(k, k as f64 / rate).expect("sample");
    }
}

fn records(ticks: &[Tick]) -> Vec<TickRecord> {
    ticks.iter().map(|t| t.record).collect()
}

#[test]
fn an_abs_stop_over_can_matches_the_plant_run_within_the_stated_tolerances() {
    let (config, scenario) = load("abs-stop");
    let mut rig = rig(&config, &scenario, PeerFaults::none());
    let ticks = run(&config, &scenario, &mut rig, |_, _, _, _| {});
    let over_can = Summary::from_records(&records(&ticks), &config, &scenario);
    let plant = Summary::from_records(
        &Simulation::new(config.clone(), &scenario).run(|_, _| {}),
        &config,
        &scenario,
    );
    // Nothing went wrong on the bus.
    let stats = rig.stats();
    assert_eq!(stats.run.degraded_ticks, 0, "{:?}", stats.run.missing);
    assert_eq!(stats.run.faults.total(), 0);
    assert_eq!(stats.run.late_frames, 0);
    assert!(ticks.iter().all(|t| t.frame.status & status::DEGRADED == 0));
    let peer = rig.bus().peer.stats();
    assert_eq!(
        peer.stale_drive_commands, 0,
        "every tick ran on its own RPDO"
    );
    assert_eq!(peer.stale_valve_commands, 0);
    assert_eq!(peer.saturated, 0);
    // Tolerances: the map quantises every signal (position and velocity
    // 0.1 um(/s), force 1 mN, wheel 1e-4 rad/s, pressure 0.01 bar, distance
    // 1 um), far below what moves the ABS controller's threshold crossings,
    // so the stop is the same stop: distance within 1 mm, stop time within
    // one tick, ABS cycle rate within 1%, the same tick count within one.
    // (Measured: 65 nm apart, identical stop time, cycles and ticks.)
    let (d_can, d_plant) = (
        over_can.stopping_distance_m.expect("stopped over CAN"),
        plant.stopping_distance_m.expect("stopped in the plant run"),
    );
    let (t_can, t_plant) = (
        over_can.stop_time_s.expect("stop time"),
        plant.stop_time_s.expect("stop time"),
    );
    eprintln!(
        "stopping distance {d_can:.9} m over CAN vs {d_plant:.9} m ({:+.3e} m); stop time {t_can:.3} s vs {t_plant:.3} s; ticks {} vs {}; ABS cycles/s {:?} vs {:?}",
        d_can - d_plant,
        over_can.ticks,
        plant.ticks,
        over_can.abs_cycles_per_s,
        plant.abs_cycles_per_s
    );
    assert!((d_can - d_plant).abs() <= 1e-3, "{d_can} vs {d_plant}");
    assert!(
        (t_can - t_plant).abs() <= 1.0e-3 + 1e-9,
        "{t_can} vs {t_plant}"
    );
    assert!(over_can.ticks.abs_diff(plant.ticks) <= 1);
    assert_eq!(
        over_can.wheel_locked_above_cutoff,
        plant.wheel_locked_above_cutoff
    );
    assert!(!over_can.diverged);
    let cycles = (
        over_can.abs_cycles_per_s.expect("ABS cycled"),
        plant.abs_cycles_per_s.expect("ABS cycled"),
    );
    assert!((cycles.0 - cycles.1).abs() <= 0.01 * cycles.1, "{cycles:?}");
}

#[test]
fn the_first_frames_over_can_equal_the_plants_sensors_within_half_an_lsb() {
    let (config, scenario) = load("abs-stop");
    let mut rig = rig(&config, &scenario, PeerFaults::none());
    let frame = rig.sample(0, 0.0).expect("tick 0");
    let truth = rig.bus().peer.plant().sensors();
    let close = |a: f64, b: f64, lsb: f64| (a - b).abs() <= 0.5 * lsb + 1e-12;
    assert!(close(
        frame.actuator_position_m,
        truth.actuator_position_m,
        1e-7
    ));
    assert!(close(
        frame.actuator_velocity_m_per_s,
        truth.actuator_velocity_m_per_s,
        1e-7
    ));
    assert!(close(
        frame.load_cell_force_n,
        truth.load_cell_force_n,
        1e-3
    ));
    assert!(close(
        frame.wheel_speed_rad_per_s,
        truth.wheel_speed_rad_per_s,
        1e-4
    ));
    assert!(close(
        frame.drum_speed_m_per_s,
        truth.drum_speed_m_per_s,
        1e-6
    ));
    assert!(close(
        frame.brake_pressure_bar,
        truth.brake_pressure_bar,
        1e-2
    ));
    assert!(close(frame.drum_distance_m, truth.drum_distance_m, 1e-6));
    assert_eq!(frame.tick, 0);
    assert_eq!(frame.status & status::DEGRADED, 0);
}

#[test]
fn a_missing_daq_frame_is_marked_degraded_and_counted_and_its_values_are_held_not_invented() {
    let (config, scenario) = load("abs-stop");
    let faults = PeerFaults {
        drop_daq_every: Some(250),
        ..PeerFaults::none()
    };
    let mut rig = rig(&config, &scenario, faults);
    let ticks = run(&config, &scenario, &mut rig, |_, _, _, _| {});
    let dropped: Vec<u64> = ticks
        .iter()
        .map(|t| t.frame.tick)
        .filter(|k| *k > 0 && k % 250 == 0)
        .collect();
    assert!(dropped.len() >= 4, "the run is long enough to drop some");
    for t in &ticks {
        let k = t.frame.tick;
        let degraded = t.frame.status & status::DEGRADED != 0;
        assert_eq!(
            degraded,
            dropped.contains(&k),
            "tick {k}: DEGRADED only where the DAQ was lost"
        );
        if dropped.contains(&k) {
            let before = &ticks[k as usize - 1].frame;
            // Held exactly: the previous tick's values, nothing extrapolated.
            assert_eq!(t.frame.load_cell_force_n, before.load_cell_force_n);
            assert_eq!(t.frame.wheel_speed_rad_per_s, before.wheel_speed_rad_per_s);
            assert_eq!(t.frame.drum_speed_m_per_s, before.drum_speed_m_per_s);
            assert_eq!(t.frame.drum_distance_m, before.drum_distance_m);
            assert_eq!(t.frame.brake_pressure_bar, before.brake_pressure_bar);
            // The drive's data still came.
            assert!(t.frame.actuator_position_m.is_finite());
        }
    }
    let stats = rig.stats();
    let n = dropped.len() as u64;
    assert_eq!(stats.run.degraded_ticks, n);
    for f in [
        Feedback::DaqForceWheel,
        Feedback::DaqDrumBrake,
        Feedback::DaqDistance,
    ] {
        assert_eq!(stats.run.missing[f as usize], n, "{}", f.name());
    }
    assert_eq!(stats.run.missing[Feedback::DrivePosition as usize], 0);
    assert!(
        !rig.in_safe_state(),
        "a lost frame now and then is no reason to stop"
    );
}

#[test]
fn an_error_frame_is_counted_and_degrades_the_tick_that_reads_it() {
    let (config, scenario) = load("abs-stop");
    let faults = PeerFaults {
        error_frame_at: vec![100, 300],
        ..PeerFaults::none()
    };
    let mut rig = rig(&config, &scenario, faults);
    let ticks = run(&config, &scenario, &mut rig, |_, _, _, _| {});
    let stats = rig.stats();
    assert_eq!(stats.run.faults.error_frame, 2);
    assert_eq!(stats.run.faults.total(), 2);
    assert_eq!(stats.run.degraded_ticks, 2);
    // The error frame follows tick k's TPDOs, so tick k+1's collection reads it.
    let degraded: Vec<u64> = ticks
        .iter()
        .filter(|t| t.frame.status & status::DEGRADED != 0)
        .map(|t| t.frame.tick)
        .collect();
    assert_eq!(degraded, [101, 301]);
    assert!(
        !rig.in_safe_state(),
        "an error frame alone is no reason to stop"
    );
}

#[test]
fn wrong_dlc_out_of_range_and_unknown_ids_are_each_counted_as_their_own_kind() {
    let (config, scenario) = load("abs-stop");
    let faults = PeerFaults {
        wrong_dlc_at: vec![50],
        out_of_range_at: vec![60, 61],
        unknown_id_at: vec![70],
        ..PeerFaults::none()
    };
    let mut rig = rig(&config, &scenario, faults);
    let ticks = run(&config, &scenario, &mut rig, |_, _, _, _| {});
    let f = rig.stats().run.faults;
    assert_eq!((f.wrong_dlc, f.out_of_range, f.unknown_id), (1, 2, 1));
    assert_eq!(f.total(), 4);
    // A rejected DAQ TPDO2 leaves its fields held and the tick degraded.
    for k in [50u64, 60, 61] {
        let t = &ticks[k as usize];
        assert_ne!(t.frame.status & status::DEGRADED, 0, "tick {k}");
        let before = &ticks[k as usize - 1].frame;
        assert_eq!(
            t.frame.brake_pressure_bar, before.brake_pressure_bar,
            "tick {k}: held"
        );
        assert_eq!(
            t.frame.drum_speed_m_per_s, before.drum_speed_m_per_s,
            "tick {k}: held"
        );
    }
    assert_eq!(rig.stats().run.missing[Feedback::DaqDrumBrake as usize], 3);
}

#[test]
fn bus_off_puts_the_rig_in_its_safe_state_on_its_own() {
    let (config, scenario) = load("abs-stop");
    let faults = PeerFaults {
        bus_off_at: vec![200],
        ..PeerFaults::none()
    };
    let mut rig = rig(&config, &scenario, faults);
    let ticks = run(&config, &scenario, &mut rig, |_, _, _, _| {});
    assert_eq!(rig.stats().run.faults.bus_off, 1);
    assert_eq!(rig.stats().link_cause, Some(LinkCause::BusOff));
    assert_eq!(rig.stats().safe_state_at, Some(201));
    assert!(ticks[202].frame.status & status::SAFE_STATE != 0);
    let peer = &rig.bus().peer;
    assert!(peer.plant().in_safe_state(), "the e-stop reached the rig");
    let valves = peer.last_valves().expect("valve RPDOs");
    assert!(valves.estop);
    assert_eq!(valves.valves, ValveState::Dump);
    assert_eq!(valves.supply_pressure_bar, 0.0);
}

#[test]
fn a_silent_drive_puts_the_rig_in_its_safe_state_after_the_configured_ticks() {
    let (config, scenario) = load("abs-stop");
    let faults = PeerFaults {
        drive_silent_from: Some(300),
        ..PeerFaults::none()
    };
    let mut rig = rig(&config, &scenario, faults);
    let ticks = run(&config, &scenario, &mut rig, |_, _, _, _| {});
    let limit = u64::from(IoOptions::new(0.001, Duration::ZERO).max_silent_ticks);
    let stats = rig.stats();
    assert_eq!(stats.link_cause, Some(LinkCause::FeedbackLost));
    // Missing at ticks 300.., the limit exceeded at the (limit+1)th miss.
    assert_eq!(stats.safe_state_at, Some(300 + limit));
    let held = ticks[299].frame.actuator_position_m;
    for t in &ticks[300..] {
        assert_eq!(
            t.frame.actuator_position_m, held,
            "tick {}: held, never invented",
            t.frame.tick
        );
        assert_ne!(t.frame.status & status::DEGRADED, 0);
    }
    assert!(rig.bus().peer.plant().in_safe_state());
}

/// The tick owner's realtime fail-safe fed as the loop would feed it: the
/// actuator command's tick stops at `dead_at`, or the watchdog's does.
fn fail_safe_run(
    command_dead_at: Option<u64>,
    watchdog_dead_at: Option<u64>,
) -> (CanRig<InlinePeerBus>, Vec<Tick>, FailSafe) {
    let (config, scenario) = load("abs-stop");
    let mut rig = rig(&config, &scenario, PeerFaults::none());
    let fail_safe = FailSafe::realtime(config.emulation.rate_hz);
    let mut newest_command: Option<ActuatorCommand> = None;
    let ticks = run(&config, &scenario, &mut rig, |k, rig, actuator, _brake| {
        if command_dead_at.is_some_and(|d| k >= d) {
            // The emulator is gone: the newest command is the last one it sent.
            *actuator = newest_command.expect("a command before it died");
        } else {
            newest_command = Some(*actuator);
        }
        let safety_tick = match watchdog_dead_at {
            Some(d) if k >= d => d - 1,
            _ => k,
        };
        if !rig.in_safe_state()
            && fail_safe
                .check(k, newest_command.map(|c| c.tick), Some(safety_tick))
                .is_some()
        {
            rig.enter_safe_state().expect("safe state");
        }
    });
    (rig, ticks, fail_safe)
}

#[test]
fn a_stale_actuator_command_puts_the_rig_in_its_safe_state_within_the_configured_time() {
    let dead_at = 1000;
    let (rig, ticks, fail_safe) = fail_safe_run(Some(dead_at), None);
    assert_eq!(
        fail_safe.check(
            dead_at + fail_safe.max_command_age_ticks,
            Some(dead_at - 1),
            Some(0)
        ),
        Some(SafeStateCause::StaleActuatorCommand)
    );
    let at = rig.stats().safe_state_at.expect("safe state entered");
    assert_eq!(
        at,
        dead_at - 1 + fail_safe.max_command_age_ticks + 1,
        "the first tick past the limit"
    );
    assert!(ticks[at as usize + 1].frame.status & status::SAFE_STATE != 0);
    let peer = &rig.bus().peer;
    assert!(peer.plant().in_safe_state());
    let valves = peer.last_valves().expect("valve RPDOs");
    assert!(valves.estop && valves.valves == ValveState::Dump && valves.supply_pressure_bar == 0.0);
    assert_eq!(
        peer.last_drive().map(|d| d.target),
        Some(0.0),
        "ramped to zero by the end"
    );
}

#[test]
fn a_lost_watchdog_puts_the_rig_in_its_safe_state() {
    let dead_at = 800;
    let (rig, _, fail_safe) = fail_safe_run(None, Some(dead_at));
    let at = rig.stats().safe_state_at.expect("safe state entered");
    assert_eq!(at, dead_at - 1 + fail_safe.max_safety_age_ticks + 1);
    assert!(rig.bus().peer.last_valves().is_some_and(|v| v.estop));
}

#[test]
fn the_fail_safe_ramps_the_velocity_reference_to_zero_within_the_deceleration_limit() {
    let (config, scenario) = load("abs-stop");
    let mut rig = rig(&config, &scenario, PeerFaults::none());
    let period = config.sample_period_s();
    let step = IoOptions::new(period, Duration::ZERO).fail_safe_decel_m_per_s2 * period;
    let moving = ActuatorCommand {
        value: 0.3,
        ..ActuatorCommand::default()
    };
    rig.sample(0, 0.0).expect("tick 0");
    rig.apply(&moving, &BrakeCommand::default()).expect("apply");
    rig.enter_safe_state().expect("safe");
    rig.bus_mut().settle().expect("peer reads its RPDOs");
    let mut targets = vec![rig.bus().peer.last_drive().map(|d| d.target)];
    for k in 1..40u64 {
        rig.sample(k, k as f64 * period).expect("sample");
        // Whatever the emulator still says is ignored in the safe state.
        rig.apply(&moving, &BrakeCommand::default()).expect("apply");
        rig.bus_mut().settle().expect("peer reads its RPDOs");
        targets.push(rig.bus().peer.last_drive().map(|d| d.target));
    }
    let targets: Vec<f64> = targets
        .into_iter()
        .map(|t| t.expect("a drive RPDO"))
        .collect();
    let mut previous = 0.3;
    for t in &targets {
        assert!(
            previous - t <= step + 1e-7,
            "{previous} -> {t}: faster than the limit"
        );
        assert!(
            *t <= previous + 1e-12 && *t >= -1e-12,
            "{previous} -> {t}: monotone to zero"
        );
        previous = *t;
    }
    assert_eq!(targets.last().copied(), Some(0.0));
    assert!(
        targets.iter().filter(|t| **t > 0.0).count() >= 25,
        "a ramp, not a step: {targets:?}"
    );
}

#[test]
fn the_locked_wheel_stops_over_can_match_the_plant_run_too() {
    for name in ["locked-wheel", "locked-wheel-load-transfer"] {
        let (config, scenario) = load(name);
        let mut rig = rig(&config, &scenario, PeerFaults::none());
        let ticks = run(&config, &scenario, &mut rig, |_, _, _, _| {});
        let over_can = Summary::from_records(&records(&ticks), &config, &scenario);
        let plant = Summary::from_records(
            &Simulation::new(config.clone(), &scenario).run(|_, _| {}),
            &config,
            &scenario,
        );
        let d = (
            over_can.stopping_distance_m.expect("stopped"),
            plant.stopping_distance_m.expect("stopped"),
        );
        let t = (
            over_can.stop_time_s.expect("stop"),
            plant.stop_time_s.expect("stop"),
        );
        eprintln!(
            "{name}: stopping distance {:.9} vs {:.9} m, stop time {} vs {} s",
            d.0, d.1, t.0, t.1
        );
        assert!((d.0 - d.1).abs() <= 1e-3, "{name}: {d:?}");
        assert!((t.0 - t.1).abs() <= 1.0e-3 + 1e-9, "{name}: {t:?}");
        assert_eq!(
            over_can.peak_load_transfer_n.is_some(),
            plant.peak_load_transfer_n.is_some()
        );
        if let (Some(a), Some(b)) = (over_can.peak_load_transfer_n, plant.peak_load_transfer_n) {
            assert!(
                (a - b).abs() <= 0.01 * b.abs().max(1.0),
                "{name}: load transfer {a} vs {b}"
            );
        }
        assert_eq!(rig.stats().run.degraded_ticks, 0, "{name}");
    }
}

/// Idle ticks `IDLE_TICK_BASE + n`, `n` in `ns`, as a realtime session's
/// tick owner runs them between runs: the bus cycled, the brake released,
/// the actuator held (velocity zero).
fn idle(rig: &mut CanRig<InlinePeerBus>, ns: std::ops::Range<u64>, period_s: f64) {
    for n in ns {
        let tick = IDLE_TICK_BASE + n;
        let frame = rig.sample(tick, n as f64 * period_s).expect("idle tick");
        assert_eq!(frame.status & status::DEGRADED, 0, "idle tick {n}");
        let actuator = ActuatorCommand {
            tick,
            time_s: frame.time_s,
            ..ActuatorCommand::default()
        };
        let brake = BrakeCommand::released(tick, frame.time_s);
        rig.apply(&actuator, &brake).expect("apply");
    }
}

#[test]
fn in_a_session_the_idle_ticks_are_counted_apart_from_the_run_and_each_run_counts_afresh() {
    let (config, scenario) = load("abs-stop");
    let mut rig = rig(&config, &scenario, PeerFaults::none());
    let period = config.sample_period_s();
    let outside = rig.stats().frames_sent_outside_run;
    idle(&mut rig, 0..250, period);
    rig.start_run(&config, &scenario, Corner::Carried)
        .expect("run starts");
    let ticks = run(&config, &scenario, &mut rig, |_, _, _, _| {});
    rig.end_run().expect("run ends");
    idle(&mut rig, 250..400, period);
    rig.end_ticks();

    // Per tick: SYNC and the two RPDOs out, the five TPDOs in, the run's
    // and the idle ticks' alike.
    let n = ticks.len() as u64;
    let stats = rig.stats();
    let (run, idle_counts) = (&stats.run, &stats.idle);
    assert_eq!(run.ticks, n);
    assert_eq!((run.frames_sent, run.frames_received), (3 * n, 5 * n));
    assert_eq!(run.sync_to_frame.map(|l| l.samples), Some(n));
    assert_eq!(run.degraded_ticks, 0, "{:?}", run.missing);
    assert_eq!(idle_counts.ticks, 400);
    assert_eq!(stats.idle_ticks_before_run, 250);
    assert_eq!(
        (idle_counts.frames_sent, idle_counts.frames_received),
        (3 * 400, 5 * 400)
    );
    assert_eq!(idle_counts.sync_to_frame.map(|l| l.samples), Some(400));
    assert_eq!(
        stats.frames_sent_outside_run, outside,
        "idle ticks are ticks, not cycles outside them"
    );
    assert!(run.wall_s > 0.0 && idle_counts.wall_s > 0.0, "{stats:?}");
    // The SYNCs the peer saw: the bring-up's and approach's, then one per tick.
    let peer = rig.bus().peer.stats();
    assert_eq!(peer.syncs, n + 400, "{peer:?}");

    // The next run's counts start at zero; the idle ticks' go on.
    rig.start_run(&config, &scenario, Corner::Carried)
        .expect("second run");
    let t = rig.stats().run.ticks;
    assert_eq!(t, 0);
    for k in 0..10u64 {
        rig.sample(k, k as f64 * period).expect("sample");
        rig.apply(&ActuatorCommand::default(), &BrakeCommand::default())
            .expect("apply");
    }
    let stats = rig.stats();
    assert_eq!(stats.run.ticks, 10);
    assert_eq!(stats.run.frames_sent, 30);
    assert_eq!(stats.run.sync_to_frame.map(|l| l.samples), Some(10));
    assert_eq!(stats.idle.ticks, 400);
    assert_eq!(stats.idle_ticks_before_run, 400);
}

#[test]
fn the_peer_serves_a_bus_from_its_own_thread_until_nmt_stop() {
    use rig_can::MemoryBus;
    use rig_node::process::StopFlag;

    let (config, scenario) = load("abs-stop");
    let (io_end, mut peer_end) = MemoryBus::pair();
    let mut peer = CanPeer::new(map(), &config, &scenario, PeerFaults::none());
    let stop = StopFlag::install().expect("signal handlers");
    let server = std::thread::spawn(move || {
        rig_can_peer::serve(
            &mut peer,
            &mut peer_end,
            &stop,
            Some(Duration::from_secs(60)),
        )
        .map(|()| *peer.stats())
    });
    // Frames come from another thread now: a generous window, so a loaded
    // machine cannot make a frame late (nothing here is timed).
    let opts = IoOptions::new(config.sample_period_s(), Duration::from_secs(10));
    let mut rig = CanRig::new(map(), io_end, opts);
    rig.boot(Duration::from_secs(30)).expect("nodes boot");
    rig.enable_drive(Duration::from_secs(10))
        .expect("drive enabled");
    rig.approach(&plan(&config)).expect("plate on the corner");
    let period = config.sample_period_s();
    for k in 0..300u64 {
        let frame = rig.sample(k, k as f64 * period).expect("sample");
        assert_eq!(frame.status & status::DEGRADED, 0, "tick {k}");
        rig.apply(
            &ActuatorCommand {
                tick: k,
                ..ActuatorCommand::default()
            },
            &BrakeCommand::default(),
        )
        .expect("apply");
    }
    rig.shutdown().expect("NMT stop");
    let peer = server.join().expect("peer thread").expect("peer ran");
    assert_eq!(peer.syncs, 300);
    assert_eq!(peer.advances, 299);
    assert_eq!(rig.stats().run.frames_received, 300 * 5);
    assert_eq!(rig.stats().run.sync_to_frame.map(|l| l.samples), Some(300));
}
