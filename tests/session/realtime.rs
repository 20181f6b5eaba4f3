//! The realtime sessions: idle ticks between runs, a stop's safe state, a
//! watchdog armed between runs, and each run's own counts.

use super::*;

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
