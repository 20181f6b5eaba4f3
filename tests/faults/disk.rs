//! Row 1: the log disk fills, or a log pipe closes. No process on the 1 kHz
//! path dies of its own logging: a line it cannot write is dropped and
//! counted (`log_drops` in its heartbeat and the summary). The logger on a
//! full disk stops, is not restarted, and the run goes on to its end; the
//! summary says the recording is incomplete and why (exit 5).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use rig_node::ipc::IpcSettings;

use crate::common::{SmallDisk, check_mcap, isolation, pid_of, rig_command, shm_leftovers};

/// A `rig test` of abs-stop into `out` (made beforehand, so a test can put
/// its logs in place), on a namespace of its own, logging at info so that
/// every process writes lines.
pub(crate) fn start(out: &Path, ipc: &IpcSettings, socket: &Path, extra: &[&str]) -> Child {
    rig_command()
        .args(["test", "config/scenarios/abs-stop.toml", "--out"])
        .arg(out)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .arg("--ctl-socket")
        .arg(socket)
        .args(extra)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig starts")
}

/// The realtime runs of the disk tests take turns: two realtime sets on a
/// 2-vCPU machine make each other late enough to trip.
static REALTIME: Mutex<()> = Mutex::new(());

pub(crate) fn realtime_turn() -> MutexGuard<'static, ()> {
    REALTIME.lock().unwrap_or_else(PoisonError::into_inner)
}

/// [`start`] on `disk`, which another program fills to `free_bytes` free
/// once the room check has passed and before the first tick: the tick
/// owner is held (SIGSTOP) as it starts, so the run waits for it however
/// fast the machine is.
pub(crate) fn start_on_a_filled_disk(
    disk: &SmallDisk,
    free_bytes: u64,
    out: &Path,
    ipc: &IpcSettings,
    socket: &Path,
) -> Child {
    use nix::sys::signal::{Signal, kill};
    let child = start(out, ipc, socket, &[]);
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let plant = loop {
        if let Some(pid) = pid_of("rig-plant", ipc) {
            break nix::unistd::Pid::from_raw(pid);
        }
        assert!(
            std::time::Instant::now() < deadline,
            "no rig-plant within 60 s"
        );
        std::thread::sleep(Duration::from_millis(1));
    };
    kill(plant, Signal::SIGSTOP).expect("SIGSTOP");
    disk.fill_leaving(free_bytes);
    kill(plant, Signal::SIGCONT).expect("SIGCONT");
    child
}

pub(crate) fn socket_of(ipc: &IpcSettings) -> PathBuf {
    PathBuf::from(format!("{}.sock", ipc.root.trim_end_matches('/')))
}

/// Waits for `rig test`; its output and `out/summary.json`.
pub(crate) fn finish(child: Child, out: &Path, ipc: &IpcSettings) -> (Output, serde_json::Value) {
    let output = child.wait_with_output().expect("rig runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    let text = std::fs::read_to_string(out.join("summary.json"))
        .unwrap_or_else(|e| panic!("summary.json: {e}; rig exit {}: {stderr}", output.status));
    let summary = serde_json::from_str(&text).expect("summary is JSON");
    let leftovers = shm_leftovers(ipc);
    assert!(leftovers.is_empty(), "shared memory left: {leftovers:?}");
    (output, summary)
}

fn exit_of(summary: &serde_json::Value, process: &str) -> String {
    summary["processes"][process]["exit"]
        .as_str()
        .unwrap_or("none")
        .to_owned()
}

#[test]
fn with_their_logs_on_a_full_disk_the_plant_emulator_and_watchdog_tick_to_the_end_and_count_what_they_dropped()
 {
    let ipc = isolation("dkf");
    let socket = socket_of(&ipc);
    let out = tempfile::tempdir().expect("tempdir");
    let logs = out.path().join("logs");
    std::fs::create_dir(&logs).expect("logs/");
    // The supervisor appends each process's output to logs/NAME.log; on
    // /dev/full every write fails with ENOSPC, as on a full disk.
    for process in ["plant", "emulator", "watchdog"] {
        std::os::unix::fs::symlink("/dev/full", logs.join(format!("{process}.log")))
            .expect("symlink");
    }
    let child = start(out.path(), &ipc, &socket, &[]);
    let (output, summary) = finish(child, out.path(), &ipc);
    let stderr = String::from_utf8_lossy(&output.stderr);

    assert_eq!(output.status.code(), Some(0), "{stderr}");
    assert_eq!(summary["test_outcome"], "completed", "{summary:#}");
    for process in ["plant", "emulator", "watchdog"] {
        assert_eq!(exit_of(&summary, process), "exit status: 0", "{process}");
        let drops = summary["log_drops"][process].as_u64().unwrap_or(0);
        assert!(drops >= 1, "{process} counted no dropped line: {summary:#}");
    }
    // The test ran as planned: every tick, the stop made, all recorded.
    assert!(summary["stopping_distance_m"].is_f64(), "{summary:#}");
    assert!(summary["ticks"].as_u64().unwrap_or(0) > 3000, "{summary:#}");
    assert_eq!(summary["recording_complete"], true);
    assert!(summary["safety_trip"].is_null() && summary["safe_stop"].is_null());
}

#[test]
fn a_realtime_tick_owner_whose_log_pipe_was_closed_runs_to_the_end_and_drops_its_lines() {
    let _turn = realtime_turn();
    let ipc = isolation("dkp");
    let socket = socket_of(&ipc);
    let out = tempfile::tempdir().expect("tempdir");
    let logs = out.path().join("logs");
    std::fs::create_dir(&logs).expect("logs/");
    // The plant's log is a pipe; its reader goes away once the plant runs.
    let fifo = logs.join("plant.log");
    let made = Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo runs");
    assert!(made.success(), "mkfifo {}", fifo.display());
    // Opening a pipe's reader waits for its writer: the supervisor, which
    // opens the log just before it starts the plant.
    let (opened, reader) = std::sync::mpsc::channel();
    let path = fifo.clone();
    std::thread::spawn(move || {
        let _ = opened.send(std::fs::File::open(path));
    });
    let child = start(out.path(), &ipc, &socket, &["--clock", "realtime"]);
    let reader = reader
        .recv_timeout(Duration::from_secs(120))
        .expect("the supervisor opened the plant's log")
        .expect("the pipe's reader");
    drop(reader);
    let (output, summary) = finish(child, out.path(), &ipc);
    let stderr = String::from_utf8_lossy(&output.stderr);

    // Realtime on a busy machine may trip for its own reasons (exit 3); what
    // this test is about is that the tick owner did not die of its log.
    assert_eq!(exit_of(&summary, "plant"), "exit status: 0", "{stderr}");
    assert!(
        matches!(output.status.code(), Some(0 | 3)),
        "rig exit {}: {stderr}",
        output.status
    );
    // It ran the run to its end: past the stop (abs-stop's 3,433 ticks), or,
    // tripped, to the end of the hold after the trip (`hold_after_trip_s`).
    let tripped = !summary["safety_trip"].is_null();
    assert!(
        tripped || summary["ticks"].as_u64().unwrap_or(0) > 3000,
        "{summary:#}"
    );
    // Its latency line, at least, went nowhere; it counted it.
    let drops = summary["log_drops"]["plant"].as_u64().unwrap_or(0);
    assert!(drops >= 1, "the plant counted no dropped line: {summary:#}");
    assert!(summary["command_latency"].is_null(), "the line was dropped");
}

#[test]
fn on_a_full_disk_the_logger_is_not_restarted_and_the_run_ends_with_exit_5_saying_the_recording_is_incomplete()
 {
    let ipc = isolation("dkd");
    let socket = socket_of(&ipc);
    // Room for the run at the start (the room check passes: 16 MB), then
    // another program fills the disk to 300 kB free before the first tick:
    // the tick owner is held (SIGSTOP) as it starts, so the run waits for
    // it however fast the machine. The recording fills the rest a second
    // into the stop; every log shares it.
    let disk = SmallDisk::mount("16m");
    let out = disk.path().join("out");
    let child = start_on_a_filled_disk(&disk, 300_000, &out, &ipc, &socket);
    let (output, summary) = finish(child, &out, &ipc);
    let stderr = String::from_utf8_lossy(&output.stderr);

    assert_eq!(output.status.code(), Some(5), "{stderr}");
    assert_eq!(summary["test_outcome"], "incomplete", "{summary:#}");
    let problem = summary["recording_problem"].as_str().unwrap_or_default();
    assert!(problem.contains("disk full"), "{summary:#}");
    assert!(problem.contains("recording.part00.mcap"), "{problem}");
    assert!(
        summary["incomplete"][0]
            .as_str()
            .is_some_and(|r| r.contains("recording is incomplete")),
        "{summary:#}"
    );
    assert!(
        stderr.contains("INCOMPLETE: the recording is incomplete"),
        "{stderr}"
    );
    // The logger died once, of the disk, and was left alone.
    let deaths = summary["deaths"].as_array().expect("deaths");
    assert_eq!(deaths.len(), 1, "{deaths:#?}");
    assert_eq!(deaths[0]["process"], "logger");
    assert_eq!(deaths[0]["action"], "not restarted: its disk is full");
    assert_eq!(summary["processes"]["logger"]["restarts"], 0);
    assert_eq!(summary["recording_parts"], 1);
    // The 1 kHz processes ran the test to its end on the full disk.
    for process in ["plant", "emulator", "watchdog", "brake"] {
        assert_eq!(exit_of(&summary, process), "exit status: 0", "{process}");
    }
    assert!(summary["safe_stop"].is_null(), "{summary:#}");
    // What the logger wrote is readable up to its last flush.
    let recording = out.join("recording.mcap");
    let (code, report, py_stderr) = check_mcap(&recording, true);
    assert_eq!(code, 0, "check_mcap.py --allow-torn: {report} {py_stderr}");
    let read = rig_recording::Recording::read(&recording).expect("recording reads");
    assert!(
        !read.sensor.is_empty(),
        "the recording kept its first ticks"
    );
    // What it has, beside the ticks the run ran (`short_recording.rs`).
    let recorded = summary["recorded_ticks"].as_u64().unwrap_or(0);
    assert!(
        recorded > 0 && recorded < 3000,
        "the recording's ticks: {recorded}"
    );
}
