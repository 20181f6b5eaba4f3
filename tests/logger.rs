//! `rig-logger` as the launcher runs it: the real binary on real iceoryx2
//! services, fed by this test acting as the other processes.
//!
//! Nothing here asserts wall-clock timing: waits have generous deadlines that
//! only turn a hang into a failure.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use rig_shared::RigConfig;
use rig_shared::ipc::{self, IpcSettings, Receiver, Sender};
use rig_shared::messages::{
    ActuatorCommand, BrakeCommand, EmulatorState, Heartbeat, SafetyState, SensorFrame,
    SequenceState, process_state, role, status,
};
use rig_shared::process::Heartbeats;
use rig_shared::recording::Recording;

const BIN: &str = env!("CARGO_BIN_EXE_rig-logger");
/// Only turns a hang into a failure; never a timing requirement.
const DEADLINE: Duration = Duration::from_secs(60);
const RATE_HZ: f64 = 1000.0;

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// One test's own iceoryx2 prefix and root, and a directory for its files;
/// all removed on drop.
struct Sandbox {
    ipc: IpcSettings,
    dir: tempfile::TempDir,
}

impl Sandbox {
    fn new() -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        let ipc = IpcSettings {
            prefix: format!("rl_{pid}_{n}_"),
            root: format!("/tmp/rl{pid}_{n}/"),
        };
        Sandbox {
            ipc,
            dir: tempfile::tempdir().expect("temp dir"),
        }
    }

    fn out(&self) -> PathBuf {
        self.dir.path().join("run.mcap")
    }

    fn log(&self) -> PathBuf {
        self.dir.path().join("logger.log")
    }

    fn start_logger(&self) -> Logger {
        let log = std::fs::File::create(self.log()).expect("log file");
        let child = Command::new(BIN)
            .arg("--config")
            .arg(repo("config/rig.toml"))
            .arg("--scenario")
            .arg(repo("config/scenarios/abs-stop.toml"))
            .args([
                "--ipc-prefix",
                &self.ipc.prefix,
                "--ipc-root",
                &self.ipc.root,
            ])
            .arg("--out")
            .arg(self.out())
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("rig-logger starts");
        Logger { child: Some(child) }
    }

    fn logger_log(&self) -> String {
        std::fs::read_to_string(self.log()).unwrap_or_default()
    }
}

impl Drop for Sandbox {
    fn drop(&mut self) {
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for entry in entries.flatten() {
                if entry
                    .file_name()
                    .to_string_lossy()
                    .starts_with(&self.ipc.prefix)
                {
                    let _ = std::fs::remove_file(entry.path());
                }
            }
        }
        let _ = std::fs::remove_dir_all(&self.ipc.root);
    }
}

/// The logger child; killed on drop if the test failed before it exited.
struct Logger {
    child: Option<Child>,
}

impl Logger {
    fn pid(&self) -> u32 {
        self.child.as_ref().map(Child::id).expect("running")
    }

    fn exited(&mut self) -> Option<ExitStatus> {
        self.child
            .as_mut()
            .and_then(|c| c.try_wait().expect("try_wait"))
    }

    fn wait_exit(&mut self) -> ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(status) = self.exited() {
                self.child = None;
                return status;
            }
            assert!(start.elapsed() < DEADLINE, "rig-logger did not exit");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn kill(&mut self) -> ExitStatus {
        let mut child = self.child.take().expect("running");
        child.kill().expect("SIGKILL");
        child.wait().expect("wait")
    }

    fn signal(&self, name: &str) {
        let ok = Command::new("sh")
            .arg("-c")
            .arg(format!("kill -{name} {}", self.pid()))
            .status()
            .expect("sh runs")
            .success();
        assert!(ok, "kill -{name}");
    }
}

impl Drop for Logger {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// This test playing plant, emulator, brake and watchdog.
struct Rig {
    sensor: Sender<SensorFrame>,
    actuator: Sender<ActuatorCommand>,
    emulator: Sender<EmulatorState>,
    brake: Sender<BrakeCommand>,
    sequence: Sender<SequenceState>,
    safety: Sender<SafetyState>,
    beats: Heartbeats,
    heartbeat_rx: Receiver<Heartbeat>,
    // Dropped last: the ports above belong to it.
    _node: iceoryx2::node::Node<iceoryx2::service::ipc::Service>,
}

fn frame(tick: u64) -> SensorFrame {
    let t = tick as f64 / RATE_HZ;
    SensorFrame {
        tick,
        time_s: t,
        // Arbitrary doubles, so a lossy float round trip would show.
        load_cell_force_n: 3000.0 + (t * 37.0).sin() * 123.456_789,
        actuator_position_m: 0.01 * (t * 11.0).cos(),
        drum_speed_m_per_s: 27.777_777_777_777_78 - t,
        wheel_speed_rad_per_s: 90.1 / 3.0,
        brake_pressure_bar: t.sqrt(),
        status: status::SIMULATED,
        ..SensorFrame::default()
    }
}

impl Rig {
    fn open(ipc: &IpcSettings) -> Self {
        let node = ipc.node("test_rig").expect("node");
        Rig {
            sensor: Sender::open(&node, ipc::SENSOR).expect("sensor"),
            actuator: Sender::open(&node, ipc::ACTUATOR).expect("actuator"),
            emulator: Sender::open(&node, ipc::EMULATOR).expect("emulator"),
            brake: Sender::open(&node, ipc::BRAKE).expect("brake"),
            sequence: Sender::open(&node, ipc::SEQUENCE).expect("sequence"),
            safety: Sender::open(&node, ipc::SAFETY).expect("safety"),
            beats: Heartbeats::open(&node, role::PLANT).expect("heartbeats"),
            heartbeat_rx: Receiver::open(&node, ipc::HEARTBEAT, ipc::LOGGER_BUFFER)
                .expect("heartbeat receiver"),
            _node: node,
        }
    }

    /// Tick `tick` of every topic, the sensor frame first (as the plant does).
    fn tick(&mut self, tick: u64, with_sensor: bool) {
        let time_s = tick as f64 / RATE_HZ;
        if with_sensor {
            self.sensor.send(frame(tick)).expect("send");
        }
        self.actuator
            .send(ActuatorCommand {
                tick,
                time_s,
                value: -0.1 * time_s,
                ..Default::default()
            })
            .expect("send");
        self.emulator
            .send(EmulatorState {
                tick,
                time_s,
                position_m: 0.002,
                velocity_m_per_s: 0.1,
                ..Default::default()
            })
            .expect("send");
        let pressure_demand_bar = if tick.is_multiple_of(2) {
            f64::NAN
        } else {
            80.0
        };
        self.brake
            .send(BrakeCommand {
                tick,
                time_s,
                supply_pressure_bar: 120.0,
                pressure_demand_bar,
                controller: 2,
                valves: 1,
                phase: 2,
                ..Default::default()
            })
            .expect("send");
        self.sequence
            .send(SequenceState {
                tick,
                time_s,
                supply_pressure_bar: 120.0,
                phase: 2,
                ..Default::default()
            })
            .expect("send");
        self.safety
            .send(SafetyState {
                tick,
                time_s,
                ..Default::default()
            })
            .expect("send");
        self.beats
            .beat(tick, time_s, process_state::RUNNING, 0, 0)
            .expect("beat");
    }

    fn finish(&self, tick: u64) {
        let last = SensorFrame {
            status: status::SIMULATED | status::RUN_COMPLETE,
            ..frame(tick)
        };
        self.sensor.send(last).expect("send");
    }

    /// The next logger heartbeat that satisfies `done`.
    fn wait_for_logger(
        &self,
        logger: &mut Logger,
        what: &str,
        done: impl Fn(&Heartbeat) -> bool,
    ) -> Heartbeat {
        let start = Instant::now();
        loop {
            while let Some(beat) = self.heartbeat_rx.try_receive().expect("receive") {
                if beat.role == role::LOGGER && done(&beat) {
                    return beat;
                }
            }
            if let Some(status) = logger.exited() {
                panic!("rig-logger exited ({status}) while waiting for {what}");
            }
            assert!(start.elapsed() < DEADLINE, "no logger heartbeat: {what}");
            self.heartbeat_rx
                .wait(Duration::from_millis(10))
                .expect("wait");
        }
    }
}

fn python_has_mcap() -> bool {
    Command::new("python3")
        .args(["-c", "import mcap"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// `tools/check_mcap.py` on `file`, or None (with a message) without python3 + mcap.
fn check_mcap_py(file: &Path, allow_torn: bool) -> Option<serde_json::Value> {
    if !python_has_mcap() {
        eprintln!(
            "SKIPPED tools/check_mcap.py: `python3 -c \"import mcap\"` fails (pip install mcap)"
        );
        return None;
    }
    let mut cmd = Command::new("python3");
    cmd.arg(repo("tools/check_mcap.py"));
    if allow_torn {
        cmd.arg("--allow-torn");
    }
    let out = cmd.arg(file).output().expect("python3 runs");
    assert!(
        out.status.success(),
        "check_mcap.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).expect("check_mcap.py prints JSON"))
}

fn ticks(frames: &[SensorFrame]) -> Vec<u64> {
    frames.iter().map(|f| f.tick).collect()
}

#[test]
fn the_logger_records_every_tick_of_a_run_and_closes_the_file_on_run_complete() {
    const TICKS: u64 = 600;
    let sandbox = Sandbox::new();
    let mut logger = sandbox.start_logger();
    let mut rig = Rig::open(&sandbox.ipc);
    rig.wait_for_logger(&mut logger, "READY", |b| b.state == process_state::READY);

    for tick in 0..TICKS {
        rig.tick(tick, true);
    }
    // The flow-control beat: the last frame written, nothing lost.
    let beat = rig.wait_for_logger(&mut logger, "RUNNING at the last tick", |b| {
        b.state == process_state::RUNNING && b.tick == TICKS - 1
    });
    assert_eq!(beat.lost_samples, 0);
    assert_eq!(beat.time_s, frame(TICKS - 1).time_s);
    rig.finish(TICKS);

    let status = logger.wait_exit();
    assert!(
        status.success(),
        "rig-logger exit {status}: {}",
        sandbox.logger_log()
    );

    let bytes = std::fs::metadata(sandbox.out()).expect("recording").len();
    let rec = Recording::read(sandbox.out()).expect("recording reads");
    assert!(!rec.torn_tail, "{:?}", rec.tail_error);
    assert_eq!(ticks(&rec.sensor), (0..=TICKS).collect::<Vec<_>>());
    assert_eq!(
        rec.sensor[..TICKS as usize],
        (0..TICKS).map(frame).collect::<Vec<_>>()[..],
        "frames bit for bit"
    );
    assert_ne!(rec.sensor[TICKS as usize].status & status::RUN_COMPLETE, 0);
    for (topic, n) in [
        ("actuator", rec.actuator.len()),
        ("emulator", rec.emulator.len()),
        ("brake", rec.brake.len()),
        ("sequence", rec.sequence.len()),
        ("safety", rec.safety.len()),
    ] {
        assert_eq!(n as u64, TICKS, "{topic}");
    }
    assert!(rec.brake[0].pressure_demand_bar.is_nan() && rec.brake[1].pressure_demand_bar == 80.0);
    let plant_beats = rec
        .heartbeat
        .iter()
        .filter(|b| b.role == role::PLANT)
        .count() as u64;
    assert_eq!(plant_beats, TICKS);
    assert!(
        rec.heartbeat.iter().any(|b| b.role == role::LOGGER),
        "the logger records its own beats"
    );

    let meta = rec.logger.as_ref().expect("logger metadata");
    assert_eq!(meta.end, "run_complete");
    assert_eq!(meta.total_lost(), 0, "{meta:?}");
    assert_eq!(meta.topics[ipc::SENSOR.name].messages, TICKS + 1);
    assert_eq!(meta.topics[ipc::ACTUATOR.name].messages, TICKS);
    assert_eq!(
        rec.metadata["rigstack.run"]["scenario"],
        repo("config/scenarios/abs-stop.toml").display().to_string()
    );

    let config = RigConfig::load(repo("config/rig.toml"), &[]).expect("config");
    let records = rec.tick_records(&config);
    assert_eq!(records.len() as u64, TICKS);
    assert_eq!(rec.incomplete_ticks(), 0);
    assert_eq!(records[10].load_cell_force_n, frame(10).load_cell_force_n);

    eprintln!(
        "recorded {TICKS} ticks ({} messages) in {bytes} B: {:.0} B per simulated second; {}",
        meta.total_messages(),
        bytes as f64 / (TICKS as f64 / RATE_HZ),
        sandbox
            .logger_log()
            .lines()
            .find(|l| l.contains("logger done"))
            .unwrap_or("")
    );

    if let Some(py) = check_mcap_py(&sandbox.out(), false) {
        assert_eq!(py["torn"], false);
        let topics = &py["topics"];
        assert_eq!(topics["rigstack/sensor"]["messages"], TICKS + 1);
        assert_eq!(
            topics["rigstack/sensor"]["schema"],
            "rigstack::SensorFrame/1"
        );
        assert_eq!(topics["rigstack/sensor"]["schema_encoding"], "jsonschema");
        assert_eq!(topics["rigstack/sensor"]["message_encoding"], "json");
        for (topic, counts) in &meta.topics {
            let py_count = topics
                .get(topic)
                .map_or(0, |t| t["messages"].as_u64().unwrap_or(0));
            assert_eq!(py_count, counts.messages, "{topic}");
        }
        assert_eq!(py["metadata"]["rigstack.logger"]["total.lost"], "0");
    }
}

#[test]
fn a_killed_logger_leaves_a_recording_readable_up_to_its_last_flush() {
    let sandbox = Sandbox::new();
    let mut logger = sandbox.start_logger();
    let mut rig = Rig::open(&sandbox.ipc);
    rig.wait_for_logger(&mut logger, "READY", |b| b.state == process_state::READY);

    // Publish at about the rig's rate until the file on disk holds frames
    // (a flush has happened mid-run) and more than 300 ms have passed.
    let start = Instant::now();
    let mut tick = 0;
    let mut on_disk = 0;
    while on_disk == 0 || start.elapsed() < Duration::from_millis(300) {
        assert!(start.elapsed() < DEADLINE, "the logger never flushed");
        rig.tick(tick, true);
        tick += 1;
        std::thread::sleep(Duration::from_millis(1));
        if tick.is_multiple_of(50) {
            on_disk = Recording::read(sandbox.out()).map_or(0, |r| r.sensor.len());
        }
    }
    for _ in 0..50 {
        rig.tick(tick, true);
        tick += 1;
    }
    let status = logger.kill();
    assert!(!status.success());

    let bytes = std::fs::metadata(sandbox.out()).expect("recording").len();
    let rec = Recording::read(sandbox.out()).expect("a torn recording still reads");
    assert!(rec.torn_tail);
    assert!(rec.logger.is_none(), "no closing record");
    let n = rec.sensor.len();
    assert!(
        n >= on_disk && n as u64 <= tick,
        "{n} frames read, {on_disk} seen on disk, {tick} published"
    );
    assert_eq!(
        ticks(&rec.sensor),
        (0..n as u64).collect::<Vec<_>>(),
        "a gapless prefix of the run"
    );
    assert_eq!(
        rec.sensor[..],
        (0..n as u64).map(frame).collect::<Vec<_>>()[..]
    );
    eprintln!(
        "killed after {tick} ticks published ({:.2} s wall): {n} frames readable, {bytes} B, tail: {:?}",
        start.elapsed().as_secs_f64(),
        rec.tail_error
    );

    if let Some(py) = check_mcap_py(&sandbox.out(), true) {
        let py_frames = py["topics"]["rigstack/sensor"]["messages"]
            .as_u64()
            .unwrap_or(0);
        assert!(
            py_frames > 0 && py_frames <= n as u64,
            "python read {py_frames} frames, Rust {n}"
        );
    }
}

#[test]
fn sigterm_closes_the_file_with_the_lost_samples_counted_and_exits_0() {
    let sandbox = Sandbox::new();
    let mut logger = sandbox.start_logger();
    let mut rig = Rig::open(&sandbox.ipc);
    rig.wait_for_logger(&mut logger, "READY", |b| b.state == process_state::READY);

    // Ticks 40, 41 and 42 never get a sensor frame.
    for tick in 0..100 {
        rig.tick(tick, !(40..43).contains(&tick));
    }
    let beat = rig.wait_for_logger(&mut logger, "RUNNING at tick 99", |b| b.tick == 99);
    assert_eq!(beat.state, process_state::RUNNING);
    assert_eq!(beat.lost_samples, 3);
    logger.signal("TERM");
    let status = logger.wait_exit();
    assert!(
        status.success(),
        "rig-logger exit {status}: {}",
        sandbox.logger_log()
    );
    assert!(
        sandbox.logger_log().contains("samples lost"),
        "a warning on the gap"
    );

    let rec = Recording::read(sandbox.out()).expect("recording reads");
    assert!(!rec.torn_tail);
    let meta = rec.logger.as_ref().expect("logger metadata");
    assert_eq!(meta.end, "stopped");
    assert_eq!(meta.topics[ipc::SENSOR.name].lost, 3);
    assert_eq!(meta.topics[ipc::SENSOR.name].messages, 97);
    assert_eq!(meta.topics[ipc::ACTUATOR.name].lost, 0);
    assert_eq!(meta.total_lost(), 3);
    assert_eq!(rec.incomplete_ticks(), 0, "no frame without its commands");
    let config = RigConfig::load(repo("config/rig.toml"), &[]).expect("config");
    assert_eq!(rec.tick_records(&config).len(), 97);
}
