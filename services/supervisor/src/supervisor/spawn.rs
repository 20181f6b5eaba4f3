//! Starting processes: the command line of each (binaries resolved by
//! [`crate::binaries::resolve`]), its log file, the wait until it reports
//! ready, and the check of the real-time settings it got.

use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use rig_msgs::Heartbeat;
use rig_node::child::{self, LogMode, SpawnError};
use rig_node::process::{ProcessArgs, StopFlag};
use rig_rt::{ProcessGrant, RealtimeArgs};
use serde::Serialize;

use super::restart::RestartWindow;
use super::{POLL, READY_TIMEOUT, Supervisor};
use crate::set::{Mode, ProcessSpec, Role};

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
    pub fn as_str(self) -> &'static str {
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

    pub fn alive(self) -> bool {
        matches!(
            self,
            ProcState::Starting | ProcState::Ready | ProcState::Running
        )
    }
}

/// One process the supervisor runs (a set member or a swapped-in controller).
pub(super) struct Proc {
    pub spec: ProcessSpec,
    /// Brake slot, for braking controllers.
    pub slot: Option<u8>,
    pub child: Option<Child>,
    pub pid: Option<u32>,
    pub state: ProcState,
    pub exit: Option<ExitStatus>,
    pub restart: Restarts,
    pub last_beat: Option<Heartbeat>,
    pub rate: RateMeter,
    pub grant: Option<ProcessGrant>,
    pub grant_problems: Vec<String>,
    /// A swap candidate is never restarted: its swap fails instead.
    pub swap_candidate: bool,
}

/// A process's restarts: how many, the window its policy counts them in,
/// and when the next one is due.
#[derive(Default)]
pub(super) struct Restarts {
    pub count: u32,
    pub window: RestartWindow,
    pub due: Option<Instant>,
}

impl Proc {
    fn new(spec: ProcessSpec, slot: Option<u8>, swap_candidate: bool) -> Proc {
        Proc {
            spec,
            slot,
            child: None,
            pid: None,
            state: ProcState::Starting,
            exit: None,
            restart: Restarts::default(),
            last_beat: None,
            rate: RateMeter::default(),
            grant: None,
            grant_problems: Vec::new(),
            swap_candidate,
        }
    }
}

/// A process's tick rate from its heartbeats, over windows of at least
/// half a second.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct RateMeter {
    mark: Option<(Instant, u64)>,
    pub hz: f64,
}

impl RateMeter {
    pub fn update(&mut self, now: Instant, tick: u64) {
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

impl Supervisor<'_> {
    /// The set's processes that `keep` keeps, in start order (every one
    /// after its `after`s), each with the specification to start.
    pub(super) fn set_members(
        &self,
        keep: impl Fn(&ProcessSpec) -> bool,
    ) -> Result<Vec<ProcessSpec>> {
        let order = self
            .request
            .set
            .start_order()
            .map_err(|c| anyhow::anyhow!("process set has a cycle through {c}"))?;
        Ok(order
            .into_iter()
            .map(|index| self.request.set.processes[index].clone())
            .filter(|spec| keep(spec))
            .collect())
    }

    /// Starts `members` (in start order): each as soon as those of its
    /// `after`s that are among them are ready (the others are up already),
    /// then waits until all are ready, at most [`READY_TIMEOUT`] in all.
    pub(super) fn start_members(
        &mut self,
        members: Vec<ProcessSpec>,
        stop: &StopFlag,
    ) -> Result<()> {
        let deadline = Instant::now() + READY_TIMEOUT;
        // By member: the index of its process once started, and whether it
        // is ready (its real-time settings checked).
        let mut started: Vec<Option<usize>> = vec![None; members.len()];
        let mut ready = vec![false; members.len()];
        loop {
            for m in 0..members.len() {
                if started[m].is_some() {
                    continue;
                }
                let waits_for = |dep: &String| {
                    members
                        .iter()
                        .position(|o| &o.name == dep)
                        .is_some_and(|d| !ready[d])
                };
                if members[m].after.iter().any(waits_for) {
                    continue;
                }
                let spec = members[m].clone();
                let slot = spec.brake_slot();
                started[m] = Some(self.add_proc(spec, slot, false)?);
            }
            if let Some(signal) = stop.take() {
                return Err(crate::lifecycle::StoppedBeforeStart { by: signal }.into());
            }
            self.poll_inputs()?;
            for m in 0..members.len() {
                if let Some(i) = started[m]
                    && !ready[m]
                    && self.ready_step(i)?
                {
                    self.check_realtime(i)?;
                    ready[m] = true;
                }
            }
            if ready.iter().all(|&r| r) {
                return Ok(());
            }
            if Instant::now() > deadline {
                let waiting: Vec<&str> = (0..members.len())
                    .filter(|&m| !ready[m])
                    .map(|m| members[m].name.as_str())
                    .collect();
                bail!("{} not ready within {READY_TIMEOUT:?}", waiting.join(", "));
            }
            self.serve_ctl();
            std::thread::sleep(POLL);
        }
    }

    /// Starts a new process; returns its index. One that cannot be started
    /// is not kept.
    pub(super) fn add_proc(
        &mut self,
        spec: ProcessSpec,
        slot: Option<u8>,
        swap_candidate: bool,
    ) -> Result<usize> {
        self.table.procs.push(Proc::new(spec, slot, swap_candidate));
        let i = self.table.procs.len() - 1;
        if let Err(e) = self.spawn(i) {
            self.table.procs.pop();
            return Err(e);
        }
        Ok(i)
    }

    /// The command line of process `i`: the set's common arguments and its
    /// real-time settings (for rigstack services), the logger's part file,
    /// the brake slot, then its own arguments.
    fn command(&mut self, i: usize) -> Command {
        let enforcement = self.request.set.mode.enforcement();
        let p = &self.table.procs[i];
        let mut command = Command::new(crate::binaries::resolve(
            &self.request.launcher,
            &p.spec.binary,
        ));
        let of_run = p.spec.per_run();
        if p.spec.process_args {
            // In a session the per-run processes get the run's arguments,
            // the persistent ones the session's and where the runs' specs
            // are.
            match self.run_process() {
                Some(run) if of_run => command.args(run.to_args()),
                _ => command.args(
                    ProcessArgs {
                        session_runs: Some(self.session.specs.path.clone()),
                        ..self.request.process.clone()
                    }
                    .to_args(),
                ),
            };
            command.args(RealtimeArgs::new(&p.spec.realtime, enforcement).to_args());
        }
        if p.spec.role == Role::Logger {
            // Each start of the logger writes its own part; the parts are
            // merged after the run.
            let out_dir = self.run_dir().unwrap_or(&self.request.out_dir);
            let part = out_dir.join(format!(
                "recording.part{:02}.mcap",
                self.run.logger_parts.len()
            ));
            command.arg("--out").arg(&part);
            self.run.logger_parts.push(part);
        }
        if matches!(p.spec.role, Role::Logger | Role::Viewer) {
            // The recording and the live view put a tick at the same date:
            // the run's start, taken when the first of them starts.
            if self.run.recording_wall_start_ns == 0 {
                self.run.recording_wall_start_ns = rig_recording::unix_now_ns();
            }
            command.args([
                "--wall-start-unix-ns".to_owned(),
                self.run.recording_wall_start_ns.to_string(),
            ]);
        }
        if let Some(s) = p.slot {
            command.args(["--slot", &s.to_string()]);
        }
        command.args(&p.spec.args);
        command
    }

    /// Starts (or restarts) process `i`, its output appended to its log
    /// ([`rig_node::child`]: it gets SIGTERM when the supervisor goes, so
    /// the set never runs on without it). Every spawn, restart and swap
    /// comes from the supervisor's main thread, which lives for the whole
    /// run, as the death signal needs.
    pub(super) fn spawn(&mut self, i: usize) -> Result<()> {
        let mut command = self.command(i);
        // Only the supervisor talks to systemd (`NotifyAccess=main`).
        command.env_remove("NOTIFY_SOCKET");
        let log_path = self.log_path(i);
        let child = child::spawn(&mut command, &log_path, LogMode::Append).map_err(|e| {
            let p = &self.table.procs[i].spec;
            match e {
                SpawnError::Start { source, .. } => anyhow::Error::new(source)
                    .context(format!("starting {} ({})", p.name, p.binary)),
                log => anyhow::Error::new(log),
            }
        })?;
        if let Some(namespace) = self.namespace.as_mut()
            && let Err(e) = namespace.record_started(child.id(), &self.table.procs[i].spec.name)
        {
            // The run goes on; only a rerun after a killed supervisor would
            // not wait for this process.
            tracing::warn!(error = %e, "process not recorded in the prefix's lock file");
        }
        let p = &mut self.table.procs[i];
        p.pid = Some(child.id());
        p.child = Some(child);
        p.state = ProcState::Starting;
        p.exit = None;
        p.last_beat = None;
        p.grant = None;
        tracing::info!(process = %p.spec.name, pid = p.pid, slot = p.slot, "started");
        Ok(())
    }

    /// Process `i`'s log: in the run's directory for a session's per-run
    /// processes, else in the set's.
    pub(super) fn log_path(&self, i: usize) -> std::path::PathBuf {
        let p = &self.table.procs[i];
        let dir = match self.run_dir() {
            Some(run) if p.spec.per_run() => run.join("logs"),
            _ => self.table.logs.clone(),
        };
        dir.join(format!("{}.log", p.spec.name))
    }

    /// Whether process `i` is ready, from the inputs polled last; Err if it
    /// exited before it was.
    fn ready_step(&mut self, i: usize) -> Result<bool> {
        let p = &mut self.table.procs[i];
        if p.spec.role.code().is_none() {
            p.state = ProcState::Ready;
        }
        if p.state == ProcState::Ready || p.state == ProcState::Running {
            return Ok(true);
        }
        if let Some(child) = p.child.as_mut()
            && let Some(status) = child.try_wait()?
        {
            p.exit = Some(status);
            let name = p.spec.name.clone();
            bail!(
                "{name} exited before it was ready: {status} (see {})",
                self.log_path(i).display()
            );
        }
        Ok(false)
    }

    /// Reads every thread's settings from /proc and compares them with the
    /// request. In rig mode a process without its settings refuses to run
    /// itself; the supervisor refuses too, in case it did not.
    fn check_realtime(&mut self, i: usize) -> Result<()> {
        let mode = self.request.set.mode;
        let p = &mut self.table.procs[i];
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
}

/// Children must not inherit the supervisor's FIFO priority: one that asks
/// for none (the logger) runs SCHED_OTHER. SCHED_RESET_ON_FORK does that.
pub(super) fn reset_policy_on_fork(priority: u8) -> Result<()> {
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
