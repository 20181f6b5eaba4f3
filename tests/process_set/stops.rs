//! Stops of a `rig test`: SIGTERM and SIGINT mid-run, in realtime and
//! lockstep, and before the run's first tick. One meaning each time: the
//! rig's safe state, the recording merged, `stopped_by`, exit 5.

use std::process::Command;
use std::time::{Duration, Instant};

use rig_msgs::{role, safe_state_cause, status};
use rig_recording::Recording;

use crate::common::{finish, rig_test, summary_json};
use crate::{assert_nothing_left, isolation, pid_of, wait_for_tick};

/// Sends `signal` (`INT`, `TERM`, `STOP`) to `pid`.
fn signal(name: &str, pid: impl std::fmt::Display) {
    let pid = pid.to_string();
    let sent = Command::new("kill")
        .args([&format!("-{name}"), &pid])
        .status();
    assert!(sent.is_ok_and(|s| s.success()), "kill -{name} {pid}");
}

#[test]
fn sigterm_stops_the_whole_set_and_leaves_nothing_behind() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ipc = isolation();
    // Realtime, so the run lasts its 3.4 s of wall time.
    let child = rig_test("abs-stop", dir.path(), &ipc, &["--clock", "realtime"]);
    wait_for_tick(&ipc, role::PLANT, 300);
    signal("TERM", child.id());
    let out = finish(child);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(5),
        "a stop, not a failure: {stderr}"
    );
    let summary = summary_json(dir.path());
    assert_eq!(summary["stopped_by"]["by"], "SIGTERM", "{stderr}");
    // A stop, so the rig ended the run in its safe state, for the stop.
    assert_eq!(summary["safe_state"]["cause"], "stopped", "{summary}");
    assert!(summary["safe_stop"].is_null(), "{summary}");
    assert_nothing_left(&ipc);
}

#[test]
fn sigint_mid_stop_of_a_realtime_rig_test_is_a_stop_with_a_merged_recording_a_plot_and_stopped_by()
{
    let dir = tempfile::tempdir().expect("tempdir");
    let ipc = isolation();
    let child = rig_test("abs-stop", dir.path(), &ipc, &["--clock", "realtime"]);
    // The brake applies at 0.5 s and the stop takes some 2.5 s: 1.2 s in,
    // the wheel is braking, far from the stop.
    wait_for_tick(&ipc, role::PLANT, 1200);
    signal("INT", child.id());
    let out = finish(child);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    // Exit 5: the test is incomplete (the stop was not made); the stack did
    // not fail and nothing tripped.
    assert_eq!(out.status.code(), Some(5), "{stdout}\n{stderr}");
    let summary = summary_json(dir.path());
    let stopped = &summary["stopped_by"];
    assert_eq!(stopped["by"], "SIGINT", "{summary}");
    let stop_tick = stopped["tick"].as_u64().expect("the stop's tick");
    assert!(stop_tick >= 1200, "stopped mid-stop, at tick {stop_tick}");
    assert_eq!(summary["test_outcome"], "incomplete", "{summary}");
    assert!(summary["safety_trip"].is_null() && summary["safe_stop"].is_null());
    assert!(summary["error"].is_null(), "{summary}");
    // Every result is known up to the stop: the recording merged, complete
    // up to its run-complete frame, which follows the stop's tick.
    assert_eq!(summary["recording_complete"], true, "{summary}");
    assert!(dir.path().join("plot.png").is_file(), "no plot");
    let parts: Vec<_> = std::fs::read_dir(dir.path())
        .expect("out dir")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".part"))
        .collect();
    assert!(parts.is_empty(), "parts left unmerged: {parts:?}");
    let recording = Recording::read(dir.path().join("recording.mcap")).expect("recording");
    let last = recording.sensor.last().expect("frames");
    assert!(
        last.status & status::RUN_COMPLETE != 0,
        "the recording ends with the run-complete frame"
    );
    assert!(
        last.tick >= stop_tick && last.tick < stop_tick + 1000,
        "it ends at the stop (tick {}), not at the run's end",
        last.tick
    );
    // Mid-stop: the drum still turned when the run ended.
    assert!(last.drum_speed_m_per_s > 1.0, "{}", last.drum_speed_m_per_s);
    // The rig ended the run in its safe state, for the stop: the summary
    // names its first tick, after the stop was asked for, and from there on
    // (one tick of it, then the run-complete frame) every frame says so,
    // and none before.
    let safe_state = &summary["safe_state"];
    assert_eq!(safe_state["cause"], "stopped", "{summary}");
    let safe_from = safe_state["tick"].as_u64().expect("the safe state's tick");
    assert!(
        safe_from > stop_tick && safe_from <= last.tick && last.tick <= safe_from + 1,
        "safe from tick {safe_from}: the stop at {stop_tick}, the last frame {}",
        last.tick
    );
    for f in &recording.sensor {
        let safe = f.status & status::SAFE_STATE != 0;
        assert_eq!(safe, f.tick >= safe_from, "frame {}: {f:?}", f.tick);
        if safe {
            assert_eq!(f.safe_state_cause, safe_state_cause::STOPPED, "{f:?}");
        }
    }
    assert!(
        recording.sensor.iter().any(|f| f.tick < safe_from),
        "the frames before the stop are recorded"
    );
    // The summary counts the complete ticks up to there.
    let ticks = summary["ticks"].as_u64().expect("ticks");
    assert!(
        ticks >= 1200 && ticks <= last.tick + 1,
        "{ticks} ticks, the last frame {}",
        last.tick
    );
    // The rig is left in its safe state and nothing of the set runs on.
    for binary in ["rig-plant", "rig-emulator", "rig-brake", "rig-watchdog"] {
        assert_eq!(pid_of(binary, &ipc), None, "{binary} still runs");
    }
    let plant_log = std::fs::read_to_string(dir.path().join("logs/plant.log")).unwrap_or_default();
    assert!(
        !plant_log.contains("ERROR"),
        "the plant went down in order: {plant_log}"
    );
}

#[test]
fn a_lockstep_run_stopped_by_sigint_records_its_last_safe_state_tick_whole_with_the_sets_answers() {
    // The stop's safe-state tick is the run's last: its frame, the
    // emulator's command and the watchdog's state of it are all on record
    // before the run-complete frame ends the recording. Snow: a long stop,
    // so that the signal finds it going however fast lockstep runs.
    let dir = tempfile::tempdir().expect("tempdir");
    let ipc = isolation();
    let child = rig_test("abs-snow", dir.path(), &ipc, &[]);
    wait_for_tick(&ipc, role::PLANT, 1200);
    signal("INT", child.id());
    let out = finish(child);
    assert_eq!(
        out.status.code(),
        Some(5),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let recording = Recording::read(dir.path().join("recording.mcap")).expect("recording");
    let frames: Vec<u64> = recording
        .sensor
        .iter()
        .filter(|f| f.status & status::RUN_COMPLETE == 0)
        .map(|f| f.tick)
        .collect();
    let last = *frames.last().expect("frames");
    let in_safe_state = recording
        .sensor
        .iter()
        .find(|f| f.tick == last)
        .is_some_and(|f| f.status & status::SAFE_STATE != 0);
    assert!(
        in_safe_state,
        "the last tick, {last}, is the stop's safe state"
    );
    let safety: Vec<u64> = recording.safety.iter().map(|s| s.tick).collect();
    let actuator: Vec<u64> = recording.actuator.iter().map(|a| a.tick).collect();
    assert_eq!(safety, frames, "one safety state per tick, the last too");
    assert_eq!(
        actuator, frames,
        "one actuator command per tick, the last too"
    );
}

#[test]
fn sigint_before_the_run_started_is_a_stop_with_no_tick_and_leaves_nothing_behind() {
    // The tick owner held (SIGSTOP) as soon as it runs: it cannot say READY
    // to the run, so the run cannot start, however fast or slow the machine.
    let dir = tempfile::tempdir().expect("tempdir");
    let ipc = isolation();
    let child = rig_test("abs-stop", dir.path(), &ipc, &[]);
    let deadline = Instant::now() + Duration::from_secs(60);
    let plant = loop {
        if let Some(pid) = pid_of("rig-plant", &ipc) {
            break pid;
        }
        assert!(Instant::now() < deadline, "no rig-plant within 60 s");
        std::thread::sleep(Duration::from_millis(1));
    };
    signal("STOP", plant);
    signal("INT", child.id());
    let out = finish(child);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(5),
        "a stop, not a failure: {stdout}\n{stderr}"
    );
    assert!(stdout.contains("incomplete (exit 5)"), "{stdout}");
    let summary = summary_json(dir.path());
    assert_eq!(summary["stopped_by"]["by"], "SIGINT", "{summary}");
    assert!(
        summary["stopped_by"]["tick"].is_null(),
        "no tick ran: {summary}"
    );
    assert_eq!(summary["exit_code"], 5, "{summary}");
    assert_nothing_left(&ipc);
}
