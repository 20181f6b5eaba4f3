//! The drive's own fault (CiA 402 Fault) in a run over the in-memory CAN
//! bus: the watchdog trips `drive_fault`, the rig holds its safe state, and
//! only the operator's reset walks the drive back to Operation Enabled.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rig_msgs::status;
use rig_recording::Recording;
use rig_supervisor::ctl::Request;

use crate::harness::{Set, start, start_file};

/// Tick at which the simulated drive faults (`--drive-fault-at-tick`).
const FAULT_TICK: u64 = 800;

/// `config/sets/offline-can-mem.toml` with the simulated drive faulting at
/// [`FAULT_TICK`], written into `dir`.
fn set_with_a_drive_fault(dir: &Path) -> PathBuf {
    let root = rig_testkit::workspace_root();
    let text = std::fs::read_to_string(root.join("config/sets/offline-can-mem.toml"))
        .expect("the in-memory CAN set");
    let marker = "binary = \"rig-io-mem\"\n";
    assert!(text.contains(marker), "{text}");
    let text = text.replace(
        marker,
        &format!("{marker}args = [\"--drive-fault-at-tick\", \"{FAULT_TICK}\"]\n"),
    );
    let path = dir.join("drive-fault.toml");
    std::fs::write(&path, text).expect("set written");
    path
}

fn faulted(recording: &Recording) -> Vec<u64> {
    recording
        .sensor
        .iter()
        .filter(|f| f.status & status::DRIVE_FAULT != 0)
        .map(|f| f.tick)
        .collect()
}

#[test]
fn a_drive_fault_holds_the_safe_state_to_the_end_without_a_reset_and_an_explicit_reset_walks_the_drive_back()
 {
    let dir = tempfile::tempdir().expect("tempdir");
    let set_file = set_with_a_drive_fault(dir.path());
    let processes = ["--processes", set_file.to_str().expect("utf-8 path")];

    // No reset: tripped at the fault, faulted and held to the end.
    let (output, summary, recording, _out) = start("abs-stop", &processes).finish();
    assert_eq!(output.status.code(), Some(3), "a trip: {summary}");
    assert_eq!(summary["safety_trip"]["reason"], "drive_fault", "{summary}");
    let tripped_at = summary["safety_trip"]["tick"].as_u64().expect("tick");
    assert!(
        (FAULT_TICK..FAULT_TICK + 5).contains(&tripped_at),
        "tripped at the fault: {tripped_at}"
    );
    let last = recording.sensor.last().expect("frames");
    assert!(
        last.status & status::DRIVE_FAULT != 0 && last.status & status::SAFE_STATE != 0,
        "nothing resets the drive on its own: the last frame is still faulted and held"
    );

    // The operator's reset: the drive is walked back and the rig leaves its
    // safe state. The trip is held for the run's whole length, not 1 s, so
    // that the reset comes within the run however fast lockstep ticks.
    let root = rig_testkit::workspace_root();
    let text =
        std::fs::read_to_string(root.join("config/scenarios/abs-stop.toml")).expect("abs-stop");
    let marker = "max_duration_s = 8.0\n";
    assert!(text.contains(marker), "{text}");
    let scenario = dir.path().join("abs-stop.toml");
    let text = text.replacen(marker, &format!("{marker}hold_after_trip_s = 8.0\n"), 1);
    std::fs::write(&scenario, text).expect("scenario written");
    let run = start_file(&scenario, &processes);
    let reset_at = reset_once_tripped(&run);
    let (_, summary, recording, _out) = run.finish();
    assert_eq!(summary["safety_trip"]["reason"], "drive_fault", "{summary}");
    let faulted = faulted(&recording);
    let last_faulted = *faulted.last().expect("the fault is recorded");
    assert!(
        last_faulted >= reset_at,
        "faulted until the reset at {reset_at}: {last_faulted}"
    );
    let back = recording
        .sensor
        .iter()
        .find(|f| {
            f.tick > last_faulted && f.status & (status::DRIVE_FAULT | status::SAFE_STATE) == 0
        })
        .map(|f| f.tick);
    assert!(
        back.is_some(),
        "after the reset the drive follows again, out of the safe state (faulted up to {last_faulted})"
    );
    println!(
        "MEASURED drive fault at {FAULT_TICK}, reset asked at tick {reset_at}, drive back at tick {back:?}"
    );
}

/// Waits until the watchdog has tripped, then asks for a reset; returns the
/// tick the set had reached.
fn reset_once_tripped(run: &Set) -> u64 {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        // The supervisor's socket comes up with the set.
        let answer =
            rig_supervisor::ctl::request(&run.socket, &Request::Status, Duration::from_secs(5));
        let Some(status) = answer.ok().and_then(|a| a.status) else {
            assert!(Instant::now() < deadline, "no supervisor within 120 s");
            std::thread::sleep(Duration::from_millis(20));
            continue;
        };
        if status.tripped.is_some() {
            let answer = run.ask(&Request::Reset);
            assert!(answer.ok, "reset: {}", answer.message);
            return status.tick;
        }
        assert!(Instant::now() < deadline, "no trip within 120 s");
        std::thread::sleep(Duration::from_millis(20));
    }
}
