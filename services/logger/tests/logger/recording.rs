//! What one logger records of a run, and how it ends.

use std::time::{Duration, Instant};

use rig_config::RigConfig;
use rig_msgs::ControllerKind;
use rig_msgs::topics;
use rig_msgs::{BrakeCommand, BrakeSelect, process_state, role, slot_event, status};
use rig_recording::{Recording, RecordingGap, gap_reason};

use crate::harness::*;

#[test]
fn the_logger_records_every_tick_of_a_run_and_closes_the_file_on_run_complete() {
    const TICKS: u64 = 600;
    let sandbox = Sandbox::new();
    let mut logger = sandbox.start_logger();
    let mut rig = Rig::open(&sandbox.ipc);
    rig.wait_for_logger(&mut logger, "READY", |b| b.state == process_state::READY);

    for tick in 0..TICKS {
        rig.tick(tick, true);
    }
    // The flow-control beat: the last frame written, nothing lost.
    let beat = rig.wait_for_logger(&mut logger, "RUNNING at the last tick", |b| {
        b.state == process_state::RUNNING && b.tick == TICKS - 1
    });
    assert_eq!(beat.lost_samples, 0);
    assert_eq!(beat.time_s, frame(TICKS - 1).time_s);
    rig.finish(TICKS);

    let status = logger.wait_exit();
    assert!(
        status.success(),
        "rig-logger exit {status}: {}",
        sandbox.logger_log()
    );

    let bytes = std::fs::metadata(sandbox.out()).expect("recording").len();
    let rec = Recording::read(sandbox.out()).expect("recording reads");
    assert!(!rec.torn_tail, "{:?}", rec.tail_error);
    assert_eq!(ticks(&rec.sensor), (0..=TICKS).collect::<Vec<_>>());
    assert_eq!(
        rec.sensor[..TICKS as usize],
        (0..TICKS).map(frame).collect::<Vec<_>>()[..],
        "frames bit for bit"
    );
    assert_ne!(rec.sensor[TICKS as usize].status & status::RUN_COMPLETE, 0);
    for (topic, n) in [
        ("actuator", rec.actuator.len()),
        ("emulator", rec.emulator.len()),
        ("brake", rec.brake.len()),
        ("sequence", rec.sequence.len()),
        ("safety", rec.safety.len()),
    ] {
        assert_eq!(n as u64, TICKS, "{topic}");
    }
    assert!(rec.brake[0].pressure_demand_bar.is_nan() && rec.brake[1].pressure_demand_bar == 80.0);
    // A steady beat every tick is recorded every 100 ticks (0, 100, ...,
    // 500); the closing record counts the rest.
    let plant_beats: Vec<u64> = rec
        .heartbeat
        .iter()
        .filter(|b| b.role == role::PLANT)
        .map(|b| b.tick)
        .collect();
    assert_eq!(plant_beats, [0, 100, 200, 300, 400, 500]);
    assert!(
        rec.heartbeat.iter().any(|b| b.role == role::LOGGER),
        "the logger records its own beats"
    );

    let meta = rec.logger.as_ref().expect("logger metadata");
    assert_eq!(meta.end, "run_complete");
    assert_eq!(meta.total_lost(), 0, "{meta:?}");
    assert_eq!(meta.topics[topics::SENSOR.name].messages, TICKS + 1);
    assert_eq!(meta.topics[topics::ACTUATOR.name].messages, TICKS);
    let beats = meta.topics[topics::HEARTBEAT.name];
    assert_eq!(beats.messages, rec.heartbeat.len() as u64, "{beats:?}");
    // The plant's 594 steady beats between the recorded ones (and maybe
    // some of the logger's own) are counted, not recorded.
    assert!(beats.unrecorded >= TICKS - 6, "{beats:?}");
    assert!(meta.cpu_ns.is_some(), "the logger's CPU time");
    assert_eq!(
        rec.metadata["rigstack.run"]["scenario"],
        repo("config/scenarios/abs-stop.toml").display().to_string()
    );

    let config = RigConfig::load(repo("config/rig.toml"), &[]).expect("config");
    let records = rec.tick_records(&config);
    assert_eq!(records.len() as u64, TICKS);
    assert_eq!(rec.incomplete_ticks(), 0);
    assert_eq!(records[10].load_cell_force_n, frame(10).load_cell_force_n);

    eprintln!(
        "recorded {TICKS} ticks ({} messages) in {bytes} B: {:.0} B per simulated second; {}",
        meta.total_messages(),
        bytes as f64 / (TICKS as f64 / RATE_HZ),
        sandbox
            .logger_log()
            .lines()
            .find(|l| l.contains("logger done"))
            .unwrap_or("")
    );

    let py = check_mcap_py(&sandbox.out(), false);
    assert_eq!(py["torn"], false);
    let topics = &py["topics"];
    assert_eq!(topics["rigstack/sensor"]["messages"], TICKS + 1);
    assert_eq!(
        topics["rigstack/sensor"]["schema"],
        "rigstack/msg/SensorFrame"
    );
    assert_eq!(topics["rigstack/sensor"]["schema_encoding"], "ros2msg");
    assert_eq!(topics["rigstack/sensor"]["message_encoding"], "cdr");
    for (topic, counts) in &meta.topics {
        let py_count = topics
            .get(topic)
            .map_or(0, |t| t["messages"].as_u64().unwrap_or(0));
        assert_eq!(py_count, counts.messages, "{topic}");
    }
    assert_eq!(py["metadata"]["rigstack.logger"]["total.lost"], "0");
}

#[test]
fn a_killed_logger_leaves_a_recording_readable_up_to_its_last_flush() {
    let sandbox = Sandbox::new();
    let mut logger = sandbox.start_logger();
    let mut rig = Rig::open(&sandbox.ipc);
    rig.wait_for_logger(&mut logger, "READY", |b| b.state == process_state::READY);

    // Publish at about the rig's rate until the file on disk holds frames
    // (a flush has happened mid-run) and more than 300 ms have passed.
    let start = Instant::now();
    let mut tick = 0;
    let mut on_disk = 0;
    while on_disk == 0 || start.elapsed() < Duration::from_millis(300) {
        assert!(start.elapsed() < DEADLINE, "the logger never flushed");
        rig.tick(tick, true);
        tick += 1;
        std::thread::sleep(Duration::from_millis(1));
        if tick.is_multiple_of(50) {
            on_disk = Recording::read(sandbox.out()).map_or(0, |r| r.sensor.len());
        }
    }
    for _ in 0..50 {
        rig.tick(tick, true);
        tick += 1;
    }
    let status = logger.kill();
    assert!(!status.success());

    let bytes = std::fs::metadata(sandbox.out()).expect("recording").len();
    let rec = Recording::read(sandbox.out()).expect("a torn recording still reads");
    assert!(rec.torn_tail);
    assert!(rec.logger.is_none(), "no closing record");
    let n = rec.sensor.len();
    assert!(
        n >= on_disk && n as u64 <= tick,
        "{n} frames read, {on_disk} seen on disk, {tick} published"
    );
    assert_eq!(
        ticks(&rec.sensor),
        (0..n as u64).collect::<Vec<_>>(),
        "a gapless prefix of the run"
    );
    assert_eq!(
        rec.sensor[..],
        (0..n as u64).map(frame).collect::<Vec<_>>()[..]
    );
    eprintln!(
        "killed after {tick} ticks published ({:.2} s wall): {n} frames readable, {bytes} B, tail: {:?}",
        start.elapsed().as_secs_f64(),
        rec.tail_error
    );

    let py = check_mcap_py(&sandbox.out(), true);
    let py_frames = py["topics"]["rigstack/sensor"]["messages"]
        .as_u64()
        .unwrap_or(0);
    assert!(
        py_frames > 0 && py_frames <= n as u64,
        "python read {py_frames} frames, Rust {n}"
    );
}

#[test]
fn sigterm_closes_the_file_with_the_lost_samples_counted_and_exits_0() {
    let sandbox = Sandbox::new();
    let mut logger = sandbox.start_logger();
    let mut rig = Rig::open(&sandbox.ipc);
    rig.wait_for_logger(&mut logger, "READY", |b| b.state == process_state::READY);

    // Ticks 40, 41 and 42 never get a sensor frame.
    for tick in 0..100 {
        rig.tick(tick, !(40..43).contains(&tick));
    }
    let beat = rig.wait_for_logger(&mut logger, "RUNNING at tick 99", |b| b.tick == 99);
    assert_eq!(beat.state, process_state::RUNNING);
    assert_eq!(beat.lost_samples, 3);
    logger.signal("TERM");
    let status = logger.wait_exit();
    assert!(
        status.success(),
        "rig-logger exit {status}: {}",
        sandbox.logger_log()
    );
    assert!(
        sandbox.logger_log().contains("samples lost"),
        "a warning on the gap"
    );

    let rec = Recording::read(sandbox.out()).expect("recording reads");
    assert!(!rec.torn_tail);
    let meta = rec.logger.as_ref().expect("logger metadata");
    assert_eq!(meta.end, "stopped");
    assert_eq!(meta.topics[topics::SENSOR.name].lost, 3);
    assert_eq!(meta.topics[topics::SENSOR.name].messages, 97);
    assert_eq!(meta.topics[topics::ACTUATOR.name].lost, 0);
    assert_eq!(meta.total_lost(), 3);
    assert_eq!(rec.incomplete_ticks(), 0, "no frame without its commands");
    let config = RigConfig::load(repo("config/rig.toml"), &[]).expect("config");
    assert_eq!(rec.tick_records(&config).len(), 97);
    // No silent loss: the gap is in the file.
    assert_eq!(
        rec.gaps,
        vec![RecordingGap::new(
            topics::SENSOR.name,
            40,
            42,
            gap_reason::NOT_RECEIVED
        )]
    );
    let py = check_mcap_py(&sandbox.out(), false);
    assert_eq!(py["continuity"]["rigstack/sensor"]["missing_ticks"], 3);
    assert_eq!(py["unrecorded_gap_ticks"], 0);
}

#[test]
fn the_logger_records_both_brake_slots_the_selection_and_the_swap() {
    const TICKS: u64 = 400;
    const SHADOW_FROM: u64 = 100;
    const SWAP_AT: u64 = 250;
    // The shadow trails the active controller by a few ticks.
    const SHADOW_LAG: u64 = 5;
    let sandbox = Sandbox::new();
    let mut logger = sandbox.start_logger();
    let mut rig = Rig::open(&sandbox.ipc);
    rig.wait_for_logger(&mut logger, "READY", |b| b.state == process_state::READY);

    let shadow = |tick: u64| BrakeCommand {
        tick,
        time_s: tick as f64 / RATE_HZ,
        supply_pressure_bar: 120.0,
        pressure_demand_bar: 70.0,
        controller: ControllerKind::SlipRegulator as u8,
        valves: if tick.is_multiple_of(4) { 1 } else { 0 },
        phase: 2,
        slot: 1,
        ..Default::default()
    };
    let select = BrakeSelect {
        sequence: 1,
        from_tick: SWAP_AT,
        active_slot: 1,
        standby_slot: 0,
        ..Default::default()
    };
    for tick in 0..TICKS {
        // The watchdog's decision: the selection takes effect at SWAP_AT.
        let (applied, event) = match tick {
            SWAP_AT => (1, slot_event::SWITCHED),
            t if t > SWAP_AT => (1, slot_event::NONE),
            _ => (0, slot_event::NONE),
        };
        rig.tick_with_slot(tick, true, applied, event);
        if tick >= SHADOW_FROM + SHADOW_LAG {
            rig.shadow_brake
                .send(shadow(tick - SHADOW_LAG))
                .expect("send");
        }
        if tick == SWAP_AT - 50 {
            rig.brake_select.send(select).expect("send");
        }
    }
    for tick in TICKS - SHADOW_LAG..TICKS {
        rig.shadow_brake.send(shadow(tick)).expect("send");
    }
    rig.wait_for_logger(&mut logger, "RUNNING at the last tick", |b| {
        b.state == process_state::RUNNING && b.tick == TICKS - 1
    });
    rig.finish(TICKS);
    let status = logger.wait_exit();
    assert!(
        status.success(),
        "rig-logger exit {status}: {}",
        sandbox.logger_log()
    );

    let rec = Recording::read(sandbox.out()).expect("recording reads");
    assert_eq!(rec.brake_select, vec![select]);
    let slot_ticks = |slot: u8| rec.brake.iter().filter(|b| b.slot == slot).count() as u64;
    assert_eq!(slot_ticks(0), TICKS);
    assert_eq!(slot_ticks(1), TICKS - SHADOW_FROM);
    let meta = rec.logger.as_ref().expect("logger metadata");
    assert_eq!(
        meta.topics[topics::BRAKE.name].lost,
        0,
        "a lagging slot loses nothing"
    );
    assert_eq!(meta.topics[topics::BRAKE_SELECT.name].messages, 1);
    assert!(rec.gaps.is_empty(), "{:?}", rec.gaps);

    let swaps = rec.controller_swaps();
    assert_eq!(swaps.len(), 1, "{swaps:?}");
    assert_eq!(
        (
            swaps[0].tick,
            swaps[0].from_slot,
            swaps[0].to_slot,
            swaps[0].from_controller.as_str(),
            swaps[0].to_controller.as_str(),
            swaps[0].selected
        ),
        (SWAP_AT, 0, 1, "rule_based", "slip_regulator", true)
    );
    let shadow_runs = rec.shadow_comparison();
    assert_eq!(shadow_runs.len(), 1, "{shadow_runs:?}");
    assert_eq!(
        (shadow_runs[0].first_tick, shadow_runs[0].last_tick),
        (SHADOW_FROM, TICKS - 1)
    );
    // Slot 0 holds (valves 1) throughout; the shadow holds on every 4th tick.
    assert_eq!(shadow_runs[0].valve_agreement, 0.25);
    let config = RigConfig::load(repo("config/rig.toml"), &[]).expect("config");
    let records = rec.tick_records(&config);
    assert_eq!(records.len() as u64, TICKS);
    assert_eq!(
        records[SWAP_AT as usize - 1].controller,
        ControllerKind::RuleBased
    );
    assert_eq!(
        records[SWAP_AT as usize].controller,
        ControllerKind::SlipRegulator
    );
    assert_eq!(records[SWAP_AT as usize].pressure_demand_bar, 70.0);

    let py = check_mcap_py(&sandbox.out(), false);
    assert_eq!(py["unrecorded_gap_ticks"], 0);
    let swaps = py["swaps"].as_array().expect("swaps");
    assert_eq!(swaps.len(), 1);
    assert_eq!(swaps[0]["tick"], SWAP_AT);
    assert_eq!(swaps[0]["from_slot"], 0);
    assert_eq!(swaps[0]["to_slot"], 1);
    assert_eq!(swaps[0]["selected"], true, "the decision says SWITCHED");
    assert_eq!(swaps[0]["to_controller"], "slip_regulator");
    assert_eq!(py["topics"]["rigstack/brake_select"]["messages"], 1);
}

#[test]
fn a_logger_whose_disk_is_full_exits_with_the_disk_full_code_and_says_so() {
    let sandbox = Sandbox::new();
    // Writes to /dev/full fail with ENOSPC, as on a full disk.
    let out = sandbox.dir.path().join("full.mcap");
    std::os::unix::fs::symlink("/dev/full", &out).expect("symlink");
    let mut logger = sandbox.start_logger_to(&out, &sandbox.log());
    let status = logger.wait_exit();
    let log = sandbox.logger_log();
    assert_eq!(
        status.code(),
        Some(i32::from(rig_node::process::DISK_FULL)),
        "rig-logger exit {status}: {log}"
    );
    assert!(log.contains("disk full"), "{log}");
    assert!(log.contains("No space left on device"), "{log}");
}
