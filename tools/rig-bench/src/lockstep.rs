//! `rig-bench lockstep`: the floor of a lockstep tick through separate
//! processes, next to the real set on `abs-stop`, in one run.
//!
//! The skeleton is raw iceoryx2 (through `rig_node::ipc`, the set's own
//! ports and waits) with the set's topology and message types: the owner
//! publishes sensor frame k; an "emulator" answers it with an actuator
//! command and an emulator state, a "brake" with a brake command; a
//! "watchdog" answers those three with safety state k, on which the owner
//! waits; a drain-only "logger" takes everything in 5 ms batches, as the
//! set's does. Every process beats as a lockstep set's do (every
//! `LOCKSTEP_BEAT_EVERY_TICKS` ticks, no wake-up). No physics, no files:
//! what is left is the cost of moving the tick through five processes.
//!
//! It runs under each waiting strategy (`Strategy`), then the set
//! runs `abs-stop` through `rig test`, and the report puts the set's tick
//! phase next to the skeleton's best.

use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use rig_msgs::topics::{ACTUATOR, BRAKE, EMULATOR, HEARTBEAT, SAFETY, SENSOR};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, EmulatorState, Heartbeat, SafetyState, SensorFrame,
    process_state, role, status,
};
use rig_node::ipc::{IpcSettings, LOCKSTEP_SPIN, Receiver, Sender, Wait};
use rig_node::process::{Heartbeats, LOCKSTEP_BEAT_EVERY_TICKS};
use serde_json::Value;

/// How the skeleton's processes wait for their inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Strategy {
    /// Block on the listener until notified (the set before issue 11).
    Block,
    /// Yield-poll for at most `LOCKSTEP_SPIN`, then block; senders notify
    /// (the set's lockstep wait).
    Spin,
    /// Yield-poll only, and senders never notify: the floor of polling,
    /// which no process set can use (a waiter past its bound would sleep
    /// for ever). Shows what the notifications cost.
    SpinNoNotify,
}

impl Strategy {
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Block => "block",
            Strategy::Spin => "spin",
            Strategy::SpinNoNotify => "spin-no-notify",
        }
    }

    fn wait(self) -> Wait {
        match self {
            Strategy::Block => Wait::Block,
            Strategy::Spin => Wait::SpinThenBlock(LOCKSTEP_SPIN),
            // Not used: `await_input` polls.
            Strategy::SpinNoNotify => Wait::Block,
        }
    }

    fn notify(self) -> bool {
        self != Strategy::SpinNoNotify
    }
}

/// A skeleton process's part.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Part {
    Emulator,
    Brake,
    Watchdog,
    Logger,
}

impl Part {
    const ALL: [Part; 4] = [Part::Emulator, Part::Brake, Part::Watchdog, Part::Logger];

    fn role(self) -> u8 {
        match self {
            Part::Emulator => role::EMULATOR,
            Part::Brake => role::BRAKE,
            Part::Watchdog => role::WATCHDOG,
            Part::Logger => role::LOGGER,
        }
    }

    fn arg(self) -> &'static str {
        match self {
            Part::Emulator => "emulator",
            Part::Brake => "brake",
            Part::Watchdog => "watchdog",
            Part::Logger => "logger",
        }
    }
}

/// Sends by `send` (publish and notify) or, for `SpinNoNotify`, by
/// `publish` alone.
struct Out<T: core::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static> {
    sender: Sender<T>,
    notify: bool,
}

impl<T: core::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static> Out<T> {
    fn open(
        node: &rig_node::ipc::IpcNode,
        spec: rig_msgs::topics::TopicSpec,
        notify: bool,
    ) -> Result<Self> {
        Ok(Out {
            sender: Sender::open(node, spec)?,
            notify,
        })
    }

    fn send(&self, value: T) -> Result<()> {
        if self.notify {
            self.sender.send(value)?;
        } else {
            self.sender.publish(value)?;
        }
        Ok(())
    }
}

/// Waits for `rx` as `strategy` says; `SpinNoNotify` yield-polls until
/// `timeout` (no one notifies).
fn await_input<T: core::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static>(
    rx: &Receiver<T>,
    strategy: Strategy,
    timeout: Duration,
) -> Result<bool> {
    if strategy != Strategy::SpinNoNotify {
        return Ok(rx.wait(timeout)?);
    }
    let by = Instant::now() + timeout;
    while !rx.has_samples()? {
        if Instant::now() > by {
            return Ok(false);
        }
        std::thread::yield_now();
    }
    Ok(true)
}

/// How long a skeleton process waits for its input before it gives up:
/// the owner is gone.
const PEER_TIMEOUT: Duration = Duration::from_secs(10);

/// The set's heartbeats, decimated as in a lockstep set.
fn heartbeats(node: &rig_node::ipc::IpcNode, role: u8) -> Result<Heartbeats> {
    Ok(Heartbeats::open(node, role)?.every(LOCKSTEP_BEAT_EVERY_TICKS))
}

/// Waits for the next frames, beating READY every 5 ms until the first
/// (a beat sent before the owner's subscriber has seen this publisher can
/// be lost, as the set's processes' READY beats can).
fn wait_frame(
    sensor: &Receiver<SensorFrame>,
    strategy: Strategy,
    beats: &mut Heartbeats,
    part: Part,
    first: &mut bool,
) -> Result<()> {
    let by = Instant::now() + PEER_TIMEOUT;
    while !await_input(sensor, strategy, Duration::from_millis(5))? {
        if Instant::now() > by {
            bail!("{}: no frame within {PEER_TIMEOUT:?}", part.arg());
        }
        if *first {
            beats.beat(0, 0.0, process_state::READY, 0, 0)?;
        }
    }
    *first = false;
    Ok(())
}

/// One skeleton process, until the run-complete frame.
pub fn peer(ipc: &IpcSettings, part: Part, strategy: Strategy) -> Result<()> {
    let node = ipc.node(&format!("skeleton-{}", part.arg()))?;
    let wait = strategy.wait();
    let notify = strategy.notify();
    let mut beats = heartbeats(&node, part.role())?;
    match part {
        Part::Emulator | Part::Brake => {
            let sensor = Receiver::<SensorFrame>::open(&node, SENSOR, 16)?.with_wait(wait);
            // Only the emulator may publish actuator commands (the topic
            // allows one publisher).
            let emulator = part == Part::Emulator;
            let actuator = emulator
                .then(|| Out::<ActuatorCommand>::open(&node, ACTUATOR, notify))
                .transpose()?;
            let state = emulator
                .then(|| Out::<EmulatorState>::open(&node, EMULATOR, notify))
                .transpose()?;
            let brake = (!emulator)
                .then(|| Out::<BrakeCommand>::open(&node, BRAKE, notify))
                .transpose()?;
            let mut first = true;
            beats.beat(0, 0.0, process_state::READY, 0, 0)?;
            loop {
                wait_frame(&sensor, strategy, &mut beats, part, &mut first)?;
                while let Some(frame) = sensor.try_receive()? {
                    if frame.status & status::RUN_COMPLETE != 0 {
                        return Ok(());
                    }
                    let (tick, time_s) = (frame.tick, frame.time_s);
                    if let Some(state) = &state {
                        state.send(EmulatorState {
                            tick,
                            time_s,
                            ..EmulatorState::default()
                        })?;
                    }
                    if let Some(actuator) = &actuator {
                        actuator.send(ActuatorCommand {
                            tick,
                            time_s,
                            ..ActuatorCommand::default()
                        })?;
                    }
                    if let Some(brake) = &brake {
                        brake.send(BrakeCommand {
                            tick,
                            time_s,
                            ..BrakeCommand::default()
                        })?;
                    }
                    beats.beat(tick, 0.0, process_state::RUNNING, 0, 0)?;
                }
            }
        }
        Part::Watchdog => {
            let sensor = Receiver::<SensorFrame>::open(&node, SENSOR, 64)?.with_wait(wait);
            let actuator = Receiver::<ActuatorCommand>::open(&node, ACTUATOR, 64)?.with_wait(wait);
            let state = Receiver::<EmulatorState>::open(&node, EMULATOR, 64)?.with_wait(wait);
            let brake = Receiver::<BrakeCommand>::open(&node, BRAKE, 64)?.with_wait(wait);
            let safety = Out::<SafetyState>::open(&node, SAFETY, notify)?;
            let mut first = true;
            beats.beat(0, 0.0, process_state::READY, 0, 0)?;
            let mut newest = [None::<u64>; 4];
            loop {
                wait_frame(&sensor, strategy, &mut beats, part, &mut first)?;
                while let Some(frame) = sensor.try_receive()? {
                    if frame.status & status::RUN_COMPLETE != 0 {
                        return Ok(());
                    }
                    let tick = frame.tick;
                    newest[0] = Some(tick);
                    let by = Instant::now() + PEER_TIMEOUT;
                    // The set's watchdog waits on one missing input at a
                    // time, as here.
                    loop {
                        while let Some(m) = actuator.try_receive()? {
                            newest[1] = Some(m.tick);
                        }
                        while let Some(m) = state.try_receive()? {
                            newest[2] = Some(m.tick);
                        }
                        while let Some(m) = brake.try_receive()? {
                            newest[3] = Some(m.tick);
                        }
                        let has = |i: usize| newest[i].is_some_and(|t| t >= tick);
                        if Instant::now() > by {
                            bail!("watchdog: inputs of tick {tick} not in within {PEER_TIMEOUT:?}");
                        }
                        // A wait may end without a sample (a notification
                        // taken with an earlier one): look again.
                        if !has(1) {
                            await_input(&actuator, strategy, PEER_TIMEOUT)?;
                        } else if !has(2) {
                            await_input(&state, strategy, PEER_TIMEOUT)?;
                        } else if !has(3) {
                            await_input(&brake, strategy, PEER_TIMEOUT)?;
                        } else {
                            break;
                        }
                    }
                    safety.send(SafetyState {
                        tick,
                        time_s: frame.time_s,
                        ..SafetyState::default()
                    })?;
                    beats.beat(tick, 0.0, process_state::RUNNING, 0, 0)?;
                }
            }
        }
        Part::Logger => {
            // As the set's logger: a drain at most every 5 ms, woken by the
            // sensor topic (which costs the owner one datagram per drain:
            // a notifier sends only to a listener that has taken its last).
            let sensor = Receiver::<SensorFrame>::open(&node, SENSOR, 2048)?;
            let actuator = Receiver::<ActuatorCommand>::open_unwoken(&node, ACTUATOR, 2048)?;
            let state = Receiver::<EmulatorState>::open_unwoken(&node, EMULATOR, 2048)?;
            let brake = Receiver::<BrakeCommand>::open_unwoken(&node, BRAKE, 2048)?;
            let safety = Receiver::<SafetyState>::open_unwoken(&node, SAFETY, 2048)?;
            let heartbeat = Receiver::<Heartbeat>::open_unwoken(&node, HEARTBEAT, 2048)?;
            beats.beat(0, 0.0, process_state::READY, 0, 0)?;
            let mut last = Instant::now();
            loop {
                std::thread::sleep(Duration::from_millis(5));
                sensor.wait(Duration::from_millis(5))?;
                let mut complete = false;
                let mut tick = 0;
                while let Some(f) = sensor.try_receive()? {
                    complete |= f.status & status::RUN_COMPLETE != 0;
                    tick = f.tick;
                    last = Instant::now();
                }
                while actuator.try_receive()?.is_some() {}
                while state.try_receive()?.is_some() {}
                while brake.try_receive()?.is_some() {}
                while safety.try_receive()?.is_some() {}
                while heartbeat.try_receive()?.is_some() {}
                if complete {
                    return Ok(());
                }
                if last.elapsed() > PEER_TIMEOUT {
                    bail!("logger: no frame within {PEER_TIMEOUT:?}");
                }
                let state = if tick == 0 {
                    process_state::READY
                } else {
                    process_state::RUNNING
                };
                beats.beat(tick, 0.0, state, 0, 0)?;
            }
        }
    }
}

/// One skeleton run's result.
#[derive(Debug, Clone, Copy)]
pub struct SkeletonRun {
    pub strategy: Strategy,
    pub ticks: u64,
    pub wall_s: f64,
}

impl SkeletonRun {
    pub fn us_per_tick(&self) -> f64 {
        self.wall_s * 1e6 / self.ticks as f64
    }
}

/// The real-time factor of `us_per_tick` at a 1 ms tick.
pub fn real_time_factor(us_per_tick: f64) -> f64 {
    1000.0 / us_per_tick
}

/// Runs the skeleton once: starts the four peers, waits for their READY
/// beats, then times `ticks` ticks of the owner.
pub fn skeleton(exe: &Path, strategy: Strategy, ticks: u64, tag: &str) -> Result<SkeletonRun> {
    let pid = std::process::id();
    let ipc = IpcSettings {
        prefix: format!("rbl{pid}{tag}_"),
        root: format!("/tmp/rbl{pid}{tag}/"),
    };
    let result = run_skeleton(exe, &ipc, strategy, ticks);
    crate::clean(&ipc);
    result
}

fn run_skeleton(
    exe: &Path,
    ipc: &IpcSettings,
    strategy: Strategy,
    ticks: u64,
) -> Result<SkeletonRun> {
    let node = ipc.node("skeleton-owner")?;
    let wait = strategy.wait();
    let sensor = Out::<SensorFrame>::open(&node, SENSOR, strategy.notify())?;
    let safety = Receiver::<SafetyState>::open(&node, SAFETY, 16)?.with_wait(wait);
    let actuator = Receiver::<ActuatorCommand>::open(&node, ACTUATOR, 16)?;
    let brake = Receiver::<BrakeCommand>::open_unwoken(&node, BRAKE, 16)?;
    let heartbeat = Receiver::<Heartbeat>::open_unwoken(&node, HEARTBEAT, 256)?;
    let mut beats = heartbeats(&node, role::PLANT)?;
    let mut peers: Vec<Child> = Vec::new();
    let spawned = (|| -> Result<()> {
        for part in Part::ALL {
            let args = [
                "skeleton-peer",
                "--part",
                part.arg(),
                "--strategy",
                strategy.name(),
                "--ipc-prefix",
                &ipc.prefix,
                "--ipc-root",
                &ipc.root,
            ]
            .map(str::to_owned);
            // Their errors go to this terminal: they print nothing else.
            let child = std::process::Command::new(exe)
                .args(&args)
                .stdin(std::process::Stdio::null())
                .stdout(std::process::Stdio::null())
                .spawn()
                .with_context(|| format!("starting {}", exe.display()))?;
            peers.push(child);
        }
        Ok(())
    })();
    let result = spawned.and_then(|()| {
        let mut ready = [false; role::COUNT];
        let by = Instant::now() + PEER_TIMEOUT;
        while Part::ALL.iter().any(|p| !ready[usize::from(p.role())]) {
            if Instant::now() > by {
                bail!("skeleton peers not ready within {PEER_TIMEOUT:?}");
            }
            while let Some(b) = heartbeat.try_receive()? {
                if let Some(r) = ready.get_mut(usize::from(b.role)) {
                    *r = true;
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let started = Instant::now();
        for tick in 0..ticks {
            sensor.send(SensorFrame {
                tick,
                time_s: tick as f64 * 1e-3,
                ..SensorFrame::default()
            })?;
            let by = Instant::now() + PEER_TIMEOUT;
            loop {
                let mut done = false;
                while let Some(s) = safety.try_receive()? {
                    done |= s.tick >= tick;
                }
                while actuator.try_receive()?.is_some() {}
                while brake.try_receive()?.is_some() {}
                while heartbeat.try_receive()?.is_some() {}
                if done {
                    break;
                }
                if Instant::now() > by {
                    bail!("skeleton: safety state {tick} not in within {PEER_TIMEOUT:?}");
                }
                await_input(&safety, strategy, PEER_TIMEOUT)?;
            }
            beats.beat(tick, 0.0, process_state::RUNNING, 0, 0)?;
        }
        let wall_s = started.elapsed().as_secs_f64();
        sensor.send(SensorFrame {
            tick: ticks,
            status: status::RUN_COMPLETE,
            ..SensorFrame::default()
        })?;
        Ok(SkeletonRun {
            strategy,
            ticks,
            wall_s,
        })
    });
    for mut p in peers {
        let by = Instant::now() + Duration::from_secs(2);
        while p.try_wait()?.is_none() && Instant::now() < by {
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = p.kill();
        let _ = p.wait();
    }
    result
}

/// One `rig test` of the set: its summary's figures and the whole
/// command's wall time.
#[derive(Debug, Clone)]
pub struct SetRun {
    /// START to the tick owner's exit (`run_wall_s`).
    pub run_wall_s: f64,
    /// The processes' start, to the set ready (`start_wall_s`).
    pub start_wall_s: f64,
    /// `rig test` from exec to exit: preflight, start, run, recording
    /// merge, summary and plot.
    pub command_wall_s: f64,
    pub simulated_s: f64,
    pub ticks: u64,
}

impl SetRun {
    pub fn us_per_tick(&self) -> f64 {
        self.run_wall_s * 1e6 / self.ticks as f64
    }
}

/// Runs `rig test SCENARIO --out OUT` and reads its summary.
pub fn set_run(rig: &Path, scenario: &Path, out: &Path, tag: &str) -> Result<SetRun> {
    let pid = std::process::id();
    let started = Instant::now();
    let output = std::process::Command::new(rig)
        .arg("test")
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .args(["--ipc-prefix", &format!("rbs{pid}{tag}_")])
        .args(["--ipc-root", &format!("/tmp/rbs{pid}{tag}/")])
        .arg("--json")
        .output()
        .with_context(|| format!("starting {}", rig.display()))?;
    let command_wall_s = started.elapsed().as_secs_f64();
    if !output.status.success() {
        bail!(
            "rig test {} failed ({}): see {}",
            scenario.display(),
            output.status,
            out.display()
        );
    }
    let summary: Value =
        serde_json::from_slice(&output.stdout).context("reading rig test's --json summary")?;
    let number = |key: &str| {
        summary
            .get(key)
            .and_then(Value::as_f64)
            .with_context(|| format!("summary.json has no number `{key}`"))
    };
    let run_wall_s = number("run_wall_s")?;
    let start_wall_s = number("start_wall_s")?;
    let real_time_factor = number("real_time_factor")?;
    let simulated_s = real_time_factor * run_wall_s;
    let ticks = summary
        .pointer("/ticks")
        .and_then(Value::as_u64)
        .context("summary.json has no `ticks`")?;
    Ok(SetRun {
        run_wall_s,
        start_wall_s,
        command_wall_s,
        simulated_s,
        ticks,
    })
}

/// The median of `values` (empty: NaN).
pub fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let mid = values.len() / 2;
    if values.len() % 2 == 1 {
        values[mid]
    } else {
        (values[mid - 1] + values[mid]) / 2.0
    }
}

/// Throughput of `jobs` set runs at once, each `runs_each` stops one after
/// another: simulated seconds per wall second over the whole batch.
pub fn parallel(
    rig: &Path,
    scenario: &Path,
    out: &Path,
    jobs: usize,
    runs_each: usize,
) -> Result<(f64, f64)> {
    let started = Instant::now();
    let results: Vec<Result<f64>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..jobs)
            .map(|j| {
                scope.spawn(move || -> Result<f64> {
                    let mut simulated_s = 0.0;
                    for r in 0..runs_each {
                        let tag = format!("p{jobs}j{j}r{r}");
                        let run = set_run(rig, scenario, &out.join(&tag), &tag)?;
                        simulated_s += run.simulated_s;
                    }
                    Ok(simulated_s)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("a job panicked")))
            })
            .collect()
    });
    let wall_s = started.elapsed().as_secs_f64();
    let mut simulated_s = 0.0;
    for r in results {
        simulated_s += r?;
    }
    Ok((simulated_s / wall_s, wall_s))
}

/// Where the set's runs go.
pub fn out_dir(base: &Path) -> PathBuf {
    base.join(format!("lockstep-{}", std::process::id()))
}

/// What `rig-bench lockstep` measures.
#[derive(Debug, Clone)]
pub struct Options {
    pub strategies: Vec<Strategy>,
    pub ticks: u64,
    pub repeats: usize,
    pub set_runs: usize,
    pub scenario: PathBuf,
    pub out: PathBuf,
    pub jobs: Vec<usize>,
    pub runs_per_job: usize,
}

/// Runs everything and prints the report: the skeleton per strategy, the
/// set, the ratio, the throughput at each job count.
pub fn report(options: &Options) -> Result<()> {
    let exe = std::env::current_exe().context("locating rig-bench")?;
    let rig = exe
        .parent()
        .context("rig-bench has no directory")?
        .join("rig");
    let out = out_dir(&options.out);
    println!(
        "skeleton: owner, emulator, brake, watchdog, logger; {} ticks, {} runs per strategy (median)",
        options.ticks, options.repeats
    );
    let mut best_usable = f64::INFINITY;
    for &strategy in &options.strategies {
        let mut us = Vec::new();
        for r in 0..options.repeats {
            let run = skeleton(
                &exe,
                strategy,
                options.ticks,
                &format!("{}{r}", strategy as u8),
            )?;
            us.push(run.us_per_tick());
        }
        let (min, max) = (
            us.iter().copied().fold(f64::INFINITY, f64::min),
            us.iter().copied().fold(0.0, f64::max),
        );
        let us_median = median(&mut us);
        if strategy != Strategy::SpinNoNotify {
            best_usable = best_usable.min(us_median);
        }
        println!(
            "  {:<15} {:>7.1} us/tick (runs {:.1}-{:.1})  real-time factor {:>6.1}x",
            strategy.name(),
            us_median,
            min,
            max,
            real_time_factor(us_median)
        );
    }
    println!(
        "set: rig test {} ({} runs, median)",
        options.scenario.display(),
        options.set_runs
    );
    let mut runs = Vec::new();
    for r in 0..options.set_runs {
        let tag = format!("s{r}");
        runs.push(set_run(&rig, &options.scenario, &out.join(&tag), &tag)?);
    }
    let mut tick_us: Vec<f64> = runs.iter().map(SetRun::us_per_tick).collect();
    let mut tick_rtf: Vec<f64> = runs.iter().map(|r| r.simulated_s / r.run_wall_s).collect();
    let mut start_s: Vec<f64> = runs.iter().map(|r| r.start_wall_s).collect();
    let mut with_start_rtf: Vec<f64> = runs
        .iter()
        .map(|r| r.simulated_s / (r.start_wall_s + r.run_wall_s))
        .collect();
    let mut command_s: Vec<f64> = runs.iter().map(|r| r.command_wall_s).collect();
    let set_us = median(&mut tick_us);
    println!(
        "  tick phase      {:>7.1} us/tick  real-time factor {:>6.1}x (summary.json real_time_factor)",
        set_us,
        median(&mut tick_rtf)
    );
    println!(
        "  with the start  {:>7.1} ms start  real-time factor {:>6.1}x (start + tick phase)",
        median(&mut start_s) * 1e3,
        median(&mut with_start_rtf)
    );
    println!(
        "  rig test        {:>7.1} ms in all (preflight, start, run, merge, summary, plot)",
        median(&mut command_s) * 1e3
    );
    println!(
        "ratio set/skeleton (best waiting strategy the set can use): {:.2}",
        set_us / best_usable
    );
    for &jobs in &options.jobs {
        let (throughput, wall_s) = parallel(
            &rig,
            &options.scenario,
            &out.join(format!("jobs{jobs}")),
            jobs,
            options.runs_per_job,
        )?;
        println!(
            "parallel: {jobs} job(s) x {} runs: {throughput:>6.1} simulated s per wall s ({:.1} runs/min, {wall_s:.1} s)",
            options.runs_per_job,
            (jobs * options.runs_per_job) as f64 / wall_s * 60.0
        );
    }
    Ok(())
}
