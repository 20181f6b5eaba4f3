//! One run of a session, from its spec file to its report: prepare, start
//! the per-run processes, START, supervise until the tick owner is done
//! with it, the exits; and who stopped it. The poll each of its steps
//! makes (inputs, deaths, swaps, `rig ctl`) is in `supervisor/run.rs`.

use std::time::{Instant, SystemTime};

use anyhow::{Context, Result, bail};
use rig_msgs::{process_state, run_command};
use rig_node::process::StopFlag;
use rig_node::session::RunSpec;

use super::state::{CurrentRun, RunPlan};
use crate::set::{ProcessSpec, Role};
use crate::supervisor::spawn::{Proc, ProcState};
use crate::supervisor::{EXIT_TIMEOUT, POLL, READY_TIMEOUT, Supervisor, SupervisorReport};

/// How a run of the session ended, for the summary.
pub struct RunEnded {
    pub plan: RunPlan,
    pub started: SystemTime,
    pub report: SupervisorReport,
    pub error: Option<anyhow::Error>,
    /// The disk space held for the run's summary since it began.
    pub reserve: crate::reserve::SummaryReserve,
}

impl Supervisor<'_> {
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
        self.write_run_record(&plan);
        self.slots = crate::supervisor::slots::Slots::default();
        self.health.start_run();
        self.run = crate::supervisor::run::RunState::default();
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

    /// `OUT/run.lock`: what `rig recover` needs if this supervisor dies
    /// before the run's summary is written. Without it the run goes on (its
    /// directory is likely unwritable, which the run reports), but it could
    /// not be recovered.
    fn write_run_record(&self, plan: &super::state::RunPlan) {
        let allow_unstable = match self.session.runs {
            crate::lifecycle::Runs::One { allow_unstable } => allow_unstable,
            crate::lifecycle::Runs::Many => false,
        };
        let record = crate::run_record::RunRecord::of(
            &plan.process,
            &self.session.set_path,
            &plan.controller,
            allow_unstable,
        )
        .and_then(|record| record.write(&plan.dir));
        if let Err(e) = record {
            tracing::warn!(
                path = %crate::run_record::RunRecord::path_in(&plan.dir).display(),
                error = %e,
                "no run record: a dead run could not be recovered"
            );
        }
    }

    fn run_steps(&mut self, plan: &RunPlan, stop: &StopFlag) -> Result<Option<f64>> {
        std::fs::create_dir_all(plan.dir.join("logs"))
            .with_context(|| format!("creating {}", plan.dir.join("logs").display()))?;
        self.write_spec(plan)?;
        self.send_control(run_command::PREPARE)?;
        // The per-run processes start while the persistent ones load the
        // run's spec: they need only their arguments, and each side takes
        // tens of milliseconds.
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
        self.await_prepared(plan.id, stop)?;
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

    /// Until every persistent process that beats says READY for run `id`
    /// (the per-run ones, started for this run, are ready already).
    fn await_prepared(&mut self, id: u16, stop: &StopFlag) -> Result<()> {
        let deadline = Instant::now() + READY_TIMEOUT;
        loop {
            if let Some(signal) = stop.take() {
                return Err(crate::lifecycle::StoppedBeforeStart { by: signal }.into());
            }
            self.poll_inputs()?;
            self.watch_deaths()?;
            let mut waiting = Vec::new();
            for p in self
                .table
                .procs
                .iter()
                .filter(|p| p.spec.role.code().is_some() && !p.spec.per_run())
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
                // An owner that exited since the step's poll sent its
                // result before it did.
                self.take_results()?;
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
    pub(in crate::supervisor) fn request_stop(&mut self, by: &'static str) {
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
    pub(super) fn run_report(&mut self, run_wall_s: Option<f64>) -> SupervisorReport {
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
            owner_result: self.run.result.take(),
            stopped_by: self.run.stop.take(),
        }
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
    p.restart.count > 0 && matches!(p.state, ProcState::Starting | ProcState::Ready)
}
