//! The harness of the gateway tests: the two network namespaces, the
//! realtime run in one of them and the remote subscriber in the other.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use crate::common::live::{Done, Run};
use crate::common::{self, isolation, workspace_root};

/// The rig PC's set with the gateway, and the same set without it.
pub const GATEWAY_SET: &str = "config/sets/rig-gateway.toml";
pub const RIG_SET: &str = "config/sets/rig.toml";
/// The rig's name on zenoh in these tests.
pub const RIG_ID: &str = "nstest";
/// The two ends of the veth pair.
pub const RIG_ADDR: &str = "10.77.0.1";
pub const REMOTE_ADDR: &str = "10.77.0.2";
pub const ZENOH_PORT: u16 = 7447;
/// The tick of the run-complete frame of [`ten_second_scenario`]: 10 s at
/// `emulation.rate_hz` = 1 kHz, from tick 0.
pub const LAST_TICK: u64 = 10_000;

/// The tests take turns: two sets on two CPUs make each other late, and a
/// lockstep run, flat out on a core, makes a realtime run beside it miss
/// ticks (in CI a lockstep test beside the first realtime run made its
/// controller miss its deadline at tick 6).
static TURN: Mutex<()> = Mutex::new(());

pub fn turn() -> MutexGuard<'static, ()> {
    TURN.lock().unwrap_or_else(PoisonError::into_inner)
}

/// `ip`, from Debian's iproute2 (installed by the test kit where missing).
pub fn ip_program() -> PathBuf {
    rig_testkit::debian_program("ip", &["iproute2"])
}

pub fn ip(args: &[&str]) {
    let out = Command::new(ip_program())
        .args(args)
        .output()
        .expect("ip runs");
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
pub struct Namespaces {
    pub rig: String,
    pub remote: String,
}

impl Namespaces {
    pub fn new() -> Self {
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
    pub fn command(space: &str, program: &Path) -> Command {
        let mut command = Command::new(ip_program());
        command.args(["netns", "exec", space]).arg(program);
        command
    }
}

impl Drop for Namespaces {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth end in it, and so the pair.
        for space in [&self.rig, &self.remote] {
            let _ = Command::new(ip_program())
                .args(["netns", "del", space])
                .status();
        }
    }
}

/// A 10 s realtime run at rest: velocity tracking, no stop to make, so it
/// runs its whole `max_duration_s` and ends completed.
pub fn ten_second_scenario(dir: &Path) -> PathBuf {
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
pub fn gateway_zenoh_config(dir: &Path) -> PathBuf {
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
pub struct Remote {
    pub child: Child,
    pub ready: PathBuf,
}

/// The tests' Python (`rig_testkit::python_with_rigstack`: the package
/// installed as a user installs it), unbuffered.
pub fn python_env(command: &mut Command) -> &mut Command {
    command.env("PYTHONUNBUFFERED", "1")
}

impl Remote {
    pub fn start(ns: &Namespaces, dir: &Path, extra: &[&str]) -> Remote {
        let ready = dir.join("remote.ready");
        let mut command = Namespaces::command(&ns.remote, &rig_testkit::python_with_rigstack());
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

    pub fn wait_ready(&mut self) {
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

    pub fn report(self) -> serde_json::Value {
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
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

pub fn start(ns: &Namespaces, set: &str, scenario: &Path, zenoh: &Path) -> Run {
    let ipc = isolation("gw");
    let socket = Run::socket_of(&ipc);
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

impl Done {
    pub fn context(&self) -> String {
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

    pub fn gateway_log(&self) -> String {
        std::fs::read_to_string(self.out.path().join("logs/gateway.log")).unwrap_or_default()
    }

    /// The gateway's own count of lost samples, from its closing warning
    /// (none: it lost nothing).
    pub fn gateway_lost(&self) -> u64 {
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

    pub fn deaths_of(&self, process: &str) -> Vec<serde_json::Value> {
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
    pub fn undisturbed(&self) -> bool {
        self.output.status.code() == Some(0)
            && self.summary["safety_trip"].is_null()
            && self.summary["safe_stop"].is_null()
            && self.summary["lost_samples"]["rigstack/sensor"] == 0
    }

    /// [`Done::undisturbed`], or a panic saying how not.
    pub fn assert_undisturbed(&self) {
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
