//! `rig-bench gateway`: the zenoh gateway at 1 kHz. The benchmark is the
//! tick owner of a synthetic set: every tick it publishes a frame on each
//! data topic (sensor, actuator, emulator, brake, sequence, safety) and six
//! heartbeats, as the real set does in realtime, on absolute 1 ms deadlines,
//! and notes when it published each sensor frame. In the same run:
//! - a local iceoryx2 subscriber (`rig-bench gateway-probe`, a process of
//!   its own blocking on the topic's event, as the set's readers do) notes
//!   when each frame reached it: the local latency;
//! - the real `rig-gateway`, in a network namespace of its own, forwards
//!   every topic to zenoh, and a remote subscriber to every topic (`python
//!   -m rigstack.remote '*'`, `eclipse-zenoh`) in a second namespace,
//!   joined to the first by a veth pair, notes when each sensor frame
//!   reached it: the end-to-end latency;
//! - the gateway's CPU time over the ticking, from its threads'
//!   `/proc/PID/task/*/schedstat`, per second of wall time.
//!
//! Times are `CLOCK_REALTIME` in ns (Rust's `SystemTime`, Python's
//! `time.time_ns()`): network namespaces share the machine's clocks.
//! Timing is wall-clock by nature: a benchmark, not a test, on a noisy VM,
//! so it reports percentiles next to the local baseline and their ratio.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use rig_msgs::topics::Topic;
use rig_msgs::{
    ActuatorCommand, BrakeCommand, EmulatorState, Heartbeat, SafetyState, SensorFrame,
    SequenceState, process_state, status,
};
use rig_node::ipc::{IpcSettings, Receiver, Sender};
use rig_tick::{LatencyMeter, LatencySummary};

const RIG_ADDR: &str = "10.78.0.1";
const REMOTE_ADDR: &str = "10.78.0.2";
const ZENOH_PORT: u16 = 7447;
const RIG_ID: &str = "bench";
/// Emulated processes beating each tick (plant, emulator, brake, standby,
/// watchdog, logger).
const BEATING: u32 = 6;

/// What `rig-bench gateway` runs with.
pub struct Options {
    pub seconds: f64,
    pub config: PathBuf,
    pub scenario: PathBuf,
    /// The Python with `eclipse-zenoh` (the tests' `target/py`).
    pub python: PathBuf,
    pub out: PathBuf,
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

fn ip(args: &[&str]) -> Result<()> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .context("running ip")?;
    if !out.status.success() {
        bail!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(())
}

/// Two network namespaces joined by a veth pair, removed on drop.
struct Namespaces {
    rig: String,
    remote: String,
}

impl Namespaces {
    fn new() -> Result<Self> {
        let pid = std::process::id();
        let ns = Namespaces {
            rig: format!("rsbench-rig-{pid}"),
            remote: format!("rsbench-remote-{pid}"),
        };
        let (a, b) = (format!("gbr{pid}"), format!("gbx{pid}"));
        ip(&["netns", "add", &ns.rig])?;
        ip(&["netns", "add", &ns.remote])?;
        ip(&[
            "link", "add", &a, "netns", &ns.rig, "type", "veth", "peer", "name", &b, "netns",
            &ns.remote,
        ])?;
        for (space, veth, addr) in [(&ns.rig, &a, RIG_ADDR), (&ns.remote, &b, REMOTE_ADDR)] {
            ip(&[
                "-n",
                space,
                "addr",
                "add",
                &format!("{addr}/24"),
                "dev",
                veth,
            ])?;
            ip(&["-n", space, "link", "set", veth, "up"])?;
            ip(&["-n", space, "link", "set", "lo", "up"])?;
        }
        Ok(ns)
    }

    fn command(space: &str, program: &Path) -> Command {
        let mut command = Command::new("ip");
        command.args(["netns", "exec", space]).arg(program);
        command
    }
}

impl Drop for Namespaces {
    fn drop(&mut self) {
        for space in [&self.rig, &self.remote] {
            let _ = Command::new("ip").args(["netns", "del", space]).status();
        }
    }
}

/// Kills and reaps a child on drop (the benchmark's own processes, on an
/// error path) unless taken.
struct Reaped(Option<Child>);

impl Reaped {
    fn new(child: Child) -> Self {
        Reaped(Some(child))
    }

    fn exited(&mut self) -> Result<Option<std::process::ExitStatus>> {
        match &mut self.0 {
            Some(child) => Ok(child.try_wait()?),
            None => bail!("the child was taken"),
        }
    }

    fn take(mut self) -> Result<Child> {
        self.0.take().context("the child was taken")
    }
}

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Some(child) = &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// CPU time of process `pid` so far, every live thread, from schedstat.
fn cpu_ns(pid: u32) -> Option<u64> {
    let mut ns = 0u64;
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))
        .ok()?
        .flatten()
    {
        let text = std::fs::read_to_string(task.path().join("schedstat")).ok()?;
        ns += text.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(ns)
}

/// `tick receive_ns` lines, as the probe and the remote subscriber write.
fn read_times(path: &Path) -> Result<HashMap<u64, u64>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let mut out = HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let mut fields = line.split_whitespace().map(str::parse::<u64>);
        match (fields.next(), fields.next()) {
            (Some(Ok(tick)), Some(Ok(ns))) => {
                out.insert(tick, ns);
            }
            _ => bail!("{}:{}: not `tick ns`: {line:?}", path.display(), i + 1),
        }
    }
    Ok(out)
}

/// The local probe (`rig-bench gateway-probe`): a blocking iceoryx2 reader
/// of the sensor topic that writes `tick receive_ns` per frame to `out`
/// once the run-complete frame came.
pub fn probe(ipc: &IpcSettings, out: &Path) -> Result<()> {
    let node = ipc.node("bench-probe")?;
    let frames = Receiver::<SensorFrame>::open(&node, SensorFrame::SPEC, 64)?;
    let mut times = Vec::with_capacity(64 * 1024);
    loop {
        frames.wait(Duration::from_millis(100))?;
        while let Some(frame) = frames.try_receive()? {
            times.push((frame.tick, now_ns()));
            if frame.status & status::RUN_COMPLETE != 0 {
                let text: String = times.iter().map(|(t, ns)| format!("{t} {ns}\n")).collect();
                std::fs::write(out, text).with_context(|| format!("{}", out.display()))?;
                return Ok(());
            }
        }
    }
}

/// The synthetic set's publishers.
struct Publishers {
    sensor: Sender<SensorFrame>,
    actuator: Sender<ActuatorCommand>,
    emulator: Sender<EmulatorState>,
    brake: Sender<BrakeCommand>,
    sequence: Sender<SequenceState>,
    safety: Sender<SafetyState>,
    heartbeat: Sender<Heartbeat>,
}

impl Publishers {
    fn open(node: &rig_node::ipc::IpcNode) -> Result<Self> {
        Ok(Publishers {
            sensor: Sender::open(node, SensorFrame::SPEC)?,
            actuator: Sender::open(node, ActuatorCommand::SPEC)?,
            emulator: Sender::open(node, EmulatorState::SPEC)?,
            brake: Sender::open(node, BrakeCommand::SPEC)?,
            sequence: Sender::open(node, SequenceState::SPEC)?,
            safety: Sender::open(node, SafetyState::SPEC)?,
            heartbeat: Sender::open(node, Heartbeat::SPEC)?,
        })
    }

    /// One tick of the set; returns when the sensor frame went out.
    fn tick(&self, tick: u64, last: bool) -> Result<u64> {
        let time_s = tick as f64 * 1e-3;
        let frame = SensorFrame {
            tick,
            time_s,
            status: if last { status::RUN_COMPLETE } else { 0 },
            ..SensorFrame::default()
        };
        let at = now_ns();
        // Woken: the probe blocks on the sensor topic as the set's readers do.
        self.sensor.send(frame)?;
        self.actuator.publish(ActuatorCommand {
            tick,
            time_s,
            ..ActuatorCommand::default()
        })?;
        self.emulator.publish(EmulatorState {
            tick,
            time_s,
            ..EmulatorState::default()
        })?;
        self.brake.publish(BrakeCommand {
            tick,
            time_s,
            ..BrakeCommand::default()
        })?;
        self.sequence.publish(SequenceState {
            tick,
            time_s,
            ..SequenceState::default()
        })?;
        self.safety.publish(SafetyState {
            tick,
            time_s,
            ..SafetyState::default()
        })?;
        for p in 0..BEATING {
            self.heartbeat.publish(Heartbeat {
                tick,
                time_s,
                counter: tick + 1,
                pid: 1_000_000 + p,
                role: p as u8,
                state: process_state::RUNNING,
                ..Heartbeat::default()
            })?;
        }
        Ok(at)
    }
}

/// Waits until a heartbeat of `pid` says READY.
fn wait_ready(beats: &Receiver<Heartbeat>, pid: u32, gateway: &mut Reaped) -> Result<()> {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        while let Some(beat) = beats.try_receive()? {
            if beat.pid == pid && beat.state == process_state::READY {
                return Ok(());
            }
        }
        if let Some(status) = gateway.exited()? {
            bail!("rig-gateway exited before it was ready: {status}");
        }
        if Instant::now() > deadline {
            bail!("rig-gateway not ready within 30 s");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn summary_line(name: &str, s: &LatencySummary) -> String {
    format!(
        "{name:<22} frames {:>6}  p50 {:>8.1} us  p90 {:>8.1} us  p99 {:>8.1} us  p99.9 {:>9.1} us  max {:>9.1} us",
        s.samples, s.p50_us, s.p90_us, s.p99_us, s.p999_us, s.max_us
    )
}

fn summarize(meter: &LatencyMeter) -> Result<LatencySummary> {
    meter.summary().context("no frame arrived")
}

/// Runs the benchmark and prints its report.
pub fn report(options: &Options) -> Result<()> {
    let exe = std::env::current_exe().context("locating rig-bench")?;
    let bin_dir = exe.parent().context("rig-bench has no directory")?;
    let gateway_bin = bin_dir.join("rig-gateway");
    let root = std::env::current_dir()?;
    std::fs::create_dir_all(&options.out)?;
    let out = options.out.canonicalize()?;
    let pid = std::process::id();
    let ipc = IpcSettings {
        prefix: format!("rbgw{pid}_"),
        root: format!("/tmp/rbgw{pid}/"),
    };
    let ns = Namespaces::new()?;
    let zenoh = out.join("zenoh-gateway.json5");
    std::fs::write(
        &zenoh,
        format!(
            r#"{{ mode: "peer",
  listen: {{ endpoints: ["tcp/{RIG_ADDR}:{ZENOH_PORT}"] }},
  connect: {{ endpoints: ["tcp/{REMOTE_ADDR}:{ZENOH_PORT}"] }},
  scouting: {{ multicast: {{ enabled: false }} }} }}"#
        ),
    )?;
    let (remote_times, probe_times, ready) = (
        out.join("remote-times.txt"),
        out.join("probe-times.txt"),
        out.join("remote.ready"),
    );
    let _ = std::fs::remove_file(&ready);

    // The remote subscriber first: the gateway's session opens once it has
    // its subscription, so it sees the first frame.
    let mut remote = Namespaces::command(&ns.remote, &options.python);
    remote
        .env("PYTHONPATH", root.join("python"))
        // Every topic: the gateway puts only what someone subscribes to.
        .args(["-m", "rigstack.remote", "*", "--rig-id", RIG_ID])
        .args(["--listen", &format!("tcp/{REMOTE_ADDR}:{ZENOH_PORT}")])
        .args(["--until-run-complete", "--report", "--timeout-s", "60"])
        .arg("--times")
        .arg(&remote_times)
        .arg("--ready-file")
        .arg(&ready)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut remote = Reaped::new(remote.spawn().context("starting the remote subscriber")?);
    let deadline = Instant::now() + Duration::from_secs(60);
    while !ready.exists() {
        if let Some(status) = remote.exited()? {
            bail!("the remote subscriber exited before it subscribed: {status}");
        }
        if Instant::now() > deadline {
            bail!("the remote subscriber never subscribed");
        }
        std::thread::sleep(Duration::from_millis(20));
    }

    let node = ipc.node("bench-owner")?;
    let publishers = Publishers::open(&node)?;
    let beats = Receiver::<Heartbeat>::open_unwoken(&node, Heartbeat::SPEC, 4096)?;
    let mut probe = Reaped::new(
        Command::new(&exe)
            .args([
                "gateway-probe",
                "--ipc-prefix",
                &ipc.prefix,
                "--ipc-root",
                &ipc.root,
            ])
            .arg("--out")
            .arg(&probe_times)
            .stdin(Stdio::null())
            .spawn()
            .context("starting the probe")?,
    );
    let process = rig_bench::process_args(options.config.clone(), options.scenario.clone(), &ipc);
    let mut gateway = Namespaces::command(&ns.rig, &gateway_bin);
    gateway
        .args(process.to_args())
        .args(["--set", &format!("gateway.rig_id={RIG_ID}")])
        .arg("--set")
        .arg(format!("gateway.zenoh_config={}", zenoh.display()))
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stderr(std::fs::File::create(out.join("gateway.log"))?);
    let gateway = gateway.spawn().context("starting rig-gateway")?;
    // `ip netns exec` execs the program: the child's pid is the gateway's.
    let gateway_pid = gateway.id();
    let mut gateway = Reaped::new(gateway);
    wait_ready(&beats, gateway_pid, &mut gateway)?;
    // The probe's subscription is in place once it is a node.
    std::thread::sleep(Duration::from_millis(300));

    let ticks = (options.seconds * 1000.0).round().max(1.0) as u64;
    let mut published = Vec::with_capacity(ticks as usize + 1);
    let cpu_start = cpu_ns(gateway_pid).context("the gateway's CPU time")?;
    let started = Instant::now();
    let mut late = 0u64;
    for tick in 0..=ticks {
        let due = started + Duration::from_millis(tick);
        let now = Instant::now();
        if now < due {
            std::thread::sleep(due - now);
        } else if now > due + Duration::from_millis(1) {
            late += 1;
        }
        published.push(publishers.tick(tick, tick == ticks)?);
        // Drain the beats the benchmark reads only for READY.
        while beats.try_receive()?.is_some() {}
    }
    let wall_s = started.elapsed().as_secs_f64();
    let cpu_end = cpu_ns(gateway_pid).context("the gateway's CPU time")?;
    // The gateway and the probe end on the run-complete frame.
    let wait_until = Instant::now() + Duration::from_secs(30);
    while probe.exited()?.is_none() || gateway.exited()?.is_none() {
        if Instant::now() > wait_until {
            bail!("the probe or the gateway did not end after the last frame");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let remote_out = remote.take()?.wait_with_output()?;
    drop(ns);
    rig_bench::clean(&ipc);
    if !remote_out.status.success() {
        bail!(
            "the remote subscriber failed: {}",
            String::from_utf8_lossy(&remote_out.stderr)
        );
    }

    let (local, remote_at) = (read_times(&probe_times)?, read_times(&remote_times)?);
    let (mut local_meter, mut remote_meter) = (LatencyMeter::new(), LatencyMeter::new());
    let mut missing = (0u64, 0u64);
    for (tick, &at) in published.iter().enumerate() {
        let tick = tick as u64;
        for (times, meter, miss) in [
            (&local, &mut local_meter, &mut missing.0),
            (&remote_at, &mut remote_meter, &mut missing.1),
        ] {
            match times.get(&tick) {
                Some(&got) => meter.record(Duration::from_nanos(got.saturating_sub(at))),
                None => *miss += 1,
            }
        }
    }
    let (l, r) = (summarize(&local_meter)?, summarize(&remote_meter)?);
    let cpu_s = (cpu_end.saturating_sub(cpu_start)) as f64 * 1e-9;
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("load average after: {}", load.trim());
    println!(
        "{} ticks at 1 kHz in {wall_s:.2} s ({late} published more than 1 ms late); every tick: 6 data topics and {BEATING} heartbeats",
        ticks + 1
    );
    println!("{}", summary_line("iceoryx2 local", &l));
    println!("{}", summary_line("zenoh remote (veth)", &r));
    println!(
        "ratio remote/local at p50: {:.1}, at p99: {:.1}",
        r.p50_us / l.p50_us,
        r.p99_us / l.p99_us
    );
    println!("frames missing: local {}, remote {}", missing.0, missing.1);
    println!(
        "rig-gateway CPU: {cpu_s:.2} s over {wall_s:.2} s = {:.1} % of one core",
        100.0 * cpu_s / wall_s
    );
    println!(
        "remote report: {}",
        String::from_utf8_lossy(&remote_out.stdout).trim()
    );
    Ok(())
}
