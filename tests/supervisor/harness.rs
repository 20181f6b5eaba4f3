//! Starting a supervised set under rig test and talking to it through rig ctl.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rig_msgs::{slot, status};
use rig_node::ipc::IpcSettings;
use rig_recording::Recording;
use rig_supervisor::ctl::{self, Request, Response};

use crate::common::{rig_command, shm_leftovers};

/// The ABS stop brakes from tick 500 (0.5 s) to about tick 3000; the middle
/// of the stop, where the tests switch controllers.
pub(crate) const MID_STOP_TICK: u64 = 1800;

pub(crate) struct Set {
    pub(crate) child: Child,
    pub(crate) ipc: IpcSettings,
    pub(crate) socket: PathBuf,
    pub(crate) out: tempfile::TempDir,
}

pub(crate) fn start(scenario: &str, extra: &[&str]) -> Set {
    start_file(
        Path::new(&format!("config/scenarios/{scenario}.toml")),
        extra,
    )
}

/// [`start`] with any scenario file.
pub(crate) fn start_file(scenario: &Path, extra: &[&str]) -> Set {
    let ipc = crate::common::isolation("sv");
    let socket = PathBuf::from(format!("{}.sock", ipc.root.trim_end_matches('/')));
    let out = tempfile::tempdir().expect("tempdir");
    let child = rig_command()
        .arg("test")
        .arg(scenario)
        .arg("--out")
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
    Set {
        child,
        ipc,
        socket,
        out,
    }
}

impl Set {
    pub(crate) fn ask(&self, request: &Request) -> Response {
        ctl::request(&self.socket, request, Duration::from_secs(5)).expect("supervisor answers")
    }

    /// Waits (polling `status`) until the set has reached `tick`.
    pub(crate) fn wait_for_tick(&self, tick: u64) {
        let deadline = Instant::now() + Duration::from_secs(120);
        loop {
            if let Ok(r) = ctl::request(&self.socket, &Request::Status, Duration::from_secs(5))
                && r.status.as_ref().is_some_and(|s| s.tick >= tick)
            {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "the set never reached tick {tick}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    pub(crate) fn pid_of(&self, process: &str) -> i32 {
        let status = self.ask(&Request::Status).status.expect("status");
        let p = status
            .processes
            .iter()
            .find(|p| p.name == process)
            .unwrap_or_else(|| panic!("no process {process}"));
        p.pid.expect("pid") as i32
    }

    pub(crate) fn swap(
        &self,
        controller: Option<&str>,
        binary: Option<&str>,
        args: &[&str],
        at: u64,
    ) {
        let r = self.ask(&Request::SwapAbs {
            controller: controller.map(str::to_owned),
            binary: binary.map(PathBuf::from),
            args: args.iter().map(|a| (*a).to_owned()).collect(),
            at_tick: Some(at),
        });
        assert!(r.ok, "swap accepted: {}", r.message);
    }

    pub(crate) fn finish(self) -> (Output, serde_json::Value, Recording, tempfile::TempDir) {
        let output = self.child.wait_with_output().expect("rig runs");
        let text =
            std::fs::read_to_string(self.out.path().join("summary.json")).unwrap_or_else(|e| {
                panic!(
                    "summary.json: {e}; stderr: {}",
                    String::from_utf8_lossy(&output.stderr)
                )
            });
        let summary: serde_json::Value = serde_json::from_str(&text).expect("summary is JSON");
        let recording =
            Recording::read(self.out.path().join("recording.mcap")).expect("recording reads");
        let leftovers = shm_leftovers(&self.ipc);
        assert!(
            leftovers.is_empty(),
            "shared memory left behind: {leftovers:?}"
        );
        (output, summary, recording, self.out)
    }
}

pub(crate) fn kill(pid: i32, signal: &str) {
    let status = Command::new("kill")
        .args([signal, &pid.to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success(), "kill {signal} {pid}");
}

/// Every tick of the run has a safety state naming an applied controller,
/// and the recorded sensor frames have no gap.
pub(crate) fn assert_every_tick_controlled(recording: &Recording) {
    let frames: Vec<u64> = recording
        .sensor
        .iter()
        .filter(|f| f.status & status::RUN_COMPLETE == 0)
        .map(|f| f.tick)
        .collect();
    assert!(
        frames.windows(2).all(|w| w[1] == w[0] + 1),
        "sensor ticks are contiguous"
    );
    let uncontrolled: Vec<u64> = recording
        .safety
        .iter()
        .filter(|s| s.brake_slot == slot::NONE)
        .map(|s| s.tick)
        .take(5)
        .collect();
    assert!(
        uncontrolled.is_empty(),
        "ticks with no controller applied: {uncontrolled:?}"
    );
    assert_eq!(
        recording.safety.len(),
        frames.len(),
        "one safety state per tick"
    );
}

/// The largest brake-pressure change from one tick to the next, bar.
pub(crate) fn max_pressure_step_bar(recording: &Recording, from: u64, to: u64) -> f64 {
    recording
        .sensor
        .windows(2)
        .filter(|w| w[0].tick >= from && w[1].tick <= to)
        .map(|w| (w[1].brake_pressure_bar - w[0].brake_pressure_bar).abs())
        .fold(0.0, f64::max)
}

pub(crate) fn rig_ctl(socket: &Path, args: &[&str]) -> Output {
    rig_command()
        .arg("ctl")
        .arg("--socket")
        .arg(socket)
        .args(args)
        .output()
        .expect("rig ctl runs")
}

/// The machine loaded: a busy-spinning thread per CPU until dropped, as a
/// build sharing the machine would.
pub(crate) struct MachineLoad {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<u64>>,
}

impl MachineLoad {
    pub(crate) fn start() -> MachineLoad {
        let cpus = std::thread::available_parallelism().map_or(2, |n| n.get());
        let stop = Arc::new(AtomicBool::new(false));
        let threads = (0..cpus)
            .map(|_| {
                let stop = Arc::clone(&stop);
                std::thread::spawn(move || {
                    let mut spins = 0u64;
                    while !stop.load(Ordering::Relaxed) {
                        spins = std::hint::black_box(spins.wrapping_add(1));
                    }
                    spins
                })
            })
            .collect();
        MachineLoad { stop, threads }
    }
}

impl Drop for MachineLoad {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Asserts that two runs' messages of a topic are the same, field for
/// field: compared in their `Debug` form, whose floats are the shortest
/// that read back to the same bits (and a NaN "no demand" equals itself
/// there, as it does not with `==`); names the first that differs rather
/// than printing both lists.
pub(crate) fn assert_same_messages<T: std::fmt::Debug>(what: &str, a: &[T], b: &[T]) {
    let text = |m: &T| format!("{m:?}");
    if let Some(i) = (0..a.len().min(b.len())).find(|&i| text(&a[i]) != text(&b[i])) {
        panic!("{what}: message {i} differs: {:?} and {:?}", a[i], b[i]);
    }
    assert_eq!(a.len(), b.len(), "{what}: as many messages");
}

/// The brake commands of every slot, by tick and slot: the logger records
/// the two slots' interleaved as they came, which the run does not fix.
pub(crate) fn brake_by_tick(recording: &Recording) -> Vec<rig_msgs::BrakeCommand> {
    let mut brake = recording.brake.clone();
    brake.sort_by_key(|b| (b.tick, b.slot));
    brake
}

/// The sequence states of every slot, by tick and slot.
pub(crate) fn sequence_by_tick(recording: &Recording) -> Vec<rig_msgs::SequenceState> {
    let mut sequence = recording.sequence.clone();
    sequence.sort_by_key(|s| (s.tick, s.slot));
    sequence
}
