//! The live view (issue 15, items 3 and 4): `rig test --processes
//! config/sets/offline-live.toml` serves the run to a real Foxglove
//! WebSocket client; a viewer stopped for a second costs the run nothing
//! (lockstep: bit-identical; realtime: only the viewer loses samples); a
//! killed or hung viewer is restarted and the run goes on.
//!
//! The client is `tools/foxglove-ws-check` (Node.js: `@foxglove/ws-protocol`
//! over `ws`, CDR decoded from the advertised ros2msg schema with
//! `@lichtblick/rosmsg2-serialization`), installed into `target/npm` by
//! `rig_testkit::node_tool`.

mod common;

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Mutex, MutexGuard, PoisonError};

use common::live::{Done, Run};
use common::{isolation, rig_command};

const LIVE_SET: &str = "config/sets/offline-live.toml";
/// The realtime runs use the rig PC's set, which has the viewer too: its
/// SCHED_FIFO priorities keep the set on time while the machine builds
/// (as tests/faults/hangs.rs does), so a run trips only for its fault. The
/// viewer asks for no priority there either.
const RIG_SET: &str = "config/sets/rig.toml";

/// Realtime runs take turns: two sets on two CPUs make each other late.
static REALTIME: Mutex<()> = Mutex::new(());

fn realtime_turn() -> MutexGuard<'static, ()> {
    REALTIME.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A port nothing listens on now (the viewer binds it a moment later).
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

fn start(scenario: &str, extra: &[&str]) -> Run {
    let ipc = isolation("vw");
    let socket = Run::socket_of(&ipc);
    let out = tempfile::tempdir().expect("tempdir");
    let child = rig_command()
        .args([
            "test",
            &format!("config/scenarios/{scenario}.toml"),
            "--out",
        ])
        .arg(out.path())
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .arg("--ctl-socket")
        .arg(&socket)
        .args(extra)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig starts");
    Run {
        child,
        ipc,
        socket,
        out,
    }
}

impl Done {
    fn context(&self) -> String {
        let s = &self.summary;
        format!(
            "exit {:?}; stderr: {}; summary: trip {} safe_stop {} lost {} misses {} deaths {} \
             distance {} ticks {}",
            self.output.status.code(),
            String::from_utf8_lossy(&self.output.stderr),
            s["safety_trip"],
            s["safe_stop"],
            s["lost_samples"],
            s["deadline_misses"],
            s["deaths"],
            s["stopping_distance_m"],
            s["ticks"],
        )
    }

    fn viewer_log(&self) -> String {
        std::fs::read_to_string(self.out.path().join("logs/viewer.log")).unwrap_or_default()
    }

    /// The viewer's own count of lost samples, from its closing warning
    /// (none: it lost nothing).
    fn viewer_lost(&self) -> u64 {
        let log = strip_ansi(&self.viewer_log());
        log.lines()
            .filter(|l| l.contains("the viewer lost samples"))
            .filter_map(|l| l.split("lost=").nth(1))
            .filter_map(|rest| rest.split_whitespace().next())
            .filter_map(|n| n.parse::<u64>().ok())
            .sum()
    }

    fn deaths_of(&self, process: &str) -> Vec<serde_json::Value> {
        self.summary["deaths"]
            .as_array()
            .map(|d| {
                d.iter()
                    .filter(|x| x["process"] == process)
                    .cloned()
                    .collect()
            })
            .unwrap_or_default()
    }

    /// The run went as an undisturbed one does: exit 0, no trip, no safe
    /// stop, a stopping distance, nothing missing from the recording.
    fn assert_unaffected(&self) {
        self.assert_undisturbed();
        for (topic, lost) in self.summary["lost_samples"]
            .as_object()
            .expect("lost_samples")
        {
            assert_eq!(lost, 0, "the recording lost {topic}: {}", self.context());
        }
    }

    /// Realtime: as [`Self::assert_unaffected`], but of the recording only
    /// the sensor frames must be complete (the logger, a reader like the
    /// viewer, kept up with them). The other topics' gaps are ticks their
    /// publishers missed (deadline misses), which a loaded machine causes
    /// with or without a viewer.
    fn assert_unaffected_realtime(&self) {
        self.assert_undisturbed();
        assert_eq!(
            self.summary["lost_samples"]["rigstack/sensor"],
            0,
            "the recording lost sensor frames: {}",
            self.context()
        );
    }

    fn assert_undisturbed(&self) {
        let context = self.context();
        assert_eq!(self.output.status.code(), Some(0), "{context}");
        assert!(self.summary["safety_trip"].is_null(), "no trip: {context}");
        assert!(self.summary["safe_stop"].is_null(), "{context}");
        assert!(
            self.summary["stopping_distance_m"].as_f64().is_some(),
            "{context}"
        );
    }
}

fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn signal(pid: u32, name: &str) {
    let status = Command::new("kill")
        .args([&format!("-{name}"), &pid.to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success(), "kill -{name} {pid}");
}

/// The Foxglove client's report (tools/foxglove-ws-check/check.js in
/// `dir`, installed by `rig_testkit::node_tool` before the run starts: its
/// first `npm ci` can take longer than a realtime run).
fn foxglove_client(dir: &Path, url: &str, topics: &[&str], min_messages: u32) -> serde_json::Value {
    let output = Command::new("node")
        .arg(dir.join("check.js"))
        .args(["--url", url, "--topics", &topics.join(",")])
        .args(["--min-messages", &min_messages.to_string()])
        .args(["--timeout-s", "120"])
        .stdin(Stdio::null())
        .output()
        .expect("node runs");
    assert!(
        output.status.success(),
        "the client failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap_or_else(|e| {
        panic!(
            "the client's report: {e}: {}",
            String::from_utf8_lossy(&output.stdout)
        )
    })
}

fn live(port: u16) -> Vec<String> {
    vec![
        "--processes".to_owned(),
        LIVE_SET.to_owned(),
        "--set".to_owned(),
        format!("viewer.listen=127.0.0.1:{port}"),
    ]
}

/// A realtime run on the rig set with the viewer on `port`.
fn live_realtime(port: u16) -> Vec<String> {
    vec![
        "--processes".to_owned(),
        RIG_SET.to_owned(),
        "--set".to_owned(),
        format!("viewer.listen=127.0.0.1:{port}"),
        "--clock".to_owned(),
        "realtime".to_owned(),
    ]
}

fn args(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

#[test]
fn a_foxglove_client_receives_decoded_sensor_frames_and_status_with_increasing_ticks_during_a_run()
{
    let _turn = realtime_turn();
    let client = rig_testkit::node_tool("foxglove-ws-check");
    let port = free_port();
    let extra = live_realtime(port);
    let run = start("abs-stop", &args(&extra));
    let report = foxglove_client(
        &client,
        &format!("ws://127.0.0.1:{port}"),
        &["rigstack/sensor", "rigstack/viewer/status"],
        20,
    );
    let done = run.finish();
    let context = format!("client: {report}; run: {}", done.context());
    assert_eq!(report["connected"], true, "{context}");
    // The foxglove crate's name for the `foxglove.websocket.v1` protocol,
    // which @foxglove/ws-protocol's client speaks.
    assert_eq!(report["subprotocol"], "foxglove.sdk.v1", "{context}");
    assert_eq!(report["server_name"], "rigstack", "{context}");
    assert_eq!(report["end"], "enough", "{context}");
    let advertised: Vec<&str> = report["advertised"]
        .as_array()
        .expect("advertised")
        .iter()
        .filter_map(|t| t.as_str())
        .collect();
    for topic in rig_msgs::topics::TOPICS.iter().map(|t| t.name) {
        assert!(advertised.contains(&topic), "{topic} advertised: {context}");
    }
    let sensor = &report["topics"]["rigstack/sensor"];
    assert_eq!(
        sensor["schema_name"], "rigstack/msg/SensorFrame",
        "{context}"
    );
    assert_eq!(sensor["schema_encoding"], "ros2msg", "{context}");
    assert_eq!(sensor["message_encoding"], "cdr", "{context}");
    for topic in ["rigstack/sensor", "rigstack/viewer/status"] {
        let t = &report["topics"][topic];
        assert_eq!(t["decode_errors"], 0, "{topic}: {context}");
        assert!(t["messages"].as_u64() >= Some(20), "{topic}: {context}");
        assert_eq!(t["ticks_increasing"], true, "{topic}: {context}");
        let (first, last) = (t["first_tick"].as_u64(), t["last_tick"].as_u64());
        let (Some(first), Some(last)) = (first, last) else {
            panic!("{topic} has ticks: {context}");
        };
        // Thinned to 100 Hz of the 1 kHz run: at most one message in each
        // 10-tick cell of the grid.
        let messages = t["messages"].as_u64().unwrap_or(0);
        assert!(
            messages <= last / 10 - first / 10 + 1,
            "{topic}: {messages} messages between ticks {first} and {last}: {context}"
        );
        // The run's real date (after 2020), not 1970.
        assert!(
            t["first_timestamp_ns"].as_f64() > Some(1.577e18),
            "{topic}: {context}"
        );
    }
    let frame = &sensor["first"];
    assert!(frame["drum_speed_m_per_s"].as_f64().is_some(), "{context}");
    let status = &report["topics"]["rigstack/viewer/status"]["first"];
    assert_eq!(status["trip_reason_name"], "none", "{context}");
    assert!(
        [1, 2, 3].contains(&status["run_state"].as_u64().unwrap_or(0)),
        "the run state: {context}"
    );
    done.assert_unaffected_realtime();
}

/// Stops the viewer once the run is at `tick` and lets it go a second of
/// run ticks later: counted in ticks, not wall time, so that however slow
/// the machine the set runs on past the viewer's buffers
/// (`rig_viewer::topics::VIEWER_BUFFER`, 256 ticks) while it is stopped.
fn stop_viewer_for_a_second(run: &Run, tick: u64) {
    const SECOND_TICKS: u64 = 1000;
    run.wait_for_tick(tick);
    let pid = run.pid_of("viewer").expect("the viewer runs");
    signal(pid, "STOP");
    let stopped_at = run.status().map_or(tick, |s| s.tick);
    run.wait_for_tick(stopped_at + SECOND_TICKS);
    signal(pid, "CONT");
}

#[test]
fn a_viewer_stopped_for_a_second_costs_a_lockstep_run_nothing_and_its_result_is_bit_identical() {
    let baseline = start("abs-stop", &[]).finish();
    let port = free_port();
    // Stopped for a second of run ticks, which a loaded machine may take
    // longer than the viewer's 5 s lockstep hang limit to make: the limit
    // is out of the way, since a hang is not what this test is about
    // (`a_hung_viewer_is_killed_and_restarted_and_the_run_goes_on_unaffected`).
    let dir = tempfile::tempdir().expect("tempdir");
    let set = set_with_viewer_hang_limit(dir.path(), LIVE_SET, 600_000);
    let set_arg = set.display().to_string();
    let listen = format!("viewer.listen=127.0.0.1:{port}");
    let run = start("abs-stop", &["--processes", &set_arg, "--set", &listen]);
    stop_viewer_for_a_second(&run, 300);
    let stopped = run.finish();
    let context = format!(
        "baseline: {}; stopped: {}",
        baseline.context(),
        stopped.context()
    );
    stopped.assert_unaffected();
    baseline.assert_unaffected();
    assert_eq!(
        stopped.summary["lost_samples"], baseline.summary["lost_samples"],
        "{context}"
    );
    assert_eq!(
        stopped.summary["deadline_misses"], baseline.summary["deadline_misses"],
        "{context}"
    );
    let distance = |d: &Done| d.summary["stopping_distance_m"].as_f64().map(f64::to_bits);
    assert_eq!(distance(&stopped), distance(&baseline), "{context}");
    assert_eq!(
        stopped.summary["ticks"], baseline.summary["ticks"],
        "{context}"
    );
    assert!(
        stopped.deaths_of("viewer").is_empty(),
        "a second's stop is no hang: {context}"
    );
    // The lockstep set went on without it: the viewer lost its samples.
    assert!(
        stopped.viewer_lost() > 0,
        "the viewer counted its losses: {}; {context}",
        stopped.viewer_log()
    );
}

#[test]
fn a_viewer_stopped_for_a_second_in_realtime_loses_only_its_own_samples() {
    let _turn = realtime_turn();
    let port = free_port();
    let extra = live_realtime(port);
    let run = start("abs-stop", &args(&extra));
    stop_viewer_for_a_second(&run, 700);
    let done = run.finish();
    let context = done.context();
    // The logger (a reader too, 4096 deep) lost no frame, and nothing
    // tripped or stopped; the viewer did lose, and counted it.
    done.assert_unaffected_realtime();
    assert!(done.deaths_of("viewer").is_empty(), "{context}");
    assert!(
        done.viewer_lost() > 0,
        "the viewer counted its losses: {}; {context}",
        done.viewer_log()
    );
    eprintln!(
        "realtime with the viewer stopped 1 s: deadline_misses = {}, recording lost {}, viewer lost {}",
        done.summary["deadline_misses"],
        done.summary["lost_samples"],
        done.viewer_lost()
    );
}

#[test]
fn a_killed_viewer_is_restarted_and_the_run_goes_on_unaffected() {
    let _turn = realtime_turn();
    let port = free_port();
    let extra = live_realtime(port);
    let run = start("abs-stop", &args(&extra));
    run.wait_for_tick(500);
    let pid = run.pid_of("viewer").expect("the viewer runs");
    signal(pid, "KILL");
    let restarted = run.wait_for_new_pid("viewer", pid);
    let done = run.finish();
    let context = done.context();
    assert!(restarted.is_some(), "the viewer came back: {context}");
    let deaths = done.deaths_of("viewer");
    assert_eq!(deaths.len(), 1, "{context}");
    assert!(
        deaths[0]["action"]
            .as_str()
            .is_some_and(|a| a.starts_with("restart")),
        "{context}"
    );
    assert_eq!(
        done.summary["processes"]["viewer"]["restarts"], 1,
        "{context}"
    );
    done.assert_unaffected_realtime();
}

/// `set` with the viewer's hang limit set to `limit_ms`.
fn set_with_viewer_hang_limit(dir: &Path, set: &str, limit_ms: u64) -> PathBuf {
    let text = std::fs::read_to_string(common::workspace_root().join(set)).expect("set");
    let viewer = "role = \"viewer\"\n";
    assert!(text.contains(viewer), "{set} has a viewer");
    let text = text.replacen(
        viewer,
        &format!("{viewer}hang = {{ realtime_ms = {limit_ms}, lockstep_ms = {limit_ms} }}\n"),
        1,
    );
    let path = dir.join("live-short-hang.toml");
    std::fs::write(&path, text).expect("write the set");
    path
}

#[test]
fn a_hung_viewer_is_killed_and_restarted_and_the_run_goes_on_unaffected() {
    let _turn = realtime_turn();
    let dir = tempfile::tempdir().expect("tempdir");
    let set = set_with_viewer_hang_limit(dir.path(), RIG_SET, 300);
    let port = free_port();
    let set_arg = set.display().to_string();
    let listen = format!("viewer.listen=127.0.0.1:{port}");
    let run = start(
        "abs-stop",
        &[
            "--processes",
            &set_arg,
            "--set",
            &listen,
            "--clock",
            "realtime",
        ],
    );
    run.wait_for_tick(500);
    let pid = run.pid_of("viewer").expect("the viewer runs");
    signal(pid, "STOP");
    let restarted = run.wait_for_new_pid("viewer", pid);
    // Killed already if it was found hung; else let it go.
    let _ = Command::new("kill")
        .args(["-CONT", &pid.to_string()])
        .status();
    let done = run.finish();
    let context = done.context();
    assert!(restarted.is_some(), "the viewer came back: {context}");
    let deaths = done.deaths_of("viewer");
    assert_eq!(deaths.len(), 1, "{context}");
    assert_eq!(deaths[0]["detected_by"], "heartbeat", "{context}");
    assert!(
        deaths[0]["action"]
            .as_str()
            .is_some_and(|a| a.starts_with("restart")),
        "{context}"
    );
    done.assert_unaffected_realtime();
}

#[test]
fn a_viewer_whose_port_is_taken_exits_once_and_is_not_restarted_and_the_run_goes_on() {
    let taken = TcpListener::bind("127.0.0.1:0").expect("a port");
    let port = taken.local_addr().expect("address").port();
    let run = start("abs-stop", &args(&live(port)));
    let done = run.finish();
    drop(taken);
    let context = done.context();
    let deaths = done.deaths_of("viewer");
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
    assert!(
        strip_ansi(&done.viewer_log()).contains("cannot listen on"),
        "the error says why: {}",
        done.viewer_log()
    );
    done.assert_unaffected();
}
