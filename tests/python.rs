//! The Python package `rigstack` (`python/`, issue 17) against the real set:
//! its ctypes structs against the layouts the Rust compiler gives (`cargo
//! run -p rig-msgs --example layouts`), its live subscriber and live view on
//! a realtime run, its recording reader against the run's own summary, and
//! the Fig. 10 example. The Python halves are pytest files and a subscriber
//! script in `python/tests`, run by the interpreter of `target/py` with the
//! package installed as `pip install ./python` installs it
//! (`rig_testkit::python_with_rigstack`).

mod common;

use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use rig_node::ipc::IpcSettings;

use common::{finish, isolation, rig_test, shm_leftovers, summary_json, workspace_root};

/// The realtime runs use the rig PC's set: its SCHED_FIFO priorities keep
/// the set on time while the machine builds (as tests/viewer.rs does).
const RIG_SET: &str = "config/sets/rig.toml";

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

/// `python -m pytest python/tests/FILE` with `env`; fails the test unless
/// every test in it passed (none skipped), and prints pytest's report.
fn pytest(file: &str, env: &[(&str, &Path)]) {
    let mut command = python();
    command.args(["-m", "pytest", "-q", "-s", "-rA", "-p", "no:cacheprovider"]);
    command.arg(format!("python/tests/{file}"));
    for (key, value) in env {
        command.env(key, value);
    }
    let output = command.output().expect("pytest runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    println!("{stdout}");
    let summary = stdout.lines().last().unwrap_or_default();
    assert!(
        output.status.success() && summary.contains(" passed") && !summary.contains("skipped"),
        "pytest {file}: {}\n{stdout}\n{}",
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
    pytest("test_messages.py", &[("RIGSTACK_LAYOUTS", &layouts)]);
}

#[test]
fn the_recording_reader_gives_the_runs_summary_figures_and_reads_a_torn_file_up_to_its_cut() {
    let out = tempfile::tempdir().expect("tempdir");
    let turn = realtime_turn();
    let output = common::rig_test_to_end(
        &workspace_root().join("config/scenarios/abs-stop.toml"),
        out.path(),
        "pyrec",
        &[],
    );
    assert_eq!(
        output.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    drop(turn);
    pytest("test_recording.py", &[("RIGSTACK_RUN_DIR", out.path())]);
}

/// A Python client of the set on `ipc`, started before the set: it waits
/// for the set's topic to appear.
fn python_client(args: &[&str], ipc: &IpcSettings) -> Child {
    python()
        .args(args)
        .args(["--prefix", &ipc.prefix, "--root", &ipc.root])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python starts")
}

fn realtime_rig(out: &Path, ipc: &IpcSettings) -> Child {
    rig_test(
        "abs-stop",
        out,
        ipc,
        &["--clock", "realtime", "--processes", RIG_SET],
    )
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// The run's output, summary and a context for messages.
fn finish_run(rig: Child, out: &Path) -> (Output, serde_json::Value, String) {
    let output = finish(rig);
    let summary = summary_json(out);
    let context = format!(
        "exit {:?}, trip {}, safe stop {}, lost {}, misses {}; stderr: {}",
        output.status.code(),
        summary["safety_trip"],
        summary["safe_stop"],
        summary["lost_samples"],
        summary["deadline_misses"],
        text(&output.stderr)
    );
    (output, summary, context)
}

/// Fails if the set left shared memory; removes the run's root.
fn assert_no_leftovers(ipc: &IpcSettings) {
    let leftovers = shm_leftovers(ipc);
    rig_testkit::remove_isolation(ipc);
    assert!(leftovers.is_empty(), "left in /dev/shm: {leftovers:?}");
}

#[test]
fn a_python_subscriber_and_the_live_view_get_every_sensor_frame_of_a_realtime_run_in_order() {
    let _turn = realtime_turn();
    let ipc = isolation("py");
    let out = tempfile::tempdir().expect("tempdir");
    let subscriber = python_client(&["python/tests/live_subscriber.py"], &ipc);
    let watch = python_client(&["-m", "rigstack.watch", "--rate-hz", "5"], &ipc);
    let rig = realtime_rig(out.path(), &ipc);
    let (output, summary, context) = finish_run(rig, out.path());
    let subscriber = subscriber.wait_with_output().expect("subscriber runs");
    let watch = watch.wait_with_output().expect("watch runs");
    assert_no_leftovers(&ipc);

    // The set, with two Python readers on its sensor topic, ran as without:
    // no trip, and its own readers lost no frame.
    assert_eq!(output.status.code(), Some(0), "{context}");
    assert!(summary["safety_trip"].is_null(), "{context}");
    assert_eq!(
        summary["lost_samples"]["rigstack/sensor"], 0,
        "the set lost sensor frames: {context}"
    );
    let recording = rig_recording::Recording::read(out.path().join("recording.mcap"))
        .expect("the run's recording");
    let recorded = recording.sensor.len() as u64;
    let last_tick = recording.sensor.last().expect("frames").tick;

    assert!(
        subscriber.status.success(),
        "the subscriber: {}",
        text(&subscriber.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_slice(&subscriber.stdout).unwrap_or_else(|e| {
            panic!(
                "the subscriber's report: {e}: {}{}",
                text(&subscriber.stdout),
                text(&subscriber.stderr)
            )
        });
    println!(
        "python subscriber: {} of {recorded} frames (ticks {} to {}), skipped {}; the set: lost {}, deadline misses {}",
        report["received"],
        report["first_tick"],
        report["last_tick"],
        report["skipped"],
        summary["lost_samples"],
        summary["deadline_misses"]
    );
    assert_eq!(report["increasing"], true, "{report}");
    assert_eq!(report["skipped"], 0, "frames missing in between: {report}");
    assert_eq!(report["last_tick"], last_tick, "{report}");
    assert_eq!(report["last_run_complete"], true, "{report}");
    let received = report["received"].as_u64().expect("received");
    assert!(received > 0 && received <= recorded, "{report}");

    // The live view followed to the end and said so.
    let watch_err = text(&watch.stderr);
    assert!(watch.status.success(), "watch: {watch_err}");
    assert!(
        watch_err.contains(&format!("run complete at tick {last_tick}"))
            && watch_err.contains(" 0 lost"),
        "{watch_err}"
    );
    let watch_out = text(&watch.stdout);
    let last_line = watch_out.lines().last().unwrap_or_default();
    assert!(
        last_line.contains(&format!("tick: {last_tick} "))
            && last_line.contains("state: run_complete")
            && last_line.contains("drum speed: ")
            && last_line.contains("load-cell force: "),
        "{watch_out}"
    );
}

#[test]
fn the_live_view_finds_a_run_by_its_iceoryx2_config_and_ends_cleanly_on_ctrl_c() {
    let _turn = realtime_turn();
    let ipc = isolation("pyint");
    let out = tempfile::tempdir().expect("tempdir");
    let rig = realtime_rig(out.path(), &ipc);
    // The view finds the set by the run's own iceoryx2 config, which the run
    // writes before it starts the set.
    let config = out.path().join("config/iceoryx2.toml");
    let deadline = Instant::now() + Duration::from_secs(120);
    while !config.is_file() {
        assert!(Instant::now() < deadline, "no {}", config.display());
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut watch = python()
        .args(["-m", "rigstack.watch", "--rate-hz", "20", "--config"])
        .arg(&config)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python starts");
    // Its first line: it is drawing frames.
    let mut stdout = BufReader::new(watch.stdout.take().expect("piped"));
    let mut first = String::new();
    stdout.read_line(&mut first).expect("watch prints");
    assert!(first.starts_with("tick: "), "{first}");
    kill(Pid::from_raw(watch.id() as i32), Signal::SIGINT).expect("SIGINT");
    let mut rest = String::new();
    stdout.read_to_string(&mut rest).expect("watch's output");
    let watch = watch.wait_with_output().expect("watch ends");
    let (output, summary, context) = finish_run(rig, out.path());
    assert_no_leftovers(&ipc);

    let stderr = text(&watch.stderr);
    assert_eq!(watch.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("rigstack.watch: interrupted"), "{stderr}");
    assert!(!stderr.contains("Traceback"), "{stderr}");
    assert_eq!(output.status.code(), Some(0), "{context}");
    assert!(summary["safety_trip"].is_null(), "{context}");
}
