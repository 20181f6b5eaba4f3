//! Errors as `rig` prints them: each names what failed and where, and its
//! cause once (an error names its cause only as its `source()`, and the
//! chain is printed `a: b: c`; `rig_node::process::error_chain`).

use std::path::Path;
use std::process::{Command, Stdio};

const NO_SUCH_FILE: &str = "No such file or directory (os error 2)";

fn rig() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_rig"));
    command
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")))
        .env_remove("RIG_CTL_SOCKET")
        .env_remove("CARGO")
        .stdin(Stdio::null());
    command
}

/// Runs `rig args`, and checks it exits `code` with a stderr that names
/// `what`, and the missing file (the argument that starts with
/// `/nonexistent/`) and its cause each exactly once.
fn assert_names_the_missing_file_once(args: &[&str], code: i32, what: &str) {
    let missing = args
        .iter()
        .find(|a| a.starts_with("/nonexistent/"))
        .expect("an argument names the missing file");
    let dir = tempfile::tempdir().expect("temp dir");
    let output = rig()
        .args(args)
        .env("HOME", dir.path())
        .output()
        .expect("rig runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(code), "rig {args:?}: {stderr}");
    assert!(
        stderr.contains(what),
        "rig {args:?} names {what:?}: {stderr}"
    );
    assert_eq!(
        stderr.matches(NO_SUCH_FILE).count(),
        1,
        "rig {args:?} names the cause once: {stderr}"
    );
    assert_eq!(
        stderr.matches(missing).count(),
        1,
        "rig {args:?} names the file once: {stderr}"
    );
}

#[test]
fn a_missing_scenario_is_named_with_its_cause_once() {
    assert_names_the_missing_file_once(
        &[
            "test",
            "/nonexistent/scenario.toml",
            "--out",
            "/tmp/rigstack-errors-test",
        ],
        2,
        "cannot read scenario /nonexistent/scenario.toml",
    );
}

#[test]
fn a_missing_rig_configuration_is_named_with_its_cause_once() {
    assert_names_the_missing_file_once(
        &[
            "test",
            "config/scenarios/abs-stop.toml",
            "--config",
            "/nonexistent/rig.toml",
            "--out",
            "/tmp/rigstack-errors-test",
        ],
        2,
        "cannot read config file /nonexistent/rig.toml",
    );
}

#[test]
fn a_missing_process_set_is_named_with_its_cause_once() {
    assert_names_the_missing_file_once(
        &[
            "test",
            "config/scenarios/abs-stop.toml",
            "--processes",
            "/nonexistent/set.toml",
            "--out",
            "/tmp/rigstack-errors-test",
        ],
        2,
        "reading process set /nonexistent/set.toml",
    );
}

#[test]
fn a_control_socket_nobody_listens_on_is_named_with_its_cause_once() {
    assert_names_the_missing_file_once(
        &["ctl", "--socket", "/nonexistent/ctl.sock", "status"],
        2,
        "no supervisor listening on /nonexistent/ctl.sock",
    );
}

#[test]
fn a_missing_recording_to_replay_is_named_with_its_cause_once() {
    assert_names_the_missing_file_once(
        &[
            "replay",
            "/nonexistent/recording.mcap",
            "--controller",
            "rule_based",
        ],
        2,
        "/nonexistent/recording.mcap",
    );
}

#[test]
fn a_missing_campaign_file_is_named_with_its_cause_once() {
    assert_names_the_missing_file_once(
        &[
            "campaign",
            "/nonexistent/campaign.toml",
            "--out",
            "/tmp/rigstack-errors-campaign",
        ],
        2,
        "/nonexistent/campaign.toml",
    );
}
