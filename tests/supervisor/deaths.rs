//! Deaths in the set, and a set killed outright.

use std::process::Command;
use std::time::Duration;

use rig_msgs::status;
use rig_supervisor::ctl::Request;

use crate::common::{check_mcap, rig_command};

use crate::harness::*;

#[test]
fn a_killed_logger_is_restarted_and_the_recording_shows_the_gap() {
    let set = start("abs-stop", &[]);
    set.wait_for_tick(1000);
    kill(set.pid_of("logger"), "-KILL");
    let (output, summary, recording, dir) = set.finish();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(summary["processes"]["logger"]["restarts"], 1);
    let death = summary["deaths"]
        .as_array()
        .and_then(|d| d.iter().find(|d| d["process"] == "logger").cloned())
        .expect("the death is on record");
    assert!(
        death["action"]
            .as_str()
            .is_some_and(|a| a.starts_with("restart")),
        "{death}"
    );
    assert_eq!(summary["recording_parts"], 2);
    let gaps = summary["recording_gaps"].as_array().expect("gaps");
    assert!(!gaps.is_empty(), "the gap is recorded, not silent");
    let sensor_gap = recording
        .gaps
        .iter()
        .find(|g| g.topic == "rigstack/sensor")
        .expect("a sensor gap record");
    // Every sensor tick is either recorded or inside a gap record.
    let recorded: std::collections::BTreeSet<u64> =
        recording.sensor.iter().map(|f| f.tick).collect();
    let last = *recorded.last().expect("frames");
    for tick in 0..=last {
        assert!(
            recorded.contains(&tick)
                || recording.gaps.iter().any(|g| g.topic == "rigstack/sensor"
                    && (g.first_missing_tick..=g.last_missing_tick).contains(&tick)),
            "tick {tick} is neither recorded nor in a gap ({sensor_gap:?})"
        );
    }
    // The merged file opens in the official Python reader.
    let (code, report, stderr) = check_mcap(&dir.path().join("recording.mcap"), false);
    assert_eq!(code, 0, "check_mcap: {report}{stderr}");
}

#[test]
fn a_killed_emulator_puts_the_rig_in_its_safe_state_within_two_ticks() {
    let set = start("abs-stop", &[]);
    set.wait_for_tick(1000);
    kill(set.pid_of("emulator"), "-KILL");
    let (output, summary, recording, _dir) = set.finish();
    assert_eq!(output.status.code(), Some(3), "a safe stop exits 3");
    assert_eq!(summary["safe_stop"], "emulator");
    let last_command = recording
        .actuator
        .iter()
        .map(|a| a.tick)
        .max()
        .expect("commands before the kill");
    let safe = recording
        .sensor
        .iter()
        .find(|f| f.status & status::SAFE_STATE != 0)
        .map(|f| f.tick)
        .expect("a frame in the safe state");
    assert!(
        safe <= last_command + 2,
        "safe state at tick {safe}, last actuator command at {last_command}"
    );
}

#[test]
fn a_set_killed_outright_leaves_stale_resources_that_the_next_start_cleans_up_by_itself() {
    let set = start("velocity-mode-settle", &[]);
    set.wait_for_tick(200);
    let status = set.ask(&Request::Status).status.expect("status");
    let mut set = set;
    // Everything dies at once, the supervisor first: nobody cleans up. The
    // emulator's single actuator publisher slot stays taken until someone
    // removes the dead node.
    let _ = set.child.kill();
    for p in &status.processes {
        if let Some(pid) = p.pid {
            let _ = Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
        }
    }
    let _ = set.child.wait();
    std::thread::sleep(Duration::from_millis(100));
    let stale = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&set.ipc.prefix))
                .count()
        })
        .unwrap_or(0);
    assert!(stale > 0, "the killed set left shared memory behind");
    // Same prefix, root and socket: the new supervisor cleans the dead nodes
    // and replaces the dead socket, and the run completes. (Into another
    // --out: the dead run's parts in its own wait for `rig recover`,
    // tests/faults/recover.rs.)
    let again_out = tempfile::tempdir().expect("tempdir");
    let again = rig_command()
        .args([
            "test",
            "config/scenarios/velocity-mode-settle.toml",
            "--out",
        ])
        .arg(again_out.path())
        .args(["--ipc-prefix", &set.ipc.prefix, "--ipc-root", &set.ipc.root])
        .arg("--ctl-socket")
        .arg(&set.socket)
        .env("RUST_LOG", "warn")
        .output()
        .expect("rig runs");
    assert!(
        again.status.success(),
        "the second start runs without manual cleanup: {}",
        String::from_utf8_lossy(&again.stderr)
    );
    let left = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&set.ipc.prefix))
                .count()
        })
        .unwrap_or(0);
    assert_eq!(left, 0, "and it leaves nothing behind");
}
