//! Running a plan's runs, or one shard of them, several at a time.
//!
//! A set run goes through the run lifecycle in this process: each worker
//! runs its share in a session of its own ([`crate::sessions`]), and the
//! run's typed summary gives its metrics. An in-process run is the models
//! without processes, in `rig-sim` (its stderr in `runs/<id>/rig-sim.log`),
//! which also draws the run's plot. Each run's judged result goes to
//! `runs/<id>/result.json` as soon as it ends, so a killed campaign keeps
//! what it ran, and `rig campaign report` merges whatever shards wrote.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::str::FromStr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rig_node::process::StopFlag;

use crate::criteria::judge;
use crate::metrics::{self, StopFigures};
use crate::plan::{Plan, PlannedRun};
use crate::results::{RunMetrics, RunResult, RunStatus, Runner};
use crate::sessions::{Watcher, Worker};

/// A run's judged result, in its directory.
pub const RESULT_FILE: &str = "result.json";

/// The in-process runner: runs a scenario on the models
/// (`rig_analysis::sim`), writes its summary and draws its plot, in a
/// process of its own so that the campaign, which `rig` links, links no
/// plotting code.
pub const SIM_TOOL: &str = "rig-sim";

#[derive(Debug, thiserror::Error)]
pub enum ExecuteError {
    #[error("--shard {0}: expected I/N with 1 <= I <= N, e.g. 2/8")]
    Shard(String),
    #[error("cannot write {path}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// `--shard I/N`: the runs whose index is I-1 modulo N.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// 1..=count.
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub const ALL: Shard = Shard { index: 1, count: 1 };

    pub fn contains(self, run_index: usize) -> bool {
        run_index % self.count == self.index - 1
    }
}

impl FromStr for Shard {
    type Err = ExecuteError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || ExecuteError::Shard(s.to_owned());
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = i.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if index == 0 || index > count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

/// How the runs are made.
#[derive(Debug, Clone)]
pub struct Execution {
    /// Runs at a time.
    pub jobs: usize,
    /// The `rig` executable.
    pub launcher: PathBuf,
    /// The in-process runner's binary ([`SIM_TOOL`], beside `rig`).
    pub sim: PathBuf,
    /// A run that takes longer than this is killed and errors.
    pub run_timeout: Duration,
}

/// Runs at a time when `--jobs` is not given: one per CPU. On this 2-vCPU
/// machine 2 parallel `rig test`s made 258 stops/min against 151 for one
/// and 221 for four (`rig-bench lockstep --jobs 1,2,4`; the book's
/// "Lockstep speed", `docs/src/running-tests.md`): a lockstep set keeps
/// about one core busy, and more runs than cores only add switching.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// What a shard's runs gave: each run's result by index (those not made
/// are missing, or `not_run` if a stop ended them), and the signal that
/// stopped the campaign, if one did.
pub struct ShardRan {
    pub results: Vec<RunResult>,
    pub stopped_by: Option<&'static str>,
}

/// How a run ended: made (its metrics), failed (why), or stopped by the
/// campaign's signal before its end (not made).
#[derive(Debug)]
pub enum Made {
    Ran(RunMetrics),
    Failed(String),
    Stopped(String),
}

/// How often the campaign's signal and the runs' time outs are looked at.
const WATCH_PERIOD: Duration = Duration::from_millis(20);

/// Runs the runs of `plan` in `shard`, `execution.jobs` at a time, each
/// result written as it ends; returns them by index. `stop` raised (Ctrl-C,
/// SIGTERM) stops the runs going and starts no more.
pub fn run_shard(
    plan: &Plan,
    dir: &Path,
    shard: Shard,
    execution: &Execution,
    stop: &StopFlag,
) -> Result<ShardRan, ExecuteError> {
    let runs: Vec<&PlannedRun> = plan
        .runs
        .iter()
        .filter(|r| shard.contains(r.index))
        .collect();
    let progress = Progress::new(runs.len());
    let next = AtomicUsize::new(0);
    let sessions = AtomicUsize::new(0);
    let jobs = execution.jobs.max(1).min(runs.len().max(1));
    let watcher = Watcher::new(jobs);
    let many = takes_many_runs(plan);
    let (sender, receiver) = mpsc::channel::<RunResult>();
    let mut results = Vec::with_capacity(runs.len());
    let mut write_error = None;
    let mut stopped_by = None;
    let (runs, next, watcher, sessions) = (&runs, &next, &watcher, &sessions);
    std::thread::scope(|scope| {
        let mut workers = Vec::with_capacity(jobs);
        for index in 0..jobs {
            let sender = sender.clone();
            let worker = Worker {
                plan,
                dir,
                execution,
                watcher,
                index,
                sessions,
                many,
            };
            workers.push(scope.spawn(move || {
                let next_run = || runs.get(next.fetch_add(1, Ordering::Relaxed)).copied();
                let send = |run: &PlannedRun, made: Made, wall_s: f64| {
                    let _ = sender.send(judged(plan, dir, run, made, wall_s));
                };
                match plan.campaign.runner {
                    Runner::Set => worker.run_all(next_run, send),
                    Runner::InProcess => in_process_runs(&worker, next_run, send),
                }
            }));
        }
        drop(sender);
        // The campaign's signal passed on to the workers while they run.
        let stopped_by = &mut stopped_by;
        scope.spawn(move || {
            while !workers.iter().all(|w| w.is_finished()) {
                if let Some(signal) = watcher.check(stop) {
                    stopped_by.get_or_insert(signal_name(signal));
                }
                std::thread::sleep(WATCH_PERIOD);
            }
        });
        for result in receiver {
            progress.done(&result);
            let path = dir.join(&result.dir).join(RESULT_FILE);
            if let Err(source) = write_result(&path, &result) {
                write_error.get_or_insert(ExecuteError::Write { path, source });
            }
            results.push(result);
        }
    });
    progress.finish();
    if let Some(e) = write_error {
        return Err(e);
    }
    results.sort_by_key(|r| r.index);
    Ok(ShardRan {
        results,
        stopped_by,
    })
}

/// A worker's in-process runs, one after another.
fn in_process_runs<'r>(
    worker: &Worker<'_>,
    mut next: impl FnMut() -> Option<&'r PlannedRun>,
    mut done: impl FnMut(&'r PlannedRun, Made, f64),
) {
    while !worker.watcher.stopping() {
        let Some(run) = next() else { break };
        let started = Instant::now();
        let made = match run_in_process(worker.plan, &worker.dir.join(run.dir()), worker.execution)
        {
            Ok(metrics) => Made::Ran(metrics),
            Err(why) => Made::Failed(why),
        };
        done(run, made, started.elapsed().as_secs_f64());
    }
}

fn signal_name(signal: i32) -> &'static str {
    match signal {
        signal_hook::consts::SIGINT => "SIGINT",
        signal_hook::consts::SIGTERM => "SIGTERM",
        _ => "a signal",
    }
}

/// Whether the plan's set takes a session of many runs; a set that cannot
/// be read here is read again by each run's lifecycle, which names what is
/// wrong with it as the run's error.
fn takes_many_runs(plan: &Plan) -> bool {
    rig_supervisor::set::ProcessSet::load(&plan.processes)
        .map_or(true, |set| rig_supervisor::lifecycle::takes_many_runs(&set))
}

fn write_result(path: &Path, result: &RunResult) -> std::io::Result<()> {
    let json = serde_json::to_string_pretty(result).map_err(std::io::Error::other)?;
    std::fs::write(path, format!("{json}\n"))
}

/// A run's result, judged: what went wrong is its `error`; a run the
/// campaign's stop cut short is `not_run`, saying so.
fn judged(plan: &Plan, dir: &Path, run: &PlannedRun, made: Made, wall_s: f64) -> RunResult {
    let plot = dir
        .join(run.dir())
        .join("plot.png")
        .is_file()
        .then(|| format!("{}/plot.png", run.dir()));
    let (status, failed, metrics, error) = match made {
        Made::Ran(metrics) => {
            let failed = judge(&plan.campaign.criteria, &metrics);
            let status = if failed.is_empty() {
                RunStatus::Pass
            } else {
                RunStatus::Fail
            };
            (status, failed, Some(metrics), None)
        }
        Made::Failed(error) => (
            RunStatus::Error,
            vec!["ran: no summary".into()],
            None,
            Some(error),
        ),
        Made::Stopped(why) => (
            RunStatus::NotRun,
            vec![format!(
                "ran: {why}, before its end (the campaign was stopped)"
            )],
            None,
            None,
        ),
    };
    RunResult {
        index: run.index,
        id: run.id.clone(),
        scenario: run.scenario.clone(),
        params: run.params.clone(),
        controller: run.controller.clone(),
        surface: run.surface.clone(),
        initial_speed_kmh: run.initial_speed_kmh,
        load_transfer: run.load_transfer,
        status,
        failed,
        metrics,
        error,
        dir: run.dir(),
        plot,
        wall_s,
    }
}

fn last_line(path: &Path) -> String {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| {
            t.lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .map(str::to_owned)
        })
        .unwrap_or_else(|| format!("see {}", path.display()))
}

/// Waits for `child` (`what`, logging to `log_path`) at most `timeout`;
/// kills it after that.
fn wait_at_most(
    child: &mut Child,
    timeout: Duration,
    what: &str,
    log_path: &Path,
) -> Result<ExitStatus, String> {
    let deadline = Instant::now() + timeout;
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return Ok(status),
            Ok(None) if Instant::now() > deadline => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!(
                    "{what} took longer than {:.0} s and was killed; see {}",
                    timeout.as_secs_f64(),
                    log_path.display()
                ));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => return Err(format!("waiting for {what}: {e}")),
        }
    }
}

/// The models without processes: `rig-sim` runs the scenario, writes
/// `summary.json` and draws `plot.png`.
fn run_in_process(
    plan: &Plan,
    run_dir: &Path,
    execution: &Execution,
) -> Result<RunMetrics, String> {
    let log_path = run_dir.join("rig-sim.log");
    let log = std::fs::File::create(&log_path)
        .map_err(|e| format!("cannot create {}: {e}", log_path.display()))?;
    let summary_path = run_dir.join("summary.json");
    let mut command = Command::new(&execution.sim);
    command
        .arg(run_dir.join("scenario.toml"))
        .arg("--config")
        .arg(&plan.config);
    for o in &plan.overrides {
        command.arg("--set").arg(o);
    }
    command
        .arg("--summary-json")
        .arg(&summary_path)
        .arg("--plot")
        .arg(run_dir.join("plot.png"));
    let mut child = command
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .map_err(|e| format!("cannot start {}: {e}", execution.sim.display()))?;
    let status = wait_at_most(&mut child, execution.run_timeout, SIM_TOOL, &log_path)?;
    if !status.success() {
        let line = last_line(&log_path);
        return Err(format!(
            "{SIM_TOOL} exit {}: {}",
            status.code().unwrap_or(-1),
            line.strip_prefix("error: ").unwrap_or(&line)
        ));
    }
    let figures: StopFigures = std::fs::read_to_string(&summary_path)
        .map_err(|e| e.to_string())
        .and_then(|text| serde_json::from_str(&text).map_err(|e| e.to_string()))
        .map_err(|e| {
            format!(
                "{SIM_TOOL} wrote no summary {}: {e}",
                summary_path.display()
            )
        })?;
    Ok(metrics::of_sim(figures))
}

/// The progress bar at a terminal; a line per run elsewhere (a batch log).
struct Progress {
    bar: ProgressBar,
    total: usize,
    done: AtomicUsize,
    failed: AtomicUsize,
}

impl Progress {
    fn new(total: usize) -> Self {
        let bar = ProgressBar::with_draw_target(Some(total as u64), ProgressDrawTarget::stderr());
        if let Ok(style) = ProgressStyle::with_template(
            "{elapsed_precise} [{bar:32}] {pos}/{len} runs, {msg}, ETA {eta}",
        ) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_message("0 failed");
        Progress {
            bar,
            total,
            done: AtomicUsize::new(0),
            failed: AtomicUsize::new(0),
        }
    }

    fn done(&self, result: &RunResult) {
        let done = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        let failed = self.failed.load(Ordering::Relaxed) + usize::from(!result.status.passed());
        self.failed.store(failed, Ordering::Relaxed);
        let distance = result
            .metrics
            .as_ref()
            .and_then(|m| m.stopping_distance_m.zip(m.distance_pct_of_ideal))
            .map_or_else(String::new, |(d, p)| {
                format!(" {d:.2} m ({p:.1} % of ideal)")
            });
        let why = if result.failed.is_empty() {
            String::new()
        } else {
            format!(": {}", result.failed.join("; "))
        };
        let line = format!(
            "[{done}/{}] {} {}{distance} in {:.2} s{why}",
            self.total,
            result.id,
            result.status.as_str(),
            result.wall_s
        );
        if self.bar.is_hidden() {
            let _ = writeln!(std::io::stderr(), "{line}");
        } else if !result.status.passed() {
            self.bar.println(line);
        }
        self.bar.set_message(format!("{failed} failed"));
        self.bar.inc(1);
    }

    fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// The flag SIGINT and SIGTERM raise: the runs going are stopped (as `rig
/// ctl stop` stops a run), no more start, and what ran is reported.
pub fn stop_flag() -> StopFlag {
    StopFlag::install().unwrap_or_else(|e| {
        tracing::warn!(error = %e, "cannot catch SIGINT and SIGTERM: either ends the campaign at once");
        StopFlag::never()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_split_the_runs_so_that_each_runs_in_exactly_one() {
        let shards: Vec<Shard> = (1..=3)
            .map(|i| format!("{i}/3").parse().expect("shard"))
            .collect();
        for run in 0..10 {
            assert_eq!(shards.iter().filter(|s| s.contains(run)).count(), 1);
        }
        assert!(shards[0].contains(0) && shards[0].contains(3) && shards[2].contains(8));
    }

    #[test]
    fn a_shard_outside_its_count_is_refused() {
        assert!("0/3".parse::<Shard>().is_err());
        assert!("4/3".parse::<Shard>().is_err());
        assert!("2".parse::<Shard>().is_err());
        assert_eq!(
            "2/3".parse::<Shard>().ok(),
            Some(Shard { index: 2, count: 3 })
        );
    }
}
