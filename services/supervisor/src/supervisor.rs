//! The supervisor: starts a process set in dependency order, waits for each
//! to be ready, runs the test, watches every process (child exit and
//! iceoryx2 dead-node detection, polled every [`POLL`]), applies each one's
//! death policy, hot-swaps the ABS controller on the operator's command,
//! and serves `rig ctl` on a Unix socket.
//!
//! Death policies: restart (logger, braking controller), with backoff and at
//! most `max_restarts` per window; safe stop (emulator, plant or I/O,
//! watchdog): SAFE_STOP to the tick owner, which holds the actuator,
//! releases the brake, records one tick of it and ends the run.
//!
//! Hot swap: the new controller process starts in the free slot, in shadow:
//! it computes on the same frames and publishes on its own slot while its
//! output is compared with the active one's. After [`SHADOW_TICKS`] compared
//! ticks the supervisor picks the switch tick (the requested one, or
//! [`SWITCH_LEAD_TICKS`] ahead of the newest) and publishes a
//! `BrakeSelect`; the watchdog switches at that tick boundary and names the
//! applied slot in every `SafetyState`. The previous controller stays
//! running as the standby: if the new one misses its deadline, the watchdog
//! falls back to it at that same tick, and the supervisor then retires the
//! failed process.

use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use rig_msgs::topics::{BRAKE, BRAKE_SELECT, HEARTBEAT, RUN_CONTROL, SAFETY};
use rig_msgs::{
    BrakeCommand, BrakeSelect, Heartbeat, RunControl, SafetyState, process_state, run_command,
    slot, trip,
};
use rig_node::ipc::{self, IpcSettings, Receiver, Sender};
use rig_node::process::{ProcessArgs, StopFlag};
use rig_rt::{ProcessGrant, RealtimeArgs, RealtimeRequest};
use serde::Serialize;

use crate::ctl::{CtlServer, ProcessStatus, Request, Response, StatusReport};
use crate::set::{Mode, OnDeath, ProcessSet, ProcessSpec, Role};

/// How often the supervisor looks at its children, the dead-node list, the
/// control socket and the set's topics. A death is seen within this (plus
/// the time one look takes), well inside the 10 ms the rig asks for.
pub const POLL: Duration = Duration::from_millis(2);
/// How long each process may take to report ready.
pub const READY_TIMEOUT: Duration = Duration::from_secs(20);
/// How long processes get to exit after the run before they are killed.
pub const EXIT_TIMEOUT: Duration = Duration::from_secs(10);
/// Ticks a new controller runs in shadow, compared, before the switch.
pub const SHADOW_TICKS: u64 = 100;
/// The switch tick is at least this far ahead of the newest tick seen, so
/// the selection reaches the watchdog before its boundary.
pub const SWITCH_LEAD_TICKS: u64 = 50;
/// A swap that has not completed in this long has failed.
pub const SWAP_TIMEOUT: Duration = Duration::from_secs(30);

#[derive(Debug, Clone)]
pub struct SuperviseRequest {
    pub process: ProcessArgs,
    pub out_dir: PathBuf,
    /// The `rig` executable: a set's binaries are looked up beside it.
    pub launcher: PathBuf,
    pub set: ProcessSet,
    /// Where `rig ctl` finds this supervisor.
    pub ctl_socket: PathBuf,
}

/// The default control socket of a set: in its iceoryx2 root, named by its
/// prefix, so parallel sets never meet.
pub fn default_ctl_socket(ipc: &IpcSettings) -> PathBuf {
    Path::new(&ipc.root).join(format!("{}ctl.sock", ipc.prefix))
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ProcState {
    Starting,
    Ready,
    Running,
    Done,
    Dead,
    Restarting,
    Retired,
}

impl ProcState {
    fn as_str(self) -> &'static str {
        match self {
            ProcState::Starting => "starting",
            ProcState::Ready => "ready",
            ProcState::Running => "running",
            ProcState::Done => "done",
            ProcState::Dead => "dead",
            ProcState::Restarting => "restarting",
            ProcState::Retired => "retired",
        }
    }

    fn alive(self) -> bool {
        matches!(
            self,
            ProcState::Starting | ProcState::Ready | ProcState::Running
        )
    }
}

/// One process the supervisor runs (a set member or a swapped-in controller).
struct Proc {
    spec: ProcessSpec,
    /// Brake slot, for braking controllers.
    slot: Option<u8>,
    child: Option<Child>,
    pid: Option<u32>,
    state: ProcState,
    started_at: Instant,
    exit: Option<ExitStatus>,
    restarts: u32,
    restart_times: VecDeque<Instant>,
    restart_due: Option<Instant>,
    last_beat: Option<Heartbeat>,
    rate: RateMeter,
    grant: Option<ProcessGrant>,
    grant_problems: Vec<String>,
    /// A swap candidate is never restarted: its swap fails instead.
    swap_candidate: bool,
}

#[derive(Debug, Clone, Copy, Default)]
struct RateMeter {
    mark: Option<(Instant, u64)>,
    hz: f64,
}

impl RateMeter {
    fn update(&mut self, now: Instant, tick: u64) {
        match self.mark {
            Some((t, k)) if now.duration_since(t) >= Duration::from_millis(500) => {
                self.hz = tick.saturating_sub(k) as f64 / now.duration_since(t).as_secs_f64();
                self.mark = Some((now, tick));
            }
            None => self.mark = Some((now, tick)),
            _ => {}
        }
    }
}

/// A death as the supervisor saw it.
#[derive(Debug, Clone, Serialize)]
pub struct DeathRecord {
    pub process: String,
    pub pid: Option<u32>,
    pub status: String,
    /// Which detector saw it first: `child_exit` or `dead_node`.
    pub detected_by: &'static str,
    /// The tick the set had reached.
    pub tick: u64,
    pub action: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SwapOutcome {
    InProgress,
    Active,
    /// Failed before the switch: the previous controller never stopped.
    Failed,
    /// Switched, then fell back to the previous controller.
    FellBack,
}

/// One `swap-abs`, for the summary and `rig ctl status`.
#[derive(Debug, Clone, Serialize)]
pub struct SwapRecord {
    pub id: u32,
    pub controller: String,
    pub slot: u8,
    pub previous_slot: u8,
    pub requested_at_tick: u64,
    pub requested_switch_tick: Option<u64>,
    pub switch_tick: Option<u64>,
    /// Wall seconds from the request until the watchdog applied the new slot.
    pub request_to_active_s: Option<f64>,
    pub shadow_ticks_compared: u64,
    pub shadow_valve_agreement: Option<f64>,
    pub outcome: SwapOutcome,
    pub message: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SwapPhase {
    Starting,
    Shadow,
    Switching { from_tick: u64 },
    Active,
    Over,
}

struct Swap {
    record: SwapRecord,
    proc_index: usize,
    phase: SwapPhase,
    requested: Instant,
    compared: u64,
    agreed: u64,
}

/// What the supervisor knows at the end of a run.
#[derive(Debug)]
pub struct SupervisorReport {
    pub processes: BTreeMap<String, ProcessReport>,
    pub deaths: Vec<DeathRecord>,
    pub swaps: Vec<SwapRecord>,
    /// The critical process whose death stopped the run.
    pub safe_stop: Option<String>,
    pub logger_parts: Vec<PathBuf>,
    pub last_beats: BTreeMap<u8, Heartbeat>,
    pub run_wall_s: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ProcessReport {
    pub role: Role,
    pub pid: Option<u32>,
    pub exit: String,
    pub restarts: u32,
    pub realtime_requested: RealtimeRequest,
    pub realtime_granted: Option<ProcessGrant>,
    pub realtime_problems: Vec<String>,
}

struct Ports {
    beats: Receiver<Heartbeat>,
    safety: Receiver<SafetyState>,
    brake: Receiver<BrakeCommand>,
    control: Sender<RunControl>,
    select: Sender<BrakeSelect>,
}

pub struct Supervisor<'a> {
    request: &'a SuperviseRequest,
    node: Option<iceoryx2::node::Node<iceoryx2::service::ipc::Service>>,
    settings: IpcSettings,
    procs: Vec<Proc>,
    ports: Ports,
    ctl: Option<CtlServer>,
    logs: PathBuf,
    last_beats: BTreeMap<u8, Heartbeat>,
    latest_safety: Option<SafetyState>,
    active_slot: u8,
    standby_slot: u8,
    select_sequence: u64,
    control_sequence: u64,
    swaps: Vec<Swap>,
    swap_count: u32,
    deaths: Vec<DeathRecord>,
    safe_stop: Option<String>,
    stop_requested: bool,
    run_started: Option<Instant>,
    logger_parts: Vec<PathBuf>,
    /// Recent brake commands of both slots by tick, for the shadow comparison.
    recent_brake: BTreeMap<u64, [Option<BrakeCommand>; slot::COUNT]>,
    last_dead_node_scan: Instant,
}

impl<'a> Supervisor<'a> {
    pub fn new(request: &'a SuperviseRequest) -> Result<Self> {
        if !request.set.supervisor_realtime.is_empty() {
            let enforcement = request.set.mode.enforcement();
            // Before any child: they would inherit a FIFO policy; each sets
            // its own anyway.
            rig_rt::apply_and_check(&request.set.supervisor_realtime, enforcement)
                .context("the supervisor's real-time settings")?;
            if let Some(priority) = request.set.supervisor_realtime.sched_fifo_priority {
                reset_policy_on_fork(priority)?;
            }
        }
        let settings = request.process.ipc();
        let cleaned = ipc::cleanup_dead_nodes(&settings)?;
        if cleaned > 0 {
            tracing::warn!(
                cleaned,
                "removed iceoryx2 resources of dead processes from an earlier run"
            );
        }
        let node = settings.node("supervisor")?;
        let ports = Ports {
            beats: Receiver::open(&node, HEARTBEAT, 1024)?,
            safety: Receiver::open_unwoken(&node, SAFETY, 1024)?,
            brake: Receiver::open_unwoken(&node, BRAKE, 1024)?,
            control: Sender::open(&node, RUN_CONTROL)?,
            select: Sender::open(&node, BRAKE_SELECT)?,
        };
        let logs = request.out_dir.join("logs");
        std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
        let ctl = match CtlServer::bind(&request.ctl_socket) {
            Ok(server) => Some(server),
            Err(e) => bail!("control socket: {e}"),
        };
        tracing::info!(socket = %request.ctl_socket.display(), "rig ctl listens");
        Ok(Supervisor {
            request,
            node: Some(node),
            settings,
            procs: Vec::new(),
            ports,
            ctl,
            logs,
            last_beats: BTreeMap::new(),
            latest_safety: None,
            active_slot: 0,
            standby_slot: slot::NONE,
            select_sequence: 0,
            control_sequence: 0,
            swaps: Vec::new(),
            swap_count: 0,
            deaths: Vec::new(),
            safe_stop: None,
            stop_requested: false,
            run_started: None,
            logger_parts: Vec::new(),
            recent_brake: BTreeMap::new(),
            last_dead_node_scan: Instant::now(),
        })
    }

    /// Starts the set, runs the test, shuts down. Always shuts the set down,
    /// also on error.
    pub fn run(mut self, stop: &StopFlag) -> Result<SupervisorReport> {
        let outcome = self.start_all(stop).and_then(|()| self.supervise(stop));
        self.shut_down();
        self.ctl = None;
        let settings = self.settings.clone();
        // The report takes the supervisor apart, dropping its ports and node
        // before the set's files go.
        let report = outcome.map(|run_wall_s| self.report(run_wall_s));
        remove_ipc_files(&settings);
        report
    }

    fn report(mut self, run_wall_s: Option<f64>) -> SupervisorReport {
        self.node = None;
        let processes = self
            .procs
            .iter()
            .map(|p| {
                (
                    p.spec.name.clone(),
                    ProcessReport {
                        role: p.spec.role,
                        pid: p.pid,
                        exit: p
                            .exit
                            .map_or_else(|| "not reaped".to_owned(), |s| s.to_string()),
                        restarts: p.restarts,
                        realtime_requested: p.spec.realtime.clone(),
                        realtime_granted: p.grant.clone(),
                        realtime_problems: p.grant_problems.clone(),
                    },
                )
            })
            .collect();
        SupervisorReport {
            processes,
            deaths: self.deaths,
            swaps: self.swaps.into_iter().map(|s| s.record).collect(),
            safe_stop: self.safe_stop,
            logger_parts: self.logger_parts,
            last_beats: self.last_beats,
            run_wall_s,
        }
    }

    fn current_tick(&self) -> u64 {
        self.latest_safety.map_or(0, |s| s.tick)
    }

    /// Starts every process in dependency order, each once the ones it
    /// starts after are ready.
    fn start_all(&mut self, stop: &StopFlag) -> Result<()> {
        let order = self
            .request
            .set
            .start_order()
            .map_err(|c| anyhow::anyhow!("process set has a cycle through {c}"))?;
        for index in order {
            let spec = self.request.set.processes[index].clone();
            let slot = (spec.role == Role::Brake).then_some(0);
            let i = self.add_proc(spec, slot, false)?;
            self.await_ready(i, stop)?;
        }
        tracing::info!("process set ready");
        Ok(())
    }

    fn add_proc(
        &mut self,
        spec: ProcessSpec,
        slot: Option<u8>,
        swap_candidate: bool,
    ) -> Result<usize> {
        self.procs.push(Proc {
            spec,
            slot,
            child: None,
            pid: None,
            state: ProcState::Starting,
            started_at: Instant::now(),
            exit: None,
            restarts: 0,
            restart_times: VecDeque::new(),
            restart_due: None,
            last_beat: None,
            rate: RateMeter::default(),
            grant: None,
            grant_problems: Vec::new(),
            swap_candidate,
        });
        let i = self.procs.len() - 1;
        self.spawn(i)?;
        Ok(i)
    }

    fn command_for(&self, binary: &str) -> Command {
        Command::new(crate::binaries::resolve(&self.request.launcher, binary))
    }

    fn spawn(&mut self, i: usize) -> Result<()> {
        let enforcement = self.request.set.mode.enforcement();
        let p = &self.procs[i];
        let mut command = self.command_for(&p.spec.binary);
        if p.spec.process_args {
            command.args(self.request.process.to_args());
            command.args(RealtimeArgs::new(&p.spec.realtime, enforcement).to_args());
        }
        if p.spec.role == Role::Logger {
            let part = self
                .request
                .out_dir
                .join(format!("recording.part{:02}.mcap", self.logger_parts.len()));
            command.arg("--out").arg(&part);
            self.logger_parts.push(part);
        }
        let p = &self.procs[i];
        if let Some(s) = p.slot {
            command.args(["--slot", &s.to_string()]);
        }
        command.args(&p.spec.args);
        let log_path = self.logs.join(format!("{}.log", p.spec.name));
        let log = File::options()
            .create(true)
            .append(true)
            .open(&log_path)
            .with_context(|| format!("opening {}", log_path.display()))?;
        let child = command
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {} ({})", p.spec.name, p.spec.binary))?;
        let p = &mut self.procs[i];
        p.pid = Some(child.id());
        p.child = Some(child);
        p.state = ProcState::Starting;
        p.started_at = Instant::now();
        p.exit = None;
        p.last_beat = None;
        p.grant = None;
        tracing::info!(process = %p.spec.name, pid = p.pid, slot = p.slot, "started");
        Ok(())
    }

    /// Waits until process `i` beats READY (or, for a peer, has been spawned),
    /// then checks its real-time settings.
    fn await_ready(&mut self, i: usize, stop: &StopFlag) -> Result<()> {
        let deadline = Instant::now() + READY_TIMEOUT;
        loop {
            if stop.raised() {
                bail!("stopped by signal before the run started");
            }
            self.poll_inputs()?;
            let p = &mut self.procs[i];
            if p.spec.role.code().is_none() {
                p.state = ProcState::Ready;
            }
            if p.state == ProcState::Ready || p.state == ProcState::Running {
                break;
            }
            if let Some(child) = p.child.as_mut()
                && let Some(status) = child.try_wait()?
            {
                p.exit = Some(status);
                bail!(
                    "{} exited before it was ready: {status} (see {})",
                    p.spec.name,
                    self.logs.join(format!("{}.log", p.spec.name)).display()
                );
            }
            if Instant::now() > deadline {
                bail!("{} not ready within {READY_TIMEOUT:?}", p.spec.name);
            }
            self.serve_ctl();
            std::thread::sleep(POLL);
        }
        self.check_realtime(i)
    }

    /// Reads every thread's settings from /proc and compares them with the
    /// request. In rig mode a process without its settings refuses to run
    /// itself; the supervisor refuses too, in case it did not.
    fn check_realtime(&mut self, i: usize) -> Result<()> {
        let mode = self.request.set.mode;
        let p = &mut self.procs[i];
        let Some(pid) = p.pid else { return Ok(()) };
        let grant = match rig_rt::inspect(pid) {
            Ok(g) => g,
            Err(e) => {
                tracing::warn!(process = %p.spec.name, error = %e, "cannot read real-time settings");
                return Ok(());
            }
        };
        let verdict = rig_rt::verify(&p.spec.realtime, &grant);
        tracing::info!(process = %p.spec.name, granted = %grant, "real-time settings");
        p.grant_problems = verdict.problems.clone();
        p.grant = Some(grant);
        if !verdict.ok {
            for problem in &verdict.problems {
                tracing::warn!(process = %p.spec.name, problem, "real-time setting not granted");
            }
            if mode == Mode::Rig {
                bail!(
                    "{} did not get its real-time settings: {}",
                    p.spec.name,
                    verdict.problems.join("; ")
                );
            }
        }
        Ok(())
    }

    fn send_control(&mut self, command: u8) -> Result<()> {
        self.control_sequence += 1;
        self.ports.control.send(RunControl {
            sequence: self.control_sequence,
            command,
            padding: [0; 7],
        })?;
        Ok(())
    }

    fn publish_select(&mut self, from_tick: u64, active: u8, standby: u8) -> Result<()> {
        self.select_sequence += 1;
        self.ports.select.send(BrakeSelect {
            sequence: self.select_sequence,
            from_tick,
            active_slot: active,
            standby_slot: standby,
            padding: [0; 6],
        })?;
        tracing::info!(from_tick, active, standby, "brake slot selection");
        Ok(())
    }

    /// Runs the test: START, then watch until the tick owner exits.
    fn supervise(&mut self, stop: &StopFlag) -> Result<Option<f64>> {
        self.send_control(run_command::START)?;
        let started = Instant::now();
        self.run_started = Some(started);
        tracing::info!("run started");
        let mut stop_sent = false;
        loop {
            if (stop.raised() || self.stop_requested) && !stop_sent {
                self.send_control(run_command::STOP)?;
                stop_sent = true;
            }
            // A plain sleep: iceoryx2's timed wait rounds up to the kernel's
            // 4 ms tick here, and heartbeats wake no one anyway.
            std::thread::sleep(POLL);
            self.poll_inputs()?;
            self.watch_deaths()?;
            self.step_swaps()?;
            self.serve_ctl();
            let owner = self
                .procs
                .iter()
                .position(|p| p.spec.role.owns_tick())
                .context("the set has no tick owner")?;
            if !self.procs[owner].state.alive() && self.procs[owner].restart_due.is_none() {
                let status = self.procs[owner].exit;
                let run_wall_s = started.elapsed().as_secs_f64();
                let success = status.is_some_and(|s| s.success());
                if !success {
                    bail!(
                        "{} failed: {}",
                        self.procs[owner].spec.name,
                        status.map_or("no status".to_owned(), |s| s.to_string())
                    );
                }
                self.await_exits()?;
                if stop.raised() && self.safe_stop.is_none() {
                    bail!("stopped by signal");
                }
                return Ok(Some(run_wall_s));
            }
        }
    }

    /// After the run: the others end on the run-complete frame.
    fn await_exits(&mut self) -> Result<()> {
        let deadline = Instant::now() + EXIT_TIMEOUT;
        while self.procs.iter().any(|p| p.state.alive()) && Instant::now() < deadline {
            self.poll_inputs()?;
            for p in self.procs.iter_mut().filter(|p| p.state.alive()) {
                if let Some(child) = p.child.as_mut()
                    && let Some(status) = child.try_wait()?
                {
                    p.exit = Some(status);
                    p.state = if status.success() {
                        ProcState::Done
                    } else {
                        ProcState::Dead
                    };
                }
            }
            self.serve_ctl();
            std::thread::sleep(POLL);
        }
        if self.safe_stop.is_some() {
            return Ok(());
        }
        for p in &self.procs {
            if p.state.alive() && p.spec.role.code().is_some() {
                bail!(
                    "{} did not exit within {EXIT_TIMEOUT:?} of the run's end",
                    p.spec.name
                );
            }
            if p.spec.critical
                && let Some(s) = p.exit
                && !s.success()
            {
                bail!("{} failed: {s}", p.spec.name);
            }
        }
        Ok(())
    }

    /// Drains heartbeats, safety states and brake commands.
    fn poll_inputs(&mut self) -> Result<()> {
        let now = Instant::now();
        while let Some(beat) = self.ports.beats.try_receive()? {
            self.last_beats.insert(beat.role, beat);
            if let Some(p) = self
                .procs
                .iter_mut()
                .find(|p| p.pid == Some(beat.pid) && p.state.alive())
            {
                p.last_beat = Some(beat);
                p.rate.update(now, beat.tick);
                match beat.state {
                    process_state::READY if p.state == ProcState::Starting => {
                        p.state = ProcState::Ready;
                    }
                    process_state::RUNNING => p.state = ProcState::Running,
                    _ => {}
                }
            }
        }
        while let Some(s) = self.ports.safety.try_receive()? {
            self.on_safety(s)?;
        }
        while let Some(b) = self.ports.brake.try_receive()? {
            if let Some(entry) = self
                .recent_brake
                .entry(b.tick)
                .or_default()
                .get_mut(usize::from(b.slot))
            {
                *entry = Some(b);
            }
        }
        self.compare_shadow();
        Ok(())
    }

    /// The watchdog's slot for each tick: a swap completes, or a fallback
    /// shows.
    fn on_safety(&mut self, s: SafetyState) -> Result<()> {
        self.latest_safety = Some(s);
        // Until the watchdog has applied the newest selection, its slot says
        // nothing about that selection.
        if s.select_sequence != self.select_sequence {
            return Ok(());
        }
        if let Some(swap) = self
            .swaps
            .iter_mut()
            .find(|w| matches!(w.phase, SwapPhase::Switching { from_tick } if s.tick >= from_tick))
        {
            if s.brake_slot == swap.record.slot {
                let id = swap.record.id;
                swap.phase = SwapPhase::Active;
                swap.record.outcome = SwapOutcome::Active;
                swap.record.switch_tick = Some(s.tick);
                swap.record.request_to_active_s = Some(swap.requested.elapsed().as_secs_f64());
                swap.record.message = format!("active from tick {}", s.tick);
                tracing::info!(
                    swap = swap.record.id,
                    tick = s.tick,
                    seconds = swap.record.request_to_active_s,
                    controller = %swap.record.controller,
                    "swap: new controller active"
                );
                self.standby_slot = self.active_slot;
                self.active_slot = swap.record.slot;
                // Earlier swaps are history now: a later fallback is not theirs.
                for earlier in self.swaps.iter_mut().filter(|w| w.record.id != id) {
                    if earlier.phase == SwapPhase::Active {
                        earlier.phase = SwapPhase::Over;
                    }
                }
                return Ok(());
            }
            // The new controller missed the switch tick itself: the watchdog
            // kept (or fell back to) the previous one at that tick.
            let failed = swap.record.slot;
            swap.phase = SwapPhase::Over;
            swap.record.outcome = SwapOutcome::FellBack;
            swap.record.switch_tick = Some(s.tick);
            swap.record.message = format!(
                "missed its deadline at the switch tick {}; slot {} stays active",
                s.tick, s.brake_slot
            );
            tracing::error!(
                swap = swap.record.id,
                tick = s.tick,
                "swap: fell back at the switch"
            );
            return self.fall_back(failed, s.brake_slot);
        }
        if s.brake_slot != slot::NONE && s.brake_slot != self.active_slot {
            // The watchdog fell back: the active controller missed its deadline.
            let failed = self.active_slot;
            tracing::error!(
                tick = s.tick,
                failed_slot = failed,
                now_active = s.brake_slot,
                "controller missed its deadline; the watchdog fell back"
            );
            for swap in self.swaps.iter_mut().filter(|w| {
                w.record.slot == failed
                    && matches!(w.phase, SwapPhase::Active | SwapPhase::Switching { .. })
            }) {
                swap.phase = SwapPhase::Over;
                swap.record.outcome = SwapOutcome::FellBack;
                swap.record.switch_tick.get_or_insert(s.tick);
                swap.record.message = format!(
                    "missed its deadline at tick {}; fell back to slot {}",
                    s.tick, s.brake_slot
                );
            }
            self.fall_back(failed, s.brake_slot)?;
        }
        Ok(())
    }

    /// The watchdog kept or made `now_active` the active slot because
    /// `failed` missed its deadline: retire the failed controller and
    /// confirm the watchdog's choice, with no standby.
    fn fall_back(&mut self, failed: u8, now_active: u8) -> Result<()> {
        self.retire_slot(failed);
        self.standby_slot = slot::NONE;
        if now_active != slot::NONE {
            self.active_slot = now_active;
        }
        self.publish_select(0, self.active_slot, slot::NONE)
    }

    /// Kills whatever runs in `slot` (a failed or replaced controller).
    fn retire_slot(&mut self, retired: u8) {
        for p in self
            .procs
            .iter_mut()
            .filter(|p| p.slot == Some(retired) && p.state.alive())
        {
            tracing::warn!(process = %p.spec.name, pid = p.pid, "retiring controller");
            if let Some(child) = p.child.as_mut() {
                let _ = child.kill();
                p.exit = child.wait().ok();
            }
            p.state = ProcState::Retired;
        }
    }

    fn compare_shadow(&mut self) {
        let newest = self.recent_brake.keys().next_back().copied().unwrap_or(0);
        let mut compared = 0;
        let mut agreed = 0;
        self.recent_brake.retain(|&tick, both| {
            if let [Some(a), Some(b)] = both {
                compared += 1;
                if a.valves == b.valves {
                    agreed += 1;
                }
                return false;
            }
            tick + 256 > newest
        });
        if compared == 0 {
            return;
        }
        for swap in self
            .swaps
            .iter_mut()
            .filter(|w| matches!(w.phase, SwapPhase::Starting | SwapPhase::Shadow))
        {
            if swap.phase == SwapPhase::Starting {
                swap.phase = SwapPhase::Shadow;
                tracing::info!(swap = swap.record.id, "swap: new controller in shadow");
            }
            swap.compared += compared;
            swap.agreed += agreed;
            swap.record.shadow_ticks_compared = swap.compared;
            swap.record.shadow_valve_agreement = Some(swap.agreed as f64 / swap.compared as f64);
        }
    }

    fn step_swaps(&mut self) -> Result<()> {
        let newest = self.current_tick();
        let mut to_select = None;
        let mut to_retire = Vec::new();
        for swap in self.swaps.iter_mut() {
            let proc = &self.procs[swap.proc_index];
            let dead = !proc.state.alive();
            match swap.phase {
                SwapPhase::Starting | SwapPhase::Shadow | SwapPhase::Switching { .. } if dead => {
                    let status = proc.exit.map_or("no status".to_owned(), |s| s.to_string());
                    swap.record.outcome = if matches!(swap.phase, SwapPhase::Switching { .. }) {
                        SwapOutcome::FellBack
                    } else {
                        SwapOutcome::Failed
                    };
                    swap.record.message = format!(
                        "controller process died ({status}); the previous one stays active"
                    );
                    tracing::error!(swap = swap.record.id, %status, "swap failed");
                    swap.phase = SwapPhase::Over;
                    to_select = Some((0, self.active_slot, slot::NONE));
                }
                SwapPhase::Starting | SwapPhase::Shadow
                    if swap.requested.elapsed() > SWAP_TIMEOUT =>
                {
                    swap.record.outcome = SwapOutcome::Failed;
                    swap.record.message =
                        format!("no shadow output within {SWAP_TIMEOUT:?}; swap abandoned");
                    swap.phase = SwapPhase::Over;
                    to_retire.push(swap.record.slot);
                }
                SwapPhase::Shadow if swap.compared >= SHADOW_TICKS => {
                    let at = newest + SWITCH_LEAD_TICKS;
                    let from_tick = swap.record.requested_switch_tick.map_or(at, |t| t.max(at));
                    if swap
                        .record
                        .requested_switch_tick
                        .is_some_and(|t| t < from_tick)
                    {
                        tracing::warn!(
                            requested = swap.record.requested_switch_tick,
                            from_tick,
                            "requested switch tick passed before the shadow was ready"
                        );
                    }
                    swap.phase = SwapPhase::Switching { from_tick };
                    to_select = Some((from_tick, swap.record.slot, swap.record.previous_slot));
                    tracing::info!(
                        swap = swap.record.id,
                        from_tick,
                        agreement = swap.record.shadow_valve_agreement,
                        "swap: switching"
                    );
                }
                _ => {}
            }
        }
        for s in to_retire {
            self.retire_slot(s);
        }
        if let Some((from_tick, active, standby)) = to_select {
            self.publish_select(from_tick, active, standby)?;
        }
        Ok(())
    }

    /// Child exits and dead iceoryx2 nodes; each death gets its policy.
    fn watch_deaths(&mut self) -> Result<()> {
        let mut died: Vec<(usize, &'static str)> = Vec::new();
        for (i, p) in self.procs.iter_mut().enumerate() {
            if !p.state.alive() {
                continue;
            }
            if let Some(child) = p.child.as_mut()
                && let Some(status) = child.try_wait()?
            {
                p.exit = Some(status);
                if status.success() {
                    p.state = ProcState::Done;
                } else {
                    died.push((i, "child_exit"));
                }
            }
        }
        if self.last_dead_node_scan.elapsed() >= POLL {
            self.last_dead_node_scan = Instant::now();
            // Listed only: on_death removes the dead node's resources after
            // the death is on record.
            for dead in ipc::list_dead_nodes(&self.settings)? {
                if let Some(i) = self
                    .procs
                    .iter()
                    .position(|p| p.state.alive() && dead.pid.is_some() && p.pid == dead.pid)
                    && !died.iter().any(|(j, _)| *j == i)
                {
                    died.push((i, "dead_node"));
                }
            }
        }
        for (i, detected_by) in died {
            self.on_death(i, detected_by)?;
        }
        let now = Instant::now();
        let due: Vec<usize> = self
            .procs
            .iter()
            .enumerate()
            .filter(|(_, p)| p.restart_due.is_some_and(|t| t <= now))
            .map(|(i, _)| i)
            .collect();
        for i in due {
            self.procs[i].restart_due = None;
            self.procs[i].restarts += 1;
            self.spawn(i)?;
        }
        Ok(())
    }

    fn on_death(&mut self, i: usize, detected_by: &'static str) -> Result<()> {
        // Reap it, and clean its iceoryx2 resources so a restart gets its
        // ports back. A dead node can show while its process is still in
        // exit (its lock is gone before waitpid reports it), so the exit
        // status decides: a clean exit is no death.
        {
            let p = &mut self.procs[i];
            if p.exit.is_none()
                && let Some(child) = p.child.as_mut()
            {
                p.exit = child.wait().ok();
            }
            if p.exit.is_some_and(|s| s.success()) {
                p.state = ProcState::Done;
                let _ = ipc::reap_dead_nodes(&self.settings)?;
                return Ok(());
            }
            tracing::warn!(process = %p.spec.name, detected_by, "death detected");
            p.state = ProcState::Dead;
        }
        let cleaned = ipc::reap_dead_nodes(&self.settings)?;
        for node in &cleaned {
            tracing::warn!(node = %node.name, pid = node.pid, "dead iceoryx2 node cleaned up");
        }
        let tick = self.current_tick();
        let p = &self.procs[i];
        let status = p.exit.map_or("unknown".to_owned(), |s| s.to_string());
        let name = p.spec.name.clone();
        tracing::error!(
            process = %name,
            pid = p.pid,
            %status,
            detected_by,
            tick,
            cleaned_nodes = cleaned.len(),
            "process died"
        );
        let action = if p.swap_candidate {
            "swap candidate: the swap handles it".to_owned()
        } else {
            match p.spec.on_death {
                OnDeath::Ignore => "ignored".to_owned(),
                OnDeath::SafeStop => {
                    if self.safe_stop.is_none() {
                        self.safe_stop = Some(name.clone());
                        self.send_control(run_command::SAFE_STOP)?;
                    }
                    "safe state and stop".to_owned()
                }
                OnDeath::Restart => self.schedule_restart(i),
            }
        };
        // A dead active controller with a standby: hand over now rather than
        // after the watchdog's wait.
        if let Some(s) = self.procs[i].slot
            && s == self.active_slot
            && self.standby_slot != slot::NONE
        {
            let standby = self.standby_slot;
            self.active_slot = standby;
            self.standby_slot = slot::NONE;
            self.publish_select(0, standby, slot::NONE)?;
        }
        self.deaths.push(DeathRecord {
            process: name,
            pid: self.procs[i].pid,
            status,
            detected_by,
            tick,
            action,
        });
        Ok(())
    }

    fn schedule_restart(&mut self, i: usize) -> String {
        let policy = self.request.set.restart_policy(&self.procs[i].spec);
        let now = Instant::now();
        let window = Duration::from_secs_f64(policy.window_s);
        let p = &mut self.procs[i];
        while p
            .restart_times
            .front()
            .is_some_and(|t| now.duration_since(*t) > window)
        {
            p.restart_times.pop_front();
        }
        if p.restart_times.len() as u32 >= policy.max_restarts {
            return format!(
                "not restarted: {} restarts within {} s already",
                p.restart_times.len(),
                policy.window_s
            );
        }
        let n = p.restart_times.len() as u32;
        let backoff_ms = policy
            .backoff_initial_ms
            .saturating_mul(1u64 << n.min(16))
            .min(policy.backoff_max_ms);
        p.restart_times.push_back(now);
        p.restart_due = Some(now + Duration::from_millis(backoff_ms));
        p.state = ProcState::Restarting;
        format!("restart in {backoff_ms} ms")
    }

    fn serve_ctl(&mut self) {
        let Some(mut server) = self.ctl.take() else {
            return;
        };
        if let Err(e) = server.poll(|request| self.handle(request)) {
            tracing::warn!(error = %e, "control socket");
        }
        self.ctl = Some(server);
    }

    fn handle(&mut self, request: Request) -> Response {
        match request {
            Request::Status => Response::with_status("ok", self.status()),
            Request::Stop => {
                self.stop_requested = true;
                Response::ok("stopping: the run ends at the next tick")
            }
            Request::Reset => self.reset(),
            Request::SwapAbs {
                controller,
                binary,
                args,
                at_tick,
            } => match self.swap(controller, binary, args, at_tick) {
                Ok(message) => Response::ok(message),
                Err(e) => Response::refused(format!("swap-abs refused: {e:#}")),
            },
        }
    }

    fn tripped(&self) -> Option<String> {
        self.latest_safety
            .filter(|s| s.tripped != 0)
            .map(|s| format!("{} at tick {}", trip::name(s.trip_reason), s.trip_tick))
    }

    fn reset(&mut self) -> Response {
        let Some(trip) = self.tripped() else {
            return Response::refused(
                "reset refused: nothing to reset, the watchdog has not tripped",
            );
        };
        if let Some(who) = &self.safe_stop {
            return Response::refused(format!("reset refused: {who} died and the set is stopping"));
        }
        if let Some(p) = self
            .procs
            .iter()
            .find(|p| p.spec.role.code().is_some() && !p.state.alive() && p.restart_due.is_some())
        {
            return Response::refused(format!(
                "reset refused: {} is restarting; try again once it runs",
                p.spec.name
            ));
        }
        match self.send_control(run_command::RESET) {
            Ok(()) => Response::ok(format!(
                "reset requested ({trip}): the watchdog re-checks at the next tick and clears the trip only if every check passes; see `rig ctl status`"
            )),
            Err(e) => Response::refused(format!("reset: {e}")),
        }
    }

    fn swap(
        &mut self,
        controller: Option<String>,
        binary: Option<PathBuf>,
        args: Vec<String>,
        at_tick: Option<u64>,
    ) -> Result<String> {
        if self.run_started.is_none() {
            bail!("the run has not started");
        }
        if let Some(trip) = self.tripped() {
            bail!("the watchdog has tripped ({trip}); reset first");
        }
        if let Some(who) = &self.safe_stop {
            bail!("{who} died and the set is stopping");
        }
        if let Some(s) = self.swaps.iter().find(|w| {
            matches!(
                w.phase,
                SwapPhase::Starting | SwapPhase::Shadow | SwapPhase::Switching { .. }
            )
        }) {
            bail!("swap {} is still in progress", s.record.id);
        }
        let (label, binary, args) = match (controller, binary) {
            (Some(name), None) => {
                let name = name.replace('-', "_");
                let spec = self.request.set.controllers.get(&name).with_context(|| {
                    let known: Vec<&str> = self
                        .request
                        .set
                        .controllers
                        .keys()
                        .map(String::as_str)
                        .collect();
                    format!("no controller named `{name}`; known: {}", known.join(", "))
                })?;
                (name, spec.binary.clone(), spec.args.clone())
            }
            (None, Some(path)) => {
                if !path.is_file() {
                    bail!("{} is not a file", path.display());
                }
                (path.display().to_string(), path.display().to_string(), args)
            }
            _ => bail!("give a controller or a binary"),
        };
        let target = slot::other(self.active_slot);
        // The standby (if any) makes room: it is no fallback for the new one.
        if self.standby_slot != slot::NONE {
            self.publish_select(0, self.active_slot, slot::NONE)?;
            self.standby_slot = slot::NONE;
        }
        self.retire_slot(target);
        self.swap_count += 1;
        let id = self.swap_count;
        let spec = ProcessSpec {
            name: format!("brake-swap{id}"),
            binary,
            args,
            role: Role::Brake,
            critical: false,
            on_death: OnDeath::Ignore,
            after: Vec::new(),
            restart: None,
            realtime: self
                .request
                .set
                .processes
                .iter()
                .find(|p| p.role == Role::Brake)
                .map(|p| p.realtime.clone())
                .unwrap_or_default(),
            process_args: true,
        };
        let proc_index = self.add_proc(spec, Some(target), true)?;
        let tick = self.current_tick();
        let message = format!(
            "swap {id}: starting {label} in slot {target} (shadow for {SHADOW_TICKS} ticks, then the switch{})",
            at_tick.map_or_else(String::new, |t| format!(" at tick {t} or later"))
        );
        tracing::info!(swap = id, controller = %label, slot = target, at_tick, "swap requested");
        self.swaps.push(Swap {
            record: SwapRecord {
                id,
                controller: label,
                slot: target,
                previous_slot: self.active_slot,
                requested_at_tick: tick,
                requested_switch_tick: at_tick,
                switch_tick: None,
                request_to_active_s: None,
                shadow_ticks_compared: 0,
                shadow_valve_agreement: None,
                outcome: SwapOutcome::InProgress,
                message: "starting".to_owned(),
            },
            proc_index,
            phase: SwapPhase::Starting,
            requested: Instant::now(),
            compared: 0,
            agreed: 0,
        });
        Ok(message)
    }

    fn status(&self) -> StatusReport {
        let swap = self.swaps.last().map(|s| {
            format!(
                "#{} {} -> slot {}: {:?} ({})",
                s.record.id, s.record.controller, s.record.slot, s.record.outcome, s.record.message
            )
        });
        StatusReport {
            mode: self.request.set.mode.as_str().to_owned(),
            clock: self.request.process.clock.as_str().to_owned(),
            tick: self.current_tick(),
            tripped: self.tripped(),
            active_brake_slot: Some(self.active_slot),
            swap,
            processes: self
                .procs
                .iter()
                .map(|p| ProcessStatus {
                    name: p.spec.name.clone(),
                    role: match p.slot {
                        Some(s) => format!("{:?} slot {s}", p.spec.role).to_lowercase(),
                        None => format!("{:?}", p.spec.role).to_lowercase(),
                    },
                    pid: p.pid,
                    state: p.state.as_str().to_owned(),
                    restarts: p.restarts,
                    tick: p.last_beat.map_or(0, |b| b.tick),
                    tick_rate_hz: p.rate.hz,
                    lost_samples: p.last_beat.map_or(0, |b| b.lost_samples),
                    deadline_misses: p.last_beat.map_or(0, |b| b.deadline_misses),
                    realtime: p
                        .grant
                        .as_ref()
                        .and_then(|g| serde_json::to_value(g.to_string()).ok()),
                })
                .collect(),
        }
    }

    /// Terminates whatever still runs: SIGTERM, then SIGKILL after a grace
    /// period.
    fn shut_down(&mut self) {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        for p in self.procs.iter_mut() {
            p.restart_due = None;
            if let Some(child) = p.child.as_mut() {
                if let Ok(Some(s)) = child.try_wait() {
                    p.exit.get_or_insert(s);
                    continue;
                }
                if let Ok(pid) = i32::try_from(child.id()) {
                    let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
                }
            }
        }
        let deadline = Instant::now() + Duration::from_secs(3);
        loop {
            let mut running = false;
            for p in self.procs.iter_mut() {
                if let Some(child) = p.child.as_mut() {
                    match child.try_wait() {
                        Ok(Some(s)) => {
                            p.exit.get_or_insert(s);
                        }
                        Ok(None) => running = true,
                        Err(_) => {}
                    }
                }
            }
            if !running || Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        for p in self.procs.iter_mut() {
            if let Some(child) = p.child.as_mut()
                && let Ok(None) = child.try_wait()
            {
                let _ = child.kill();
                if let Ok(s) = child.wait() {
                    p.exit.get_or_insert(s);
                }
            }
            p.child = None;
        }
    }
}

/// Children must not inherit the supervisor's FIFO priority: one that asks
/// for none (the logger) runs SCHED_OTHER. SCHED_RESET_ON_FORK does that.
fn reset_policy_on_fork(priority: u8) -> Result<()> {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: plain syscall on this thread with a valid, initialised param.
    let rc = unsafe {
        libc::sched_setscheduler(0, libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK, &param)
    };
    if rc != 0 {
        bail!(
            "sched_setscheduler(SCHED_FIFO | SCHED_RESET_ON_FORK, {priority}): {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

/// Removes the set's shared-memory and socket files once every process has
/// exited: iceoryx2 leaves a small management file per prefix behind. Only
/// files named with the set's prefix go, and then the directories they leave
/// empty, so a root shared with anything else keeps what is not ours.
pub fn remove_ipc_files(settings: &IpcSettings) {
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
