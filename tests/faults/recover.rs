//! A dead run recovered (issue 26): `rig test`'s supervisor and every one
//! of its children SIGKILLed mid-stop, as a power loss would end them, then
//! `rig recover OUT`: the parts merged into a recording ordinary readers
//! open, the summary made by `rig test`'s own code from it, the parts gone
//! only once the merged file is there. Until then `rig test` will not write
//! over them; after, there is nothing more to recover.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Output;
use std::time::{Duration, SystemTime};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use rig_recording::Recording;
use rig_supervisor::ctl::Request;

use crate::common::{check_mcap, rig_command, rig_test_to_end, summary_json};
use crate::harness::start;

/// `rig recover DIR`, to its end.
fn rig_recover(dir: &Path) -> Output {
    rig_command()
        .arg("recover")
        .arg(dir)
        .env("RUST_LOG", "warn")
        .output()
        .expect("rig runs")
}

/// The logger's parts in `dir`, by name.
fn parts_in(dir: &Path) -> Vec<String> {
    let mut parts: Vec<String> = std::fs::read_dir(dir)
        .expect("dir")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("recording.part") && n.ends_with(".mcap"))
        .collect();
    parts.sort();
    parts
}

/// Every file under `dir` (not below `logs/`), with its size and mtime.
fn listing(dir: &Path) -> BTreeMap<String, (u64, SystemTime)> {
    std::fs::read_dir(dir)
        .expect("dir")
        .flatten()
        .map(|e| {
            let meta = e.metadata().expect("metadata");
            (
                e.file_name().to_string_lossy().into_owned(),
                (meta.len(), meta.modified().expect("mtime")),
            )
        })
        .collect()
}

fn abs_stop_config() -> rig_config::RigConfig {
    let root = rig_testkit::workspace_root();
    let scenario =
        rig_config::scenario::Scenario::load(root.join("config/scenarios/abs-stop.toml"))
            .expect("scenario");
    let source = rig_config::ConfigSource::read(root.join("config/rig.toml")).expect("config");
    scenario.rig_config(&source, &[]).expect("valid")
}

#[test]
fn a_run_whose_supervisor_and_children_were_sigkilled_mid_stop_is_recovered_into_a_recording_and_summary()
 {
    let mut set = start("abs-stop", &["--clock", "realtime"]);
    // The brake applies at 0.5 s and the stop takes some 2.5 s: 1.2 s in,
    // the wheel is braking, far from the stop.
    set.wait_for_tick(1200);
    let status = set.ask(&Request::Status).status.expect("status");
    let mut pids: Vec<i32> = vec![set.child.id() as i32];
    pids.extend(status.processes.iter().filter_map(|p| Some(p.pid? as i32)));
    assert!(pids.len() >= 6, "the supervisor and its set: {pids:?}");
    // All at once, the supervisor first: none of them gets to react, as on
    // a power loss.
    for &pid in &pids {
        let _ = kill(Pid::from_raw(pid), Signal::SIGKILL);
    }
    let _ = set.child.wait();
    let out = set.out.path();
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while pids[1..]
        .iter()
        .any(|&p| kill(Pid::from_raw(p), None).is_ok())
    {
        assert!(
            std::time::Instant::now() < deadline,
            "a child outlived SIGKILL"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let parts = parts_in(out);
    assert!(!parts.is_empty(), "the logger left its parts");
    assert!(out.join("run.lock").is_file(), "the run's record is left");
    assert!(!out.join("summary.json").exists(), "nobody wrote a summary");
    assert!(!out.join("recording.mcap").exists());

    // A rig test into that directory would write over the parts: refused.
    let again = rig_command()
        .args(["test", "config/scenarios/abs-stop.toml", "--out"])
        .arg(out)
        .args(["--ipc-prefix", &set.ipc.prefix, "--ipc-root", &set.ipc.root])
        .arg("--ctl-socket")
        .arg(&set.socket)
        .env("RUST_LOG", "warn")
        .output()
        .expect("rig runs");
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert_eq!(again.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("rig recover {}", out.display())),
        "it names the recovery: {stderr}"
    );
    assert_eq!(parts_in(out), parts, "the refused run touched no part");

    // A merge that cannot finish removes no part: its output is blocked.
    let blocker = out.join("recording.mcap.merging");
    std::fs::create_dir(&blocker).expect("blocker");
    let failed = rig_recover(out);
    let stderr = String::from_utf8_lossy(&failed.stderr);
    assert_eq!(failed.status.code(), Some(1), "{stderr}");
    assert_eq!(parts_in(out), parts, "the parts are kept: {stderr}");
    assert!(!out.join("recording.mcap").exists());
    assert!(out.join("run.lock").is_file(), "still recoverable");
    std::fs::remove_dir(&blocker).expect("unblock");

    let recovered = rig_recover(out);
    let stderr = String::from_utf8_lossy(&recovered.stderr);
    let stdout = String::from_utf8_lossy(&recovered.stdout);
    assert_eq!(recovered.status.code(), Some(0), "{stdout}\n{stderr}");
    assert!(out.join("recording.mcap").is_file(), "{stderr}");
    assert_eq!(
        parts_in(out),
        Vec::<String>::new(),
        "the parts went once merged"
    );
    assert!(!out.join("run.lock").exists(), "the run is no longer dead");

    // Ordinary readers open it: the official Python reader, every message
    // decoded, no tick lost without its gap record, summary and footer there.
    let recording_path = out.join("recording.mcap");
    let (code, report, py_stderr) = check_mcap(&recording_path, false);
    assert_eq!(code, 0, "{py_stderr}\n{report}");
    let sensor_messages = report["topics"]["rigstack/sensor"]["messages"]
        .as_u64()
        .expect("sensor frames");

    let summary = summary_json(out);
    assert_eq!(summary["recovered"], true, "{summary}");
    // Incomplete: the run did not end. A trip the recording holds (a
    // loaded machine can starve the watchdog of commands) stays safety.
    let outcome = if summary["safety_trip"].is_null() {
        "incomplete"
    } else {
        "safety"
    };
    assert_eq!(summary["test_outcome"], outcome, "{summary}");
    assert!(
        summary["recovered_from"]["supervisor_pid"].as_u64() == Some(u64::from(set.child.id())),
        "{summary}"
    );
    let recording = Recording::read(&recording_path).expect("recording");
    let held = recording.tick_records(&abs_stop_config()).len() as u64;
    let ticks = summary["ticks"].as_u64().expect("ticks");
    assert_eq!(ticks, held, "the summary has the ticks the recording holds");
    // How far the logger got before the kill is the machine's pace; what
    // it flushed is there, and the summary counts exactly that.
    assert!(
        ticks > 0 && ticks <= sensor_messages,
        "{ticks} ticks of {sensor_messages} sensor frames"
    );
    // Killed mid-stop (tick 1200 of a stop that ends near 3000): the stop
    // is not in the data, and the last frame is no run-complete one.
    let last = recording.sensor.last().expect("frames");
    assert_eq!(last.status & rig_msgs::status::RUN_COMPLETE, 0, "{last:?}");
    assert!(summary["stopping_distance_m"].is_null(), "{summary}");
    assert!(
        summary["incomplete"].as_array().is_some_and(|r| r
            .iter()
            .any(|r| r.as_str().is_some_and(|r| r.contains("rig recover")))),
        "{summary}"
    );
    assert!(
        out.join("plot.png").is_file(),
        "the plot is drawn: {stderr}"
    );

    // Recovered: there is nothing more to recover, and nothing is touched.
    let before = listing(out);
    let again = rig_recover(out);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert_eq!(again.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("nothing to recover"), "{stderr}");
    assert_eq!(listing(out), before, "nothing touched");
    // What the killed set left in /dev/shm and its root.
    rig_testkit::remove_isolation(&set.ipc);
    let _ = std::fs::remove_file(&set.socket);
}

#[test]
fn rig_recover_refuses_a_finished_runs_directory_and_touches_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let done = rig_test_to_end(
        Path::new("config/scenarios/abs-stop.toml"),
        dir.path(),
        "rcv",
        &[],
    );
    assert_eq!(
        done.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    assert!(
        !dir.path().join("run.lock").exists(),
        "a finished run leaves no record"
    );
    assert_eq!(summary_json(dir.path())["recovered"], false);
    let before = listing(dir.path());
    let out = rig_recover(dir.path());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("nothing to recover") && stderr.contains("run.lock"),
        "{stderr}"
    );
    assert_eq!(listing(dir.path()), before, "nothing touched");
}
