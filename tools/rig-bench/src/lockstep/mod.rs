//! `rig-bench lockstep`: the floor of a lockstep tick through separate
//! processes, next to the real set on `abs-stop`, in one run.
//!
//! It runs the skeleton ([`skeleton`]) under each waiting strategy
//! ([`Strategy`]), then the set runs `abs-stop` through `rig test`, and the
//! report puts the set's tick phase next to the skeleton's best; last, the
//! throughput of N `rig test`s at once.

mod skeleton;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde_json::Value;

pub use skeleton::{Part, SkeletonRun, Strategy, peer, real_time_factor, skeleton};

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
