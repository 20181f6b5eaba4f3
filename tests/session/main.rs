//! Sessions (`rig up`, `rig ctl run`, `rig ctl down`) through the real
//! binaries: the persistent processes stay up across runs, each run is
//! collected as a `rig test` is, and nothing outlives the session.

#[path = "../common/mod.rs"]
mod common;
mod harness;
mod realtime;

use std::time::Duration;

use common::{shm_leftovers, summary_json};
use harness::{Session, processes_on};
use rig_msgs::ControllerKind;
use rig_recording::Recording;

/// The stopping distances of `runs` (scenario, controller) run one after
/// another in process, each run starting from where the one before left
/// the corner (`Simulation::next_run`): a lockstep session in process. Its
/// first run is a fresh `rig test`, bit for bit (tests/process_set.rs).
fn in_process_session(runs: &[(&str, ControllerKind)]) -> Vec<f64> {
    use rig_analysis::sim::Simulation;
    use rig_analysis::summary::Summary;
    use rig_config::ConfigSource;
    use rig_config::scenario::Scenario;
    let root = rig_testkit::workspace_root();
    let source = ConfigSource::read(root.join("config/rig.toml")).expect("config");
    let mut sim: Option<Simulation> = None;
    let mut distances = Vec::new();
    for (name, controller) in runs {
        let mut scenario =
            Scenario::load(root.join(format!("config/scenarios/{name}.toml"))).expect("scenario");
        scenario.controller = *controller;
        let config = scenario.rig_config(&source, &[]).expect("valid");
        let sim = match sim.as_mut() {
            Some(sim) => {
                sim.next_run(config.clone(), &scenario);
                sim
            }
            None => sim.insert(Simulation::new(config.clone(), &scenario)),
        };
        let records = sim.run_to_end();
        let summary = Summary::from_records(&records, &config, &scenario);
        distances.push(summary.stopping_distance_m.expect("the stop is made"));
    }
    distances
}

fn distance(dir: &std::path::Path) -> f64 {
    summary_json(dir)["stopping_distance_m"]
        .as_f64()
        .unwrap_or_else(|| panic!("no stopping distance in {}", dir.display()))
}

/// A realtime session (the idle scenario has the corner's damping).
const REALTIME: &[&str] = &["--clock", "realtime"];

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
    assert_eq!(
        session.pid_of("emulator"),
        emulator,
        "one emulator for all runs"
    );
    assert_eq!(
        session.pid_of("plant"),
        plant,
        "one tick owner for all runs"
    );

    let dirs: Vec<_> = (1..=3).map(|i| session.run_dir(i, "abs-stop")).collect();
    for dir in &dirs {
        for file in ["recording.mcap", "summary.json", "plot.png"] {
            assert!(dir.join(file).is_file(), "{} has no {file}", dir.display());
        }
    }
    let measured: Vec<f64> = dirs.iter().map(|d| distance(d)).collect();
    // Run 1 starts from the corner a fresh set starts from: it is a
    // separate `rig test`, bit for bit.
    let fresh = in_process_session(&[("abs-stop", ControllerKind::RuleBased)]);
    assert_eq!(measured[0], fresh[0], "run 1 = a fresh rig test");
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
    // That carried-over corner is all that differs from a separate test:
    // the same runs one after another in process, each from the state the
    // one before left, give the session's distances bit for bit. (At the end
    // of a stop the corner has not settled: the plate is ~10 mm above its
    // equilibrium after the 0.3 s hold, and in lockstep no time passes
    // between runs.)
    let chained = in_process_session(&[
        ("abs-stop", ControllerKind::RuleBased),
        ("abs-stop", ControllerKind::RuleBased),
        ("abs-stop", ControllerKind::SlipRegulator),
    ]);
    assert_eq!(
        measured, chained,
        "the session = the runs chained in process"
    );
    let separate = [
        fresh[0],
        fresh[0],
        in_process_session(&[("abs-stop", ControllerKind::SlipRegulator)])[0],
    ];
    let offset_m =
        recordings[1].sensor[0].actuator_position_m - recordings[0].sensor[0].actuator_position_m;
    println!(
        "MEASURED session {measured:?} m; separate tests {separate:?} m; run 2 starts {offset_m:+.4} m from the fresh plate position"
    );
    assert_ne!(
        measured[2], measured[1],
        "run 3 ran the other controller (the swap between runs took)"
    );
    assert_eq!(
        summary_json(&dirs[2])["controller"],
        "slip_regulator",
        "run 3's summary names the controller that ran"
    );

    let runs = session.ctl(&["runs"]);
    let table = String::from_utf8_lossy(&runs.stdout);
    assert!(runs.status.success(), "{runs:?}");
    assert_eq!(
        table.lines().count(),
        4,
        "a header and three runs:\n{table}"
    );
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

#[test]
fn a_run_that_trips_refuses_the_next_until_trip_reset_and_then_a_clean_run_goes() {
    let mut session = Session::up("sesstrip", &[]);
    // A stroke limit the braking pitch of the corner passes: a trip in
    // the middle of the stop.
    let (code, stdout, stderr) = session.run("abs-stop", &["--set", "drive.stroke_limit_m=0.0005"]);
    assert_eq!(code, 3, "a trip is exit 3: {stdout}\n{stderr}");
    let tripped = summary_json(&session.run_dir(1, "abs-stop"));
    assert_eq!(
        tripped["safety_trip"]["reason"], "stroke_limit",
        "{tripped}"
    );

    let (code, _, stderr) = session.run("abs-stop", &[]);
    assert_eq!(code, 1, "refused while tripped");
    assert!(
        stderr.contains("trip-reset"),
        "the refusal says what to do: {stderr}"
    );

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

/// Waits until `done`, for as long as the session's status changes within
/// a minute (the tick owner ticks, or the swap goes on while it holds): a
/// slow machine is waited for, a stalled set is not.
fn wait_while_progressing(session: &Session, mut done: impl FnMut() -> bool) -> bool {
    const STALL: Duration = Duration::from_secs(60);
    let progress = |s: &Session| {
        let status = s.status();
        let tick = status["processes"]
            .as_array()
            .and_then(|ps| ps.iter().find(|p| p["name"] == "plant"))
            .and_then(|p| p["tick"].as_u64());
        (tick, status["swap"].as_str().map(str::to_owned))
    };
    let mut last = progress(session);
    let mut since = std::time::Instant::now();
    while since.elapsed() < STALL {
        if done() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(200));
        let now = progress(session);
        if now != last {
            (last, since) = (now, std::time::Instant::now());
        }
    }
    done()
}

#[test]
fn down_leaves_no_process_running_and_dev_shm_clean() {
    let mut session = Session::up("sessdown", &[]);
    let (code, stdout, stderr) = session.run("locked-wheel", &[]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(
        !processes_on(&session.ipc.prefix).is_empty(),
        "the set runs"
    );
    let status = session.down();
    assert!(status.success(), "down: {status}\n{}", session.log());
    assert_eq!(
        processes_on(&session.ipc.prefix),
        vec![],
        "nothing left running"
    );
    assert_eq!(
        shm_leftovers(&session.ipc),
        Vec::<String>::new(),
        "/dev/shm clean"
    );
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
    assert!(
        gone,
        "left running: {:?}",
        processes_on(&session.ipc.prefix)
    );
}

/// `rig ctl run SCENARIO` in a thread: its output once it is over.
fn run_in_background(
    session: &Session,
    scenario: &str,
) -> std::thread::JoinHandle<std::process::Output> {
    let socket = session.socket.clone();
    let scenario = format!("config/scenarios/{scenario}.toml");
    std::thread::spawn(move || {
        common::rig_command()
            .args(["ctl", "--socket"])
            .arg(&socket)
            .arg("run")
            .arg(&scenario)
            .env("RUST_LOG", "warn")
            .output()
            .expect("rig ctl runs")
    })
}

/// Until the run's braking controller runs (the run has started).
fn await_run_going(session: &Session) {
    let going = wait_for(Duration::from_secs(30), || {
        session.status()["processes"].as_array().is_some_and(|ps| {
            ps.iter()
                .any(|p| p["name"] == "brake" && p["state"] == "running")
        })
    });
    assert!(going, "the run started: {}", session.log());
}

#[test]
fn a_second_run_while_one_goes_is_refused_naming_it_and_a_stop_of_it_leaves_the_next_run_out_of_the_safe_state()
 {
    let mut session = Session::up("sessbusy", &[]);
    // A minute at rest in lockstep: long enough to ask for a second.
    let first = run_in_background(&session, "swap-bench");
    await_run_going(&session);
    let (code, _, stderr) = session.run("abs-stop", &[]);
    assert_eq!(code, 1, "refused: {stderr}");
    assert!(
        stderr.contains("run 1")
            && stderr.contains("swap-bench")
            && stderr.contains("one run at a time"),
        "{stderr}"
    );
    // `stop` ends the run going, not the session.
    let stop = session.ctl(&["stop"]);
    assert!(stop.status.success(), "{stop:?}");
    let first = first.join().expect("first run");
    assert!(
        String::from_utf8_lossy(&first.stdout).contains("001-swap-bench"),
        "run 1 ran to its end and printed its summary: {first:?}"
    );
    // It ended in the safe state, for the stop: no safety matter.
    let stopped = summary_json(&session.run_dir(1, "swap-bench"));
    assert_eq!(stopped["stopped_by"]["by"], "operator", "{stopped}");
    assert_eq!(stopped["safe_state"]["cause"], "stopped", "{stopped}");
    assert!(stopped["safe_stop"].is_null(), "{stopped}");
    // The next run starts out of that safe state and makes its stop.
    let (code, stdout, stderr) = session.run("locked-wheel", &[]);
    assert_eq!(code, 0, "the session runs on: {stdout}\n{stderr}");
    assert_starts_out_of_the_safe_state(&session.run_dir(2, "locked-wheel"));
    assert!(session.down().success());
}

/// The run in `dir` never was in the safe state: neither its summary nor a
/// frame of its recording, the first on, says so.
fn assert_starts_out_of_the_safe_state(dir: &std::path::Path) {
    let summary = summary_json(dir);
    assert!(summary["safe_state"].is_null(), "{summary}");
    let recording = Recording::read(dir.join("recording.mcap")).expect("recording");
    let first = recording.sensor.first().expect("frames");
    assert_eq!(first.tick, 0, "the run's ticks from 0");
    assert!(
        recording
            .sensor
            .iter()
            .all(|f| f.status & rig_msgs::status::SAFE_STATE == 0),
        "a frame in the safe state"
    );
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

#[test]
fn a_hot_swap_during_a_session_run_switches_at_the_tick_asked_and_the_next_run_starts_with_the_set_s_controller()
 {
    let mut session = Session::up("sesshot", &[]);
    let run = run_in_background(&session, "swap-bench");
    await_run_going(&session);
    let swap = session.ctl(&[
        "swap-abs",
        "--controller",
        "slip_regulator",
        "--at-tick",
        "8000",
    ]);
    assert!(swap.status.success(), "hot swap: {swap:?}");
    // However slow the machine (a loaded one runs the lockstep set at tens
    // of ticks per second): waited for as long as the set makes progress,
    // or holds for the swap.
    let switched = wait_while_progressing(&session, || {
        session.status()["swap"]
            .as_str()
            .is_some_and(|s| s.contains("Active"))
    });
    assert!(switched, "the swap went active: {}", session.status());
    assert!(session.ctl(&["stop"]).status.success());
    let run = run.join().expect("run");
    let summary = summary_json(&session.run_dir(1, "swap-bench"));
    let swaps = summary["controller_swaps"]
        .as_array()
        .expect("controller_swaps");
    assert_eq!(swaps.len(), 1, "one switch: {summary}\n{run:?}");
    assert_eq!(swaps[0]["to_controller"], "slip_regulator");
    assert_eq!(swaps[0]["tick"], 8000, "at the tick asked");
    assert_eq!(summary["swaps"][0]["outcome"], "active");
    assert_eq!(summary["safe_state"]["cause"], "stopped", "{summary}");
    // A hot swap is the run's: the next run starts with the set's own
    // controller, the scenario's, and out of the stop's safe state.
    let (code, stdout, stderr) = session.run("abs-stop", &[]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert_starts_out_of_the_safe_state(&session.run_dir(2, "abs-stop"));
    let next = summary_json(&session.run_dir(2, "abs-stop"));
    assert_eq!(next["controller"], "rule_based", "{next}");
    assert!(
        next["controller_swaps"]
            .as_array()
            .is_some_and(Vec::is_empty),
        "{next}"
    );
    assert!(session.down().success());
}

#[test]
fn rig_up_tells_systemd_it_is_ready_once_the_set_is_up() {
    use std::os::unix::net::UnixDatagram;
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&path).expect("bind");
    socket
        .set_read_timeout(Some(Duration::from_secs(60)))
        .expect("timeout");
    let mut session = Session::up_with_env("sessnotify", &[], &[("NOTIFY_SOCKET", &path)]);
    let mut buffer = [0u8; 4096];
    let n = socket.recv(&mut buffer).expect("a readiness datagram");
    let message = String::from_utf8_lossy(&buffer[..n]).into_owned();
    assert!(message.starts_with("READY=1\n"), "{message}");
    assert!(message.contains("STATUS=session up"), "{message}");
    // Only once the set is up: the persistent processes run by then.
    assert!(processes_on(&session.ipc.prefix).len() >= 3);
    assert!(session.down().success());
    let n = socket.recv(&mut buffer).expect("a stopping datagram");
    assert_eq!(&buffer[..n], b"STOPPING=1");
}

#[test]
fn an_emulator_killed_in_a_session_stops_its_runs_and_down_still_brings_the_rest_down() {
    let mut session = Session::up("sessdead", &[]);
    let emulator = session.pid_of("emulator");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(i32::try_from(emulator).expect("pid")),
        nix::sys::signal::Signal::SIGKILL,
    )
    .expect("kill");
    let refused = wait_for(Duration::from_secs(10), || {
        session.status()["session"]
            .as_str()
            .is_some_and(|s| s.contains("emulator"))
    });
    assert!(refused, "status names the loss: {}", session.status());
    let (code, _, stderr) = session.run("abs-stop", &[]);
    assert_eq!(code, 1, "no run without the emulator: {stderr}");
    assert!(
        stderr.contains("emulator") && stderr.contains("rig up"),
        "{stderr}"
    );
    let status = session.down();
    assert!(
        status.success() || status.code() == Some(1),
        "down: {status}"
    );
    assert_eq!(
        processes_on(&session.ipc.prefix),
        vec![],
        "nothing left running"
    );
    assert_eq!(
        shm_leftovers(&session.ipc),
        Vec::<String>::new(),
        "/dev/shm clean"
    );
}

#[test]
fn a_second_rig_up_on_the_prefix_of_a_live_session_is_refused_with_exit_2_and_touches_nothing() {
    let mut session = Session::up("sesstwice", &[]);
    let second = common::rig_command()
        .arg("up")
        .args([
            "--ipc-prefix",
            &session.ipc.prefix,
            "--ipc-root",
            &session.ipc.root,
        ])
        .arg("--ctl-socket")
        .arg(session.socket.with_extension("second"))
        .arg("--session-dir")
        .arg(session.session_dir().with_extension("second"))
        .env("RUST_LOG", "warn")
        .output()
        .expect("rig up runs");
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&session.supervisor_pid().to_string()),
        "names the holder: {stderr}"
    );
    // The first session is untouched: it runs a test.
    let (code, stdout, stderr) = session.run("locked-wheel", &[]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(session.down().success());
}

#[test]
fn a_session_on_the_in_memory_can_bus_is_refused_before_anything_starts_naming_why() {
    let ipc = common::isolation("sessmem");
    let dir = tempfile::tempdir().expect("tempdir");
    let out = common::rig_command()
        .arg("up")
        .args(["--processes", "config/sets/offline-can-mem.toml"])
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .arg("--ctl-socket")
        .arg(dir.path().join("ctl.sock"))
        .arg("--session-dir")
        .arg(dir.path().join("session"))
        .env("RUST_LOG", "warn")
        .output()
        .expect("rig up runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("rig-io-mem") && stderr.contains("rig test"),
        "{stderr}"
    );
    assert_eq!(processes_on(&ipc.prefix), vec![], "nothing started");
}

#[test]
fn a_session_warns_in_status_once_its_disk_falls_below_its_reserve_and_refuses_a_run_that_cannot_fit()
 {
    let disk = common::SmallDisk::mount("24m");
    let sets = tempfile::tempdir().expect("tempdir");
    let set = sets.path().join("offline-reserve.toml");
    let offline = std::fs::read_to_string("config/sets/offline.toml").expect("offline set");
    std::fs::write(&set, format!("{offline}\n[disk]\nreserve_mb = 12.0\n")).expect("set");
    let set = set.to_string_lossy().into_owned();
    let mut session = Session::up_in(
        "sessroom",
        &disk.path().join("session"),
        &["--processes", &set],
    );
    assert!(
        session.status()["disk_warning"].is_null(),
        "24 MB free, 12 MB reserve: {}",
        session.status()
    );

    // Another program fills the disk to 6 MB free: below the reserve, and
    // below the 9.4 MB an abs-stop may write.
    disk.fill_leaving(6_000_000);
    let warning = session.status()["disk_warning"].clone();
    let warning = warning
        .as_str()
        .unwrap_or_else(|| panic!("no warning: {warning}"));
    assert!(
        warning.contains("below the session's reserve of 12.0 MB"),
        "{warning}"
    );
    let text = session.ctl(&["status"]);
    assert!(
        String::from_utf8_lossy(&text.stdout).contains("warning: disk low"),
        "{text:?}"
    );
    let (code, stdout, stderr) = session.run("abs-stop", &[]);
    assert_eq!(code, 2, "{stdout}\n{stderr}");
    assert!(stderr.contains("no room for the run"), "{stderr}");
    assert!(
        stderr.contains("MB free, but the run may write up to"),
        "{stderr}"
    );
    assert!(session.down().success());
}
