//! Row 11: a set without a logger is refused (exit 2) unless it says
//! `recording = false`, and then the summary says there is no recording.

use std::path::Path;

use crate::common::{finish, isolation, rig_test, summary_json, workspace_root};

/// config/sets/offline.toml without its logger (and the tick owner not
/// starting after it).
fn set_without_logger() -> String {
    let text = std::fs::read_to_string(workspace_root().join("config/sets/offline.toml"))
        .expect("offline set");
    let start = text
        .find("[[process]]\nname = \"logger\"")
        .expect("the logger's entry");
    let end = start
        + 1
        + text[start + 1..]
            .find("[[process]]")
            .expect("the entry after the logger");
    let text = format!("{}{}", &text[..start], &text[end..]);
    assert!(
        text.contains("after = [\"logger\", "),
        "the tick owner starts after it"
    );
    text.replace("after = [\"logger\", ", "after = [")
}

fn write_set(dir: &Path, text: &str) -> String {
    let path = dir.join("set.toml");
    std::fs::write(&path, text).expect("write set");
    path.display().to_string()
}

#[test]
fn a_set_without_a_logger_is_refused_with_exit_2_before_anything_starts() {
    let dir = tempfile::tempdir().expect("tempdir");
    let set = write_set(dir.path(), &set_without_logger());
    let out = dir.path().join("out");
    let ipc = isolation("nolog");
    let output = finish(rig_test("abs-stop", &out, &ipc, &["--processes", &set]));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("no logger") && stderr.contains("recording = false"),
        "the refusal says what is missing and how to run without: {stderr}"
    );
    assert!(
        !out.join("logs").join("plant.log").exists(),
        "nothing was started"
    );
}

#[test]
fn a_set_that_says_recording_false_runs_without_a_logger_and_the_summary_says_so() {
    let dir = tempfile::tempdir().expect("tempdir");
    let set = write_set(
        dir.path(),
        &format!("recording = false\n{}", set_without_logger()),
    );
    let out = dir.path().join("out");
    let ipc = isolation("norec");
    let output = finish(rig_test("abs-stop", &out, &ipc, &["--processes", &set]));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(0), "{stderr}");
    let summary = summary_json(&out);
    let why = summary["no_recording"].as_str().unwrap_or_default();
    assert!(why.contains("recording = false"), "{summary}");
    assert_eq!(summary["recording_complete"], false);
    assert_eq!(summary["recording_parts"], 0);
    // The stop is the tick owner's, and says so; what only a recording
    // gives is not known.
    assert!(summary["stopping_distance_m"].is_f64(), "{summary}");
    assert_eq!(summary["sources"]["stopping_distance_m"], "tick_owner");
    assert!(summary["max_slip_above_cutoff"].is_null(), "{summary}");
    assert_eq!(summary["sources"]["max_slip_above_cutoff"], "not_known");
    assert!(
        !out.join("recording.mcap").exists(),
        "no recording by choice"
    );
    assert_eq!(summary["processes"]["plant"]["exit"], "exit status: 0");
    assert!(summary["processes"].get("logger").is_none());
}
