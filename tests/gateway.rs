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

mod common;

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use rig_supervisor::ctl::{self, Request};

use common::{isolation, shm_leftovers, workspace_root};

/// The rig PC's set with the gateway, and the same set without it.
const GATEWAY_SET: &str = "config/sets/rig-gateway.toml";
const RIG_SET: &str = "config/sets/rig.toml";
/// The rig's name on zenoh in these tests.
const RIG_ID: &str = "nstest";
/// The two ends of the veth pair.
const RIG_ADDR: &str = "10.77.0.1";
const REMOTE_ADDR: &str = "10.77.0.2";
const ZENOH_PORT: u16 = 7447;
/// The tick of the run-complete frame of [`ten_second_scenario`]: 10 s at
/// `emulation.rate_hz` = 1 kHz, from tick 0.
const LAST_TICK: u64 = 10_000;

/// The tests take turns: two sets on two CPUs make each other late, and a
/// lockstep run, flat out on a core, makes a realtime run beside it miss
/// ticks (in CI a lockstep test beside the first realtime run made its
/// controller miss its deadline at tick 6).
static TURN: Mutex<()> = Mutex::new(());

fn turn() -> MutexGuard<'static, ()> {
    TURN.lock().unwrap_or_else(PoisonError::into_inner)
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("ip runs");
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Two network namespaces joined by a veth pair of their own, removed on
/// drop (a failing test's too): `rig` has [`RIG_ADDR`], `remote`
/// [`REMOTE_ADDR`], each with its loopback up.
struct Namespaces {
    rig: String,
    remote: String,
}

impl Namespaces {
    fn new() -> Self {
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let pid = std::process::id();
        // Interface names end at 15 bytes: "gwr" + pid (at most 7 digits) + n.
        let (veth_rig, veth_remote) = (format!("gwr{pid}{n}"), format!("gwx{pid}{n}"));
        let ns = Namespaces {
            rig: format!("rsgw-rig-{pid}-{n}"),
            remote: format!("rsgw-remote-{pid}-{n}"),
        };
        // From here on, whatever was made is removed by the guard.
        ip(&["netns", "add", &ns.rig]);
        ip(&["netns", "add", &ns.remote]);
        ip(&[
            "link",
            "add",
            &veth_rig,
            "netns",
            &ns.rig,
            "type",
            "veth",
            "peer",
            "name",
            &veth_remote,
            "netns",
            &ns.remote,
        ]);
        for (space, veth, addr) in [
            (&ns.rig, &veth_rig, RIG_ADDR),
            (&ns.remote, &veth_remote, REMOTE_ADDR),
        ] {
            ip(&[
                "-n",
                space,
                "addr",
                "add",
                &format!("{addr}/24"),
                "dev",
                veth,
            ]);
            ip(&["-n", space, "link", "set", veth, "up"]);
            ip(&["-n", space, "link", "set", "lo", "up"]);
        }
        ns
    }

    /// `program` run inside namespace `space`.
    fn command(space: &str, program: &Path) -> Command {
        let mut command = Command::new("ip");
        command.args(["netns", "exec", space]).arg(program);
        command
    }
}

impl Drop for Namespaces {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth end in it, and so the pair.
        for space in [&self.rig, &self.remote] {
            let _ = Command::new("ip").args(["netns", "del", space]).status();
        }
    }
}

/// A 10 s realtime run at rest: velocity tracking, no stop to make, so it
/// runs its whole `max_duration_s` and ends completed.
fn ten_second_scenario(dir: &Path) -> PathBuf {
    let path = dir.join("gateway-10s.toml");
    std::fs::write(
        &path,
        r#"name = "gateway-10s"
description = "Ten seconds of velocity tracking at rest, for the gateway tests"
surface = "dry"
initial_speed_kmh = 0.0
controller = "none"
max_duration_s = 10.0

[rig]
"emulation.reference_mode" = "velocity"
"corner.suspension_damping_n_s_per_m" = 1200.0
"corner.tire_damping_n_s_per_m" = 100.0
"#,
    )
    .expect("write the scenario");
    path
}

/// zenoh's configuration for the gateway: it listens on its end of the
/// veth pair and connects to the remote subscriber's, so that its session
/// opens, and its first frames (queued since it beat READY, before the
/// run's first tick) go out, only once the subscriber's subscription has
/// reached it.
fn gateway_zenoh_config(dir: &Path) -> PathBuf {
    let path = dir.join("zenoh-gateway.json5");
    std::fs::write(
        &path,
        format!(
            r#"{{
  mode: "peer",
  listen: {{ endpoints: ["tcp/{RIG_ADDR}:{ZENOH_PORT}"] }},
  connect: {{ endpoints: ["tcp/{REMOTE_ADDR}:{ZENOH_PORT}"] }},
  scouting: {{ multicast: {{ enabled: false }} }},
}}"#
        ),
    )
    .expect("write zenoh's config");
    path
}

/// The remote subscriber: `python -m rigstack.remote sensor` in the remote
/// namespace, listening on its end of the veth pair, until the run's last
/// frame; its report is one JSON line on stdout.
struct Remote {
    child: Child,
    ready: PathBuf,
}

fn python_env(command: &mut Command) -> &mut Command {
    command
        .env("PYTHONPATH", workspace_root().join("python"))
        .env("PYTHONUNBUFFERED", "1")
}

impl Remote {
    fn start(ns: &Namespaces, dir: &Path, extra: &[&str]) -> Remote {
        let ready = dir.join("remote.ready");
        let mut command = Namespaces::command(&ns.remote, &rig_testkit::python());
        python_env(&mut command)
            .args(["-m", "rigstack.remote", "sensor", "--rig-id", RIG_ID])
            .args(["--listen", &format!("tcp/{REMOTE_ADDR}:{ZENOH_PORT}")])
            .args(["--until-run-complete", "--report", "--timeout-s", "120"])
            .arg("--ready-file")
            .arg(&ready)
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let child = command.spawn().expect("the remote subscriber starts");
        let mut remote = Remote { child, ready };
        remote.wait_ready();
        remote
    }

    fn wait_ready(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(60);
        while !self.ready.exists() {
            if let Ok(Some(status)) = self.child.try_wait() {
                let out = self.child.stderr.take().map(std::io::read_to_string);
                panic!("the remote subscriber exited ({status}) before it subscribed: {out:?}");
            }
            assert!(
                Instant::now() < deadline,
                "the remote subscriber never subscribed"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn report(self) -> serde_json::Value {
        let out = self.child.wait_with_output().expect("the subscriber runs");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "the remote subscriber failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        let line = stdout.lines().last().unwrap_or_default();
        serde_json::from_str(line).unwrap_or_else(|e| panic!("its report {line:?}: {e}"))
    }
}

/// A port nothing listens on now (the viewer binds it a moment later).
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// A `rig test` running in the rig's namespace with its own prefix, root,
/// control socket and output directory.
struct Run {
    child: Child,
    ipc: rig_node::ipc::IpcSettings,
    socket: PathBuf,
    out: tempfile::TempDir,
}

fn start(ns: &Namespaces, set: &str, scenario: &Path, zenoh: &Path) -> Run {
    let ipc = isolation("gw");
    let socket = PathBuf::from(format!("{}.sock", ipc.root.trim_end_matches('/')));
    let out = tempfile::tempdir().expect("tempdir");
    let mut command = Namespaces::command(&ns.rig, &common::rig());
    command
        .current_dir(workspace_root())
        .env_remove("CARGO")
        .arg("test")
        .arg(scenario)
        .arg("--out")
        .arg(out.path())
        .args(["--processes", set, "--clock", "realtime"])
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .arg("--ctl-socket")
        .arg(&socket)
        .args(["--set", &format!("viewer.listen=127.0.0.1:{}", free_port())])
        .args(["--set", &format!("gateway.rig_id={RIG_ID}")])
        .arg("--set")
        .arg(format!("gateway.zenoh_config={}", zenoh.display()))
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let child = command.spawn().expect("rig starts");
    Run {
        child,
        ipc,
        socket,
        out,
    }
}

/// What a finished run left.
struct Done {
    output: Output,
    summary: serde_json::Value,
    out: tempfile::TempDir,
}

impl Run {
    fn status(&self) -> Option<rig_supervisor::ctl::StatusReport> {
        ctl::request(&self.socket, &Request::Status, Duration::from_secs(5))
            .ok()
            .and_then(|r| r.status)
    }

    fn wait_for_tick(&self, tick: u64) {
        let deadline = Instant::now() + Duration::from_secs(120);
        while self.status().is_none_or(|s| s.tick < tick) {
            assert!(
                Instant::now() < deadline,
                "the set never reached tick {tick}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn pid_of(&self, process: &str) -> Option<u32> {
        self.status()?
            .processes
            .iter()
            .find(|p| p.name == process)
            .and_then(|p| p.pid)
    }

    fn wait_for_new_pid(&self, process: &str, old: u32) -> Option<u32> {
        let deadline = Instant::now() + Duration::from_secs(60);
        while Instant::now() < deadline {
            if let Some(pid) = self.pid_of(process).filter(|&p| p != old) {
                return Some(pid);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    fn finish(self) -> Done {
        let output = self.child.wait_with_output().expect("rig runs");
        let text =
            std::fs::read_to_string(self.out.path().join("summary.json")).unwrap_or_else(|e| {
                panic!(
                    "summary.json: {e}; stderr: {}",
                    String::from_utf8_lossy(&output.stderr)
                )
            });
        let summary = serde_json::from_str(&text).expect("summary is JSON");
        let leftovers = shm_leftovers(&self.ipc);
        assert!(leftovers.is_empty(), "left in /dev/shm: {leftovers:?}");
        rig_testkit::remove_isolation(&self.ipc);
        Done {
            output,
            summary,
            out: self.out,
        }
    }
}

impl Done {
    fn context(&self) -> String {
        let s = &self.summary;
        format!(
            "exit {:?}; stderr: {}; summary: trip {} safe_stop {} lost {} misses {} deaths {} \
             ticks {}; gateway log: {}",
            self.output.status.code(),
            String::from_utf8_lossy(&self.output.stderr),
            s["safety_trip"],
            s["safe_stop"],
            s["lost_samples"],
            s["deadline_misses"],
            s["deaths"],
            s["ticks"],
            self.gateway_log(),
        )
    }

    fn gateway_log(&self) -> String {
        std::fs::read_to_string(self.out.path().join("logs/gateway.log")).unwrap_or_default()
    }

    /// The gateway's own count of lost samples, from its closing warning
    /// (none: it lost nothing).
    fn gateway_lost(&self) -> u64 {
        self.gateway_log()
            .lines()
            .filter(|l| l.contains("the gateway lost samples"))
            .filter_map(|l| l.split("lost=").nth(1))
            .filter_map(|rest| rest.split_whitespace().next())
            .filter_map(|n| {
                n.trim_matches(|c: char| !c.is_ascii_digit())
                    .parse::<u64>()
                    .ok()
            })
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

    /// Exit 0, no trip, no safe stop, every sensor frame recorded.
    fn undisturbed(&self) -> bool {
        self.output.status.code() == Some(0)
            && self.summary["safety_trip"].is_null()
            && self.summary["safe_stop"].is_null()
            && self.summary["lost_samples"]["rigstack/sensor"] == 0
    }

    /// [`Done::undisturbed`], or a panic saying how not.
    fn assert_undisturbed(&self) {
        let context = self.context();
        assert_eq!(self.output.status.code(), Some(0), "{context}");
        assert!(self.summary["safety_trip"].is_null(), "no trip: {context}");
        assert!(self.summary["safe_stop"].is_null(), "{context}");
        assert_eq!(
            self.summary["lost_samples"]["rigstack/sensor"], 0,
            "the recording lost sensor frames: {context}"
        );
    }
}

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
    let mut query = Namespaces::command(&ns.remote, &rig_testkit::python());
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
    // frame) is the machine's doing: nothing of the gateway runs then. It
    // gives no reference to compare with, so the three runs are made
    // again, up to ATTEMPTS times, each refused attempt printed.
    const ATTEMPTS: usize = 3;
    let mut attempt = 1;
    let (before, with, report, after) = loop {
        let before = start(&ns, RIG_SET, &scenario, &zenoh).finish();
        let remote = Remote::start(&ns, dir.path(), &[]);
        let with = start(&ns, GATEWAY_SET, &scenario, &zenoh).finish();
        let report = remote.report();
        let after = start(&ns, RIG_SET, &scenario, &zenoh).finish();
        if before.undisturbed() && after.undisturbed() || attempt == ATTEMPTS {
            break (before, with, report, after);
        }
        eprintln!(
            "attempt {attempt} of {ATTEMPTS}: a run without the gateway was disturbed; \
             before: {}; after: {}",
            before.context(),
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

/// The rig set with the gateway, its hang limit cut to `limit_ms`.
fn set_with_gateway_hang_limit(dir: &Path, limit_ms: u64) -> PathBuf {
    let text = std::fs::read_to_string(workspace_root().join(GATEWAY_SET)).expect("set");
    let gateway = "name = \"gateway\"\n";
    assert!(text.contains(gateway), "the set has a gateway");
    let text = text.replacen(
        gateway,
        &format!("{gateway}hang = {{ realtime_ms = {limit_ms}, lockstep_ms = {limit_ms} }}\n"),
        1,
    );
    let path = dir.join("rig-gateway-short-hang.toml");
    std::fs::write(&path, text).expect("write the set");
    path
}

#[test]
fn a_hung_gateway_is_killed_and_restarted_and_the_rig_is_not_affected() {
    let _turn = turn();
    let dir = tempfile::tempdir().expect("tempdir");
    let ns = Namespaces::new();
    let scenario = ten_second_scenario(dir.path());
    let zenoh = gateway_zenoh_config(dir.path());
    let set = set_with_gateway_hang_limit(dir.path(), 300);
    let set = set.display().to_string();
    let remote = Remote::start(&ns, dir.path(), &[]);
    let run = start(&ns, &set, &scenario, &zenoh);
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
    let mut command = Command::new(rig_testkit::python());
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
