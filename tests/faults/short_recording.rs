//! The summary knows what happened apart from what was recorded: the tick
//! owner sends its own view of the run at the end (the ticks it ran, the
//! stop, the safe state), and when the recording is short (here a full
//! disk, the logger not restarted) the summary's results come from it,
//! each saying where it came from. In a complete run the owner's view is
//! the recording's own result, bit for bit (lockstep).

use std::path::Path;

use serde_json::Value;

use crate::common::{SmallDisk, isolation};
use crate::disk::{finish, socket_of, start, start_on_a_filled_disk};

/// A lockstep abs-stop into `out`: its exit code, stdout and summary.
fn abs_stop(tag: &str, out: &Path) -> (Option<i32>, String, Value) {
    let ipc = isolation(tag);
    let child = start(out, &ipc, &socket_of(&ipc), &[]);
    let (output, summary) = finish(child, out, &ipc);
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    (output.status.code(), stdout, summary)
}

#[test]
fn in_a_complete_run_the_tick_owners_view_is_the_recordings_stop_and_ticks_bit_for_bit() {
    let out = tempfile::tempdir().expect("tempdir");
    let (code, _, summary) = abs_stop("srf", out.path());

    assert_eq!(code, Some(0), "{summary:#}");
    let owner = &summary["tick_owner"];
    assert_eq!(owner["stop_made"], true, "{summary:#}");
    assert!(summary["stopping_distance_m"].is_f64(), "{summary:#}");
    // serde_json writes the shortest text that reads back as the same f64:
    // equal values are equal bits.
    assert_eq!(owner["stopping_distance_m"], summary["stopping_distance_m"]);
    assert_eq!(owner["stop_time_s"], summary["stop_time_s"]);
    assert_eq!(owner["ticks"], summary["ticks"]);
    assert_eq!(summary["recorded_ticks"], summary["ticks"]);
    let sources = summary["sources"].as_object().expect("sources");
    assert!(
        sources.values().all(|s| s == "recording"),
        "a complete recording gives every result: {sources:#?}"
    );
}

#[test]
fn a_recording_cut_short_by_a_full_disk_takes_the_stop_and_the_ticks_from_the_tick_owner() {
    // The run as it goes on a disk with room: what the owner must report.
    let roomy = tempfile::tempdir().expect("tempdir");
    let (_, _, full) = abs_stop("srr", roomy.path());
    assert!(full["stopping_distance_m"].is_f64(), "{full:#}");

    // 300 kB left once the run has passed its room check: the logger's
    // disk fills a second into the stop.
    let disk = SmallDisk::mount("16m");
    let out = disk.path().join("out");
    let ipc = isolation("srs");
    let child = start_on_a_filled_disk(&disk, 300_000, &out, &ipc, &socket_of(&ipc));
    let (output, summary) = finish(child, &out, &ipc);
    let (code, stdout) = (
        output.status.code(),
        String::from_utf8_lossy(&output.stdout).into_owned(),
    );

    assert_eq!(code, Some(5), "{summary:#}");
    assert!(
        summary["recording_problem"]
            .as_str()
            .is_some_and(|p| p.contains("disk full")),
        "{summary:#}"
    );
    let recorded = summary["recorded_ticks"].as_u64().expect("recorded_ticks");
    let ticks = summary["ticks"].as_u64().expect("ticks");
    assert!(recorded < ticks, "{summary:#}");
    assert_eq!(summary["ticks"], full["ticks"], "the ticks the run ran");
    // The stop was made, at the distance the complete run measured, and
    // the summary says whose figure it is.
    assert_eq!(summary["stopping_distance_m"], full["stopping_distance_m"]);
    assert_eq!(summary["stop_time_s"], full["stop_time_s"]);
    let sources = &summary["sources"];
    assert_eq!(sources["ticks"], "tick_owner", "{summary:#}");
    assert_eq!(sources["stopping_distance_m"], "tick_owner");
    assert_eq!(sources["stop_time_s"], "tick_owner");
    // What only the recording can tell is not known: it lacks the stop.
    for key in ["max_slip_above_cutoff", "wheel_locked_above_cutoff"] {
        assert_eq!(sources[key], "not_known", "{key}: {summary:#}");
        assert!(summary[key].is_null(), "{key}: {summary:#}");
    }

    // The short summary: the owner's stop, never "not made", and only the
    // files that are there.
    assert!(
        stdout.contains("(the tick owner's: the recording is short)"),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!(
            "ticks:              {ticks} run, {recorded} recorded"
        )),
        "{stdout}"
    );
    assert!(!stdout.contains("not made"), "{stdout}");
    for (key, file) in [("plot:", "plot.png"), ("recording:", "recording.mcap")] {
        assert_eq!(
            stdout.contains(key),
            out.join(file).is_file(),
            "{key} named iff {file} is there: {stdout}"
        );
    }
}
