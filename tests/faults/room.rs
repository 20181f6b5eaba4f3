//! No room at the start: a run whose recording may not fit on its `--out`
//! is refused before anything starts (exit 2, both numbers), and the room
//! it asks for covers what a run really writes
//! (`rig_supervisor::room`, `rig_recording::RecordingBound`).

use std::path::Path;

use crate::common::{SmallDisk, rig_test_to_end};

/// The bytes of every file below `dir`.
fn bytes_below(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .expect("readable dir")
        .map(|e| e.expect("entry"))
        .map(|e| {
            let meta = e.metadata().expect("metadata");
            if meta.is_dir() {
                bytes_below(&e.path())
            } else {
                meta.len()
            }
        })
        .sum()
}

#[test]
fn a_run_that_cannot_fit_on_its_disk_is_refused_with_exit_2_and_both_numbers_before_anything_starts()
 {
    let disk = SmallDisk::mount("48k");
    let out = disk.path().join("run");
    let output = rig_test_to_end(
        Path::new("config/scenarios/abs-stop.toml"),
        &out,
        "rmn",
        &[],
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert_eq!(output.status.code(), Some(2), "{stdout}\n{stderr}");
    // Both numbers: what is free and what the run may need (8 s of abs-stop
    // at some 920 B per tick uncompressed: megabytes).
    assert!(stderr.contains("kB free"), "{stderr}");
    assert!(stderr.contains("may write up to"), "{stderr}");
    assert!(stderr.contains(" MB ("), "{stderr}");
    assert!(stderr.contains("max_duration_s"), "{stderr}");
    // Nothing started: no process wrote a log, no part was made.
    assert!(!out.join("logs").exists(), "a process started");
    assert!(!out.join("recording.part00.mcap").exists());
}

#[test]
fn the_room_a_run_asks_for_covers_every_byte_it_writes_and_the_recording_uncompressed() {
    let out = tempfile::tempdir().expect("tempdir");
    let scenario = Path::new("config/scenarios/abs-stop.toml");
    let output = rig_test_to_end(scenario, out.path(), "rmc", &[]);
    assert_eq!(
        output.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let config = rig_config::RigConfig::load("config/rig.toml", &[]).expect("config");
    let scenario = rig_config::scenario::Scenario::load(scenario).expect("scenario");
    let set =
        rig_supervisor::set::ProcessSet::load(Path::new("config/sets/offline.toml")).expect("set");
    let (needed, what) =
        rig_supervisor::room::needed_bytes(&config, &scenario, &set).expect("bound");
    // What the run left: recording, summary, plot, logs, its config.
    let written = bytes_below(out.path());
    assert!(
        written <= needed,
        "wrote {written} B, asked for {needed} B ({what})"
    );

    // The bound holds for the data uncompressed too (a real sensor's noise
    // compresses worse than the simulated plant's): the chunks' inflated
    // bytes and the message indexes, against the recording's own ticks.
    let bytes = std::fs::read(out.path().join("recording.mcap")).expect("recording");
    let summary = mcap::Summary::read(&bytes)
        .expect("readable")
        .expect("a summary section");
    let inflated: u64 = summary
        .chunk_indexes
        .iter()
        .map(|c| c.uncompressed_size + c.message_index_length)
        .sum();
    let text = std::fs::read_to_string(out.path().join("summary.json")).expect("summary");
    let json: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    let ticks = json["ticks"].as_u64().expect("ticks");
    let beating = set
        .processes
        .iter()
        .filter(|p| p.role.code().is_some())
        .count();
    let bound = rig_recording::RecordingBound::new(beating).expect("bound");
    assert!(
        inflated <= bound.bytes(ticks),
        "{inflated} B inflated over {ticks} ticks, bound {} B",
        bound.bytes(ticks)
    );
    // And not wildly above: a bound ten times the data would refuse runs
    // that fit.
    assert!(
        bound.bytes(ticks) < 3 * inflated,
        "bound {} B against {inflated} B",
        bound.bytes(ticks)
    );
}
