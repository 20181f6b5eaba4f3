//! The skeleton: raw iceoryx2 (through `rig_node::ipc`, the set's own
//! ports and waits) with the set's topology and message types. The owner
//! publishes sensor frame k; an "emulator" answers it with an actuator
//! command and an emulator state, a "brake" with a brake command; a
//! "watchdog" answers those three with safety state k, on which the owner
//! waits; a drain-only "logger" takes everything in 5 ms batches, as the
//! set's does. Every process beats as a lockstep set's do (every
//! `LOCKSTEP_BEAT_EVERY_TICKS` ticks, no wake-up). No physics, no files:
//! what is left is the cost of moving the tick through five processes.

use std::path::Path;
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
