//! What `rig test` prints for a person and for a script: the short summary
//! on stdout, `--json` for the whole summary, log lines without colour on a
//! pipe, and the live status of a realtime run. Each run starts the real
//! binaries on an iceoryx2 prefix, root and control socket of its own.

use std::path::Path;
use std::process::{Output, Stdio};

mod common;

use common::{check_mcap, isolation, rig_command, rig_test_to_end, shm_leftovers, summary_json};

const ABS_STOP: &str = "config/scenarios/abs-stop.toml";

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// `rig test` with `RUST_LOG` as given (the testkit's runner says `warn`).
fn rig_test_logging(scenario: &str, out: &Path, rust_log: &str, extra: &[&str]) -> Output {
    let ipc = isolation("out");
    let socket = format!("{}.sock", ipc.root.trim_end_matches('/'));
    let output = rig_command()
        .args(["test", scenario, "--out"])
        .arg(out)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .args(["--ctl-socket", &socket])
        .args(extra)
        .env("RUST_LOG", rust_log)
        .env_remove("NO_COLOR")
        .stdin(Stdio::null())
        .output()
        .expect("rig runs");
    let leftovers = shm_leftovers(&ipc);
    assert!(leftovers.is_empty(), "left in /dev/shm: {leftovers:?}");
    output
}

#[test]
fn rig_test_prints_a_short_summary_with_the_stopping_distance_of_summary_json() {
    let dir = tempfile::tempdir().expect("tempdir");
    // Info, so that the log on the pipe is as long as it gets.
    let output = rig_test_logging(ABS_STOP, dir.path(), "info", &[]);
    let (stdout, stderr) = (text(&output.stdout), text(&output.stderr));
    assert_eq!(output.status.code(), Some(0), "{stderr}");
    let lines: Vec<&str> = stdout.lines().collect();
    assert!(lines.len() <= 15, "{} lines:\n{stdout}", lines.len());
    let summary = summary_json(dir.path());
    let distance_m = summary["stopping_distance_m"]
        .as_f64()
        .expect("the stop was made");
    let ideal_m = summary["ideal_stopping_distance_m"]
        .as_f64()
        .expect("an ideal stop");
    let expected = format!(
        "stopping distance:  {distance_m:.2} m, {:.1} % of the ideal {ideal_m:.2} m",
        100.0 * distance_m / ideal_m
    );
    assert!(
        lines.contains(&expected.as_str()),
        "no `{expected}` in:\n{stdout}"
    );
    assert!(
        lines.contains(&"result:             completed (exit 0)"),
        "{stdout}"
    );
    // The files it names are there: the recording one the official reader
    // opens, the plot a PNG.
    let file = |key: &str| {
        let line = lines
            .iter()
            .find_map(|l| l.strip_prefix(&format!("{key}:")))
            .unwrap_or_else(|| panic!("no {key} line in:\n{stdout}"));
        std::path::PathBuf::from(line.trim())
    };
    assert_eq!(file("summary"), dir.path().join("summary.json"));
    let (code, report, py_stderr) = check_mcap(&file("recording"), false);
    assert_eq!(code, 0, "check_mcap.py: {report} {py_stderr}");
    let png = std::fs::read(file("plot")).expect("plot.png");
    assert!(png.starts_with(b"\x89PNG"), "plot.png is a PNG");
    assert!(!stdout.contains('{'), "no JSON without --json:\n{stdout}");
    // Both are pipes here: no colour on either.
    assert!(!output.stdout.contains(&0x1b), "ESC on stdout: {stdout:?}");
    assert!(
        stderr.contains(" INFO "),
        "the log was on stderr at info: {stderr}"
    );
    assert!(!output.stderr.contains(&0x1b), "ESC on stderr: {stderr:?}");
}

#[test]
fn rig_test_json_prints_exactly_summary_json_to_stdout() {
    let dir = tempfile::tempdir().expect("tempdir");
    let output = rig_test_to_end(Path::new(ABS_STOP), dir.path(), "outj", &["--json"]);
    assert_eq!(output.status.code(), Some(0), "{}", text(&output.stderr));
    let printed: serde_json::Value =
        serde_json::from_slice(&output.stdout).expect("stdout is JSON");
    assert_eq!(printed, summary_json(dir.path()));
    // The same text, not merely the same values.
    let file = std::fs::read_to_string(dir.path().join("summary.json")).expect("summary.json");
    assert_eq!(text(&output.stdout).trim_end(), file.trim_end());
}

#[test]
fn a_run_refused_on_bad_input_prints_its_error_in_the_short_summary() {
    let dir = tempfile::tempdir().expect("tempdir");
    let output = rig_test_logging(ABS_STOP, dir.path(), "warn", &["--set", "drive.kpv=oops"]);
    let (stdout, stderr) = (text(&output.stdout), text(&output.stderr));
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    let result = stdout
        .lines()
        .find(|l| l.starts_with("result:"))
        .unwrap_or_else(|| panic!("no result line in:\n{stdout}"));
    assert!(
        result.contains("refused, bad input (exit 2): ") && result.contains("drive.kpv"),
        "{result}"
    );
    assert!(
        stderr.contains("error: "),
        "the error is on stderr too: {stderr}"
    );
}

#[test]
fn a_realtime_run_logs_its_live_status_on_a_pipe_and_leaves_nothing_behind() {
    let dir = tempfile::tempdir().expect("tempdir");
    // At info the status's plain line is in the log: the first as soon as
    // it reads a frame, then one every 5 s.
    let output = rig_test_logging(ABS_STOP, dir.path(), "info", &["--clock", "realtime"]);
    let (stdout, stderr) = (text(&output.stdout), text(&output.stderr));
    // On a busy VM a realtime run may trip: any outcome of a run that ended.
    assert!(
        matches!(output.status.code(), Some(0 | 3 | 5)),
        "{stdout}\n{stderr}"
    );
    let live = stderr
        .lines()
        .find(|l| l.contains("live: tick "))
        .unwrap_or_else(|| panic!("no live status in the log:\n{stderr}"));
    assert!(live.contains(" km/h"), "{live}");
    assert!(!output.stderr.contains(&0x1b), "ESC on stderr: {stderr:?}");
    assert!(!output.stderr.contains(&b'\r'), "a redrawn line on a pipe");
    assert!(
        stdout.contains("(realtime, offline)") && stdout.lines().count() <= 15,
        "{stdout}"
    );
}
