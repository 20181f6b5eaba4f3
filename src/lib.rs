//! The launcher behind `rig test`: starts the process set, runs one
//! scenario through it, shuts it down and writes the recording, summary and
//! plot.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use rig_shared::ipc::{self, HEARTBEAT, IpcSettings, RUN_CONTROL, Receiver, Sender};
use rig_shared::messages::{Heartbeat, RunControl, process_state, role, run_command, trip};
use rig_shared::process::{ProcessArgs, StopFlag};
use rig_shared::recording::Recording;
use rig_shared::summary::Summary;
use serde::Serialize;

/// The processes of an offline set, in start order, with their roles.
pub const OFFLINE_SET: [(&str, u8); 5] = [
    ("rig-logger", role::LOGGER),
    ("rig-watchdog", role::WATCHDOG),
    ("rig-emulator", role::EMULATOR),
    ("rig-brake", role::BRAKE),
    ("rig-plant", role::PLANT),
];

/// How long the set may take to report ready.
pub const READY_TIMEOUT: Duration = Duration::from_secs(20);
/// How long processes get to exit after the run before they are killed.
pub const EXIT_TIMEOUT: Duration = Duration::from_secs(10);

/// The first argument that makes `rig` run one service of the set.
pub const SERVICE_ARG: &str = "__service";

#[derive(Debug, Clone)]
pub struct TestRequest {
    pub process: ProcessArgs,
    pub out_dir: PathBuf,
    /// The `rig` executable: each service runs as `rig __service NAME ...`.
    pub launcher: PathBuf,
}

/// The summary of `rig test`: the in-process runner's keys plus the set's.
#[derive(Debug, Clone, Serialize)]
pub struct TestSummary {
    #[serde(flatten)]
    pub summary: Summary,
    pub clock: &'static str,
    /// Samples each topic's readers lost, by topic (from the logger).
    pub lost_samples: BTreeMap<String, u64>,
    /// Ticks the plant advanced without a command computed from their frame.
    pub deadline_misses: u64,
    /// The latched safety trip, if any.
    pub safety_trip: Option<SafetyTrip>,
    /// Exit status of each process.
    pub processes: BTreeMap<String, String>,
    pub recording_complete: bool,
    /// Wall time from the start command to the plant's exit, s.
    pub run_wall_s: f64,
    /// Simulated seconds per wall second over the run.
    pub real_time_factor: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SafetyTrip {
    pub reason: &'static str,
    pub tick: u64,
    pub value: f64,
}

struct Running {
    name: &'static str,
    role: u8,
    child: Child,
    status: Option<ExitStatus>,
}

/// Runs one test through the full process set.
pub fn run_test(request: &TestRequest, stop: &StopFlag) -> Result<TestSummary> {
    let (config, scenario) = request.process.load()?;
    std::fs::create_dir_all(&request.out_dir)
        .with_context(|| format!("creating {}", request.out_dir.display()))?;
    let logs = request.out_dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let recording_path = request.out_dir.join("recording.mcap");
    let settings = request.process.ipc();
    let cleaned = ipc::cleanup_dead_nodes(&settings)?;
    if cleaned > 0 {
        tracing::warn!(
            cleaned,
            "removed iceoryx2 resources of dead processes from an earlier run"
        );
    }

    let node = settings.node("launcher")?;
    let beats = Receiver::<Heartbeat>::open(&node, HEARTBEAT, 1024)?;
    let control = Sender::<RunControl>::open(&node, RUN_CONTROL)?;

    let mut set = Vec::new();
    for (name, role) in OFFLINE_SET {
        let mut args = request.process.to_args();
        if role == role::LOGGER {
            args.push("--out".to_owned());
            args.push(recording_path.display().to_string());
        }
        let log = File::create(logs.join(format!("{name}.log")))?;
        let child = Command::new(&request.launcher)
            .args([SERVICE_ARG, name])
            .args(&args)
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {name} from {}", request.launcher.display()))?;
        set.push(Running {
            name,
            role,
            child,
            status: None,
        });
    }

    let started = Instant::now();
    let outcome = supervise(&mut set, &beats, &control, stop);
    shut_down(&mut set);
    drop((beats, control, node));
    remove_ipc_files(&settings);
    let (last_beats, run_wall_s) = outcome?;
    let run_wall_s = run_wall_s.unwrap_or_else(|| started.elapsed().as_secs_f64());

    let recording = Recording::read(&recording_path)?;
    let records = recording.tick_records(&config);
    let summary = Summary::from_records(&records, &config, &scenario);
    let safety_trip = recording
        .safety
        .iter()
        .find(|s| s.tripped != 0)
        .map(|s| SafetyTrip {
            reason: trip::name(s.trip_reason),
            tick: s.trip_tick,
            value: s.trip_value,
        });
    let processes = set
        .iter()
        .map(|r| {
            let status = r.status.map_or("not reaped".to_owned(), |s| s.to_string());
            (r.name.to_owned(), status)
        })
        .collect();
    let test = TestSummary {
        summary,
        clock: request.process.clock.as_str(),
        lost_samples: recording
            .logger
            .as_ref()
            .map(|m| {
                m.topics
                    .iter()
                    .map(|(topic, counts)| (topic.clone(), counts.lost))
                    .collect()
            })
            .unwrap_or_default(),
        deadline_misses: last_beats
            .get(&role::PLANT)
            .map_or(0, |b| b.deadline_misses),
        safety_trip,
        processes,
        recording_complete: !recording.torn_tail,
        run_wall_s,
        real_time_factor: records.len() as f64 * config.sample_period_s() / run_wall_s,
    };
    std::fs::write(
        request.out_dir.join("summary.json"),
        serde_json::to_string_pretty(&test)?,
    )?;
    let plot_path = request.out_dir.join("plot.png");
    let info = rig_sim::plot::PlotInfo::new(&scenario, &config, &test.summary);
    rig_sim::plot::draw(&records, &info, &plot_path, rig_sim::plot::Format::Png)?;
    Ok(test)
}

/// Waits for readiness, starts the run, and waits for its end. Returns the
/// last heartbeat of each role and the wall time of the run itself.
fn supervise(
    set: &mut [Running],
    beats: &Receiver<Heartbeat>,
    control: &Sender<RunControl>,
    stop: &StopFlag,
) -> Result<(BTreeMap<u8, Heartbeat>, Option<f64>)> {
    let mut last: BTreeMap<u8, Heartbeat> = BTreeMap::new();
    let ready_deadline = Instant::now() + READY_TIMEOUT;
    loop {
        check_children(set)?;
        if let Some(r) = set.iter().find(|r| r.status.is_some()) {
            bail!("{} exited before the run started", r.name);
        }
        if stop.raised() {
            bail!("stopped by signal before the run started");
        }
        let ready = set.iter().all(|r| {
            last.get(&r.role).is_some_and(|b| {
                b.state == process_state::READY || b.state == process_state::RUNNING
            })
        });
        if ready {
            break;
        }
        if Instant::now() > ready_deadline {
            let missing: Vec<&str> = set
                .iter()
                .filter(|r| !last.contains_key(&r.role))
                .map(|r| r.name)
                .collect();
            bail!(
                "processes not ready within {READY_TIMEOUT:?}: {}",
                missing.join(", ")
            );
        }
        beats.wait(Duration::from_millis(20))?;
        drain_beats(beats, &mut last)?;
    }
    control.send(RunControl {
        sequence: 1,
        command: run_command::START,
        padding: [0; 7],
    })?;
    tracing::info!("process set ready; run started");
    let run_started = Instant::now();
    let run_wall_s;
    loop {
        if stop.raised() {
            control.send(RunControl {
                sequence: 2,
                command: run_command::STOP,
                padding: [0; 7],
            })?;
            bail!("stopped by signal");
        }
        beats.wait(Duration::from_millis(50))?;
        drain_beats(beats, &mut last)?;
        let plant_done = set
            .iter_mut()
            .find(|r| r.role == role::PLANT)
            .map(|r| r.child.try_wait())
            .transpose()?
            .flatten();
        if let Some(status) = plant_done {
            run_wall_s = Some(run_started.elapsed().as_secs_f64());
            if let Some(r) = set.iter_mut().find(|r| r.role == role::PLANT) {
                r.status = Some(status);
            }
            if !status.success() {
                bail!("rig-plant failed: {status}");
            }
            break;
        }
        check_children(set)?;
    }
    // The others end on the run-complete frame; give them time to finish.
    let deadline = Instant::now() + EXIT_TIMEOUT;
    while set.iter().any(|r| r.status.is_none()) && Instant::now() < deadline {
        for r in set.iter_mut().filter(|r| r.status.is_none()) {
            r.status = r.child.try_wait()?;
        }
        beats.wait(Duration::from_millis(20))?;
        drain_beats(beats, &mut last)?;
    }
    for r in set.iter() {
        match r.status {
            Some(s) if !s.success() && !matches!(r.role, role::BRAKE | role::LOGGER) => {
                bail!("{} failed: {s}", r.name)
            }
            None => bail!(
                "{} did not exit within {EXIT_TIMEOUT:?} of the run's end",
                r.name
            ),
            _ => {}
        }
    }
    Ok((last, run_wall_s))
}

fn drain_beats(beats: &Receiver<Heartbeat>, last: &mut BTreeMap<u8, Heartbeat>) -> Result<()> {
    while let Some(b) = beats.try_receive()? {
        last.insert(b.role, b);
    }
    Ok(())
}

/// A critical process (plant, emulator, watchdog) that fails ends the run.
/// The braking controller and the logger may die without stopping it: the
/// watchdog trips on a dead controller and the plant releases the brake; a
/// dead logger shows as a gap.
fn check_children(set: &mut [Running]) -> Result<()> {
    for r in set.iter_mut().filter(|r| r.status.is_none()) {
        if let Some(status) = r.child.try_wait()? {
            r.status = Some(status);
            if status.success() {
                continue;
            }
            if matches!(r.role, role::BRAKE | role::LOGGER) {
                tracing::error!(process = r.name, %status, "process died; the run goes on");
            } else {
                return Err(anyhow!("{} died: {status}", r.name));
            }
        }
    }
    Ok(())
}

/// Terminates whatever still runs: SIGTERM, then SIGKILL after a grace period.
fn shut_down(set: &mut [Running]) {
    use nix::sys::signal::{Signal, kill};
    use nix::unistd::Pid;
    for r in set.iter_mut().filter(|r| r.status.is_none()) {
        if let Ok(Some(s)) = r.child.try_wait() {
            r.status = Some(s);
            continue;
        }
        let _ = kill(Pid::from_raw(r.child.id() as i32), Signal::SIGTERM);
    }
    let deadline = Instant::now() + Duration::from_secs(3);
    while set.iter().any(|r| r.status.is_none()) && Instant::now() < deadline {
        for r in set.iter_mut().filter(|r| r.status.is_none()) {
            r.status = r.child.try_wait().ok().flatten();
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    for r in set.iter_mut().filter(|r| r.status.is_none()) {
        let _ = r.child.kill();
        r.status = r.child.wait().ok();
    }
}

/// Removes the set's shared-memory and socket files once every process has
/// exited: iceoryx2 leaves a small management file per prefix behind. Only
/// files named with the set's prefix go, and then the directories they leave
/// empty, so a root shared with anything else keeps what is not ours.
fn remove_ipc_files(settings: &IpcSettings) {
    remove_prefixed(Path::new("/dev/shm"), &settings.prefix, false);
    remove_prefixed(Path::new(&settings.root), &settings.prefix, true);
}

fn remove_prefixed(dir: &Path, prefix: &str, recurse: bool) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
        if is_dir && recurse {
            remove_prefixed(&path, prefix, true);
        } else if !is_dir && entry.file_name().to_string_lossy().starts_with(prefix) {
            let _ = std::fs::remove_file(&path);
        }
    }
    if recurse {
        // Fails, harmlessly, unless empty.
        let _ = std::fs::remove_dir(dir);
    }
}
