//! Running a plan's runs, or one shard of them, several at a time.
//!
//! A set run is `rig test` in a child process on its own iceoryx2 prefix
//! (so parallel runs, and shards on one machine, never meet), with its
//! stderr in `runs/<id>/rig-test.log`; an in-process run is the models
//! without processes, in `rig-sim` (its stderr in `runs/<id>/rig-sim.log`),
//! which also draws the run's plot. Each run's judged result goes to
//! `runs/<id>/result.json` as soon as it ends, so a killed campaign keeps
//! what it ran, and `rig campaign report` merges whatever shards wrote.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::str::FromStr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::Value;

use crate::criteria::judge;
use crate::plan::{Plan, PlannedRun};
use crate::results::{RunMetrics, RunResult, RunStatus, Runner};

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

/// Runs the runs of `plan` in `shard`, `execution.jobs` at a time, each
/// result written as it ends; returns them by index. `stop` raised (Ctrl-C)
/// starts no more runs.
pub fn run_shard(
    plan: &Plan,
    dir: &Path,
    shard: Shard,
    execution: &Execution,
    stop: &Arc<AtomicBool>,
) -> Result<Vec<RunResult>, ExecuteError> {
    let runs: Vec<&PlannedRun> = plan
        .runs
        .iter()
        .filter(|r| shard.contains(r.index))
        .collect();
    let progress = Progress::new(runs.len());
    let next = AtomicUsize::new(0);
    let (sender, receiver) = mpsc::channel::<RunResult>();
    let mut results = Vec::with_capacity(runs.len());
    let mut write_error = None;
    std::thread::scope(|scope| {
        for _ in 0..execution.jobs.max(1).min(runs.len().max(1)) {
            let sender = sender.clone();
            let (runs, next) = (&runs, &next);
            scope.spawn(move || {
                loop {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let Some(run) = runs.get(next.fetch_add(1, Ordering::Relaxed)) else {
                        break;
                    };
                    let result = run_one(plan, dir, run, execution);
                    if sender.send(result).is_err() {
                        break;
                    }
                }
            });
        }
        drop(sender);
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
    Ok(results)
}

fn write_result(path: &Path, result: &RunResult) -> std::io::Result<()> {
    let json = serde_json::to_string_pretty(result).map_err(std::io::Error::other)?;
    std::fs::write(path, format!("{json}\n"))
}

/// Makes one run and judges it; never fails: what went wrong is the
/// result's `error`.
fn run_one(plan: &Plan, dir: &Path, run: &PlannedRun, execution: &Execution) -> RunResult {
    let started = Instant::now();
    let run_dir = dir.join(run.dir());
    let made = match plan.campaign.runner {
        Runner::Set => run_set(plan, &run_dir, run, execution),
        Runner::InProcess => run_in_process(plan, &run_dir, execution),
    };
    let plot = run_dir
        .join("plot.png")
        .is_file()
        .then(|| format!("{}/plot.png", run.dir()));
    let (status, failed, metrics, error) = match made {
        Ok(metrics) => {
            let failed = judge(&plan.campaign.criteria, &metrics);
            let status = if failed.is_empty() {
                RunStatus::Pass
            } else {
                RunStatus::Fail
            };
            (status, failed, Some(metrics), None)
        }
        Err(error) => (
            RunStatus::Error,
            vec!["ran: no summary".into()],
            None,
            Some(error),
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
        wall_s: started.elapsed().as_secs_f64(),
    }
}

/// `rig test` through the set; its summary.json read back.
fn run_set(
    plan: &Plan,
    run_dir: &Path,
    run: &PlannedRun,
    execution: &Execution,
) -> Result<RunMetrics, String> {
    let log_path = run_dir.join("rig-test.log");
    let log = std::fs::File::create(&log_path)
        .map_err(|e| format!("cannot create {}: {e}", log_path.display()))?;
    // Unique among live processes on this machine, so parallel runs and
    // other shards' runs never share a prefix or a root. The root is this
    // run's own, made here and removed after it (with what the set left in
    // it: its control socket, iceoryx2's directories).
    let name = format!("rc{}x{}", std::process::id(), run.index);
    let prefix = format!("{name}_");
    let root = Path::new(IPC_ROOTS).join(&name);
    std::fs::create_dir_all(&root).map_err(|e| format!("cannot create {}: {e}", root.display()))?;
    let made = run_set_in(plan, run_dir, &prefix, &root, execution, &log_path, log);
    // (IPC_ROOTS itself stays: another run may be making its root in it.)
    let _ = std::fs::remove_dir_all(&root);
    made
}

/// Where the runs' iceoryx2 roots are made: short, for the control
/// socket's path (Unix sockets end at ~108 bytes).
const IPC_ROOTS: &str = "/tmp/rigstack-campaign";

fn run_set_in(
    plan: &Plan,
    run_dir: &Path,
    prefix: &str,
    root: &Path,
    execution: &Execution,
    log_path: &Path,
    log: std::fs::File,
) -> Result<RunMetrics, String> {
    let mut command = Command::new(&execution.launcher);
    command
        .arg("test")
        .arg(run_dir.join("scenario.toml"))
        .arg("--out")
        .arg(run_dir)
        .arg("--config")
        .arg(&plan.config)
        .arg("--processes")
        .arg(&plan.processes)
        .arg("--ipc-prefix")
        .arg(prefix)
        .arg("--ipc-root")
        .arg(format!("{}/", root.display()));
    for o in &plan.overrides {
        command.arg("--set").arg(o);
    }
    let started = SystemTime::now();
    let mut child = command
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .map_err(|e| format!("cannot start {}: {e}", execution.launcher.display()))?;
    let status = wait_at_most(&mut child, execution.run_timeout, "rig test", log_path)?;
    let exit_code = status.code().unwrap_or(-1);
    let summary_path = run_dir.join("summary.json");
    // A summary from an earlier campaign is not this run's.
    let fresh = std::fs::metadata(&summary_path)
        .and_then(|m| m.modified())
        .is_ok_and(|modified| modified >= started);
    let summary: Option<Value> = fresh
        .then(|| std::fs::read_to_string(&summary_path).ok())
        .flatten()
        .and_then(|text| serde_json::from_str(&text).ok());
    match summary {
        Some(summary) if summary.get("error").is_none_or(Value::is_null) => {
            Ok(metrics_from(&summary, exit_code))
        }
        Some(summary) => Err(format!(
            "rig test exit {exit_code}: {}",
            summary["error"].as_str().unwrap_or("failed")
        )),
        None => Err(format!(
            "rig test exit {exit_code} wrote no summary: {}",
            last_line(log_path)
        )),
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
                // SIGKILL leaves a set's processes to their own death
                // handling (they see the supervisor gone); the next run
                // has another prefix.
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
    let mut summary: Value = std::fs::read_to_string(&summary_path)
        .map_err(|e| e.to_string())
        .and_then(|text| serde_json::from_str(&text).map_err(|e| e.to_string()))
        .map_err(|e| {
            format!(
                "{SIM_TOOL} wrote no summary {}: {e}",
                summary_path.display()
            )
        })?;
    let stopped = summary
        .get("stopping_distance_m")
        .is_some_and(|d| !d.is_null());
    summary["test_outcome"] = Value::from(if stopped { "completed" } else { "incomplete" });
    Ok(metrics_from(&summary, 0))
}

/// The figures of a summary (`rig test`'s or the in-process runner's).
pub fn metrics_from(summary: &Value, exit_code: i32) -> RunMetrics {
    let f = |key: &str| summary.get(key).and_then(Value::as_f64);
    let s = |key: &str| summary.get(key).and_then(Value::as_str).map(str::to_owned);
    let stopping = f("stopping_distance_m");
    let ideal = f("ideal_stopping_distance_m");
    RunMetrics {
        stopping_distance_m: stopping,
        ideal_stopping_distance_m: ideal,
        distance_pct_of_ideal: stopping
            .zip(ideal)
            .filter(|(_, i)| *i > 0.0)
            .map(|(s, i)| s / i * 100.0),
        stop_time_s: f("stop_time_s"),
        mean_decel_g: f("mean_decel_g"),
        max_slip_above_cutoff: f("max_slip_above_cutoff"),
        min_slip_above_cutoff: f("min_slip_above_cutoff"),
        wheel_locked_above_cutoff: summary
            .get("wheel_locked_above_cutoff")
            .and_then(Value::as_bool)
            .unwrap_or(false),
        abs_cycles_per_s: f("abs_cycles_per_s"),
        safety_trip: summary
            .get("safety_trip")
            .and_then(|t| t.get("reason"))
            .and_then(Value::as_str)
            .map(str::to_owned),
        safe_stop: s("safe_stop"),
        test_outcome: s("test_outcome").unwrap_or_else(|| "unknown".into()),
        exit_code,
    }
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

/// A flag that SIGINT and SIGTERM raise: no more runs start, the ones
/// running end (they get the signal too, at a terminal), and what ran is
/// reported.
pub fn stop_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        if let Err(e) = signal_hook::flag::register(signal, Arc::clone(&flag)) {
            tracing::warn!(signal, error = %e, "cannot catch the signal: it ends the campaign at once");
        }
    }
    flag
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

    #[test]
    fn the_figures_of_a_rig_test_summary_give_the_percentage_of_ideal() {
        let summary = serde_json::json!({
            "stopping_distance_m": 36.0,
            "ideal_stopping_distance_m": 30.0,
            "wheel_locked_above_cutoff": true,
            "safety_trip": { "reason": "stroke_limit", "tick": 10, "value": 0.2 },
            "test_outcome": "safety",
        });
        let m = metrics_from(&summary, 3);
        assert_eq!(m.distance_pct_of_ideal, Some(120.0));
        assert!(m.wheel_locked_above_cutoff);
        assert_eq!(m.safety_trip.as_deref(), Some("stroke_limit"));
        assert_eq!((m.test_outcome.as_str(), m.exit_code), ("safety", 3));
        assert_eq!(m.max_slip_above_cutoff, None);
    }
}
