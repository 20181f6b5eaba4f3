//! The zenoh gateway (issue 17, items 3-5): the rig and `rig-gateway` run
//! in one network namespace, a remote subscriber (`python -m
//! rigstack.remote`, on `eclipse-zenoh`) in another, joined by a veth pair
//! the test makes; the subscriber receives every sensor frame of a 10 s
//! realtime run, in order; the run's own figures are those of a run without
//! the gateway; a killed gateway is restarted and the rig goes on
//! unaffected.
//!
//! Loss allowed: none. Between the namespaces is a veth pair (no loss, no
//! congestion) carrying one TCP session; the gateway keeps four seconds of
//! each topic (`rig_gateway::topics::GATEWAY_BUFFER`) between its 1 ms
//! polls (and while its zenoh session opens, after it is ready), and the
//! subscriber queues samples in memory as they arrive. A
//! gateway that lost samples counts them, and the test then fails naming
//! the count.

#[path = "../common/mod.rs"]
mod common;
mod harness;

use std::net::TcpListener;
use std::process::{Command, Stdio};

use common::isolation;
use common::live::Done;
use harness::*;

#[test]
fn a_subscriber_in_another_network_namespace_receives_every_sensor_frame_of_a_10_s_realtime_run_in_order()
 {
    let _turn = turn();
    let dir = tempfile::tempdir().expect("tempdir");
    let ns = Namespaces::new();
    let scenario = ten_second_scenario(dir.path());
    let zenoh = gateway_zenoh_config(dir.path());
    let remote = Remote::start(&ns, dir.path(), &[]);
    let run = start(&ns, GATEWAY_SET, &scenario, &zenoh);
    // While the run goes on: the schema, asked from the remote namespace.
    run.wait_for_tick(2000);
    let mut query = Namespaces::command(&ns.remote, &rig_testkit::python_with_rigstack());
    let schema = python_env(&mut query)
        .args([
            "-m",
            "rigstack.remote",
            "sensor",
            "--schema",
            "--rig-id",
            RIG_ID,
        ])
        .args(["--connect", &format!("tcp/{RIG_ADDR}:{ZENOH_PORT}")])
        .output()
        .expect("the schema query runs");
    let done = run.finish();
    let report = remote.report();
    let context = format!("remote: {report}; run: {}", done.context());
    done.assert_undisturbed();
    assert_eq!(report["first_tick"], 0, "from the first frame: {context}");
    assert_eq!(report["last_tick"], LAST_TICK, "to the last: {context}");
    assert_eq!(report["missing"], 0, "{context}");
    assert_eq!(report["out_of_order"], 0, "{context}");
    assert_eq!(report["in_order"], true, "{context}");
    assert_eq!(report["run_complete"], true, "{context}");
    assert_eq!(report["messages"], LAST_TICK + 1, "{context}");
    assert_eq!(done.gateway_lost(), 0, "{context}");
    assert!(done.deaths_of("gateway").is_empty(), "{context}");

    assert!(
        schema.status.success(),
        "the schema query: {}",
        String::from_utf8_lossy(&schema.stderr)
    );
    let schema: serde_json::Value =
        serde_json::from_slice(&schema.stdout).expect("the schema is JSON");
    assert_eq!(
        schema["key"],
        format!("rigstack/{RIG_ID}/sensor"),
        "{schema}"
    );
    assert_eq!(schema["type_name"], "rigstack::SensorFrame/1", "{schema}");
    assert_eq!(
        schema["schema_name"], "rigstack/msg/SensorFrame",
        "{schema}"
    );
    assert_eq!(schema["schema_encoding"], "ros2msg", "{schema}");
    assert_eq!(schema["message_encoding"], "cdr", "{schema}");
    assert!(
        schema["schema"]
            .as_str()
            .is_some_and(|s| s.starts_with("uint64 tick\nfloat64 time_s\n")),
        "{schema}"
    );
}

/// What a realtime run of the 1 kHz set counts against itself: the tick
/// owner's deadline misses and the samples its recording misses, over
/// every topic.
fn misses_and_losses(done: &Done) -> u64 {
    let lost: u64 = done.summary["lost_samples"]
        .as_object()
        .expect("lost_samples")
        .values()
        .filter_map(serde_json::Value::as_u64)
        .sum();
    done.summary["deadline_misses"]
        .as_u64()
        .expect("deadline_misses")
        + lost
}

/// Deadline misses are the VM's as much as the set's (a late wake-up of a
/// few tens of ms costs as many ticks; runs of the same set here: 10 to 36
/// in 10 s), so the run with the gateway is held to the spread of two runs
/// without it, plus 1 % of its ticks. What the gateway could do to the set
/// costs far more: a reader that held up a publisher stops the tick chain
/// (thousands of misses in 10 s, a watchdog trip), and the offline set's
/// unprioritised processes under a build miss half their ticks.
const ALLOWED_EXTRA_PER_TICK: f64 = 0.01;

#[test]
fn the_runs_own_1_khz_figures_are_those_of_the_same_run_without_the_gateway() {
    let _turn = turn();
    let dir = tempfile::tempdir().expect("tempdir");
    let ns = Namespaces::new();
    let scenario = ten_second_scenario(dir.path());
    let zenoh = gateway_zenoh_config(dir.path());
    // A run without the gateway that is disturbed (a trip, a lost sensor
    // frame, a death) is the machine's doing: nothing of the gateway runs
    // then. It gives no reference to compare with. The run with the
    // gateway is disturbed the same way by the same machine, so a single
    // disturbed run with it proves nothing either. (CI once saw most runs,
    // with the gateway or without, lose their controller at tick 6: the
    // cost of connecting its ports at the first tick, now paid before it;
    // `rig_node::ipc::Connect`.) The three runs
    // are made again, up to ATTEMPTS times, each refused attempt printed:
    // what the gateway does to the set disturbs every attempt and fails.
    const ATTEMPTS: usize = 4;
    let reference =
        |d: &Done| d.undisturbed() && d.summary["deaths"].as_array().is_some_and(Vec::is_empty);
    let mut attempt = 1;
    let (before, with, report, after) = loop {
        let before = start(&ns, RIG_SET, &scenario, &zenoh).finish();
        let remote = Remote::start(&ns, dir.path(), &[]);
        let with = start(&ns, GATEWAY_SET, &scenario, &zenoh).finish();
        let report = remote.report();
        let after = start(&ns, RIG_SET, &scenario, &zenoh).finish();
        if [&before, &with, &after].into_iter().all(reference) || attempt == ATTEMPTS {
            break (before, with, report, after);
        }
        eprintln!(
            "attempt {attempt} of {ATTEMPTS}: a run was disturbed; \
             before: {}; with: {}; after: {}",
            before.context(),
            with.context(),
            after.context()
        );
        attempt += 1;
    };
    let context = format!(
        "before: {}; with: {}; after: {}; remote: {report}",
        before.context(),
        with.context(),
        after.context()
    );
    for done in [&before, &with, &after] {
        done.assert_undisturbed();
    }
    let figures = |d: &Done| {
        format!(
            "lost {} misses {} deaths {}",
            d.summary["lost_samples"], d.summary["deadline_misses"], d.summary["deaths"]
        )
    };
    eprintln!(
        "without the gateway: {}, then {}; with it: {}",
        figures(&before),
        figures(&after),
        figures(&with)
    );
    // The sensor frames: every one recorded, with the gateway as without.
    for done in [&with, &after] {
        assert_eq!(
            done.summary["lost_samples"]["rigstack/sensor"],
            before.summary["lost_samples"]["rigstack/sensor"],
            "{context}"
        );
    }
    let (a, b) = (misses_and_losses(&before), misses_and_losses(&after));
    let ticks = LAST_TICK as f64;
    let bound = a.max(b) + a.abs_diff(b) + (ALLOWED_EXTRA_PER_TICK * ticks) as u64;
    assert!(
        misses_and_losses(&with) <= bound,
        "with the gateway {} misses and losses, without {a} and {b}: {context}",
        misses_and_losses(&with)
    );
    // No process of the set died with the gateway running.
    assert_eq!(
        with.summary["deaths"], before.summary["deaths"],
        "{context}"
    );
    assert_eq!(
        report["missing"], 0,
        "the gateway served the run: {context}"
    );
    assert_eq!(report["run_complete"], true, "{context}");
}

#[test]
fn a_killed_gateway_is_restarted_and_the_rig_is_not_affected() {
    let _turn = turn();
    let dir = tempfile::tempdir().expect("tempdir");
    let ns = Namespaces::new();
    let scenario = ten_second_scenario(dir.path());
    let zenoh = gateway_zenoh_config(dir.path());
    let remote = Remote::start(&ns, dir.path(), &[]);
    let run = start(&ns, GATEWAY_SET, &scenario, &zenoh);
    run.wait_for_tick(3000);
    let pid = run.pid_of("gateway").expect("the gateway runs");
    let status = Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success(), "kill -KILL {pid}");
    let restarted = run.wait_for_new_pid("gateway", pid);
    let done = run.finish();
    let report = remote.report();
    let context = format!("remote: {report}; run: {}", done.context());
    assert!(restarted.is_some(), "the gateway came back: {context}");
    let deaths = done.deaths_of("gateway");
    assert_eq!(deaths.len(), 1, "{context}");
    assert!(
        deaths[0]["action"]
            .as_str()
            .is_some_and(|a| a.starts_with("restart")),
        "{context}"
    );
    assert_eq!(
        done.summary["processes"]["gateway"]["restarts"], 1,
        "{context}"
    );
    done.assert_undisturbed();
    // The restarted gateway reconnected to the subscriber and served the
    // rest of the run, to its last frame; only the frames while it was
    // down are missing.
    assert_eq!(report["run_complete"], true, "{context}");
    assert_eq!(report["last_tick"], LAST_TICK, "{context}");
    assert!(report["missing"].as_u64() > Some(0), "{context}");
}

#[test]
fn a_gateway_whose_zenoh_port_is_taken_exits_once_and_is_not_restarted_and_the_run_goes_on() {
    let _turn = turn();
    let taken = TcpListener::bind("127.0.0.1:0").expect("a port");
    let port = taken.local_addr().expect("address").port();
    let dir = tempfile::tempdir().expect("tempdir");
    let zenoh = dir.path().join("zenoh-taken.json5");
    std::fs::write(
        &zenoh,
        format!(
            r#"{{ mode: "peer", listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},
                 scouting: {{ multicast: {{ enabled: false }} }} }}"#
        ),
    )
    .expect("write zenoh's config");
    let ipc = isolation("gwport");
    let out = tempfile::tempdir().expect("tempdir");
    let zenoh_set = format!("gateway.zenoh_config={}", zenoh.display());
    let output = common::finish(common::rig_test(
        "abs-stop",
        out.path(),
        &ipc,
        &[
            "--processes",
            "config/sets/offline-gateway.toml",
            "--set",
            &zenoh_set,
        ],
    ));
    drop(taken);
    let summary = common::summary_json(out.path());
    let log = std::fs::read_to_string(out.path().join("logs/gateway.log")).unwrap_or_default();
    rig_testkit::remove_isolation(&ipc);
    let context = format!(
        "exit {:?}; stderr: {}; deaths {}; gateway log: {log}",
        output.status.code(),
        String::from_utf8_lossy(&output.stderr),
        summary["deaths"]
    );
    assert_eq!(output.status.code(), Some(0), "{context}");
    let deaths: Vec<&serde_json::Value> = summary["deaths"]
        .as_array()
        .expect("deaths")
        .iter()
        .filter(|d| d["process"] == "gateway")
        .collect();
    assert_eq!(deaths.len(), 1, "one death, no restart loop: {context}");
    assert!(
        deaths[0]["status"]
            .as_str()
            .is_some_and(|s| s.contains('7')),
        "exit 7: {context}"
    );
    assert_eq!(
        deaths[0]["action"], "not restarted: its listening address is in use",
        "{context}"
    );
    assert!(log.contains("zenoh cannot listen"), "{context}");
    for (topic, lost) in summary["lost_samples"].as_object().expect("lost_samples") {
        assert_eq!(lost, 0, "the recording lost {topic}: {context}");
    }
    assert!(
        summary["stopping_distance_m"].as_f64().is_some(),
        "{context}"
    );
}

#[test]
fn a_hung_gateway_is_killed_and_restarted_and_the_rig_is_not_affected() {
    let _turn = turn();
    let dir = tempfile::tempdir().expect("tempdir");
    let ns = Namespaces::new();
    let scenario = ten_second_scenario(dir.path());
    let zenoh = gateway_zenoh_config(dir.path());
    // The shipped hang limit (the viewer role's, 2 s): a tighter one in
    // the test made the restarted gateway, on a loaded machine, late
    // enough for a second kill.
    let remote = Remote::start(&ns, dir.path(), &[]);
    let run = start(&ns, GATEWAY_SET, &scenario, &zenoh);
    run.wait_for_tick(3000);
    let pid = run.pid_of("gateway").expect("the gateway runs");
    let stop = Command::new("kill")
        .args(["-STOP", &pid.to_string()])
        .status()
        .expect("kill runs");
    assert!(stop.success(), "kill -STOP {pid}");
    let restarted = run.wait_for_new_pid("gateway", pid);
    // Killed already if it was found hung; else let it go.
    let _ = Command::new("kill")
        .args(["-CONT", &pid.to_string()])
        .status();
    let done = run.finish();
    let report = remote.report();
    let context = format!("remote: {report}; run: {}", done.context());
    assert!(restarted.is_some(), "the gateway came back: {context}");
    let deaths = done.deaths_of("gateway");
    assert_eq!(deaths.len(), 1, "{context}");
    assert_eq!(deaths[0]["detected_by"], "heartbeat", "{context}");
    assert!(
        deaths[0]["action"]
            .as_str()
            .is_some_and(|a| a.starts_with("restart")),
        "{context}"
    );
    done.assert_undisturbed();
    assert_eq!(report["run_complete"], true, "{context}");
    assert_eq!(report["last_tick"], LAST_TICK, "{context}");
}

#[test]
fn a_sensor_decimation_of_10_sends_every_tenth_tick_and_the_last_frame_of_a_lockstep_run() {
    let _turn = turn();
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    // On loopback, no namespaces: the remote listens, the gateway connects.
    let zenoh = dir.path().join("zenoh-loopback.json5");
    std::fs::write(
        &zenoh,
        format!(
            r#"{{ mode: "peer", listen: {{ endpoints: ["tcp/127.0.0.1:0"] }},
                 connect: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},
                 scouting: {{ multicast: {{ enabled: false }} }} }}"#
        ),
    )
    .expect("write zenoh's config");
    let ready = dir.path().join("remote.ready");
    let times = dir.path().join("remote-times.txt");
    let mut command = Command::new(rig_testkit::python_with_rigstack());
    let remote = python_env(&mut command)
        .args(["-m", "rigstack.remote", "sensor", "--rig-id", RIG_ID])
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(["--until-run-complete", "--report", "--timeout-s", "120"])
        .arg("--times")
        .arg(&times)
        .arg("--ready-file")
        .arg(&ready)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the remote subscriber starts");
    let mut remote = Remote {
        child: remote,
        ready,
    };
    remote.wait_ready();
    let ipc = isolation("gwdec");
    let out = tempfile::tempdir().expect("tempdir");
    let zenoh_set = format!("gateway.zenoh_config={}", zenoh.display());
    let rig_id = format!("gateway.rig_id={RIG_ID}");
    let output = common::finish(common::rig_test(
        "abs-stop",
        out.path(),
        &ipc,
        &[
            "--processes",
            "config/sets/offline-gateway.toml",
            "--set",
            &zenoh_set,
            "--set",
            &rig_id,
            "--set",
            "gateway.decimation.sensor=10",
        ],
    ));
    rig_testkit::remove_isolation(&ipc);
    let report = remote.report();
    let summary = common::summary_json(out.path());
    let context = format!(
        "exit {:?}; stderr: {}; remote: {report}",
        output.status.code(),
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(output.status.code(), Some(0), "{context}");
    assert_eq!(report["run_complete"], true, "{context}");
    let ticks: Vec<u64> = std::fs::read_to_string(&times)
        .expect("the remote's times")
        .lines()
        .filter_map(|l| l.split_whitespace().next()?.parse().ok())
        .collect();
    let last = *ticks.last().expect("frames came");
    // Lockstep: the set waits for no one, the gateway loses nothing, so
    // the grid is exact: 0, 10, 20, ... and the run-complete frame.
    let mut expected: Vec<u64> = (0..=last).step_by(10).collect();
    if !last.is_multiple_of(10) {
        expected.push(last);
    }
    assert_eq!(ticks, expected, "{context}");
    assert!(last > 1000, "a whole ABS stop: {context}");
    assert!(
        summary["stopping_distance_m"].as_f64().is_some(),
        "{context}"
    );
}
