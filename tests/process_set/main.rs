//! The full process set started by `rig test`, in lockstep with the plant.
//! Each test has its own iceoryx2 prefix and root, so they run in parallel.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use rig_analysis::sim::Simulation;
use rig_analysis::summary::Summary;
use rig_config::ConfigSource;
use rig_config::scenario::Scenario;
use rig_msgs::topics::{ACTUATOR, HEARTBEAT};
use rig_msgs::{ActuatorCommand, Heartbeat, role, status};
use rig_node::ipc::{IpcSettings, Receiver, Sender};
use rig_recording::Recording;

#[path = "../common/mod.rs"]
mod common;
mod stops;

use common::{check_mcap, finish, pid_of, rig_test, shm_leftovers, summary_json, workspace_root};

fn isolation() -> IpcSettings {
    common::isolation("ps")
}

fn in_process(scenario: &str) -> Summary {
    let scenario =
        Scenario::load(workspace_root().join(format!("config/scenarios/{scenario}.toml")))
            .expect("scenario");
    let source = ConfigSource::read(workspace_root().join("config/rig.toml")).expect("config");
    let config = scenario.rig_config(&source, &[]).expect("valid");
    let records = Simulation::new(config.clone(), &scenario).run(|_, _| {});
    Summary::from_records(&records, &config, &scenario)
}

fn assert_same_as_in_process(scenario: &str) {
    let dir = tempfile::tempdir().expect("tempdir");
    let ipc = isolation();
    let out = finish(rig_test(scenario, dir.path(), &ipc, &[]));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{scenario}: rig test failed: {stderr}"
    );
    let json = summary_json(dir.path());
    let reference = serde_json::to_value(in_process(scenario)).expect("summary json");
    for key in [
        "stopping_distance_m",
        "stop_time_s",
        "mean_decel_g",
        "initial_speed_mps",
        "max_slip_above_cutoff",
        "wheel_locked_above_cutoff",
        "abs_cycles_per_s",
        "peak_load_transfer_n",
        "diverged",
        "ticks",
    ] {
        let (a, b) = (&json[key], &reference[key]);
        match (a.as_f64(), b.as_f64()) {
            (Some(x), Some(y)) => assert!(
                (x - y).abs() <= 1e-9 * y.abs().max(1.0),
                "{scenario} {key}: {x} vs {y}; the run's summary: {json}"
            ),
            _ => assert_eq!(a, b, "{scenario} {key}; the run's summary: {json}"),
        }
    }
    assert_eq!(json["clock"], "lockstep");
    assert!(
        json["safety_trip"].is_null(),
        "{scenario}: {}",
        json["safety_trip"]
    );
    assert_eq!(json["recording_complete"], true);
    let lost: u64 = json["lost_samples"]
        .as_object()
        .expect("lost samples per topic")
        .values()
        .map(|v| v.as_u64().unwrap_or(u64::MAX))
        .sum();
    assert_eq!(
        lost, 0,
        "{scenario}: lockstep loses nothing: {}",
        json["lost_samples"]
    );
    assert!(dir.path().join("plot.png").exists());
    assert!(
        shm_leftovers(&ipc).is_empty(),
        "left in /dev/shm: {:?}",
        shm_leftovers(&ipc)
    );
}

#[test]
fn abs_stop_through_the_process_set_matches_the_in_process_runner() {
    assert_same_as_in_process("abs-stop");
}

#[test]
fn locked_wheel_with_load_transfer_through_the_process_set_matches_the_in_process_runner() {
    assert_same_as_in_process("locked-wheel-load-transfer");
}

#[test]
fn a_mu_jump_through_the_process_set_matches_the_in_process_runner() {
    // The surface schedule lives in the plant core, so the plant process
    // switches the road at the same tick as the in-process runner.
    assert_same_as_in_process("abs-dry-to-wet");
}

/// The data topics of a recording, as text (heartbeats carry wall-clock
/// liveness counts and are left out).
fn data_topics(path: &Path) -> String {
    let r = Recording::read(path).expect("recording");
    format!(
        "{:?}{:?}{:?}{:?}{:?}{:?}",
        r.sensor, r.actuator, r.emulator, r.brake, r.sequence, r.safety
    )
}

#[test]
fn two_lockstep_runs_record_identical_data() {
    let (a, b) = (
        tempfile::tempdir().expect("tempdir"),
        tempfile::tempdir().expect("tempdir"),
    );
    let (ia, ib) = (isolation(), isolation());
    let (ra, rb) = (
        rig_test("locked-wheel", a.path(), &ia, &[]),
        rig_test("locked-wheel", b.path(), &ib, &[]),
    );
    assert!(finish(ra).status.success() && finish(rb).status.success());
    let (da, db) = (
        data_topics(&a.path().join("recording.mcap")),
        data_topics(&b.path().join("recording.mcap")),
    );
    assert!(da.len() > 100_000, "a real recording");
    assert_eq!(da, db);
    // Their log times are each run's own date: now, not 1970.
    let now_ns = rig_recording::unix_now_ns();
    for dir in [&a, &b] {
        let rec = Recording::read(dir.path().join("recording.mcap")).expect("recording");
        let (first, last) = rec.log_time_range_ns.expect("messages");
        let hour_ns = 3_600_000_000_000;
        assert!(
            first + hour_ns > now_ns && last < now_ns + hour_ns,
            "log times {first}..{last} ns, now {now_ns} ns"
        );
        let tick_ns = (rec.sensor.len() as u64 - 1) * 1_000_000;
        assert_eq!(last - first, tick_ns, "tick time spaces them");
    }

    // tools/compare_runs.py, the check a restructure is held to, agrees,
    // and tells a run with other physics apart.
    let (code, stdout) = rig_testkit::compare_runs(a.path(), b.path());
    assert_eq!(code, 0, "{stdout}");
    assert!(
        stdout.contains("summary: 20 physics keys, 0 differ"),
        "{stdout}"
    );
    let c = tempfile::tempdir().expect("tempdir");
    let run = rig_test(
        "locked-wheel",
        c.path(),
        &isolation(),
        &["--set", "corner.suspension_damping_n_s_per_m=1100"],
    );
    assert!(finish(run).status.success());
    let (code, stdout) = rig_testkit::compare_runs(a.path(), c.path());
    assert_eq!(code, 1, "{stdout}");
    assert!(stdout.contains("rigstack/sensor: "), "{stdout}");
}

#[test]
fn position_mode_is_stopped_by_the_watchdog_before_the_stroke_limit() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ipc = isolation();
    let out = finish(rig_test(
        "position-mode-divergence",
        dir.path(),
        &ipc,
        &["--allow-unstable"],
    ));
    assert_eq!(
        out.status.code(),
        Some(3),
        "a trip exits non-zero: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = summary_json(dir.path());
    let reason = json["safety_trip"]["reason"]
        .as_str()
        .expect("the summary names the trip");
    assert_ne!(reason, "none");
    let recording = Recording::read(dir.path().join("recording.mcap")).expect("recording");
    assert!(
        recording
            .sensor
            .iter()
            .all(|f| f.status & status::END_STOP == 0),
        "the actuator never reached its end stops"
    );
    let trip_tick = json["safety_trip"]["tick"].as_u64().expect("trip tick");
    let safe = recording
        .sensor
        .iter()
        .find(|f| f.status & status::SAFE_STATE != 0)
        .expect("safe state reached");
    assert!(
        safe.tick <= trip_tick + 2,
        "safe state at {} after the trip at {trip_tick}",
        safe.tick
    );
}

/// Waits until process `who` of the set beats past run tick `tick` (a
/// session's idle ticks, numbered from `IDLE_TICK_BASE`, are no run's), or
/// panics.
fn wait_for_tick(ipc: &IpcSettings, who: u8, tick: u64) {
    let node = ipc.node("test-observer").expect("node");
    let beats = Receiver::<Heartbeat>::open(&node, HEARTBEAT, 1024).expect("heartbeats");
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        assert!(Instant::now() < deadline, "no heartbeat past tick {tick}");
        let _ = beats.wait(Duration::from_millis(20));
        while let Ok(Some(b)) = beats.try_receive() {
            if b.role == who && b.tick >= tick && !rig_msgs::is_idle_tick(b.tick) {
                return;
            }
        }
    }
}

/// No process of the set runs on and nothing of it is left in `/dev/shm`.
fn assert_nothing_left(ipc: &IpcSettings) {
    for binary in [
        "rig-plant",
        "rig-emulator",
        "rig-brake",
        "rig-watchdog",
        "rig-logger",
    ] {
        assert_eq!(pid_of(binary, ipc), None, "{binary} still runs");
    }
    assert!(
        shm_leftovers(ipc).is_empty(),
        "left in /dev/shm: {:?}",
        shm_leftovers(ipc)
    );
}

#[test]
fn a_killed_braking_controller_trips_the_watchdog_and_the_emulator_keeps_running() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ipc = isolation();
    let child = rig_test("abs-stop", dir.path(), &ipc, &[]);
    // 1 s into the stop (braking from 0.5 s), then SIGKILL the controller.
    wait_for_tick(&ipc, role::BRAKE, 1000);
    let pid = pid_of("rig-brake", &ipc).expect("brake process");
    Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .expect("kill");
    let out = finish(child);
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = summary_json(dir.path());
    assert_eq!(
        json["safety_trip"]["reason"], "stale_brake_command",
        "{}",
        json["safety_trip"]
    );
    let recording = Recording::read(dir.path().join("recording.mcap")).expect("recording");
    let trip_tick = json["safety_trip"]["tick"].as_u64().expect("tick");
    let safe = recording
        .sensor
        .iter()
        .find(|f| f.status & status::SAFE_STATE != 0)
        .expect("safe state");
    assert!(
        safe.tick <= trip_tick + 2,
        "safe at {} after trip at {trip_tick}",
        safe.tick
    );
    // The emulator kept commanding after the trip.
    let last_command = recording.actuator.last().expect("commands").tick;
    assert!(
        last_command > trip_tick + 100,
        "emulator stopped at {last_command}"
    );
    // The brake sent nothing after its death; the plant released the brake.
    let last_frame = recording
        .sensor
        .iter()
        .rev()
        .find(|f| f.status & status::RUN_COMPLETE == 0)
        .expect("frames");
    assert!(
        last_frame.brake_pressure_bar < 1.0,
        "brake released: {} bar",
        last_frame.brake_pressure_bar
    );
}

#[test]
fn a_second_actuator_publisher_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ipc = isolation();
    let child = rig_test("abs-stop", dir.path(), &ipc, &[]);
    wait_for_tick(&ipc, role::EMULATOR, 10);
    let node = ipc.node("intruder").expect("node");
    let second = Sender::<ActuatorCommand>::open(&node, ACTUATOR);
    let refused = match &second {
        Err(e) => e.to_string(),
        Ok(_) => String::new(),
    };
    drop(second);
    drop(node);
    let out = finish(child);
    assert!(
        refused.contains("ExceedsMaxSupportedPublishers"),
        "second publisher: {refused:?}"
    );
    assert!(
        out.status.success(),
        "the run is unaffected: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_recording_opens_in_the_official_python_mcap_reader() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ipc = isolation();
    assert!(
        finish(rig_test("locked-wheel", dir.path(), &ipc, &[]))
            .status
            .success()
    );
    let recording: PathBuf = dir.path().join("recording.mcap");
    let (code, report, stderr) = check_mcap(&recording, false);
    assert_eq!(code, 0, "{stderr}");
    let ours = Recording::read(&recording).expect("recording");
    let text = report.to_string();
    assert!(text.contains("rigstack/sensor"), "{text}");
    assert!(
        text.contains(&ours.sensor.len().to_string()),
        "same sensor count {}: {text}",
        ours.sensor.len()
    );
}

/// The supervisor's log lines of `what` (`started`, `real-time settings`),
/// by process name, in the order they came.
fn start_events(stderr: &str, what: &str) -> Vec<(usize, String)> {
    stderr
        .lines()
        .enumerate()
        .filter(|(_, line)| {
            line.contains("rig_supervisor::supervisor::spawn") && line.contains(what)
        })
        .filter_map(|(n, line)| {
            let name = line.split("process=").nth(1)?.split_whitespace().next()?;
            Some((n, name.to_owned()))
        })
        .collect()
}

#[test]
fn the_processes_start_side_by_side_the_tick_owner_once_they_are_ready_and_the_runs_once_the_set_is_up()
 {
    let dir = tempfile::tempdir().expect("tempdir");
    let ipc = isolation();
    let mut command = common::rig_command();
    command
        .args(["test", "config/scenarios/abs-stop.toml", "--out"])
        .arg(dir.path())
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .stdin(std::process::Stdio::null());
    let out = command.output().expect("rig runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "rig test failed: {stderr}");
    let started = start_events(&stderr, "started");
    let ready = start_events(&stderr, "real-time settings");
    let line = |events: &[(usize, String)], name: &str| {
        events
            .iter()
            .find(|(_, n)| n == name)
            .map(|(l, _)| *l)
            .unwrap_or_else(|| panic!("no line for {name}: {stderr}"))
    };
    // config/sets/offline.toml, a session of one run: the set's
    // persistent processes first (no order between the watchdog and the
    // emulator; the plant after both), then the run's (logger and brake,
    // side by side) once the set is up.
    let side_by_side = |names: [&str; 2]| {
        let first_ready = names.map(|n| line(&ready, n)).into_iter().min();
        for name in names {
            assert!(
                Some(line(&started, name)) < first_ready,
                "{name} started only after another was ready: {stderr}"
            );
        }
        names.map(|n| line(&ready, n)).into_iter().max()
    };
    let persistent_ready = side_by_side(["watchdog", "emulator"]);
    assert!(
        Some(line(&started, "plant")) > persistent_ready,
        "the tick owner started before the set was ready: {stderr}"
    );
    let plant_ready = Some(line(&ready, "plant"));
    side_by_side(["logger", "brake"]);
    assert!(
        Some(line(&started, "logger")) > plant_ready && Some(line(&started, "brake")) > plant_ready,
        "the run's processes started before the set was up: {stderr}"
    );
    let json = summary_json(dir.path());
    let start_wall_s = json["start_wall_s"].as_f64().expect("start_wall_s");
    assert!(start_wall_s > 0.0, "start_wall_s {start_wall_s}");
}
