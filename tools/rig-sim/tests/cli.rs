//! `rig-sim` as a user runs it: the real binary, the shipped scenarios.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_rig-sim");

fn root() -> PathBuf {
    rig_testkit::workspace_root()
}

fn shipped_config() -> PathBuf {
    root().join("config/rig.toml")
}

fn scenario(name: &str) -> PathBuf {
    root().join("config/scenarios").join(format!("{name}.toml"))
}

fn path_arg(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Runs rig-sim on `scenario` with the shipped config and `extra` arguments.
fn run(scenario: &Path, extra: &[&str]) -> Output {
    Command::new(BIN)
        .arg(scenario)
        .args(["--config", path_arg(&shipped_config())])
        .args(extra)
        .env("RUST_LOG", "error")
        .output()
        .expect("rig-sim starts")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A shipped scenario's text with `edit` applied, in a temp file.
fn scenario_with(dir: &tempfile::TempDir, name: &str, edit: impl Fn(&str) -> String) -> PathBuf {
    let text = std::fs::read_to_string(scenario(name)).expect("shipped scenario");
    let edited = edit(&text);
    assert_ne!(edited, text, "the edit changed the scenario");
    let path = dir.path().join(format!("edited-{name}.toml"));
    std::fs::write(&path, edited).expect("write temp scenario");
    path
}

/// Checks the bad-input contract: exit 2, every needle in stderr, no panic,
/// no result on stdout.
fn assert_rejected(out: &Output, must_mention: &[&str]) {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(2), "exit code; stderr: {err}");
    assert!(!err.contains("panicked"), "panicked: {err}");
    assert!(
        stdout(out).is_empty(),
        "no summary printed: {}",
        stdout(out)
    );
    for needle in must_mention {
        assert!(err.contains(needle), "stderr lacks `{needle}`: {err}");
    }
}

fn is_number(v: &Value) -> bool {
    v.as_f64().is_some_and(f64::is_finite)
}

#[test]
fn abs_stop_writes_a_complete_summary_a_row_per_tick_csv_and_a_png_plot() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (json_path, csv_path, png_path) = (
        dir.path().join("summary.json"),
        dir.path().join("ticks.csv"),
        dir.path().join("plot.png"),
    );
    let out = run(
        &scenario("abs-stop"),
        &[
            "--summary-json",
            path_arg(&json_path),
            "--csv",
            path_arg(&csv_path),
            "--plot",
            path_arg(&png_path),
        ],
    );
    assert_eq!(out.status.code(), Some(0), "stderr: {}", stderr(&out));

    let file: Value =
        serde_json::from_str(&std::fs::read_to_string(&json_path).expect("summary file written"))
            .expect("summary file is JSON");
    let printed: Value = serde_json::from_str(&stdout(&out)).expect("stdout is JSON");
    assert_eq!(printed, file, "stdout and --summary-json agree");

    // Every key is there; only load transfer, off in this test, may be null.
    for key in [
        "stopping_distance_m",
        "stop_time_s",
        "mean_decel_g",
        "initial_speed_mps",
        "max_slip_above_cutoff",
        "abs_cycles_per_s",
        "ticks",
    ] {
        assert!(is_number(&file[key]), "{key} is a number: {file:#}");
    }
    for key in ["wheel_locked_above_cutoff", "diverged"] {
        assert_eq!(file[key], Value::Bool(false), "{key}: {file:#}");
    }
    assert!(
        file.get("peak_load_transfer_n").is_some_and(Value::is_null),
        "peak_load_transfer_n is present and null without load transfer: {file:#}"
    );
    let speed = file["initial_speed_mps"].as_f64().unwrap_or_default();
    assert!((speed - 100.0 / 3.6).abs() < 1e-9, "100 km/h: {speed}");
    // The ABS keeps the wheel rolling and actually cycles.
    assert!(file["abs_cycles_per_s"].as_f64().unwrap_or_default() > 1.0);
    assert!(file["max_slip_above_cutoff"].as_f64().unwrap_or(1.0) < 0.5);

    let csv = std::fs::read_to_string(&csv_path).expect("CSV written");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("CSV header").split(',').collect();
    for column in [
        "tick",
        "time_s",
        "phase",
        "drum_speed_m_per_s",
        "wheel_speed_m_per_s",
        "slip",
        "brake_pressure_bar",
        "load_cell_force_n",
        "actuator_position_m",
    ] {
        assert!(header.contains(&column), "header has {column}: {header:?}");
    }
    let rows: Vec<&str> = lines.collect();
    assert_eq!(
        Some(rows.len() as u64),
        file["ticks"].as_u64(),
        "one CSV row per tick"
    );
    for row in &rows {
        assert_eq!(row.split(',').count(), header.len(), "row: {row}");
    }

    let png = std::fs::read(&png_path).expect("plot written");
    assert!(
        png.starts_with(b"\x89PNG\r\n\x1a\n"),
        "plot starts with the PNG signature"
    );
}

#[test]
fn an_svg_plot_name_writes_an_svg_document() {
    let dir = tempfile::tempdir().expect("temp dir");
    let svg_path = dir.path().join("plot.svg");
    let out = run(&scenario("locked-wheel"), &["--plot", path_arg(&svg_path)]);
    assert_eq!(out.status.code(), Some(0), "stderr: {}", stderr(&out));
    let svg = std::fs::read_to_string(&svg_path).expect("plot written");
    assert!(
        svg.starts_with("<svg"),
        "SVG document: {}",
        &svg[..80.min(svg.len())]
    );
    assert!(
        svg.contains("load-cell force, N"),
        "the force panel's axis label"
    );
}

#[test]
fn a_scenario_with_an_unknown_key_exits_2_naming_the_file_and_the_key() {
    let dir = tempfile::tempdir().expect("temp dir");
    let bad = scenario_with(&dir, "abs-stop", |t| {
        t.replacen("max_duration_s", "max_durration_s", 1)
    });
    let out = run(&bad, &[]);
    assert_rejected(&out, &[path_arg(&bad), "max_durration_s"]);
}

#[test]
fn an_abs_scenario_without_a_brake_section_exits_2_naming_the_file() {
    let dir = tempfile::tempdir().expect("temp dir");
    let bad = scenario_with(&dir, "abs-stop", |t| {
        let start = t.find("[brake]").expect("abs-stop has [brake]");
        let end = t.find("[rig]").expect("abs-stop has [rig]");
        format!("{}{}", &t[..start], &t[end..])
    });
    let out = run(&bad, &[]);
    assert_rejected(&out, &[path_arg(&bad), "[brake]"]);
}

#[test]
fn a_missing_scenario_file_exits_2_naming_it() {
    let dir = tempfile::tempdir().expect("temp dir");
    let missing = dir.path().join("no-such-scenario.toml");
    let out = run(&missing, &[]);
    assert_rejected(&out, &[path_arg(&missing)]);
}

#[test]
fn an_invalid_set_override_exits_2_naming_the_key() {
    let out = run(
        &scenario("locked-wheel"),
        &["--set", "emulation.sprung_mass_kg=10"],
    );
    assert_rejected(&out, &["emulation.sprung_mass_kg"]);
}

#[test]
fn a_plot_name_that_is_neither_png_nor_svg_exits_2_before_running() {
    let dir = tempfile::tempdir().expect("temp dir");
    let plot = dir.path().join("plot.jpg");
    let out = run(&scenario("locked-wheel"), &["--plot", path_arg(&plot)]);
    assert_rejected(&out, &[path_arg(&plot), ".png"]);
    assert!(!plot.exists(), "nothing written");
}

#[test]
fn an_unwritable_csv_path_exits_1_naming_it_after_printing_the_summary() {
    let dir = tempfile::tempdir().expect("temp dir");
    let csv = dir.path().join("no-such-dir").join("ticks.csv");
    let out = run(&scenario("locked-wheel"), &["--csv", path_arg(&csv)]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "exit code; stderr: {err}");
    assert!(!err.contains("panicked"), "panicked: {err}");
    assert!(err.contains(path_arg(&csv)), "stderr names the file: {err}");
    let printed: Value = serde_json::from_str(&stdout(&out)).expect("summary still printed");
    assert!(printed["ticks"].as_u64().is_some_and(|t| t > 0));
}

#[test]
fn the_same_scenario_run_twice_writes_byte_identical_csv() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (first, second) = (dir.path().join("a.csv"), dir.path().join("b.csv"));
    for path in [&first, &second] {
        let out = run(
            &scenario("locked-wheel-load-transfer"),
            &["--csv", path_arg(path)],
        );
        assert_eq!(out.status.code(), Some(0), "stderr: {}", stderr(&out));
    }
    let (a, b) = (
        std::fs::read(&first).expect("first CSV"),
        std::fs::read(&second).expect("second CSV"),
    );
    assert!(a.len() > 1000, "a real CSV, {} bytes", a.len());
    assert!(a == b, "the two runs' CSVs differ");
}
