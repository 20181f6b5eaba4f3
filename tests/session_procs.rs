//! The process side of a session (issue 14): the tick owner (rig-plant),
//! the emulator and the watchdog started once with `--session-runs`, and
//! per run a braking controller and a logger, driven by a small
//! supervisor stand-in here (PREPARE, START, STOP over `RunControl`, the
//! heartbeats read back).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use rig_analysis::sim::Simulation;
use rig_analysis::summary::Summary;
use rig_config::ConfigSource;
use rig_config::scenario::Scenario;
use rig_msgs::topics::{HEARTBEAT, RUN_CONTROL, SENSOR};
use rig_msgs::{
    Heartbeat, IDLE_TICK_BASE, RunControl, SensorFrame, is_idle_tick, process_state, role,
    run_command, status,
};
use rig_node::ipc::{IpcSettings, Receiver, Sender};
use rig_node::process::{Corner, RunSpec};
use rig_recording::Recording;

#[allow(unused_imports)] // The helpers this file does not use.
mod common;

use common::workspace_root;

const SCENARIO: &str = "config/scenarios/abs-stop.toml";
const PERSISTENT: [(&str, u8); 3] = [
    ("rig-watchdog", role::WATCHDOG),
    ("rig-emulator", role::EMULATOR),
    ("rig-plant", role::PLANT),
];
/// Generous: a loaded 2-vCPU machine; never a timing assertion.
const WAIT: Duration = Duration::from_secs(120);

struct SessionSet {
    ipc: IpcSettings,
    clock: &'static str,
    runs_dir: tempfile::TempDir,
    out: tempfile::TempDir,
    persistent: Vec<(u8, Child)>,
    _node: rig_node::ipc::IpcNode,
    control: Sender<RunControl>,
    beats: Receiver<Heartbeat>,
    sequence: u64,
    /// The newest beat of each role.
    newest: [Option<Heartbeat>; role::COUNT],
}

fn args(ipc: &IpcSettings, clock: &str) -> Vec<String> {
    args_on(ipc, clock, SCENARIO)
}

/// The arguments of a process on `scenario` (relative to the root).
fn args_on(ipc: &IpcSettings, clock: &str, scenario: &str) -> Vec<String> {
    [
        "--config",
        "config/rig.toml",
        "--scenario",
        scenario,
        "--clock",
        clock,
        "--ipc-prefix",
        &ipc.prefix,
        "--ipc-root",
        &ipc.root,
    ]
    .map(str::to_owned)
    .to_vec()
}

fn spawn(binary: &str, args: &[String], log: &Path) -> Child {
    let log = std::fs::File::create(log).expect("log file");
    Command::new(rig_testkit::binary(binary))
        .current_dir(workspace_root())
        .args(args)
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .expect("binary starts")
}

impl SessionSet {
    fn start(clock: &'static str) -> Self {
        let ipc = common::isolation("sp");
        let runs_dir = tempfile::tempdir().expect("tempdir");
        let out = tempfile::tempdir().expect("tempdir");
        let node = ipc.node("session_test").expect("node");
        let control = Sender::<RunControl>::open(&node, RUN_CONTROL).expect("control");
        let beats = Receiver::<Heartbeat>::open(&node, HEARTBEAT, 256).expect("beats");
        let mut set = SessionSet {
            ipc,
            clock,
            runs_dir,
            out,
            persistent: Vec::new(),
            _node: node,
            control,
            beats,
            sequence: 0,
            newest: [None; role::COUNT],
        };
        for (binary, role) in PERSISTENT {
            let mut a = args(&set.ipc, clock);
            a.push("--session-runs".to_owned());
            a.push(set.runs_dir.path().display().to_string());
            let log = set.out.path().join(format!("{binary}.log"));
            set.persistent.push((role, spawn(binary, &a, &log)));
            set.await_beat(role, |b| b.state == process_state::IDLE, "idle");
        }
        set
    }

    fn log(&self, binary: &str) -> String {
        std::fs::read_to_string(self.out.path().join(format!("{binary}.log"))).unwrap_or_default()
    }

    fn send(&mut self, command: u8, run: u16) {
        self.sequence += 1;
        self.control
            .send(RunControl::new(self.sequence, command, run))
            .expect("send");
    }

    fn await_beat(&mut self, role: u8, want: impl Fn(&Heartbeat) -> bool, what: &str) -> Heartbeat {
        let deadline = Instant::now() + WAIT;
        loop {
            while let Some(b) = self.beats.try_receive().expect("beats") {
                if let Some(slot) = self.newest.get_mut(usize::from(b.role)) {
                    *slot = Some(b);
                }
                if b.role == role && want(&b) {
                    return b;
                }
            }
            assert!(
                Instant::now() < deadline,
                "no {what} beat from {}; newest: {:?}\nplant: {}\nemulator: {}\nwatchdog: {}",
                role::name(role),
                self.newest[usize::from(role)],
                self.log("rig-plant"),
                self.log("rig-emulator"),
                self.log("rig-watchdog"),
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn pid(&self, role: u8) -> u32 {
        self.persistent
            .iter()
            .find(|(r, _)| *r == role)
            .map(|(_, c)| c.id())
            .expect("started")
    }

    /// Run `run` of `scenario` (relative to the root): PREPARE, the per-run
    /// processes, START, to DONE; returns the run's recording.
    fn run(&mut self, run: u16, scenario: &str) -> PathBuf {
        self.run_from(run, scenario, Corner::Carried)
    }

    /// [`Self::run`] with its corner `corner`; the per-run processes run
    /// on `scenario`, as a supervisor starts them.
    fn run_from(&mut self, run: u16, scenario: &str, corner: Corner) -> PathBuf {
        RunSpec {
            scenario: workspace_root().join(scenario),
            set: Vec::new(),
            corner,
        }
        .write(self.runs_dir.path(), run)
        .expect("spec");
        self.send(run_command::PREPARE, run);
        for (_, role) in PERSISTENT {
            self.await_beat(
                role,
                |b| b.state == process_state::READY && b.run == run,
                "READY for the run",
            );
        }
        let recording = self.out.path().join(format!("run-{run}.mcap"));
        let mut logger_args = args_on(&self.ipc, self.clock, scenario);
        logger_args.push("--out".to_owned());
        logger_args.push(recording.display().to_string());
        let logger_log = self.out.path().join(format!("logger-{run}.log"));
        let mut logger = spawn("rig-logger", &logger_args, &logger_log);
        self.await_beat(
            role::LOGGER,
            |b| b.state == process_state::READY,
            "logger READY",
        );
        let brake_log = self.out.path().join(format!("brake-{run}.log"));
        let brake_args = args_on(&self.ipc, self.clock, scenario);
        let mut brake = spawn("rig-brake", &brake_args, &brake_log);
        self.await_beat(
            role::BRAKE,
            |b| b.state == process_state::READY,
            "brake READY",
        );
        self.send(run_command::START, run);
        self.await_beat(
            role::PLANT,
            |b| b.state == process_state::DONE && b.run == run,
            "plant DONE",
        );
        for (name, child) in [("rig-brake", &mut brake), ("rig-logger", &mut logger)] {
            let status = wait_exit(child);
            assert_eq!(status, Some(0), "{name} of run {run} exits 0");
        }
        self.await_beat(
            role::PLANT,
            |b| b.state == process_state::IDLE && b.run == run,
            "plant IDLE after the run",
        );
        recording
    }

    /// STOP: every persistent process exits 0.
    fn down(mut self) {
        self.send(run_command::STOP, 0);
        for (role, child) in &mut self.persistent {
            assert_eq!(
                wait_exit(child),
                Some(0),
                "{} exits 0 on STOP",
                role::name(*role)
            );
        }
        rig_testkit::remove_isolation(&self.ipc);
    }
}

impl Drop for SessionSet {
    fn drop(&mut self) {
        for (_, child) in &mut self.persistent {
            let _ = child.kill();
            let _ = child.wait();
        }
        rig_testkit::remove_isolation(&self.ipc);
    }
}

fn wait_exit(child: &mut Child) -> Option<i32> {
    let deadline = Instant::now() + WAIT;
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            return status.code();
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            return None;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn config_and_scenario() -> (rig_config::RigConfig, Scenario) {
    config_and_scenario_of(SCENARIO)
}

fn config_and_scenario_of(scenario: &str) -> (rig_config::RigConfig, Scenario) {
    let scenario = Scenario::load(workspace_root().join(scenario)).expect("scenario");
    let source = ConfigSource::read(workspace_root().join("config/rig.toml")).expect("config");
    let config = scenario.rig_config(&source, &[]).expect("valid");
    (config, scenario)
}

fn summary(recording: &Recording) -> Summary {
    let (config, scenario) = config_and_scenario();
    Summary::from_records(&recording.tick_records(&config), &config, &scenario)
}

fn stopping_distance_m(summary: &Summary) -> f64 {
    serde_json::to_value(summary).expect("json")["stopping_distance_m"]
        .as_f64()
        .expect("a stop was made")
}

#[test]
fn two_lockstep_runs_in_a_session_keep_the_processes_and_carry_the_corner_over() {
    let mut set = SessionSet::start("lockstep");
    let pids = (set.pid(role::PLANT), set.pid(role::EMULATOR));
    // A run whose spec is missing is refused by each, naming the file, and
    // the set stays up, idle, for the next.
    set.send(run_command::PREPARE, 9);
    for (_, role) in PERSISTENT {
        set.await_beat(
            role,
            |b| b.state == process_state::FAILED && b.run == 9,
            "FAILED for a missing spec",
        );
    }
    assert!(
        set.log("rig-plant").contains("run-9.toml"),
        "{}",
        set.log("rig-plant")
    );
    let first = Recording::read(set.run(1, SCENARIO)).expect("run 1 recording");
    let second = Recording::read(set.run(2, SCENARIO)).expect("run 2 recording");
    // The same processes served both runs: none exited in between.
    for (_, child) in &mut set.persistent {
        assert_eq!(
            child.try_wait().expect("wait"),
            None,
            "still up after two runs"
        );
    }
    assert_eq!((set.pid(role::PLANT), set.pid(role::EMULATOR)), pids);
    let plant_pids = |r: &Recording| {
        r.heartbeat
            .iter()
            .filter(|b| b.role == role::PLANT)
            .map(|b| b.pid)
            .collect::<std::collections::BTreeSet<_>>()
    };
    assert_eq!(
        plant_pids(&first),
        plant_pids(&second),
        "one plant for both runs"
    );
    set.down();

    // Run 1 starts from the same fresh corner as a `rig test`: the
    // in-process runner (which a lockstep `rig test` reproduces bit for
    // bit, tests/process_set) gives the same stop.
    let (config, scenario) = config_and_scenario();
    let records = Simulation::new(config.clone(), &scenario).run(|_, _| {});
    let reference = Summary::from_records(&records, &config, &scenario);
    let run1 = summary(&first);
    assert_eq!(
        stopping_distance_m(&run1).to_bits(),
        stopping_distance_m(&reference).to_bits(),
        "run 1 is a fresh abs-stop"
    );

    // Run 2 starts where run 1 left the corner: its first frame's vertical
    // state is run 1's last frame's (the run-complete frame; lockstep idle
    // freezes the plant), and it starts at tick 0 at the run's speed.
    let last = first.sensor.last().expect("run 1 frames");
    assert_ne!(last.status & status::RUN_COMPLETE, 0);
    let start = second.sensor.first().expect("run 2 frames");
    assert_eq!(start.tick, 0);
    assert_eq!(
        start.actuator_position_m.to_bits(),
        last.actuator_position_m.to_bits()
    );
    assert_eq!(
        start.actuator_velocity_m_per_s.to_bits(),
        last.actuator_velocity_m_per_s.to_bits()
    );
    assert_eq!(
        start.load_cell_force_n.to_bits(),
        last.load_cell_force_n.to_bits()
    );
    let fresh_start = first.sensor.first().expect("run 1 frames");
    assert_eq!(start.drum_speed_m_per_s, fresh_start.drum_speed_m_per_s);
    assert_eq!(start.drum_distance_m, 0.0);
    assert_ne!(
        start.actuator_position_m.to_bits(),
        fresh_start.actuator_position_m.to_bits(),
        "run 1 ended with the corner elsewhere than its fresh start"
    );

    // The stop itself differs only through the corner's starting state:
    // run 2 starts with the plate, suspension and tire where run 1 left
    // them (not at the static equilibrium with the scenario's plate offset)
    // and the emulated mass moving, which the hold-speed phase settles
    // almost entirely (measured: 16 um of 36.56 m).
    let (d1, d2) = (
        stopping_distance_m(&run1),
        stopping_distance_m(&summary(&second)),
    );
    eprintln!("stopping distance: run 1 {d1} m, run 2 {d2} m");
    assert!(
        (d1 - d2).abs() <= 1e-3,
        "run 2's stop {d2} m within 1 mm of run 1's {d1} m"
    );
}

/// The next `count` frames the set publishes.
fn frames(set: &SessionSet, count: usize) -> Vec<SensorFrame> {
    let node = set.ipc.node("idle_probe").expect("node");
    let sensor = Receiver::<SensorFrame>::open(&node, SENSOR, 64).expect("sensor");
    let mut frames = Vec::new();
    let deadline = Instant::now() + WAIT;
    while frames.len() < count {
        assert!(Instant::now() < deadline, "no idle frames between runs");
        sensor.wait(Duration::from_millis(10)).expect("wait");
        while let Some(f) = sensor.try_receive().expect("frames") {
            frames.push(f);
        }
    }
    frames
}

#[test]
fn a_realtime_session_ticks_idle_frames_between_runs_and_records_none_of_them() {
    let mut set = SessionSet::start("realtime");
    set.run(1, SCENARIO);
    // Between runs the owner ticks on: idle frames, in the idle tick space,
    // their time on the idle clock (from the session's first idle tick).
    let idle = frames(&set, 20);
    let rate_hz = config_and_scenario().0.emulation.rate_hz;
    for f in &idle {
        assert!(
            is_idle_tick(f.tick) && f.tick >= IDLE_TICK_BASE,
            "tick {}",
            f.tick
        );
        assert_ne!(f.status & status::IDLE, 0);
        assert_eq!(f.time_s, (f.tick - IDLE_TICK_BASE) as f64 / rate_hz);
    }
    assert!(
        idle.windows(2).all(|w| w[1].tick > w[0].tick),
        "idle ticks count on"
    );
    // The owner's beats say IDLE with the idle tick it handled.
    let beat = set.await_beat(
        role::PLANT,
        |b| b.state == process_state::IDLE && b.tick > idle[0].tick,
        "idle-tick",
    );
    assert!(is_idle_tick(beat.tick), "tick {}", beat.tick);
    let second = Recording::read(set.run(2, SCENARIO)).expect("run 2 recording");
    let after = frames(&set, 1);
    assert!(
        after.iter().all(|f| f.tick > beat.tick),
        "idle ticks count on over the session, across runs"
    );
    let plant_log = set.log("rig-plant");
    set.down();
    assert_eq!(
        plant_log.matches(rig_tick::LATENCY_LINE_MARKER).count(),
        2,
        "one latency line per run: {plant_log}"
    );
    assert_eq!(
        second.sensor.first().map(|f| f.tick),
        Some(0),
        "run 2 starts at tick 0"
    );
    assert!(
        second
            .sensor
            .iter()
            .all(|f| !is_idle_tick(f.tick) && f.status & status::IDLE == 0)
    );
    assert!(second.actuator.iter().all(|m| !is_idle_tick(m.tick)));
    assert!(second.emulator.iter().all(|m| !is_idle_tick(m.tick)));
    assert!(second.safety.iter().all(|m| !is_idle_tick(m.tick)));
    assert!(
        second
            .heartbeat
            .iter()
            .all(|b| !is_idle_tick(b.tick) && b.state != process_state::IDLE),
        "no idle heartbeat recorded"
    );
    assert!(second.sensor.len() > 100, "run 2 ran");
}

#[test]
fn three_lockstep_runs_from_a_reset_corner_each_equal_a_separate_rig_test_bit_for_bit() {
    const LOCKED_WHEEL: &str = "config/scenarios/locked-wheel.toml";
    let runs = [SCENARIO, LOCKED_WHEEL, SCENARIO];
    let mut set = SessionSet::start("lockstep");
    let session_dirs = tempfile::tempdir().expect("tempdir");
    let mut dirs = Vec::new();
    for (run, scenario) in (1..).zip(runs) {
        let recording = set.run_from(run, scenario, Corner::Reset);
        // The run as compare_runs reads a `rig test`'s directory: its
        // recording, and the summary the supervisor builds from it.
        let dir = session_dirs.path().join(format!("run-{run}"));
        std::fs::create_dir(&dir).expect("run dir");
        std::fs::rename(&recording, dir.join("recording.mcap")).expect("recording moved");
        let read = Recording::read(dir.join("recording.mcap")).expect("recording");
        let (config, scenario) = config_and_scenario_of(scenario);
        let summary = Summary::from_records(&read.tick_records(&config), &config, &scenario);
        let json = serde_json::to_string_pretty(&summary).expect("json");
        std::fs::write(dir.join("summary.json"), json).expect("summary written");
        dirs.push((dir, serde_json::to_value(&summary).expect("json")));
    }
    set.down();

    let references = tempfile::tempdir().expect("tempdir");
    for (scenario, tag) in [(SCENARIO, "rs-abs"), (LOCKED_WHEEL, "rs-lw")] {
        let out = references.path().join(tag);
        let output = common::rig_test_to_end(&workspace_root().join(scenario), &out, tag, &[]);
        assert!(
            output.status.success(),
            "rig test {scenario}: {}",
            String::from_utf8_lossy(&output.stderr)
        );
    }
    let reference = |scenario: &str| {
        let tag = if scenario == SCENARIO {
            "rs-abs"
        } else {
            "rs-lw"
        };
        references.path().join(tag)
    };
    for ((dir, summary), scenario) in dirs.iter().zip(runs) {
        let (code, report) = rig_testkit::compare_runs(&reference(scenario), dir);
        let keys = summary.as_object().expect("an object").len();
        eprintln!("{} against rig test {scenario}:\n{report}", dir.display());
        assert_eq!(
            code,
            0,
            "{} = rig test {scenario}:\n{report}",
            dir.display()
        );
        assert!(
            report.contains(&format!("summary: {keys} physics keys, 0 differ")),
            "every physics key compared: {report}"
        );
        assert!(
            report.contains("rigstack/sensor: ") && !report.contains("rigstack/sensor: 0 "),
            "the frames compared: {report}"
        );
    }
    // Each run's stop is made, and the runs differ from each other where
    // their scenarios do (so the comparison tells runs apart).
    let distance = |v: &serde_json::Value| v["stopping_distance_m"].as_f64();
    assert_eq!(distance(&dirs[0].1), distance(&dirs[2].1));
    assert!(distance(&dirs[0].1).is_some());
    assert_ne!(distance(&dirs[0].1), distance(&dirs[1].1));
}
