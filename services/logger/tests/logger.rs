//! `rig-logger` as the launcher runs it: the real binary on real iceoryx2
//! services, fed by this test acting as the other processes.
//!
//! Nothing here asserts wall-clock timing: waits have generous deadlines that
//! only turn a hang into a failure.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use rig_config::RigConfig;
use rig_msgs::ControllerKind;
use rig_msgs::topics;
use rig_msgs::{
    ActuatorCommand, BrakeCommand, BrakeSelect, EmulatorState, Heartbeat, SafetyState, SensorFrame,
    SequenceState, process_state, role, slot, slot_event, status,
};
use rig_node::ipc::{IpcSettings, Receiver, Sender};
use rig_node::process::Heartbeats;
use rig_recording::{
    GAP_TOPIC, Recording, RecordingGap, RecordingWriter, TICK_TOPICS, gap_reason, merge_segments,
    part_path,
};

/// Only turns a hang into a failure; never a timing requirement.
const DEADLINE: Duration = Duration::from_secs(60);
const RATE_HZ: f64 = 1000.0;

fn repo(path: &str) -> PathBuf {
    rig_testkit::workspace_root().join(path)
}

/// One test's own iceoryx2 prefix and root, and a directory for its files;
/// all removed on drop.
struct Sandbox {
    ipc: IpcSettings,
    dir: tempfile::TempDir,
}

impl Sandbox {
    fn new() -> Self {
        Sandbox {
            ipc: rig_testkit::isolation("rl"),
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
        self.start_logger_to(&self.out(), &self.log())
    }

    /// A logger incarnation writing `out`, logging to `log`.
    fn start_logger_to(&self, out: &Path, log: &Path) -> Logger {
        let log = std::fs::File::create(log).expect("log file");
        let child = Command::new(rig_testkit::binary("rig-logger"))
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
            .arg(out)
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
        rig_testkit::remove_ipc_files(&self.ipc);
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
    /// A second braking controller's port (slot 1).
    shadow_brake: Sender<BrakeCommand>,
    brake_select: Sender<BrakeSelect>,
    sequence: Sender<SequenceState>,
    safety: Sender<SafetyState>,
    beats: Heartbeats,
    heartbeat_rx: Receiver<Heartbeat>,
    // Dropped last: the ports above belong to it.
    _node: rig_node::ipc::IpcNode,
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
            sensor: Sender::open(&node, topics::SENSOR).expect("sensor"),
            actuator: Sender::open(&node, topics::ACTUATOR).expect("actuator"),
            emulator: Sender::open(&node, topics::EMULATOR).expect("emulator"),
            brake: Sender::open(&node, topics::BRAKE).expect("brake"),
            shadow_brake: Sender::open(&node, topics::BRAKE).expect("second brake publisher"),
            brake_select: Sender::open(&node, topics::BRAKE_SELECT).expect("brake select"),
            sequence: Sender::open(&node, topics::SEQUENCE).expect("sequence"),
            safety: Sender::open(&node, topics::SAFETY).expect("safety"),
            beats: Heartbeats::open(&node, role::PLANT).expect("heartbeats"),
            heartbeat_rx: Receiver::open(&node, topics::HEARTBEAT, topics::LOGGER_BUFFER)
                .expect("heartbeat receiver"),
            _node: node,
        }
    }

    /// Tick `tick` of every topic, the sensor frame first (as the plant does).
    fn tick(&mut self, tick: u64, with_sensor: bool) {
        self.tick_with_slot(tick, with_sensor, 0, slot_event::NONE);
    }

    /// Like `tick`, with the watchdog's decision applying `brake_slot`
    /// (`slot_event`: what the decision changed at this tick).
    fn tick_with_slot(&mut self, tick: u64, with_sensor: bool, brake_slot: u8, slot_event: u8) {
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
                brake_slot,
                active_slot: brake_slot,
                standby_slot: slot::NONE,
                slot_event,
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

/// `tools/check_mcap.py` on `file`, which must pass; its JSON report.
fn check_mcap_py(file: &Path, allow_torn: bool) -> serde_json::Value {
    let (code, report) = check_mcap_py_status(file, allow_torn);
    assert_eq!(code, 0, "check_mcap.py failed: {report}");
    report
}

/// `tools/check_mcap.py`'s exit code and JSON report, run by the tests'
/// Python (`rig_testkit::python`, which has `mcap`).
fn check_mcap_py_status(file: &Path, allow_torn: bool) -> (i32, serde_json::Value) {
    let mut cmd = Command::new(rig_testkit::python());
    cmd.arg(repo("tools/check_mcap.py"));
    if allow_torn {
        cmd.arg("--allow-torn");
    }
    let out = cmd.arg(file).output().expect("the tests' python runs");
    let code = out.status.code().unwrap_or(-1);
    let report = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "check_mcap.py (exit {code}) prints no JSON ({e}): {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (code, report)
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
    assert_eq!(meta.topics[topics::SENSOR.name].messages, TICKS + 1);
    assert_eq!(meta.topics[topics::ACTUATOR.name].messages, TICKS);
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

    let py = check_mcap_py(&sandbox.out(), false);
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

    let py = check_mcap_py(&sandbox.out(), true);
    let py_frames = py["topics"]["rigstack/sensor"]["messages"]
        .as_u64()
        .unwrap_or(0);
    assert!(
        py_frames > 0 && py_frames <= n as u64,
        "python read {py_frames} frames, Rust {n}"
    );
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
    assert_eq!(meta.topics[topics::SENSOR.name].lost, 3);
    assert_eq!(meta.topics[topics::SENSOR.name].messages, 97);
    assert_eq!(meta.topics[topics::ACTUATOR.name].lost, 0);
    assert_eq!(meta.total_lost(), 3);
    assert_eq!(rec.incomplete_ticks(), 0, "no frame without its commands");
    let config = RigConfig::load(repo("config/rig.toml"), &[]).expect("config");
    assert_eq!(rec.tick_records(&config).len(), 97);
    // No silent loss: the gap is in the file.
    assert_eq!(
        rec.gaps,
        vec![RecordingGap::new(
            topics::SENSOR.name,
            40,
            42,
            gap_reason::NOT_RECEIVED
        )]
    );
    let py = check_mcap_py(&sandbox.out(), false);
    assert_eq!(py["continuity"]["rigstack/sensor"]["missing_ticks"], 3);
    assert_eq!(py["unrecorded_gap_ticks"], 0);
}

#[test]
fn the_logger_records_both_brake_slots_the_selection_and_the_swap() {
    const TICKS: u64 = 400;
    const SHADOW_FROM: u64 = 100;
    const SWAP_AT: u64 = 250;
    // The shadow trails the active controller by a few ticks.
    const SHADOW_LAG: u64 = 5;
    let sandbox = Sandbox::new();
    let mut logger = sandbox.start_logger();
    let mut rig = Rig::open(&sandbox.ipc);
    rig.wait_for_logger(&mut logger, "READY", |b| b.state == process_state::READY);

    let shadow = |tick: u64| BrakeCommand {
        tick,
        time_s: tick as f64 / RATE_HZ,
        supply_pressure_bar: 120.0,
        pressure_demand_bar: 70.0,
        controller: ControllerKind::SlipRegulator as u8,
        valves: if tick.is_multiple_of(4) { 1 } else { 0 },
        phase: 2,
        slot: 1,
        ..Default::default()
    };
    let select = BrakeSelect {
        sequence: 1,
        from_tick: SWAP_AT,
        active_slot: 1,
        standby_slot: 0,
        ..Default::default()
    };
    for tick in 0..TICKS {
        // The watchdog's decision: the selection takes effect at SWAP_AT.
        let (applied, event) = match tick {
            SWAP_AT => (1, slot_event::SWITCHED),
            t if t > SWAP_AT => (1, slot_event::NONE),
            _ => (0, slot_event::NONE),
        };
        rig.tick_with_slot(tick, true, applied, event);
        if tick >= SHADOW_FROM + SHADOW_LAG {
            rig.shadow_brake
                .send(shadow(tick - SHADOW_LAG))
                .expect("send");
        }
        if tick == SWAP_AT - 50 {
            rig.brake_select.send(select).expect("send");
        }
    }
    for tick in TICKS - SHADOW_LAG..TICKS {
        rig.shadow_brake.send(shadow(tick)).expect("send");
    }
    rig.wait_for_logger(&mut logger, "RUNNING at the last tick", |b| {
        b.state == process_state::RUNNING && b.tick == TICKS - 1
    });
    rig.finish(TICKS);
    let status = logger.wait_exit();
    assert!(
        status.success(),
        "rig-logger exit {status}: {}",
        sandbox.logger_log()
    );

    let rec = Recording::read(sandbox.out()).expect("recording reads");
    assert_eq!(rec.brake_select, vec![select]);
    let slot_ticks = |slot: u8| rec.brake.iter().filter(|b| b.slot == slot).count() as u64;
    assert_eq!(slot_ticks(0), TICKS);
    assert_eq!(slot_ticks(1), TICKS - SHADOW_FROM);
    let meta = rec.logger.as_ref().expect("logger metadata");
    assert_eq!(
        meta.topics[topics::BRAKE.name].lost,
        0,
        "a lagging slot loses nothing"
    );
    assert_eq!(meta.topics[topics::BRAKE_SELECT.name].messages, 1);
    assert!(rec.gaps.is_empty(), "{:?}", rec.gaps);

    let swaps = rec.controller_swaps();
    assert_eq!(swaps.len(), 1, "{swaps:?}");
    assert_eq!(
        (
            swaps[0].tick,
            swaps[0].from_slot,
            swaps[0].to_slot,
            swaps[0].from_controller.as_str(),
            swaps[0].to_controller.as_str(),
            swaps[0].selected
        ),
        (SWAP_AT, 0, 1, "rule_based", "slip_regulator", true)
    );
    let shadow_runs = rec.shadow_comparison();
    assert_eq!(shadow_runs.len(), 1, "{shadow_runs:?}");
    assert_eq!(
        (shadow_runs[0].first_tick, shadow_runs[0].last_tick),
        (SHADOW_FROM, TICKS - 1)
    );
    // Slot 0 holds (valves 1) throughout; the shadow holds on every 4th tick.
    assert_eq!(shadow_runs[0].valve_agreement, 0.25);
    let config = RigConfig::load(repo("config/rig.toml"), &[]).expect("config");
    let records = rec.tick_records(&config);
    assert_eq!(records.len() as u64, TICKS);
    assert_eq!(
        records[SWAP_AT as usize - 1].controller,
        ControllerKind::RuleBased
    );
    assert_eq!(
        records[SWAP_AT as usize].controller,
        ControllerKind::SlipRegulator
    );
    assert_eq!(records[SWAP_AT as usize].pressure_demand_bar, 70.0);

    let py = check_mcap_py(&sandbox.out(), false);
    assert_eq!(py["unrecorded_gap_ticks"], 0);
    let swaps = py["swaps"].as_array().expect("swaps");
    assert_eq!(swaps.len(), 1);
    assert_eq!(swaps[0]["tick"], SWAP_AT);
    assert_eq!(swaps[0]["from_slot"], 0);
    assert_eq!(swaps[0]["to_slot"], 1);
    assert_eq!(swaps[0]["selected"], true, "the decision says SWITCHED");
    assert_eq!(swaps[0]["to_controller"], "slip_regulator");
    assert_eq!(py["topics"]["rigstack/brake_select"]["messages"], 1);
}

#[test]
fn a_logger_killed_mid_run_and_restarted_leaves_parts_that_merge_with_the_gap_recorded() {
    let sandbox = Sandbox::new();
    let dir = sandbox.dir.path();
    let part0 = part_path(dir, 0);
    let part1 = part_path(dir, 1);
    let mut logger = sandbox.start_logger_to(&part0, &dir.join("logger.part00.log"));
    let mut rig = Rig::open(&sandbox.ipc);
    rig.wait_for_logger(&mut logger, "READY", |b| b.state == process_state::READY);

    // Run until part 0 on disk holds frames (a flush has happened), then a
    // little more, then SIGKILL.
    let start = Instant::now();
    let mut tick = 0;
    let mut on_disk = 0;
    while on_disk == 0 {
        assert!(start.elapsed() < DEADLINE, "the logger never flushed");
        rig.tick(tick, true);
        tick += 1;
        std::thread::sleep(Duration::from_millis(1));
        if tick.is_multiple_of(50) {
            on_disk = Recording::read(&part0).map_or(0, |r| r.sensor.len());
        }
    }
    for _ in 0..50 {
        rig.tick(tick, true);
        tick += 1;
    }
    assert!(!logger.kill().success());
    let killed_at = tick;

    // The run goes on without a logger, then the supervisor starts part 1.
    for _ in 0..100 {
        rig.tick(tick, true);
        tick += 1;
    }
    let mut logger = sandbox.start_logger_to(&part1, &dir.join("logger.part01.log"));
    let pid = logger.pid();
    rig.wait_for_logger(&mut logger, "the new logger READY", |b| {
        b.pid == pid && b.state == process_state::READY
    });
    let restarted_at = tick;
    let end = tick + 300;
    while tick < end {
        rig.tick(tick, true);
        tick += 1;
    }
    rig.wait_for_logger(&mut logger, "RUNNING at the last tick", |b| {
        b.pid == pid && b.state == process_state::RUNNING && b.tick == end - 1
    });
    rig.finish(end);
    let status = logger.wait_exit();
    assert!(status.success(), "rig-logger part 1 exit {status}");

    let torn = Recording::read(&part0).expect("part 0 reads");
    assert!(torn.torn_tail);
    let second = Recording::read(&part1).expect("part 1 reads");
    assert!(!second.torn_tail);
    assert!(
        second.gaps.is_empty(),
        "a restarted logger counts no gap before its first tick"
    );
    assert_eq!(second.logger.as_ref().map(|m| m.total_lost()), Some(0));
    let first_after = second.sensor[0].tick;
    assert!(
        first_after >= restarted_at,
        "{first_after} < {restarted_at}"
    );

    let merged_path = dir.join("recording.mcap");
    let report = merge_segments(&[part0.clone(), part1.clone()], &merged_path).expect("merges");
    assert_eq!(report.parts, 2);
    assert_eq!(report.torn_parts, vec![0]);
    let rec = Recording::read(&merged_path).expect("merged recording reads");
    assert!(!rec.torn_tail, "{:?}", rec.tail_error);
    assert_eq!(rec.gaps, report.gaps);

    // Every frame of both parts, in order.
    assert_eq!(
        ticks(&rec.sensor),
        [ticks(&torn.sensor), ticks(&second.sensor)].concat()
    );
    let last_before = torn
        .sensor
        .last()
        .map(|f| f.tick)
        .expect("part 0 has frames");
    let sensor_gap = rec
        .gaps
        .iter()
        .find(|g| g.topic == topics::SENSOR.name)
        .expect("a sensor gap record");
    assert_eq!(
        *sensor_gap,
        RecordingGap::new(
            topics::SENSOR.name,
            last_before + 1,
            first_after - 1,
            gap_reason::TORN
        )
    );
    assert!(
        sensor_gap.first_missing_tick <= killed_at
            && sensor_gap.last_missing_tick >= killed_at + 99,
        "the ticks published while no logger ran are in the gap: {sensor_gap:?}, killed at {killed_at}"
    );
    for topic in TICK_TOPICS {
        assert!(
            rec.gaps
                .iter()
                .any(|g| g.topic == topic && g.reason == gap_reason::TORN),
            "{topic} has its gap record"
        );
    }
    let meta = rec.logger.as_ref().expect("merged logger record");
    assert_eq!(meta.end, "run_complete");
    assert_eq!(
        meta.topics[topics::SENSOR.name].lost,
        sensor_gap.missing_ticks
    );
    assert_eq!(rec.metadata["rigstack.logger.part00"]["part.torn"], "true");
    assert_ne!(
        rec.metadata["rigstack.run.part00"]["logger_pid"],
        rec.metadata["rigstack.run.part01"]["logger_pid"]
    );
    let config = RigConfig::load(repo("config/rig.toml"), &[]).expect("config");
    let records = rec.tick_records(&config);
    assert!(
        rec.incomplete_ticks() <= 1,
        "at most the tick the kill cut in half"
    );
    assert!(records.iter().all(|r| !sensor_gap.covers(r.tick)));
    assert_eq!(records.last().map(|r| r.tick), Some(end - 1));
    eprintln!(
        "killed at tick {killed_at}, restarted at {restarted_at}: gap {}..={} ({} ticks); merged {} messages",
        sensor_gap.first_missing_tick,
        sensor_gap.last_missing_tick,
        sensor_gap.missing_ticks,
        report.messages
    );

    let py = check_mcap_py(&merged_path, false);
    assert_eq!(py["torn"], false);
    assert_eq!(py["unrecorded_gap_ticks"], 0, "{}", py["continuity"]);
    assert_eq!(
        py["continuity"]["rigstack/sensor"]["missing_ticks"],
        sensor_gap.missing_ticks
    );
    let py_gaps = py["gaps"].as_array().expect("gaps");
    assert_eq!(py_gaps.len(), rec.gaps.len());
    assert!(py_gaps.iter().any(|g| g["topic"] == "rigstack/sensor"
        && g["reason"] == "logger killed; part torn"
        && g["first_missing_tick"] == sensor_gap.first_missing_tick));
    assert_eq!(
        py["topics"]["rigstack/sensor"]["messages"],
        rec.sensor.len() as u64
    );
}

#[test]
fn check_mcap_fails_on_missing_ticks_without_a_gap_record() {
    let dir = tempfile::tempdir().expect("temp dir");
    let write = |path: &Path, with_gap_record: bool| {
        let mut writer = RecordingWriter::create(path).expect("create");
        for tick in (0..100).filter(|t| !(30..35).contains(t)) {
            writer.write(&frame(tick)).expect("write");
            if tick == 35 && with_gap_record {
                writer
                    .write_gap(&RecordingGap::new(
                        topics::SENSOR.name,
                        30,
                        34,
                        gap_reason::NOT_RECEIVED,
                    ))
                    .expect("gap");
            }
        }
        writer
            .finish()
            .expect("finish")
            .into_inner()
            .expect("flush");
    };
    let silent = dir.path().join("silent.mcap");
    let recorded = dir.path().join("recorded.mcap");
    write(&silent, false);
    write(&recorded, true);
    let (code, report) = check_mcap_py_status(&silent, false);
    assert_eq!(code, 3, "{report}");
    assert_eq!(
        report["continuity"]["rigstack/sensor"]["unrecorded"],
        serde_json::json!([[30, 34]])
    );
    let (code, report) = check_mcap_py_status(&recorded, false);
    assert_eq!(code, 0, "{report}");
    assert_eq!(report["topics"][GAP_TOPIC]["messages"], 1);
    assert_eq!(report["gaps"][0]["missing_ticks"], 5);
}

#[test]
fn check_mcap_like_the_rust_reader_refuses_a_safety_state_without_the_decision() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("no-decision.mcap");
    let mut writer = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&path).expect("create"),
    ))
    .expect("writer");
    let channel = writer
        .add_channel(0, topics::SAFETY.name, "json", &Default::default())
        .expect("channel");
    // A safety state as an older watchdog wrote it: no `slot_event`, so no
    // decision to read (and no slot to assume).
    let message = serde_json::json!({
        "tick": 0, "time_s": 0.0, "trip_tick": 0, "trip_value": 0.0, "trip_reason": 0,
        "tripped": 0, "brake_slot": 0, "padding": [0, 0, 0, 0, 0, 0, 0],
    });
    writer
        .write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: 0,
                log_time: 0,
                publish_time: 0,
            },
            &serde_json::to_vec(&message).expect("json"),
        )
        .expect("write");
    writer.finish().expect("finish");
    drop(writer);

    assert!(
        matches!(
            Recording::read(&path),
            Err(rig_recording::RecordingError::Decode { .. })
        ),
        "the Rust reader refuses it"
    );
    let out = Command::new(rig_testkit::python())
        .arg(repo("tools/check_mcap.py"))
        .arg(&path)
        .output()
        .expect("the tests' python runs");
    assert_eq!(
        out.status.code(),
        Some(2),
        "a decode failure: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("slot_event"));
}
