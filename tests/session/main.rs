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
fn a_realtime_session_keeps_ticking_between_runs_and_records_none_of_its_idle_ticks() {
    let mut session = Session::up("sessrt", REALTIME);
    // Between runs the tick owner ticks on, in the idle tick space.
    let idle_tick = |s: &Session| {
        s.status()["processes"]
            .as_array()
            .and_then(|ps| ps.iter().find(|p| p["name"] == "plant"))
            .and_then(|p| p["tick"].as_u64())
            .filter(|t| rig_msgs::is_idle_tick(*t))
    };
    let first = wait_for(Duration::from_secs(10), || idle_tick(&session).is_some());
    assert!(first, "idle ticks: {}", session.status());
    let before = idle_tick(&session).expect("idle tick");
    assert!(
        wait_for(Duration::from_secs(10), || idle_tick(&session)
            .is_some_and(|t| t > before + 100)),
        "the idle ticks go on: {}",
        session.status()
    );
    // On a busy machine the armed watchdog may trip while idle (a late
    // emulator): the run is then refused until a reset, as on the rig.
    let (mut code, mut stdout, mut stderr) = session.run("locked-wheel", &[]);
    if code == 1 && stderr.contains("trip-reset") {
        assert!(session.ctl(&["trip-reset"]).status.success());
        assert!(wait_for(Duration::from_secs(10), || {
            session.status()["tripped"].is_null()
        }));
        (code, stdout, stderr) = session.run("locked-wheel", &[]);
    }
    assert!(
        matches!(code, 0 | 3),
        "the run ran: {code}\n{stdout}\n{stderr}"
    );
    let recording = Recording::read(session.run_dir(1, "locked-wheel").join("recording.mcap"))
        .or_else(|_| Recording::read(session.run_dir(2, "locked-wheel").join("recording.mcap")))
        .expect("recording");
    assert_eq!(
        recording.sensor.first().map(|f| f.tick),
        Some(0),
        "the run's ticks from 0"
    );
    assert!(
        recording
            .sensor
            .iter()
            .all(|f| !rig_msgs::is_idle_tick(f.tick))
            && recording
                .safety
                .iter()
                .all(|s| !rig_msgs::is_idle_tick(s.tick)),
        "no idle tick recorded"
    );
    assert!(session.down().success());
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
fn in_a_realtime_session_an_emulator_stopped_between_runs_trips_the_armed_watchdog_and_runs_wait_for_trip_reset()
 {
    let mut session = Session::up("sessidlehang", REALTIME);
    let emulator = session.pid_of("emulator");
    let pid = nix::unistd::Pid::from_raw(i32::try_from(emulator).expect("pid"));
    // Between runs: the emulator stops answering the idle frames.
    nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGSTOP).expect("stop");
    std::thread::sleep(Duration::from_millis(500));
    nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGCONT).expect("cont");
    let tripped = wait_for(Duration::from_secs(10), || {
        session.status()["tripped"]
            .as_str()
            .is_some_and(|t| t.contains("stale_actuator_command"))
    });
    assert!(tripped, "the armed watchdog tripped: {}", session.status());
    let (code, _, stderr) = session.run("locked-wheel", &[]);
    assert_eq!(code, 1, "refused while tripped: {stderr}");
    assert!(stderr.contains("trip-reset"), "{stderr}");
    assert!(session.ctl(&["trip-reset"]).status.success());
    assert!(
        wait_for(Duration::from_secs(10), || session.status()["tripped"]
            .is_null()),
        "cleared once the emulator answers again: {}",
        session.status()
    );
    assert_eq!(session.pid_of("emulator"), emulator, "the same emulator");
    assert!(session.down().success());
}

/// Every DONE beat of the tick owner on `ipc`, as (run, deadline misses),
/// collected from the heartbeat topic until `stop`: what the owner itself
/// said at each run's end, read apart from the supervisor.
fn collect_owner_done_beats(
    ipc: rig_node::ipc::IpcSettings,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<Vec<(u16, u64)>> {
    use rig_msgs::{Heartbeat, process_state, role, topics::HEARTBEAT};
    std::thread::spawn(move || {
        let node = ipc.node("done_beats").expect("node");
        let beats =
            rig_node::ipc::Receiver::<Heartbeat>::open(&node, HEARTBEAT, 1024).expect("beats");
        let mut done = Vec::new();
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            let _ = beats.wait(Duration::from_millis(1));
            while let Some(b) = beats.try_receive().expect("receive") {
                if b.role == role::PLANT && b.state == process_state::DONE && b.run != 0 {
                    done.push((b.run, b.deadline_misses));
                }
            }
        }
        done
    })
}

/// The run directory a `rig ctl run` wrote ("run N into DIR").
fn run_dir_of(stdout: &str, stderr: &str) -> Option<(u16, std::path::PathBuf)> {
    stdout.lines().chain(stderr.lines()).find_map(|line| {
        let rest = line.trim().strip_prefix("run ")?;
        let (id, dir) = rest.split_once(" into ")?;
        Some((id.parse().ok()?, dir.trim().into()))
    })
}

#[test]
fn each_run_of_a_realtime_session_counts_its_own_deadline_misses_and_latency_samples_alone() {
    let mut session = Session::up("sesscount", REALTIME);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let collector = collect_owner_done_beats(session.ipc.clone(), stop.clone());
    // Three runs that ran. A slow machine may trip the armed watchdog (a
    // late emulator, in a run or while idle): a run it ends still counts;
    // the next is refused until a reset, which holds only once every check
    // passes again.
    let mut runs = Vec::new();
    for _ in 0..20 {
        if runs.len() == 3 {
            break;
        }
        if !session.status()["tripped"].is_null() {
            assert!(session.ctl(&["trip-reset"]).status.success());
            wait_for(Duration::from_secs(10), || {
                session.status()["tripped"].is_null()
            });
            continue;
        }
        let (code, stdout, stderr) = session.run("abs-stop", &[]);
        if code == 1 && stderr.contains("trip-reset") {
            continue;
        }
        assert!(
            matches!(code, 0 | 3),
            "the run ran: {code}\n{stdout}\n{stderr}"
        );
        runs.push(run_dir_of(&stdout, &stderr).expect("the run's directory"));
    }
    assert_eq!(runs.len(), 3, "three runs ran");
    assert!(session.down().success());
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let done_beats = collector.join().expect("collector");

    let mut misses = Vec::new();
    for (id, dir) in &runs {
        let summary = summary_json(dir);
        let counted = summary["deadline_misses"]
            .as_u64()
            .expect("deadline_misses");
        // What the owner said at the run's end, on the heartbeat topic.
        let said: Vec<u64> = done_beats
            .iter()
            .filter(|(run, _)| run == id)
            .map(|&(_, m)| m)
            .collect();
        assert!(!said.is_empty(), "run {id}'s DONE beat was seen");
        assert!(
            said.contains(&counted),
            "run {id}: the summary's {counted} misses are what the owner said at its end, {said:?}"
        );
        // The run's own recording: its ticks bound every count of it, and
        // the owner's beats the logger recorded count from the run's
        // first tick; the summary's is at least the newest recorded one's.
        let recording = Recording::read(dir.join("recording.mcap")).expect("recording");
        let last_tick = recording.sensor.last().expect("frames").tick;
        let owner_beats: Vec<_> = recording
            .heartbeat
            .iter()
            .filter(|b| b.role == rig_msgs::role::PLANT)
            .collect();
        let newest = owner_beats.last().expect("the owner's beats recorded");
        assert!(
            owner_beats.iter().all(|b| b.deadline_misses <= b.tick + 1),
            "run {id}'s beats count its own ticks alone"
        );
        assert!(
            (newest.deadline_misses..=last_tick + 1).contains(&counted),
            "run {id}: {counted} misses between the newest recorded beat's {} and its {} ticks",
            newest.deadline_misses,
            last_tick + 1
        );
        let latency = &summary["command_latency"];
        let timed = latency["samples"].as_u64().unwrap_or(0)
            + latency["never_arrived"].as_u64().unwrap_or(0);
        assert!(
            timed <= last_tick + 1,
            "run {id}: {timed} commands timed in {} ticks",
            last_tick + 1
        );
        misses.push(counted);
    }
    println!("MEASURED deadline misses per run: {misses:?}");
}

/// The owner's newest frame on `frames` once those queued are drained.
fn newest_frame(frames: &rig_node::ipc::Receiver<rig_msgs::SensorFrame>) -> rig_msgs::SensorFrame {
    while let Ok(Some(_)) = frames.try_receive() {}
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    let mut newest = None;
    while newest.is_none() {
        assert!(std::time::Instant::now() < deadline, "no frame in 10 s");
        let _ = frames.wait(Duration::from_millis(20));
        while let Ok(Some(f)) = frames.try_receive() {
            newest = Some(f);
        }
    }
    newest.expect("a frame")
}

/// Until the tick owner's beats say run tick `tick` or later.
fn await_run_tick(session: &Session, tick: u64) {
    let reached = wait_for(Duration::from_secs(60), || {
        session.status()["processes"].as_array().is_some_and(|ps| {
            ps.iter().any(|p| {
                p["name"] == "plant"
                    && p["tick"]
                        .as_u64()
                        .is_some_and(|t| t >= tick && !rig_msgs::is_idle_tick(t))
            })
        })
    });
    assert!(reached, "the run reached tick {tick}: {}", session.status());
}

#[test]
fn a_stopped_run_of_a_realtime_session_idles_in_the_stops_safe_state_and_the_next_run_starts_out_of_it()
 {
    use rig_msgs::{SensorFrame, safe_state_cause, status, topics::SENSOR};
    let mut session = Session::up("sessrtstop", REALTIME);
    let node = session.ipc.node("stop_observer").expect("node");
    let frames = rig_node::ipc::Receiver::<SensorFrame>::open(&node, SENSOR, 64).expect("sensor");
    let reset = |session: &Session| {
        if !session.status()["tripped"].is_null() {
            assert!(session.ctl(&["trip-reset"]).status.success());
            wait_for(Duration::from_secs(10), || {
                session.status()["tripped"].is_null()
            });
        }
    };
    // A run stopped before anything tripped. (A slow machine may trip the
    // armed watchdog, a late emulator: that run's safe state is the
    // trip's, and the next try follows a reset.)
    let mut stopped = None;
    for _ in 0..5 {
        reset(&session);
        let run = run_in_background(&session, "abs-stop");
        await_run_tick(&session, 500);
        assert!(session.ctl(&["stop"]).status.success());
        let out = run.join().expect("run");
        let (stdout, stderr) = (
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr),
        );
        let (_, dir) = run_dir_of(&stdout, &stderr).expect("the run's directory");
        let summary = summary_json(&dir);
        if summary["safety_trip"].is_null() {
            stopped = Some(summary);
            break;
        }
    }
    let summary = stopped.expect("a run stopped with nothing tripped in five tries");
    assert_eq!(summary["stopped_by"]["by"], "operator", "{summary}");
    assert_eq!(summary["safe_state"]["cause"], "stopped", "{summary}");
    assert!(summary["safe_stop"].is_null(), "{summary}");
    assert_eq!(summary["test_outcome"], "incomplete", "{summary}");
    // The set idles in that safe state (the drive held, the brake
    // released), for the stop; unless the watchdog has tripped since, whose
    // safe state it then is.
    let idle = newest_frame(&frames);
    assert!(rig_msgs::is_idle_tick(idle.tick), "{idle:?}");
    assert_ne!(idle.status & status::SAFE_STATE, 0, "{idle:?}");
    let tripped = !session.status()["tripped"].is_null();
    assert!(
        idle.safe_state_cause == safe_state_cause::STOPPED
            || (tripped && idle.safe_state_cause == safe_state_cause::WATCHDOG_TRIP),
        "{idle:?}"
    );
    // The next run starts out of it, as runs start.
    reset(&session);
    let (mut code, mut stdout, mut stderr) = session.run("locked-wheel", &[]);
    if code == 1 && stderr.contains("trip-reset") {
        reset(&session);
        (code, stdout, stderr) = session.run("locked-wheel", &[]);
    }
    assert!(
        matches!(code, 0 | 3),
        "the run ran: {code}\n{stdout}\n{stderr}"
    );
    let (_, dir) = run_dir_of(&stdout, &stderr).expect("the run's directory");
    let next = summary_json(&dir);
    let recording = Recording::read(dir.join("recording.mcap")).expect("recording");
    let first = recording.sensor.first().expect("frames");
    assert_eq!(first.tick, 0, "the run's ticks from 0");
    assert_eq!(first.status & status::SAFE_STATE, 0, "{first:?}");
    if code == 0 {
        assert!(next["safe_state"].is_null(), "{next}");
    } else {
        // A slow machine's trip or fail-safe, in the run: its safe state,
        // not the stop's.
        assert!(
            !next["safety_trip"].is_null() || !next["safe_stop"].is_null(),
            "{next}"
        );
        assert_ne!(next["safe_state"]["cause"], "stopped", "{next}");
    }
    drop(frames);
    drop(node);
    assert!(session.down().success());
}
