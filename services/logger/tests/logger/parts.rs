//! A restarted logger's parts, their merge, and the gaps check_mcap.py finds.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use rig_config::RigConfig;
use rig_msgs::process_state;
use rig_msgs::topics;
use rig_recording::{
    GAP_TOPIC, Recording, RecordingGap, RecordingWriter, TICK_TOPICS, gap_reason, merge_segments,
    part_path,
};

use crate::harness::*;

#[test]
fn a_logger_killed_mid_run_and_restarted_leaves_parts_that_merge_with_the_gap_recorded() {
    let sandbox = Sandbox::new();
    let dir = sandbox.dir.path();
    let part0 = part_path(dir, 0);
    let part1 = part_path(dir, 1);
    let mut logger = sandbox.start_logger_to(&part0, &dir.join("logger.part00.log"));
    let mut rig = Rig::open(&sandbox.ipc);
    rig.wait_for_logger(&mut logger, "READY", |b| b.state == process_state::READY);

    // Run until part 0 on disk holds frames (a flush has happened), then a
    // little more, then SIGKILL.
    let start = Instant::now();
    let mut tick = 0;
    let mut on_disk = 0;
    while on_disk == 0 {
        assert!(start.elapsed() < DEADLINE, "the logger never flushed");
        rig.tick(tick, true);
        tick += 1;
        std::thread::sleep(Duration::from_millis(1));
        if tick.is_multiple_of(50) {
            on_disk = Recording::read(&part0).map_or(0, |r| r.sensor.len());
        }
    }
    for _ in 0..50 {
        rig.tick(tick, true);
        tick += 1;
    }
    assert!(!logger.kill().success());
    let killed_at = tick;

    // The run goes on without a logger, then the supervisor starts part 1.
    for _ in 0..100 {
        rig.tick(tick, true);
        tick += 1;
    }
    let mut logger = sandbox.start_logger_to(&part1, &dir.join("logger.part01.log"));
    let pid = logger.pid();
    rig.wait_for_logger(&mut logger, "the new logger READY", |b| {
        b.pid == pid && b.state == process_state::READY
    });
    let restarted_at = tick;
    let end = tick + 300;
    while tick < end {
        rig.tick(tick, true);
        tick += 1;
    }
    rig.wait_for_logger(&mut logger, "RUNNING at the last tick", |b| {
        b.pid == pid && b.state == process_state::RUNNING && b.tick == end - 1
    });
    rig.finish(end);
    let status = logger.wait_exit();
    assert!(status.success(), "rig-logger part 1 exit {status}");

    let torn = Recording::read(&part0).expect("part 0 reads");
    assert!(torn.torn_tail);
    let second = Recording::read(&part1).expect("part 1 reads");
    assert!(!second.torn_tail);
    assert!(
        second.gaps.is_empty(),
        "a restarted logger counts no gap before its first tick"
    );
    assert_eq!(second.logger.as_ref().map(|m| m.total_lost()), Some(0));
    let first_after = second.sensor[0].tick;
    assert!(
        first_after >= restarted_at,
        "{first_after} < {restarted_at}"
    );

    let merged_path = dir.join("recording.mcap");
    let report = merge_segments(&[part0.clone(), part1.clone()], &merged_path).expect("merges");
    assert_eq!(report.parts, 2);
    assert_eq!(report.torn_parts, vec![0]);
    let rec = Recording::read(&merged_path).expect("merged recording reads");
    assert!(!rec.torn_tail, "{:?}", rec.tail_error);
    assert_eq!(rec.gaps, report.gaps);

    // Every frame of both parts, in order.
    assert_eq!(
        ticks(&rec.sensor),
        [ticks(&torn.sensor), ticks(&second.sensor)].concat()
    );
    let last_before = torn
        .sensor
        .last()
        .map(|f| f.tick)
        .expect("part 0 has frames");
    let sensor_gap = rec
        .gaps
        .iter()
        .find(|g| g.topic == topics::SENSOR.name)
        .expect("a sensor gap record");
    assert_eq!(
        *sensor_gap,
        RecordingGap::new(
            topics::SENSOR.name,
            last_before + 1,
            first_after - 1,
            gap_reason::TORN
        )
    );
    assert!(
        sensor_gap.first_missing_tick <= killed_at
            && sensor_gap.last_missing_tick >= killed_at + 99,
        "the ticks published while no logger ran are in the gap: {sensor_gap:?}, killed at {killed_at}"
    );
    for topic in TICK_TOPICS {
        assert!(
            rec.gaps
                .iter()
                .any(|g| g.topic == topic && g.reason == gap_reason::TORN),
            "{topic} has its gap record"
        );
    }
    let meta = rec.logger.as_ref().expect("merged logger record");
    assert_eq!(meta.end, "run_complete");
    assert_eq!(
        meta.topics[topics::SENSOR.name].lost,
        sensor_gap.missing_ticks
    );
    assert_eq!(rec.metadata["rigstack.logger.part00"]["part.torn"], "true");
    assert_ne!(
        rec.metadata["rigstack.run.part00"]["logger_pid"],
        rec.metadata["rigstack.run.part01"]["logger_pid"]
    );
    let config = RigConfig::load(repo("config/rig.toml"), &[]).expect("config");
    let records = rec.tick_records(&config);
    assert!(
        rec.incomplete_ticks() <= 1,
        "at most the tick the kill cut in half"
    );
    assert!(records.iter().all(|r| !sensor_gap.covers(r.tick)));
    assert_eq!(records.last().map(|r| r.tick), Some(end - 1));
    eprintln!(
        "killed at tick {killed_at}, restarted at {restarted_at}: gap {}..={} ({} ticks); merged {} messages",
        sensor_gap.first_missing_tick,
        sensor_gap.last_missing_tick,
        sensor_gap.missing_ticks,
        report.messages
    );

    let py = check_mcap_py(&merged_path, false);
    assert_eq!(py["torn"], false);
    assert_eq!(py["unrecorded_gap_ticks"], 0, "{}", py["continuity"]);
    assert_eq!(
        py["continuity"]["rigstack/sensor"]["missing_ticks"],
        sensor_gap.missing_ticks
    );
    let py_gaps = py["gaps"].as_array().expect("gaps");
    assert_eq!(py_gaps.len(), rec.gaps.len());
    assert!(py_gaps.iter().any(|g| g["topic"] == "rigstack/sensor"
        && g["reason"] == "logger killed; part torn"
        && g["first_missing_tick"] == sensor_gap.first_missing_tick));
    assert_eq!(
        py["topics"]["rigstack/sensor"]["messages"],
        rec.sensor.len() as u64
    );
}

#[test]
fn check_mcap_fails_on_missing_ticks_without_a_gap_record() {
    let dir = tempfile::tempdir().expect("temp dir");
    let write = |path: &Path, with_gap_record: bool| {
        let mut writer = RecordingWriter::create(path, 0).expect("create");
        for tick in (0..100).filter(|t| !(30..35).contains(t)) {
            writer.write(&frame(tick)).expect("write");
            if tick == 35 && with_gap_record {
                writer
                    .write_gap(&RecordingGap::new(
                        topics::SENSOR.name,
                        30,
                        34,
                        gap_reason::NOT_RECEIVED,
                    ))
                    .expect("gap");
            }
        }
        writer
            .finish()
            .expect("finish")
            .into_inner()
            .expect("flush");
    };
    let silent = dir.path().join("silent.mcap");
    let recorded = dir.path().join("recorded.mcap");
    write(&silent, false);
    write(&recorded, true);
    let (code, report) = check_mcap_py_status(&silent, false);
    assert_eq!(code, 3, "{report}");
    assert_eq!(
        report["continuity"]["rigstack/sensor"]["unrecorded"],
        serde_json::json!([[30, 34]])
    );
    let (code, report) = check_mcap_py_status(&recorded, false);
    assert_eq!(code, 0, "{report}");
    assert_eq!(report["topics"][GAP_TOPIC]["messages"], 1);
    assert_eq!(report["gaps"][0]["missing_ticks"], 5);
}

#[test]
fn check_mcap_like_the_rust_reader_refuses_a_safety_state_without_the_decision() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("no-decision.mcap");
    let mut writer = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&path).expect("create"),
    ))
    .expect("writer");
    // A safety state as an older watchdog wrote it (layout 2): no
    // `slot_event`, so no decision to read (and no slot to assume).
    let schema = writer
        .add_schema(
            "rigstack/msg/SafetyState",
            "ros2msg",
            b"uint64 tick\nfloat64 time_s\nuint64 trip_tick\nfloat64 trip_value\n\
              uint32 trip_reason\nuint8 tripped\nuint8 brake_slot\nuint8[2] padding\n",
        )
        .expect("schema");
    let metadata = [(
        "rigstack.type_name".to_owned(),
        "rigstack::SafetyState/2".to_owned(),
    )]
    .into();
    let channel = writer
        .add_channel(schema, topics::SAFETY.name, "cdr", &metadata)
        .expect("channel");
    // The CDR header, then its 40 bytes: all zero (tick 0, untripped).
    let mut message = vec![0x00, 0x01, 0x00, 0x00];
    message.resize(4 + 40, 0);
    writer
        .write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: 0,
                log_time: 0,
                publish_time: 0,
            },
            &message,
        )
        .expect("write");
    writer.finish().expect("finish");
    drop(writer);

    assert!(
        matches!(
            Recording::read(&path),
            Err(rig_recording::RecordingError::Layout { .. })
        ),
        "the Rust reader refuses it"
    );
    let out = Command::new(rig_testkit::python())
        .arg(repo("tools/check_mcap.py"))
        .arg(&path)
        .output()
        .expect("the tests' python runs");
    assert_eq!(
        out.status.code(),
        Some(2),
        "a decode failure: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("slot_event"));
}
