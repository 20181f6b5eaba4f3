//! A session (`rig up`): the set's persistent processes (the tick owner,
//! the emulator, the watchdog and any peer) stay up across runs, holding
//! the corner; each `rig ctl run` starts the per-run processes (braking
//! controllers and logger), prepares and starts the run, and collects it
//! as `rig test` does. The protocol between the processes is in the book:
//! `docs/src/architecture.md`, "Sessions".
//!
//! One run at a time: a `run` while one goes on is refused with the run
//! that goes on (not queued: a queued test would start on a rig the
//! operator is not looking at). A run is refused while the watchdog's trip
//! is latched (`rig ctl trip-reset` first) and once a persistent process
//! is gone (the session must come down and up again).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Instant, SystemTime};

use anyhow::{Context, Result, bail};
use rig_msgs::{process_state, run_command};
use rig_node::process::{ProcessArgs, StopFlag};
use rig_node::session::{Corner, RunSpec};

use super::spawn::Proc;
use super::swap::{Selections, Swaps};
use super::{EXIT_TIMEOUT, POLL, READY_TIMEOUT, Supervisor, SupervisorReport, hangs};

mod requests;
use crate::ctl::{RunEntry, RunState};
use crate::set::{ControllerSpec, ProcessSpec, Role};

/// Whether a process of the set is started for each run (braking
/// controllers, the logger and the viewer) rather than kept for the
/// session. The viewer serves one run, as a `rig test`'s does: its
/// clients reconnect to the next run's.
pub fn per_run(spec: &ProcessSpec) -> bool {
    matches!(spec.role, Role::Brake | Role::Logger | Role::Viewer)
}

/// A run asked for and cleared (its input loaded, its loop through the
/// preflight), waiting for the session loop to take it.
#[derive(Debug, Clone)]
pub struct RunPlan {
    pub id: u16,
    /// The run's arguments: the session's configuration and `--set`, the
    /// run's scenario and `--set`.
    pub process: ProcessArgs,
    /// The run's own `--set`, as written into its spec file.
    pub sets: Vec<String>,
    pub dir: PathBuf,
    pub controller: String,
    /// The preflight that cleared it (at `rig ctl run`).
    pub preflight: crate::preflight::PreflightReport,
    /// The run's `wheel.rolling_radius_m`, for the client's live status.
    pub wheel_radius_m: f64,
}

/// The run the session is in.
#[derive(Debug, Clone)]
struct CurrentRun {
    plan: RunPlan,
}

/// What a session keeps beside the supervisor's per-run state.
#[derive(Debug)]
pub struct SessionState {
    /// The session's directory: `logs/` of the persistent processes,
    /// `specs/run-N.toml`, `runs/NNN-SCENARIO/` and `runs.jsonl`.
    pub dir: PathBuf,
    /// The process-set file, named in errors and the preflight.
    pub set_path: PathBuf,
    /// Where the runs' spec files go (`run-N.toml`), read by the persistent
    /// processes (`--session-runs`).
    pub runs_dir: PathBuf,
    current: Option<CurrentRun>,
    pending: Option<RunPlan>,
    last_id: u16,
    pub(super) down: bool,
    /// The persistent processes are up: runs can go.
    up: bool,
    /// Why no more runs can go (a persistent process is gone).
    broken: Option<String>,
    /// A swap between runs: the controller the next runs start with.
    next_controller: Option<(String, ControllerSpec)>,
    finished: BTreeMap<u16, RunState>,
    index: Vec<RunEntry>,
}

impl SessionState {
    pub fn new(dir: PathBuf, set_path: PathBuf) -> Self {
        SessionState {
            runs_dir: dir.join("specs"),
            dir,
            set_path,
            current: None,
            pending: None,
            last_id: 0,
            down: false,
            up: false,
            broken: None,
            next_controller: None,
            finished: BTreeMap::new(),
            index: Vec::new(),
        }
    }

    /// The run id control messages carry: the current run's, else the last.
    pub fn run_id(&self) -> u16 {
        self.current.as_ref().map_or(self.last_id, |c| c.plan.id)
    }

    /// Why a new run cannot go now, if one is going.
    pub fn busy(&self) -> Option<String> {
        self.pending_or_current().map(|plan| {
            format!(
                "run {} ({}) is going; one run at a time: wait for it to end (`rig ctl runs`)",
                plan.id,
                plan.process.scenario.display()
            )
        })
    }

    /// For `rig ctl status`: the run going (or idle) and the runs so far.
    pub fn describe(&self) -> String {
        let now = match (self.pending_or_current(), &self.broken) {
            (Some(plan), _) => format!(
                "run {} ({}) going",
                plan.id,
                plan.process.scenario.display()
            ),
            (None, Some(why)) => format!("stopped: {why}"),
            (None, None) if self.up => "idle".to_owned(),
            (None, None) => "coming up".to_owned(),
        };
        format!("{now}; {} runs done", self.index.len())
    }

    pub fn broken(&self) -> Option<&str> {
        self.broken.as_deref()
    }

    pub fn in_run(&self) -> bool {
        self.current.is_some()
    }

    pub fn next_id(&self) -> u16 {
        self.last_id + 1
    }

    /// Takes a cleared run: the session loop starts it.
    pub fn queue(&mut self, plan: RunPlan) {
        self.last_id = plan.id;
        self.pending = Some(plan);
    }

    pub fn pending_or_current(&self) -> Option<&RunPlan> {
        self.pending
            .as_ref()
            .or(self.current.as_ref().map(|c| &c.plan))
    }

    pub fn finished(&self, id: u16) -> Option<&RunState> {
        self.finished.get(&id)
    }

    pub fn index(&self) -> &[RunEntry] {
        &self.index
    }

    /// A swap between runs: the controller the next runs start with.
    pub fn choose_controller(&mut self, name: String, spec: ControllerSpec) {
        self.next_controller = Some((name, spec));
    }

    pub fn controller_label(&self, scenario_controller: &str) -> String {
        self.next_controller
            .as_ref()
            .map_or_else(|| scenario_controller.to_owned(), |(n, _)| n.clone())
    }

    pub fn record(&mut self, state: RunState, entry: RunEntry) {
        self.finished.insert(state.id, state);
        self.index.push(entry);
    }
}

/// How a run of the session ended, for the summary.
pub struct RunEnded {
    pub plan: RunPlan,
    pub started: SystemTime,
    pub report: SupervisorReport,
    pub error: Option<anyhow::Error>,
}

impl Supervisor<'_> {
    fn session(&self) -> &SessionState {
        self.session.as_ref().expect("a session supervisor")
    }

    fn session_mut(&mut self) -> &mut SessionState {
        self.session.as_mut().expect("a session supervisor")
    }

    /// `rig up`: starts the persistent processes, calls `up` once they are
    /// ready, then idles until `down` (or a signal), running each run
    /// `rig ctl run` asks for and handing it to `on_run` when it is over.
    /// Always brings the set down in order and releases the prefix.
    pub fn run_session(
        mut self,
        stop: &StopFlag,
        up: impl FnOnce(&Self),
        mut on_run: impl FnMut(&mut SessionState, RunEnded),
    ) -> Result<()> {
        let outcome = self.start_persistent(stop).and_then(|()| {
            up(&self);
            self.idle(stop, &mut on_run)
        });
        let down = self.bring_down();
        self.shut_down();
        // The ports and the node go before the prefix's files do.
        let namespace = self.namespace.take();
        drop(self);
        if let Some(namespace) = namespace {
            let removed = namespace.release();
            tracing::debug!(%removed, "iceoryx2 namespace released");
        }
        outcome.and(down)
    }

    /// The persistent processes, in the set's order, each once the ones it
    /// starts after (that are persistent) are ready.
    fn start_persistent(&mut self, stop: &StopFlag) -> Result<()> {
        let members = self.set_members(|spec| !per_run(spec))?;
        self.start_members(members, stop)?;
        tracing::info!("session up: the set idles until `rig ctl run`");
        self.session_mut().up = true;
        Ok(())
    }

    fn idle(
        &mut self,
        stop: &StopFlag,
        on_run: &mut impl FnMut(&mut SessionState, RunEnded),
    ) -> Result<()> {
        loop {
            if stop.raised() || self.session().down {
                return Ok(());
            }
            std::thread::sleep(POLL);
            self.poll_inputs()?;
            self.watch_deaths()?;
            self.note_broken();
            self.serve_ctl();
            if let Some(plan) = self.session_mut().pending.take() {
                let ended = self.run_one(plan, stop);
                let session = self.session.as_mut().expect("a session supervisor");
                on_run(session, ended);
            }
        }
    }

    /// A persistent process that died ends the session's runs.
    fn note_broken(&mut self) {
        if self.session().broken.is_some() {
            return;
        }
        let gone = self
            .procs
            .iter()
            .find(|p| !per_run(&p.spec) && !p.state.alive() && p.restart_due.is_none())
            .map(|p| format!("{} is gone ({})", p.spec.name, p.state.as_str()));
        if let Some(why) = gone.or_else(|| self.safe_stop.clone().map(|w| format!("{w} stopped"))) {
            tracing::error!(
                why,
                "the session can run no more tests: `rig ctl down`, then `rig up`"
            );
            self.session_mut().broken = Some(format!(
                "{why}; the session can run no more tests: `rig ctl down`, then `rig up`"
            ));
        }
    }

    /// One run, from its spec file to the report: prepare, start the
    /// per-run processes, START, supervise until the tick owner is done
    /// with it, collect. Per-run state is fresh for each run.
    fn run_one(&mut self, plan: RunPlan, stop: &StopFlag) -> RunEnded {
        let started = SystemTime::now();
        self.swaps = Swaps::default();
        self.selections = Selections::default();
        self.deaths.clear();
        self.hangs = hangs::HangWatch::default();
        self.standby_offered = None;
        self.stop_requested = false;
        self.run_started = None;
        self.latest_safety = None;
        self.logger_parts.clear();
        self.recording_wall_start_ns = 0;
        self.session_mut().current = Some(CurrentRun { plan: plan.clone() });
        let outcome = self.run_steps(&plan, stop);
        let (run_wall_s, error) = match outcome {
            Ok(wall) => (wall, None),
            Err(e) => {
                tracing::error!(run = plan.id, error = %format!("{e:#}"), "run failed");
                // What still runs of this run goes; the session stays.
                self.stop_per_run();
                (None, Some(e))
            }
        };
        let report = self.run_report(run_wall_s);
        self.procs.retain(|p| !per_run(&p.spec));
        self.hangs = hangs::HangWatch::default();
        self.run_started = None;
        self.session_mut().current = None;
        self.note_broken();
        RunEnded {
            plan,
            started,
            report,
            error,
        }
    }

    fn run_steps(&mut self, plan: &RunPlan, stop: &StopFlag) -> Result<Option<f64>> {
        std::fs::create_dir_all(plan.dir.join("logs"))
            .with_context(|| format!("creating {}", plan.dir.join("logs").display()))?;
        self.write_spec(plan)?;
        self.send_control(run_command::PREPARE)?;
        self.await_prepared(plan.id, stop)?;
        let controller = self.session().next_controller.clone();
        let mut members = self.set_members(per_run)?;
        if let Some((_, c)) = &controller {
            for spec in &mut members {
                if spec.role == Role::Brake && !spec.standby {
                    spec.binary.clone_from(&c.binary);
                    spec.args.clone_from(&c.args);
                }
            }
        }
        let started = std::time::Instant::now();
        self.start_members(members, stop)?;
        self.select_initial_standby()?;
        self.start_wall_s = Some(started.elapsed().as_secs_f64());
        self.supervise_run(plan.id, stop)
    }

    /// `RUNS/run-N.toml`: what the persistent processes load on PREPARE.
    fn write_spec(&self, plan: &RunPlan) -> Result<()> {
        let scenario = std::path::absolute(&plan.process.scenario)
            .with_context(|| format!("resolving {}", plan.process.scenario.display()))?;
        let spec = RunSpec {
            scenario,
            set: plan.sets.clone(),
            // `rig ctl run` goes on from the corner the run before left.
            corner: Corner::Carried,
        };
        let dir = &self.session().runs_dir;
        spec.write(dir, plan.id)
            .with_context(|| format!("writing {}", RunSpec::path(dir, plan.id).display()))?;
        Ok(())
    }

    /// Until every persistent process that beats says READY for run `id`.
    fn await_prepared(&mut self, id: u16, stop: &StopFlag) -> Result<()> {
        let deadline = Instant::now() + READY_TIMEOUT;
        loop {
            if stop.raised() {
                bail!("stopped by signal before run {id} started");
            }
            self.poll_inputs()?;
            self.watch_deaths()?;
            let mut waiting = Vec::new();
            for p in self.procs.iter().filter(|p| p.spec.role.code().is_some()) {
                match p.last_beat {
                    Some(b) if b.run == id && b.state == process_state::FAILED => bail!(
                        "{} could not load run {id}'s spec (see {})",
                        p.spec.name,
                        self.logs.join(format!("{}.log", p.spec.name)).display()
                    ),
                    Some(b) if b.run == id && b.state == process_state::READY => {}
                    _ if !p.state.alive() => bail!("{} is gone", p.spec.name),
                    _ => waiting.push(p.spec.name.clone()),
                }
            }
            if waiting.is_empty() {
                return Ok(());
            }
            if Instant::now() > deadline {
                bail!(
                    "not prepared for run {id} within {READY_TIMEOUT:?}: {}",
                    waiting.join(", ")
                );
            }
            self.serve_ctl();
            std::thread::sleep(POLL);
        }
    }

    /// START, then watch until the tick owner is done with run `id`, then
    /// until the per-run processes have exited.
    fn supervise_run(&mut self, id: u16, stop: &StopFlag) -> Result<Option<f64>> {
        self.send_control(run_command::START)?;
        let started = Instant::now();
        self.run_started = Some(started);
        tracing::info!(run = id, "run started");
        let mut stop_sent = false;
        loop {
            let stop_now = stop.raised() || self.stop_requested || self.session().down;
            let owner = self.supervise_step(stop_now, &mut stop_sent)?;
            let done = self.procs[owner].last_beat.is_some_and(|b| {
                b.run == id && matches!(b.state, process_state::DONE | process_state::IDLE)
            });
            let owner_gone =
                !self.procs[owner].state.alive() && self.procs[owner].restart_due.is_none();
            if done || owner_gone {
                let run_wall_s = started.elapsed().as_secs_f64();
                if owner_gone && self.safe_stop.is_none() {
                    bail!(
                        "{} failed: {}",
                        self.procs[owner].spec.name,
                        self.procs[owner]
                            .exit
                            .map_or("no status".to_owned(), |s| s.to_string())
                    );
                }
                self.await_exits_of_run()?;
                return Ok(Some(run_wall_s));
            }
        }
    }

    /// After the run: the per-run processes end on the run-complete frame.
    fn await_exits_of_run(&mut self) -> Result<()> {
        let deadline = Instant::now() + EXIT_TIMEOUT;
        let of_run = |p: &Proc| per_run(&p.spec) && p.state.alive();
        while self.procs.iter().any(of_run) && Instant::now() < deadline {
            self.poll_inputs()?;
            for p in self.procs.iter_mut().filter(|p| of_run(p)) {
                if let Some(child) = p.child.as_mut()
                    && let Some(status) = child.try_wait()?
                {
                    p.exit = Some(status);
                    p.state = if status.success() {
                        super::ProcState::Done
                    } else {
                        super::ProcState::Dead
                    };
                }
            }
            self.watch_hangs_after_run();
            self.serve_ctl();
            std::thread::sleep(POLL);
        }
        if let Some(p) = self.procs.iter().find(|p| of_run(p)) {
            let name = p.spec.name.clone();
            self.stop_per_run();
            bail!("{name} did not exit within {EXIT_TIMEOUT:?} of the run's end");
        }
        Ok(())
    }

    /// Kills what still runs of the current run's processes.
    fn stop_per_run(&mut self) {
        for p in self.procs.iter_mut().filter(|p| per_run(&p.spec)) {
            p.restart_due = None;
            if let Some(child) = p.child.as_mut() {
                if let Ok(Some(s)) = child.try_wait() {
                    p.exit.get_or_insert(s);
                    continue;
                }
                let _ = child.kill();
                if let Ok(s) = child.wait() {
                    p.exit.get_or_insert(s);
                }
            }
            p.state = super::ProcState::Dead;
        }
    }

    /// The run's report: the persistent processes as they are, the run's
    /// own as they ended.
    fn run_report(&mut self, run_wall_s: Option<f64>) -> SupervisorReport {
        SupervisorReport {
            processes: self.process_reports(),
            deaths: std::mem::take(&mut self.deaths),
            swaps: std::mem::take(&mut self.swaps).into_records(),
            safe_stop: self.safe_stop.clone(),
            safe_stop_cause: self.safe_stop_cause.clone(),
            logger_parts: std::mem::take(&mut self.logger_parts),
            last_beats: self.last_beats.clone(),
            run_wall_s,
            start_wall_s: self.start_wall_s.take(),
            cleaned_at_start: self.cleaned_at_start.take(),
            last_safety: self.latest_safety,
        }
    }

    /// `down`: STOP to the idle set (each persistent process ends: the tick
    /// owner leaves the rig in its safe state), then the exits.
    fn bring_down(&mut self) -> Result<()> {
        tracing::info!("session down: stopping the set");
        // Run 0: the session, not a run.
        self.send_control_for(run_command::STOP, 0)?;
        let deadline = Instant::now() + EXIT_TIMEOUT;
        while self.procs.iter().any(|p| p.state.alive()) && Instant::now() < deadline {
            for p in self.procs.iter_mut().filter(|p| p.state.alive()) {
                if let Some(child) = p.child.as_mut()
                    && let Some(status) = child.try_wait()?
                {
                    p.exit = Some(status);
                    p.state = if status.success() {
                        super::ProcState::Done
                    } else {
                        super::ProcState::Dead
                    };
                }
                if p.spec.role.code().is_none() {
                    // A peer does not take run control: it is stopped by
                    // the shutdown once the rest is down.
                    continue;
                }
            }
            if self
                .procs
                .iter()
                .all(|p| !p.state.alive() || p.spec.role.code().is_none())
            {
                break;
            }
            std::thread::sleep(POLL);
        }
        let failed: Vec<String> = self
            .procs
            .iter()
            .filter(|p| p.spec.role.code().is_some())
            .filter_map(|p| match p.exit {
                Some(s) if !s.success() => Some(format!("{} {s}", p.spec.name)),
                None if p.state.alive() => Some(format!("{} still running", p.spec.name)),
                _ => None,
            })
            .collect();
        if failed.is_empty() {
            Ok(())
        } else {
            bail!("the set did not come down cleanly: {}", failed.join(", "))
        }
    }

    /// The current run's arguments, in a session run.
    pub(super) fn run_process(&self) -> Option<&ProcessArgs> {
        self.session
            .as_ref()
            .and_then(|s| s.current.as_ref())
            .map(|c| &c.plan.process)
    }

    /// The current run's directory, in a session run.
    pub(super) fn run_dir(&self) -> Option<&std::path::Path> {
        self.session
            .as_ref()
            .and_then(|s| s.current.as_ref())
            .map(|c| c.plan.dir.as_path())
    }
}
