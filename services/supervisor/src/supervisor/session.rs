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
use super::{EXIT_TIMEOUT, POLL, READY_TIMEOUT, Supervisor, SupervisorReport};

mod requests;
use crate::ctl::{RunEntry, RunState};
use crate::set::{ControllerSpec, ProcessSpec, Role};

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
    /// The corner the run starts from: `rig ctl run` goes on from the one
    /// the run before left; a campaign's run starts from its scenario's
    /// initial state, so that it equals a separate `rig test`.
    pub corner: Corner,
}

/// The run the session is in.
#[derive(Debug, Clone)]
struct CurrentRun {
    plan: RunPlan,
}

/// How many runs a set is up for: `rig test`'s one, or a session's many
/// (the [lifecycle](crate::lifecycle)'s `Runs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Runs {
    /// `rig test`: the set starts with the run's own scenario, and that
    /// run's preflight clears it (`--allow-unstable` as given).
    One { allow_unstable: bool },
    /// `rig up`: the set idles with its idle scenario; each run is cleared
    /// when it is asked for. In rig mode the host must pass `rig doctor`.
    Many,
}

/// What a session keeps beside the supervisor's per-run state.
#[derive(Debug)]
pub struct SessionState {
    pub runs: Runs,
    /// The session's directory: `logs/` of the persistent processes,
    /// `specs/run-N.toml`, `runs/NNN-SCENARIO/` and `runs.jsonl` (a `rig
    /// test`'s: its output directory, its one spec elsewhere).
    pub dir: PathBuf,
    /// The process-set file, named in errors and the preflight.
    pub set_path: PathBuf,
    /// Where the runs' spec files go (`run-N.toml`), read by the persistent
    /// processes (`--session-runs`).
    pub specs: SpecDir,
    queue: RunQueue,
    pub(super) down: bool,
    /// The persistent processes' start, first spawn to all ready, s: set
    /// once they are up (runs can go).
    pub(super) up_wall_s: Option<f64>,
    /// Why no more runs can go (a persistent process is gone).
    broken: Option<String>,
    /// A swap between runs: the controller the next runs start with.
    next_controller: Option<(String, ControllerSpec)>,
    history: RunHistory,
}

/// The directory of a session's run specs. A `rig test`'s one spec lives in
/// a directory of its own, not among its outputs; removed with the session.
#[derive(Debug)]
pub struct SpecDir {
    pub path: PathBuf,
    _of_one_run: Option<tempfile::TempDir>,
}

/// The run asked for and the one going.
#[derive(Debug, Default)]
struct RunQueue {
    current: Option<CurrentRun>,
    pending: Option<RunPlan>,
    last_id: u16,
}

/// The runs over: their results for `run-result`, their index lines.
#[derive(Debug, Default)]
struct RunHistory {
    finished: BTreeMap<u16, RunState>,
    index: Vec<RunEntry>,
}

impl SessionState {
    /// A session in `dir`; its runs' specs in `dir/specs` (a session of
    /// one run: in a temporary directory of its own).
    pub fn new(dir: PathBuf, set_path: PathBuf, runs: Runs) -> Result<Self> {
        let specs = match runs {
            Runs::Many => SpecDir {
                path: dir.join("specs"),
                _of_one_run: None,
            },
            Runs::One { .. } => {
                let tmp = tempfile::Builder::new()
                    .prefix("rig-test-specs.")
                    .tempdir()
                    .context("a directory for the run's spec")?;
                SpecDir {
                    path: tmp.path().to_owned(),
                    _of_one_run: Some(tmp),
                }
            }
        };
        std::fs::create_dir_all(&specs.path)
            .with_context(|| format!("creating {}", specs.path.display()))?;
        Ok(SessionState {
            runs,
            dir,
            set_path,
            specs,
            queue: RunQueue::default(),
            down: false,
            up_wall_s: None,
            broken: None,
            next_controller: None,
            history: RunHistory::default(),
        })
    }

    /// The run id control messages carry: the current run's, else the last.
    pub fn run_id(&self) -> u16 {
        self.queue
            .current
            .as_ref()
            .map_or(self.queue.last_id, |c| c.plan.id)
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
            (None, None) if self.up_wall_s.is_some() => "idle".to_owned(),
            (None, None) => "coming up".to_owned(),
        };
        format!("{now}; {} runs done", self.history.index.len())
    }

    pub fn broken(&self) -> Option<&str> {
        self.broken.as_deref()
    }

    pub fn in_run(&self) -> bool {
        self.queue.current.is_some()
    }

    pub fn next_id(&self) -> u16 {
        self.queue.last_id + 1
    }

    /// Takes a cleared run: the session loop starts it.
    pub fn queue(&mut self, plan: RunPlan) {
        self.queue.last_id = plan.id;
        self.queue.pending = Some(plan);
    }

    pub fn pending_or_current(&self) -> Option<&RunPlan> {
        self.queue
            .pending
            .as_ref()
            .or(self.queue.current.as_ref().map(|c| &c.plan))
    }

    pub fn finished(&self, id: u16) -> Option<&RunState> {
        self.history.finished.get(&id)
    }

    pub fn index(&self) -> &[RunEntry] {
        &self.history.index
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
        self.history.finished.insert(state.id, state);
        self.history.index.push(entry);
    }
}

/// How a run of the session ended, for the summary.
pub struct RunEnded {
    pub plan: RunPlan,
    pub started: SystemTime,
    pub report: SupervisorReport,
    pub error: Option<anyhow::Error>,
    /// The disk space held for the run's summary since it began.
    pub reserve: crate::reserve::SummaryReserve,
}

/// What `down` leaves: each process's end, and whether the set came down
/// cleanly.
pub struct Down {
    pub processes: BTreeMap<String, super::ProcessReport>,
    pub result: Result<()>,
}

impl Supervisor<'_> {
    /// The persistent processes, in the set's order, each once the ones it
    /// starts after (that are persistent) are ready.
    pub(super) fn start_persistent(&mut self, stop: &StopFlag) -> Result<()> {
        let started = Instant::now();
        let members = self.set_members(|spec| !spec.per_run())?;
        self.start_members(members, stop)?;
        self.session.up_wall_s = Some(started.elapsed().as_secs_f64());
        tracing::info!("set up: it idles until a run starts");
        Ok(())
    }

    /// `rig up`: idles until `down` (or a signal), running each run `rig
    /// ctl run` asks for and handing it to `on_run` when it is over.
    pub fn serve(
        &mut self,
        stop: &StopFlag,
        mut on_run: impl FnMut(&mut SessionState, RunEnded),
    ) -> Result<()> {
        loop {
            if let Some(signal) = stop.take() {
                tracing::info!(signal, "going down");
                self.session.down = true;
            }
            if self.session.down {
                return Ok(());
            }
            std::thread::sleep(POLL);
            self.poll_inputs()?;
            self.watch_deaths()?;
            self.note_broken();
            self.serve_ctl();
            if let Some(plan) = self.session.queue.pending.take() {
                let ended = self.run_one(plan, stop);
                on_run(&mut self.session, ended);
            }
        }
    }

    /// Step 4 of the [lifecycle](crate::lifecycle): STOP to the idle set
    /// (each persistent process ends; the tick owner leaves the rig in its
    /// safe state), the exits, what still runs stopped, the prefix
    /// released.
    pub fn down(mut self) -> Down {
        let result = self.bring_down();
        let report = self.take_down();
        Down {
            processes: report.processes,
            result,
        }
    }

    /// Whatever still runs stopped, the prefix released; what the
    /// supervisor knew, reported.
    pub(super) fn take_down(mut self) -> SupervisorReport {
        self.table.stop(|_| true);
        let report = self.run_report(None);
        let namespace = self.namespace.take();
        // The ports, the node and the socket go before the prefix's files do.
        drop(self);
        if let Some(namespace) = namespace {
            let removed = namespace.release();
            tracing::debug!(%removed, "iceoryx2 namespace released");
        }
        report
    }

    /// A persistent process that died ends the session's runs.
    fn note_broken(&mut self) {
        if self.session.broken.is_some() {
            return;
        }
        let gone = self
            .table
            .procs
            .iter()
            .find(|p| !p.spec.per_run() && !p.state.alive() && p.restart.due.is_none())
            .map(|p| format!("{} is gone ({})", p.spec.name, p.state.as_str()));
        if let Some(why) = gone.or_else(|| {
            self.health
                .safe_stop
                .clone()
                .map(|w| format!("{w} stopped"))
        }) {
            if self.session.runs == Runs::Many {
                tracing::error!(
                    why,
                    "the session can run no more tests: `rig ctl down`, then `rig up`"
                );
            }
            self.session.broken = Some(format!(
                "{why}; the session can run no more tests: `rig ctl down`, then `rig up`"
            ));
        }
    }

    /// Step 3 of the [lifecycle](crate::lifecycle): one run, from its spec
    /// file to the report: prepare, start the per-run processes, START,
    /// supervise until the tick owner is done with it, the exits. Per-run
    /// state is fresh for each run.
    pub fn run_one(&mut self, plan: RunPlan, stop: &StopFlag) -> RunEnded {
        let started = SystemTime::now();
        // The run's directory first: the summary's space is held in it
        // (a failure to make it is the run's, in `run_steps`).
        let _ = std::fs::create_dir_all(&plan.dir);
        let reserve = crate::reserve::SummaryReserve::hold(&plan.dir);
        self.slots = super::slots::Slots::default();
        self.health.start_run();
        self.run = super::run::RunState::default();
        self.link.latest_safety = None;
        self.session.queue.current = Some(CurrentRun { plan: plan.clone() });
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
        self.table.procs.retain(|p| !p.spec.per_run());
        self.health.start_run();
        self.run.started = None;
        self.session.queue.current = None;
        self.note_broken();
        RunEnded {
            plan,
            started,
            report,
            error,
            reserve,
        }
    }

    fn run_steps(&mut self, plan: &RunPlan, stop: &StopFlag) -> Result<Option<f64>> {
        std::fs::create_dir_all(plan.dir.join("logs"))
            .with_context(|| format!("creating {}", plan.dir.join("logs").display()))?;
        self.write_spec(plan)?;
        self.send_control(run_command::PREPARE)?;
        self.await_prepared(plan.id, stop)?;
        let controller = self.session.next_controller.clone();
        let mut members = self.set_members(ProcessSpec::per_run)?;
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
        self.run.start_wall_s = Some(started.elapsed().as_secs_f64());
        self.supervise_run(plan.id, stop)
    }

    /// `RUNS/run-N.toml`: what the persistent processes load on PREPARE.
    fn write_spec(&self, plan: &RunPlan) -> Result<()> {
        let scenario = std::path::absolute(&plan.process.scenario)
            .with_context(|| format!("resolving {}", plan.process.scenario.display()))?;
        let spec = RunSpec {
            scenario,
            set: plan.sets.clone(),
            corner: plan.corner,
        };
        let dir = &self.session.specs.path;
        spec.write(dir, plan.id)
            .with_context(|| format!("writing {}", RunSpec::path(dir, plan.id).display()))?;
        Ok(())
    }

    /// Until every persistent process that beats says READY for run `id`.
    fn await_prepared(&mut self, id: u16, stop: &StopFlag) -> Result<()> {
        let deadline = Instant::now() + READY_TIMEOUT;
        loop {
            if let Some(signal) = stop.take() {
                bail!("stopped by {signal} before run {id} started");
            }
            self.poll_inputs()?;
            self.watch_deaths()?;
            let mut waiting = Vec::new();
            for p in self
                .table
                .procs
                .iter()
                .filter(|p| p.spec.role.code().is_some())
            {
                match p.last_beat {
                    Some(b) if b.run == id && b.state == process_state::FAILED => bail!(
                        "{} could not load run {id}'s spec (see {})",
                        p.spec.name,
                        self.table
                            .logs
                            .join(format!("{}.log", p.spec.name))
                            .display()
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
    /// until the per-run processes have exited. A signal is a stop, as
    /// `rig ctl stop` is ([`RunStop`]); so is `rig ctl down` mid-run.
    fn supervise_run(&mut self, id: u16, stop: &StopFlag) -> Result<Option<f64>> {
        self.send_control(run_command::START)?;
        let started = Instant::now();
        self.run.started = Some(started);
        tracing::info!(run = id, "run started");
        let mut stop_sent = false;
        loop {
            if let Some(signal) = stop.take() {
                self.request_stop(signal);
            }
            if self.session.down {
                self.request_stop(StopBy::OPERATOR);
            }
            let owner = self.supervise_step(self.run.stop.is_some(), &mut stop_sent)?;
            let done = self.table.procs[owner].last_beat.is_some_and(|b| {
                b.run == id && matches!(b.state, process_state::DONE | process_state::IDLE)
            });
            let owner_gone = !self.table.procs[owner].state.alive()
                && self.table.procs[owner].restart.due.is_none();
            if done || owner_gone {
                let run_wall_s = started.elapsed().as_secs_f64();
                if owner_gone {
                    if self.health.safe_stop.is_none() {
                        bail!(
                            "{} failed: {}",
                            self.table.procs[owner].spec.name,
                            self.table.procs[owner]
                                .exit
                                .map_or("no status".to_owned(), |s| s.to_string())
                        );
                    }
                    // Its death is on record as a safe stop (or one came
                    // first). No run-complete frame will come: the run's
                    // processes are stopped, the logger closing its part
                    // up to the last tick it got.
                    self.stop_per_run();
                    return Ok(Some(run_wall_s));
                }
                self.await_exits_of_run()?;
                return Ok(Some(run_wall_s));
            }
        }
    }

    /// A stop of the run going, asked for by `by` (the operator through
    /// `rig ctl stop` or `down`, or a signal): the first one counts.
    pub(super) fn request_stop(&mut self, by: &'static str) {
        if self.run.stop.is_none() {
            let tick = self.current_tick();
            tracing::info!(by, tick, "run stopped");
            self.run.stop = Some(RunStop { by, tick });
        }
    }

    /// After the run: the per-run processes end on the run-complete frame.
    /// One restarted too late to see it is stopped, not waited for; a
    /// critical one that failed fails the run.
    fn await_exits_of_run(&mut self) -> Result<()> {
        let deadline = Instant::now() + EXIT_TIMEOUT;
        let awaited = |p: &Proc| p.spec.per_run() && p.state.alive() && !restarted_too_late(p);
        while self.table.procs.iter().any(awaited) && Instant::now() < deadline {
            self.poll_inputs()?;
            // A swap still in progress ends with the run: its candidate,
            // which no run-complete frame will end, is retired.
            self.step_swaps()?;
            self.table.reap(ProcessSpec::per_run)?;
            self.watch_hangs_after_run();
            self.serve_ctl();
            std::thread::sleep(POLL);
        }
        let late: Option<String> = self
            .table
            .procs
            .iter()
            .find(|p| awaited(p))
            .map(|p| p.spec.name.clone());
        for p in self.table.procs.iter().filter(|p| restarted_too_late(p)) {
            tracing::warn!(
                process = %p.spec.name,
                "restarted after the run's last frame: stopped, not waited for"
            );
        }
        self.stop_per_run();
        if let Some(name) = late {
            bail!("{name} did not exit within {EXIT_TIMEOUT:?} of the run's end");
        }
        if self.health.safe_stop.is_none()
            && let Some(p) = self.table.procs.iter().find(|p| {
                p.spec.per_run() && p.spec.critical && p.exit.is_some_and(|s| !s.success())
            })
        {
            bail!(
                "{} failed: {}",
                p.spec.name,
                p.exit.map_or_else(String::new, |s| s.to_string())
            );
        }
        Ok(())
    }

    /// Stops what still runs of the current run's processes: SIGTERM, then
    /// SIGKILL after a grace period (the logger closes its part on SIGTERM).
    fn stop_per_run(&mut self) {
        self.table.stop(ProcessSpec::per_run);
    }

    /// The run's report: the persistent processes as they are, the run's
    /// own as they ended.
    fn run_report(&mut self, run_wall_s: Option<f64>) -> SupervisorReport {
        SupervisorReport {
            processes: self.table.reports(),
            deaths: std::mem::take(&mut self.health.deaths),
            swaps: std::mem::take(&mut self.slots.swaps).into_records(),
            safe_stop: self.health.safe_stop.clone(),
            safe_stop_cause: self.health.safe_stop_cause.clone(),
            logger_parts: std::mem::take(&mut self.run.logger_parts),
            last_beats: std::mem::take(&mut self.run.last_beats),
            run_wall_s,
            start_wall_s: self.run.start_wall_s.take(),
            up_wall_s: self.session.up_wall_s.unwrap_or(0.0),
            cleaned_at_start: self.cleaned_at_start.take(),
            last_safety: self.run.last_safety.take(),
            stopped_by: self.run.stop.take(),
        }
    }

    /// `down`: STOP to the idle set (each persistent process ends: the tick
    /// owner leaves the rig in its safe state), then the exits. A peer does
    /// not take run control: it is stopped once the rest is down.
    fn bring_down(&mut self) -> Result<()> {
        if let Some(why) = &self.session.broken {
            // A set missing a process (a safe stop) cannot be trusted to
            // answer STOP(0) (a lockstep watchdog waits for a dead
            // emulator's frame): what runs gets SIGTERM from the shutdown,
            // the tick owner ending in its safe state.
            tracing::info!(why, "down: the set is broken; stopping what runs");
            return Ok(());
        }
        tracing::info!("down: stopping the set");
        // Run 0: the session, not a run.
        self.send_control_for(run_command::STOP, 0)?;
        let deadline = Instant::now() + EXIT_TIMEOUT;
        let controlled = |p: &Proc| p.spec.role.code().is_some();
        // What died before is on record as a death: the down is judged by
        // those that were up when it began.
        let up: Vec<bool> = self
            .table
            .procs
            .iter()
            .map(|p| controlled(p) && p.state.alive())
            .collect();
        while self
            .table
            .procs
            .iter()
            .any(|p| controlled(p) && p.state.alive())
            && Instant::now() < deadline
        {
            self.table.reap(|_| true)?;
            std::thread::sleep(POLL);
        }
        let failed: Vec<String> = self
            .table
            .procs
            .iter()
            .zip(up)
            .filter(|(_, up)| *up)
            .filter_map(|(p, _)| match p.exit {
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

    /// The current run's arguments, in a run.
    pub(super) fn run_process(&self) -> Option<&ProcessArgs> {
        self.session.queue.current.as_ref().map(|c| &c.plan.process)
    }

    /// The current run's directory, in a run.
    pub(super) fn run_dir(&self) -> Option<&std::path::Path> {
        self.session
            .queue
            .current
            .as_ref()
            .map(|c| c.plan.dir.as_path())
    }
}

/// Who stopped a run before its end, and at which tick (the watchdog's
/// newest when the stop was asked for): the summary's `stopped_by`.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct RunStop {
    /// `operator` (`rig ctl stop`, or `rig ctl down` during the run) or the
    /// signal's name (`SIGINT`, `SIGTERM`).
    pub by: &'static str,
    pub tick: u64,
}

/// Who asks for a stop.
pub struct StopBy;

impl StopBy {
    /// `rig ctl stop`, or `rig ctl down` during a run.
    pub const OPERATOR: &'static str = "operator";
}

/// A process restarted too late to see the run-complete frame (a
/// controller killed for a late command near the end): it never ran in
/// this run and waits for one that will not come. It is stopped; the run
/// is not the worse for it.
fn restarted_too_late(p: &Proc) -> bool {
    p.restart.count > 0
        && matches!(
            p.state,
            super::ProcState::Starting | super::ProcState::Ready
        )
}
