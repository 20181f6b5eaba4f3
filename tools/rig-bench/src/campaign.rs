//! Campaign throughput, two `rig` binaries side by side: the same campaign
//! run by each in turn (A B A B ...), so that a machine whose load drifts
//! loads both alike; runs per minute over the whole `rig campaign` (plan,
//! runs, report), median and range per binary. And a session's supervisor
//! memory over many lockstep runs (`rig up`, then `rig ctl run` N times):
//! its resident set before and after, per run.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail, ensure};

/// What the throughput benchmark runs.
#[derive(Debug, Clone)]
pub struct ThroughputOptions {
    /// The `rig` binaries compared, by label (`main=/path/to/rig`).
    pub binaries: Vec<(String, PathBuf)>,
    pub campaign: PathBuf,
    pub jobs: usize,
    pub reps: usize,
    pub out: PathBuf,
}

/// One `rig campaign`: its wall time, the runs it made, the load then.
#[derive(Debug, Clone)]
struct Sample {
    wall_s: f64,
    runs: usize,
    passed: usize,
    load_1min: f64,
}

impl Sample {
    fn runs_per_min(&self) -> f64 {
        self.runs as f64 / self.wall_s * 60.0
    }
}

/// Runs the benchmark and prints its table.
pub fn throughput(options: &ThroughputOptions) -> Result<()> {
    ensure!(
        !options.binaries.is_empty(),
        "name at least one binary: --rig LABEL=PATH"
    );
    let mut samples: Vec<Vec<Sample>> = vec![Vec::new(); options.binaries.len()];
    for rep in 0..options.reps {
        for (i, (label, rig)) in options.binaries.iter().enumerate() {
            let out = options.out.join(format!("{label}-{rep}"));
            let sample = one_campaign(rig, &options.campaign, options.jobs, &out)
                .with_context(|| format!("{label} ({}), repetition {rep}", rig.display()))?;
            eprintln!(
                "{label} rep {rep}: {:.2} s, {} runs ({} passed), {:.1} runs/min, load {:.1}",
                sample.wall_s,
                sample.runs,
                sample.passed,
                sample.runs_per_min(),
                sample.load_1min
            );
            samples[i].push(sample);
        }
    }
    println!(
        "campaign {} at --jobs {}, {} repetitions, interleaved",
        options.campaign.display(),
        options.jobs,
        options.reps
    );
    println!(
        "| binary | runs | passed | wall s (median, range) | runs/min (median, range) | load (1 min) |"
    );
    println!("|---|---|---|---|---|---|");
    let mut medians = Vec::new();
    for ((label, _), samples) in options.binaries.iter().zip(&samples) {
        let walls: Vec<f64> = samples.iter().map(|s| s.wall_s).collect();
        let rates: Vec<f64> = samples.iter().map(Sample::runs_per_min).collect();
        let loads: Vec<f64> = samples.iter().map(|s| s.load_1min).collect();
        let (w, r, l) = (Spread::of(&walls), Spread::of(&rates), Spread::of(&loads));
        println!(
            "| {label} | {} | {} | {:.2} ({:.2}-{:.2}) | {:.1} ({:.1}-{:.1}) | {:.1}-{:.1} |",
            samples.first().map_or(0, |s| s.runs),
            samples.first().map_or(0, |s| s.passed),
            w.median,
            w.min,
            w.max,
            r.median,
            r.min,
            r.max,
            l.min,
            l.max
        );
        medians.push((label, r.median));
    }
    if let [(a, base), rest @ ..] = medians.as_slice() {
        for (b, rate) in rest {
            println!(
                "{b} / {a}: {:.2}x the runs per minute (medians)",
                rate / base
            );
        }
    }
    Ok(())
}

/// One `rig campaign FILE --jobs J --out OUT`, timed from start to exit.
fn one_campaign(rig: &Path, campaign: &Path, jobs: usize, out: &Path) -> Result<Sample> {
    if out.exists() {
        std::fs::remove_dir_all(out).with_context(|| format!("removing {}", out.display()))?;
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let log = std::fs::File::create(out.join("campaign.log")).context("campaign.log")?;
    let load_1min = load_1min();
    let started = Instant::now();
    let status = Command::new(rig)
        .arg("campaign")
        .arg(campaign)
        .args(["--jobs", &jobs.to_string(), "--out"])
        .arg(out.join("campaign"))
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(log.try_clone().context("campaign.log")?)
        .stderr(log)
        .status()
        .with_context(|| format!("starting {}", rig.display()))?;
    let wall_s = started.elapsed().as_secs_f64();
    // Exit 1 is a campaign whose runs failed their criteria: a result.
    ensure!(
        matches!(status.code(), Some(0 | 1)),
        "rig campaign: {status}; see {}",
        out.join("campaign.log").display()
    );
    let results: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("campaign/results.json")).context("results.json")?,
    )
    .context("results.json")?;
    let runs = results["runs"].as_array().context("results.json: runs")?;
    let made = runs.iter().filter(|r| r["status"] != "not_run").count();
    let errored = runs.iter().filter(|r| r["status"] == "error").count();
    ensure!(
        made == runs.len() && errored == 0,
        "{} of {} runs made, {errored} errored; see {}",
        made,
        runs.len(),
        out.display()
    );
    Ok(Sample {
        wall_s,
        runs: made,
        passed: runs.iter().filter(|r| r["status"] == "pass").count(),
        load_1min,
    })
}

/// The machine's load average over the last minute.
fn load_1min() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|t| t.split_whitespace().next()?.parse().ok())
        .unwrap_or(f64::NAN)
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Spread {
    median: f64,
    min: f64,
    max: f64,
}

impl Spread {
    fn of(values: &[f64]) -> Spread {
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n == 0 {
            return Spread {
                median: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
            };
        }
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        };
        Spread {
            median,
            min: v[0],
            max: v[n - 1],
        }
    }
}

/// What the memory benchmark runs.
#[derive(Debug, Clone)]
pub struct MemoryOptions {
    pub rig: PathBuf,
    pub scenario: PathBuf,
    pub runs: usize,
    /// Resident set sampled every this many runs.
    pub every: usize,
    pub out: PathBuf,
}

/// `rig up` (lockstep, offline set), `rig ctl run SCENARIO` `runs` times
/// one after another, `rig ctl down`; the supervisor's VmRSS after the
/// first run and every `every` runs, and the growth per run.
pub fn session_memory(options: &MemoryOptions) -> Result<()> {
    let out = std::path::absolute(&options.out).context("resolving --out")?;
    if out.exists() {
        std::fs::remove_dir_all(&out).with_context(|| format!("removing {}", out.display()))?;
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let name = format!("rbm{}", std::process::id());
    let root = format!("/tmp/{name}/");
    let socket = PathBuf::from(format!("/tmp/{name}.sock"));
    let log = std::fs::File::create(out.join("up.log")).context("up.log")?;
    let mut up = Command::new(&options.rig)
        .arg("up")
        .arg("--session-dir")
        .arg(out.join("session"))
        .args(["--ipc-prefix", &format!("{name}_"), "--ipc-root", &root])
        .arg("--ctl-socket")
        .arg(&socket)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .context("starting rig up")?;
    let pid = up.id();
    let measured = await_up(&out.join("up.log")).and_then(|()| measure_runs(options, &socket, pid));
    let down = ctl(&options.rig, &socket, &["down"]);
    let deadline = Instant::now() + Duration::from_secs(30);
    while up.try_wait()?.is_none() {
        if Instant::now() > deadline {
            let _ = up.kill();
            bail!("rig up did not come down within 30 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = std::fs::remove_dir_all(&root);
    let samples = measured?;
    down?;
    println!(
        "session of {} lockstep runs of {} (rig up, one stream of rig ctl run)",
        options.runs,
        options.scenario.display()
    );
    println!("| after run | supervisor VmRSS, kB |");
    println!("|---|---|");
    for (run, kb) in &samples {
        println!("| {run} | {kb} |");
    }
    let growth = |from: Option<&(usize, u64)>, what: &str| {
        if let (Some((r0, k0)), Some((r1, k1))) = (from, samples.last())
            && r1 > r0
        {
            let per_run = (*k1 as f64 - *k0 as f64) / (r1 - r0) as f64;
            println!(
                "growth from run {r0} to {r1}{what}: {} kB, {per_run:.2} kB per run",
                *k1 as i64 - *k0 as i64
            );
        }
    };
    growth(samples.first(), "");
    growth(
        samples.iter().find(|(run, _)| *run >= SESSION_RUNS_KEPT),
        " (once the session holds its newest runs)",
    );
    Ok(())
}

/// A session holds its newest 100 runs' results in memory (the
/// supervisor's `RUNS_KEPT`): its memory fills to them first, and from
/// then on must stay flat.
const SESSION_RUNS_KEPT: usize = 100;

/// Until `rig up` says the session is up (its line on stderr, in `log`).
fn await_up(log: &Path) -> Result<()> {
    let deadline = Instant::now() + Duration::from_secs(120);
    while !std::fs::read_to_string(log).is_ok_and(|t| t.contains("session up")) {
        ensure!(
            Instant::now() < deadline,
            "the session is not up after 120 s; see {}",
            log.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

fn measure_runs(options: &MemoryOptions, socket: &Path, pid: u32) -> Result<Vec<(usize, u64)>> {
    let scenario = std::path::absolute(&options.scenario).context("resolving --scenario")?;
    let scenario = scenario.to_str().context("a UTF-8 scenario path")?;
    let mut samples = Vec::new();
    for run in 1..=options.runs {
        ctl(&options.rig, socket, &["run", scenario]).with_context(|| format!("run {run}"))?;
        if run == 1 || run % options.every.max(1) == 0 || run == options.runs {
            samples.push((run, vm_rss_kb(pid)?));
        }
    }
    Ok(samples)
}

fn ctl(rig: &Path, socket: &Path, args: &[&str]) -> Result<()> {
    let output = Command::new(rig)
        .arg("ctl")
        .arg("--socket")
        .arg(socket)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .context("rig ctl")?;
    ensure!(
        output.status.success(),
        "rig ctl {}: {}: {}",
        args.join(" "),
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    Ok(())
}

/// A process's resident set, kB (`VmRSS` of /proc/PID/status).
fn vm_rss_kb(pid: u32) -> Result<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .with_context(|| format!("reading /proc/{pid}/status"))?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .context("no VmRSS")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spread_of_five_rates_is_their_median_and_extremes_and_of_four_the_middle_pair_mean() {
        assert_eq!(
            Spread::of(&[3.0, 1.0, 2.0, 5.0, 4.0]),
            Spread {
                median: 3.0,
                min: 1.0,
                max: 5.0
            }
        );
        assert_eq!(Spread::of(&[4.0, 1.0, 2.0, 3.0]).median, 2.5);
        assert!(Spread::of(&[]).median.is_nan());
    }

    #[test]
    fn a_campaign_of_48_runs_in_14_5_s_makes_199_runs_a_minute() {
        let s = Sample {
            wall_s: 14.5,
            runs: 48,
            passed: 35,
            load_1min: 0.0,
        };
        assert!((s.runs_per_min() - 198.62).abs() < 0.01);
    }
}
