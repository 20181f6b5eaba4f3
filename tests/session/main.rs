//! Sessions (`rig up`, `rig ctl run`, `rig ctl down`) through the real
//! binaries: the persistent processes stay up across runs, each run is
//! collected as a `rig test` is, and nothing outlives the session.

#[path = "../common/mod.rs"]
mod common;
mod harness;

use std::time::Duration;

use common::{shm_leftovers, summary_json};
use harness::{Session, processes_on};
use rig_msgs::ControllerKind;
use rig_recording::Recording;

/// The in-process runner's stopping distance for `scenario` with
/// `controller`: what a fresh `rig test` gives bit for bit
/// (tests/process_set.rs).
fn fresh_stopping_distance_m(scenario: &str, controller: ControllerKind) -> f64 {
    use rig_analysis::sim::Simulation;
    use rig_analysis::summary::Summary;
    use rig_config::ConfigSource;
    use rig_config::scenario::Scenario;
    let root = rig_testkit::workspace_root();
    let mut scenario =
        Scenario::load(root.join(format!("config/scenarios/{scenario}.toml"))).expect("scenario");
    scenario.controller = controller;
    let source = ConfigSource::read(root.join("config/rig.toml")).expect("config");
    let config = scenario.rig_config(&source, &[]).expect("valid");
    let records = Simulation::new(config.clone(), &scenario).run(|_, _| {});
    Summary::from_records(&records, &config, &scenario)
        .stopping_distance_m
        .expect("the stop is made")
}

fn distance(dir: &std::path::Path) -> f64 {
    summary_json(dir)["stopping_distance_m"]
        .as_f64()
        .unwrap_or_else(|| panic!("no stopping distance in {}", dir.display()))
}

#[test]
fn three_runs_in_a_session_keep_the_emulator_and_each_equals_a_separate_test_but_for_the_corner_it_starts_from()
 {
    let mut session = Session::up("sess3", &[]);
    let emulator = session.pid_of("emulator");
    let plant = session.pid_of("plant");

    let (code, stdout, stderr) = session.run("abs-stop", &[]);
    assert_eq!(code, 0, "run 1: {stdout}\n{stderr}");
    let (code, stdout, stderr) = session.run("abs-stop", &[]);
    assert_eq!(code, 0, "run 2: {stdout}\n{stderr}");
    let swap = session.ctl(&["swap-abs", "--controller", "slip_regulator"]);
    assert!(swap.status.success(), "swap between runs: {swap:?}");
    let (code, stdout, stderr) = session.run("abs-stop", &[]);
    assert_eq!(code, 0, "run 3: {stdout}\n{stderr}");
    assert_eq!(session.pid_of("emulator"), emulator, "one emulator for all runs");
    assert_eq!(session.pid_of("plant"), plant, "one tick owner for all runs");

    let dirs: Vec<_> = (1..=3).map(|i| session.run_dir(i, "abs-stop")).collect();
    for dir in &dirs {
        for file in ["recording.mcap", "summary.json", "plot.png"] {
            assert!(dir.join(file).is_file(), "{} has no {file}", dir.display());
        }
    }
    // Run 1 starts from the corner a fresh set starts from: it is a
    // separate `rig test`, bit for bit.
    let fresh_rule = fresh_stopping_distance_m("abs-stop", ControllerKind::RuleBased);
    assert_eq!(distance(&dirs[0]), fresh_rule, "run 1 = a fresh rig test");

    // Runs 2 and 3 start from where the run before left the corner: the
    // vertical state of their first frame is the last frame's of the run
    // before (the drum brought back to speed, distance and time from 0).
    let recordings: Vec<Recording> = dirs
        .iter()
        .map(|d| Recording::read(d.join("recording.mcap")).expect("recording"))
        .collect();
    for pair in recordings.windows(2) {
        let last = pair[0].sensor.last().expect("frames");
        let first = pair[1].sensor.first().expect("frames");
        assert_eq!(first.tick, 0, "each run counts its ticks from 0");
        assert_eq!(first.drum_distance_m, 0.0);
        assert_eq!(
            (first.actuator_position_m, first.load_cell_force_n),
            (last.actuator_position_m, last.load_cell_force_n),
            "the corner carries over from the run before"
        );
    }
    // That is all that differs: the carried-over corner is within a few
    // micrometres of the fresh equilibrium after a full stop and its hold,
    // and moves the stop by less than a millimetre.
    let fresh_first = fresh_first_frame("abs-stop");
    let run2_first = recordings[1].sensor.first().expect("frames");
    let offset_m = (run2_first.actuator_position_m - fresh_first.actuator_position_m).abs();
    let d2 = distance(&dirs[1]);
    println!(
        "MEASURED run 1 {} m, run 2 {d2} m (corner offset {offset_m:e} m), fresh {fresh_rule} m",
        distance(&dirs[0])
    );
    assert!(
        (d2 - fresh_rule).abs() < 1e-3,
        "run 2 {d2} m vs fresh {fresh_rule} m"
    );
    let fresh_slip = fresh_stopping_distance_m("abs-stop", ControllerKind::SlipRegulator);
    let d3 = distance(&dirs[2]);
    assert!(
        (d3 - fresh_slip).abs() < 1e-3,
        "run 3 with the swapped-in slip regulator {d3} m vs a fresh one {fresh_slip} m"
    );
    assert_ne!(
        d3, d2,
        "run 3 ran the other controller (the swap between runs took)"
    );

    let runs = session.ctl(&["runs"]);
    let table = String::from_utf8_lossy(&runs.stdout);
    assert!(runs.status.success(), "{runs:?}");
    assert_eq!(table.lines().count(), 4, "a header and three runs:\n{table}");
    let index = std::fs::read_to_string(session.session_dir().join("runs.jsonl")).expect("index");
    let controllers: Vec<String> = index
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("JSON line");
            v["controller"].as_str().expect("controller").to_owned()
        })
        .collect();
    assert_eq!(
        controllers,
        ["rule_based", "rule_based", "slip_regulator"],
        "{index}"
    );
    let status = session.down();
    assert!(status.success(), "down: {status}\n{}", session.log());
}

/// The first frame of a fresh plant for `scenario`: the corner at rest.
fn fresh_first_frame(scenario: &str) -> rig_msgs::SensorFrame {
    use rig_config::ConfigSource;
    use rig_config::scenario::Scenario;
    use rig_model::cores::PlantCore;
    let root = rig_testkit::workspace_root();
    let scenario =
        Scenario::load(root.join(format!("config/scenarios/{scenario}.toml"))).expect("scenario");
    let source = ConfigSource::read(root.join("config/rig.toml")).expect("config");
    let config = scenario.rig_config(&source, &[]).expect("valid");
    PlantCore::new(&config, &scenario).sensors()
}

#[test]
fn a_run_that_trips_refuses_the_next_until_trip_reset_and_then_a_clean_run_goes() {
    let mut session = Session::up("sesstrip", &[]);
    // A stroke limit the braking pitch of the corner passes: a trip in
    // the middle of the stop.
    let (code, stdout, stderr) = session.run("abs-stop", &["--set", "drive.stroke_limit_m=0.0005"]);
    assert_eq!(code, 3, "a trip is exit 3: {stdout}\n{stderr}");
    let tripped = summary_json(&session.run_dir(1, "abs-stop"));
    assert_eq!(tripped["safety_trip"]["reason"], "stroke_limit", "{tripped}");

    let (code, _, stderr) = session.run("abs-stop", &[]);
    assert_eq!(code, 1, "refused while tripped");
    assert!(stderr.contains("trip-reset"), "the refusal says what to do: {stderr}");

    let reset = session.ctl(&["trip-reset"]);
    assert!(reset.status.success(), "trip-reset: {reset:?}");
    let cleared = wait_for(Duration::from_secs(10), || {
        session.status()["tripped"].is_null()
    });
    assert!(cleared, "the trip clears: {}", session.status());

    let (code, stdout, stderr) = session.run("abs-stop", &[]);
    assert_eq!(code, 0, "a clean run after the reset: {stdout}\n{stderr}");
    assert!(summary_json(&session.run_dir(2, "abs-stop"))["safety_trip"].is_null());
    assert!(session.down().success());
}

fn wait_for(limit: Duration, mut done: impl FnMut() -> bool) -> bool {
    let deadline = std::time::Instant::now() + limit;
    while std::time::Instant::now() < deadline {
        if done() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    done()
}

#[test]
fn down_leaves_no_process_running_and_dev_shm_clean() {
    let mut session = Session::up("sessdown", &[]);
    let (code, stdout, stderr) = session.run("locked-wheel", &[]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(!processes_on(&session.ipc.prefix).is_empty(), "the set runs");
    let status = session.down();
    assert!(status.success(), "down: {status}\n{}", session.log());
    assert_eq!(processes_on(&session.ipc.prefix), vec![], "nothing left running");
    assert_eq!(shm_leftovers(&session.ipc), Vec::<String>::new(), "/dev/shm clean");
}

#[test]
fn a_killed_supervisor_leaves_no_child_of_its_session_running() {
    let mut session = Session::up("sesskill", &[]);
    let children = processes_on(&session.ipc.prefix);
    assert!(children.len() >= 3, "the persistent set runs: {children:?}");
    let supervisor = session.supervisor_pid();
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(i32::try_from(supervisor).expect("pid")),
        nix::sys::signal::Signal::SIGKILL,
    )
    .expect("kill");
    let _ = session.wait_exit(Duration::from_secs(5));
    let gone = wait_for(Duration::from_secs(10), || {
        processes_on(&session.ipc.prefix).is_empty()
    });
    assert!(gone, "left running: {:?}", processes_on(&session.ipc.prefix));
}

#[test]
fn a_second_run_while_one_goes_is_refused_naming_the_run_that_goes() {
    let mut session = Session::up("sessbusy", &["--clock", "realtime"]);
    let socket = session.socket.clone();
    let first = std::thread::spawn(move || {
        common::rig_command()
            .args(["ctl", "--socket"])
            .arg(&socket)
            .args(["run", "config/scenarios/abs-stop.toml"])
            .env("RUST_LOG", "warn")
            .output()
            .expect("rig ctl runs")
    });
    let going = wait_for(Duration::from_secs(20), || {
        session.status()["processes"]
            .as_array()
            .is_some_and(|ps| ps.iter().any(|p| p["name"] == "logger"))
    });
    assert!(going, "run 1 started: {}", session.log());
    let (code, _, stderr) = session.run("abs-stop", &[]);
    assert_eq!(code, 1, "refused: {stderr}");
    assert!(
        stderr.contains("run 1") && stderr.contains("one run at a time"),
        "{stderr}"
    );
    let first = first.join().expect("first run");
    assert_eq!(first.status.code(), Some(0), "{first:?}");
    assert!(session.down().success());
}

#[test]
fn a_run_with_bad_input_exits_2_naming_the_key_and_the_session_runs_on() {
    let mut session = Session::up("sessbad", &[]);
    let (code, _, stderr) = session.run("abs-stop", &["--set", "drive.no_such_key=1"]);
    assert_eq!(code, 2, "bad input: {stderr}");
    assert!(stderr.contains("drive.no_such_key"), "{stderr}");
    let (code, stdout, stderr) = session.run("locked-wheel", &[]);
    assert_eq!(code, 0, "the session runs on: {stdout}\n{stderr}");
    assert!(session.down().success());
}
