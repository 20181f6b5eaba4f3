//! The Python package `rigstack` (`python/`, issue 17) against the real set:
//! the pytest files of `python/tests`, run by the interpreter of `target/py`
//! with the package installed as `pip install ./python` installs it
//! (`rig_testkit::python_with_rigstack`). They also run on their own
//! (`target/py/bin/python -m pytest python/tests`, making what they need with
//! cargo); here they get what these tests made: the Rust layouts (`cargo run
//! -p rig-msgs --example layouts`), a lockstep run of abs-stop, and the
//! binaries of this test's profile, and they run while no other set of
//! these tests runs.

mod common;

use std::path::Path;
use std::process::Command;
use std::sync::{Mutex, MutexGuard, PoisonError};

use common::workspace_root;

/// Runs of a set take turns: two sets on two CPUs make each other late,
/// and a lockstep set's spinning waits starve a realtime set's readers.
static REALTIME: Mutex<()> = Mutex::new(());

fn realtime_turn() -> MutexGuard<'static, ()> {
    REALTIME.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The tests' Python, with the package installed, in the workspace root.
fn python() -> Command {
    let mut command = Command::new(rig_testkit::python_with_rigstack());
    command
        .current_dir(workspace_root())
        // Nothing written into python/ by the run.
        .env("PYTHONDONTWRITEBYTECODE", "1");
    command
}

/// `python -m pytest python/tests/TEST...` (files or node ids) with `env`
/// and the binaries of this profile; fails the test unless every test in
/// them passed (none skipped), and prints pytest's report.
fn pytest(tests: &[&str], env: &[(&str, &Path)]) {
    let bin_dir = common::rig()
        .parent()
        .expect("rig is in the profile dir")
        .to_owned();
    let mut command = python();
    command.args(["-m", "pytest", "-q", "-s", "-rA", "-p", "no:cacheprovider"]);
    command.args(tests.iter().map(|t| format!("python/tests/{t}")));
    command.env("RIGSTACK_BIN_DIR", &bin_dir);
    for (key, value) in env {
        command.env(key, value);
    }
    let output = command.output().expect("pytest runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    println!("{stdout}");
    let summary = stdout.lines().last().unwrap_or_default();
    assert!(
        output.status.success() && summary.contains(" passed") && !summary.contains("skipped"),
        "pytest {tests:?}: {}\n{stdout}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
}

/// The Rust layouts' JSON, from the generator in shared/msgs.
fn rust_layouts(dir: &Path) -> std::path::PathBuf {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut command = Command::new(cargo);
    command
        .args(["run", "-q", "-p", "rig-msgs", "--example", "layouts"])
        .current_dir(workspace_root());
    if rig_testkit::profile_dir().ends_with("release") {
        command.arg("--release");
    }
    let output = command.output().expect("cargo runs");
    assert!(
        output.status.success(),
        "the layouts example: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let path = dir.join("layouts.json");
    std::fs::write(&path, &output.stdout).expect("write layouts.json");
    path
}

#[test]
fn the_python_structs_have_the_rust_layouts_type_names_topics_and_codes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let layouts = rust_layouts(dir.path());
    pytest(&["test_messages.py"], &[("RIGSTACK_LAYOUTS", &layouts)]);
}

#[test]
fn the_python_package_has_the_workspace_version_checks_with_mypy_and_installs_rigstack_watch() {
    pytest(&["test_package.py"], &[]);
}

/// A lockstep `rig test` of abs-stop into a directory of its own.
fn abs_stop_run(tag: &str) -> tempfile::TempDir {
    let out = tempfile::tempdir().expect("tempdir");
    let _turn = realtime_turn();
    let output = common::rig_test_to_end(
        &workspace_root().join("config/scenarios/abs-stop.toml"),
        out.path(),
        tag,
        &[],
    );
    assert_eq!(
        output.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    out
}

#[test]
fn the_recording_reader_gives_the_runs_summary_and_reads_in_bulk_what_a_per_message_decoding_reads()
{
    let out = abs_stop_run("pyrec");
    pytest(
        &["test_recording.py", "test_bulk_reading.py"],
        &[("RIGSTACK_RUN_DIR", out.path())],
    );
}

#[test]
fn rosbags_reads_a_recording_as_a_ros2_bag_and_deserialises_every_message_from_its_schemas() {
    let out = abs_stop_run("pyros");
    pytest(&["test_rosbags.py"], &[("RIGSTACK_RUN_DIR", out.path())]);
}

#[test]
fn a_python_subscriber_and_the_live_view_get_every_sensor_frame_of_a_realtime_run_in_order() {
    let _turn = realtime_turn();
    pytest(
        &[
            "test_live.py::test_a_python_subscriber_and_the_live_view_get_every_sensor_frame_of_a_realtime_run_in_order",
        ],
        &[],
    );
}

#[test]
fn the_rigstack_watch_script_finds_a_run_by_its_iceoryx2_config_and_ends_cleanly_on_ctrl_c() {
    let _turn = realtime_turn();
    pytest(
        &[
            "test_live.py::test_the_rigstack_watch_script_finds_a_run_by_its_iceoryx2_config_and_ends_cleanly_on_ctrl_c",
        ],
        &[],
    );
}
