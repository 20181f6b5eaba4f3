//! Recordings open in Lichtblick and Foxglove: a real `rig test` of the ABS
//! stop (lockstep, the real binaries on an iceoryx2 prefix, root and control
//! socket of its own), then `tools/lichtblick-check` on its recording. That
//! Node.js tool parses each channel's schema and decodes each message with
//! the packages of Lichtblick's own parser (`@lichtblick/rosmsg`,
//! `@lichtblick/rosmsg2-serialization`, `@mcap/core`), installed by
//! `rig_testkit::node_tool` with `npm ci`. What it decoded is compared with
//! what the project's reader (`rig_recording`) and the logger's closing
//! record say the file holds.

use std::collections::BTreeMap;
use std::path::Path;

use rig_msgs::topics::TOPICS;
use rig_recording::{GAP_TOPIC, RUN_METADATA, Recording, WALL_START_KEY, log_time_ns, unix_now_ns};
use serde_json::Value;

mod common;

use common::rig_test_to_end;
use rig_testkit::lichtblick_check;

const ABS_STOP: &str = "config/scenarios/abs-stop.toml";

/// A recording of the ABS stop in `dir`.
fn abs_stop_recording(dir: &Path) -> std::path::PathBuf {
    let output = rig_test_to_end(Path::new(ABS_STOP), dir, "lichtblick", &[]);
    assert_eq!(
        output.status.code(),
        Some(0),
        "rig test: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    dir.join("recording.mcap")
}

fn count(value: &Value) -> u64 {
    value
        .as_u64()
        .unwrap_or_else(|| panic!("not a count: {value}"))
}

#[test]
fn every_channel_of_an_abs_stop_recording_parses_and_every_message_decodes_in_lichtblick() {
    let dir = tempfile::tempdir().expect("tempdir");
    let before_run_ns = unix_now_ns();
    let recording = abs_stop_recording(dir.path());
    let after_run_ns = unix_now_ns();
    let (code, report, stderr) = lichtblick_check(&recording, false);
    assert_eq!(code, 0, "lichtblick-check: {stderr}");
    assert_eq!(report["reader"], "indexed");
    assert_eq!(report["failures"], serde_json::json!([]), "{stderr}");

    let rust = Recording::read(&recording).expect("the project's reader reads it");
    let logger = rust.logger.as_ref().expect("the logger's closing record");
    let channels = report["channels"]
        .as_object()
        .expect("a channel table in the report");
    // Every topic of the table and the gap channel, each parsed, each
    // message of it decoded: as many as the logger says it wrote.
    let mut expected: Vec<&str> = TOPICS.iter().map(|t| t.name).collect();
    expected.push(GAP_TOPIC);
    let mut found: Vec<&str> = channels.keys().map(String::as_str).collect();
    expected.sort_unstable();
    found.sort_unstable();
    assert_eq!(found, expected);
    for (topic, channel) in channels {
        assert_eq!(channel["parse_error"], Value::Null, "{topic}");
        assert_eq!(channel["message_encoding"], "cdr", "{topic}");
        assert_eq!(channel["schema_encoding"], "ros2msg", "{topic}");
        assert_eq!(count(&channel["decode_errors"]), 0, "{topic}");
        let written = logger.topics.get(topic).map_or(0, |c| c.messages);
        assert_eq!(count(&channel["messages"]), written, "{topic}");
        assert_eq!(count(&channel["decoded"]), written, "{topic}");
    }
    assert!(logger.topics["rigstack/sensor"].messages > 1000);

    // The sensor ticks are 0..N, in order, none skipped; the last frame is
    // the one the project's reader reads, field by field.
    let sensor = &channels["rigstack/sensor"];
    let frames = rust.sensor.len() as u64;
    assert_eq!(count(&sensor["first_tick"]), 0);
    assert_eq!(count(&sensor["last_tick"]), frames - 1);
    assert_eq!(count(&sensor["ticks_not_increasing"]), 0);
    assert_eq!(count(&sensor["ticks_skipped"]), 0);
    let last = rust.sensor.last().expect("sensor frames");
    let last_seen = &sensor["last"];
    assert_eq!(count(&last_seen["tick"]), last.tick);
    for (field, value) in [
        ("time_s", last.time_s),
        ("load_cell_force_n", last.load_cell_force_n),
        ("actuator_position_m", last.actuator_position_m),
        ("drum_speed_m_per_s", last.drum_speed_m_per_s),
        ("drum_distance_m", last.drum_distance_m),
        ("wheel_speed_rad_per_s", last.wheel_speed_rad_per_s),
        ("brake_pressure_bar", last.brake_pressure_bar),
    ] {
        assert_eq!(last_seen[field].as_f64(), Some(value), "sensor.{field}");
    }
    assert_eq!(count(&last_seen["status"]), u64::from(last.status));

    // The timeline a viewer shows is the run's: its wall-clock start (during
    // this test) plus the tick time.
    let wall_start_ns: u64 = rust.metadata[RUN_METADATA][WALL_START_KEY]
        .parse()
        .expect("the run's wall-clock start");
    assert!((before_run_ns..=after_run_ns).contains(&wall_start_ns));
    let log_time = |key: &str| -> u64 {
        sensor[key]
            .as_str()
            .and_then(|ns| ns.parse().ok())
            .unwrap_or_else(|| panic!("sensor.{key}: {}", sensor[key]))
    };
    assert_eq!(log_time("first_log_time_ns"), wall_start_ns);
    assert_eq!(
        log_time("last_log_time_ns"),
        wall_start_ns + log_time_ns(last.time_s)
    );

    // A NaN written stays NaN: a brake command without a pressure demand
    // (the valves drive the brake) carries NaN, and Lichtblick reads NaN
    // for each of them.
    let nan_demands = rust
        .brake
        .iter()
        .filter(|c| c.pressure_demand_bar.is_nan())
        .count() as u64;
    assert!(
        nan_demands > 0,
        "the ABS stop has brake commands without a demand"
    );
    assert_eq!(
        count(&channels["rigstack/brake"]["nan"]["pressure_demand_bar"]),
        nan_demands
    );
}

#[test]
fn an_abs_stop_recording_cut_in_the_middle_of_a_chunk_decodes_up_to_the_cut_in_lichtblick() {
    let dir = tempfile::tempdir().expect("tempdir");
    let recording = abs_stop_recording(dir.path());
    let bytes = std::fs::read(&recording).expect("the recording");
    let summary = mcap::Summary::read(&bytes)
        .expect("a summary")
        .expect("a complete file has a summary");
    // The last chunk, cut in half: the chunks before it hold the frames
    // to read (the first is the channels' alone).
    let chunks = &summary.chunk_indexes;
    assert!(chunks.len() >= 3, "{} chunks", chunks.len());
    let last = chunks.last().expect("chunks");
    let cut = usize::try_from(last.chunk_start_offset + last.chunk_length / 2)
        .expect("an offset in memory");
    let torn = dir.path().join("torn.mcap");
    std::fs::write(&torn, &bytes[..cut]).expect("the torn copy");

    let (code, report, stderr) = lichtblick_check(&torn, true);
    assert_eq!(code, 0, "lichtblick-check --allow-torn: {stderr}");
    assert_eq!(report["reader"], "stream");
    assert_eq!(report["torn"], true);
    // Up to the cut: every message of the chunks before it (read from the
    // whole file's chunks), in order, and none of the cut one.
    let before_cut = &chunks[..chunks.len() - 1];
    let mut expected: BTreeMap<String, u64> = BTreeMap::new();
    for chunk in before_cut {
        for message in summary.stream_chunk(&bytes, chunk).expect("a chunk") {
            let message = message.expect("a message of a whole chunk");
            *expected.entry(message.channel.topic.clone()).or_default() += 1;
        }
    }
    let whole = Recording::read(&recording).expect("the project's reader reads it");
    let frames = expected.get("rigstack/sensor").copied().unwrap_or(0);
    assert!(
        frames > 0 && frames < whole.sensor.len() as u64,
        "{frames} frames before the cut"
    );
    assert_eq!(
        count(&report["total_messages"]),
        expected.values().sum::<u64>()
    );
    let channels = report["channels"]
        .as_object()
        .expect("a channel table in the report");
    for (topic, channel) in channels {
        let messages = expected.get(topic).copied().unwrap_or(0);
        assert_eq!(count(&channel["decoded"]), messages, "{topic}");
        assert_eq!(count(&channel["decode_errors"]), 0, "{topic}");
    }
    let sensor = &channels["rigstack/sensor"];
    assert_eq!(count(&sensor["first_tick"]), 0);
    assert_eq!(count(&sensor["last_tick"]), frames - 1);
    assert_eq!(count(&sensor["ticks_skipped"]), 0);
    assert_eq!(count(&sensor["ticks_not_increasing"]), 0);
}
