//! `rig campaign` on a real single-node Slurm cluster: tools/slurm/local-cluster brings
//! slurmctld, slurmd and munged up in a temporary directory, tools/slurm/submit-campaign
//! plans a small campaign (tests/campaigns/slurm-small.toml) and submits it as a job array of
//! shards with the report as a dependent job, and the report must be byte-identical to that
//! of the same campaign run by `rig campaign` on this machine.
//!
//! Nothing here skips: Debian's slurm-wlm and munge are installed by the test kit where they
//! are missing (`rig_testkit::debian_program`), and where they cannot be (no root), the test
//! fails with the command that installs them.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::{rig, workspace_root};
use serde_json::Value;

/// The campaign both runs make, relative to the workspace root (as the plan records it).
const CAMPAIGN: &str = "tests/campaigns/slurm-small.toml";
/// Its run ids (2 controllers × 2 speeds, the last axis varying fastest), by index.
const RUN_IDS: [&str; 4] = [
    "000-abs-stop-rule_based-50kmh",
    "001-abs-stop-rule_based-80kmh",
    "002-abs-stop-slip_regulator-50kmh",
    "003-abs-stop-slip_regulator-80kmh",
];
/// Three shards of four runs: 2, 1 and 1 runs, two of them at a time on two CPUs.
const SHARDS: usize = 3;
/// A loaded 2-vCPU machine runs a debug lockstep stop in 10-20 s; minutes of slack.
const CAMPAIGN_TIMEOUT: Duration = Duration::from_secs(30 * 60);

/// The Slurm and munge programs the cluster needs.
const SLURM_PROGRAMS: [&str; 7] = [
    "sbatch",
    "scontrol",
    "scancel",
    "slurmctld",
    "slurmd",
    "munged",
    "mungekey",
];

/// The Debian packages that hold them.
const SLURM_PACKAGES: [&str; 2] = ["slurm-wlm", "munge"];

fn tool(name: &str) -> PathBuf {
    workspace_root().join("tools/slurm").join(name)
}

fn text(output: &Output) -> String {
    format!(
        "{}\nstdout:\n{}\nstderr:\n{}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// The tail of a file, for a failure message.
fn tail(path: &Path, lines: usize) -> String {
    match std::fs::read_to_string(path) {
        Ok(text) => {
            let all: Vec<&str> = text.lines().collect();
            all[all.len().saturating_sub(lines)..].join("\n")
        }
        Err(e) => format!("({e})"),
    }
}

/// A cluster of tools/slurm/local-cluster; down on drop, whatever happened.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    down: bool,
}

impl Cluster {
    fn up(dir: &Path) -> Cluster {
        // Debian's slurm-wlm and munge, installed by the test kit where missing.
        for program in SLURM_PROGRAMS {
            rig_testkit::debian_program(program, &SLURM_PACKAGES);
        }
        let output = Command::new(tool("local-cluster"))
            .arg("up")
            .arg(dir)
            .output()
            .expect("tools/slurm/local-cluster starts");
        // From here on, whatever `up` started goes down again.
        let cluster = Cluster {
            dir: dir.to_owned(),
            conf: dir.join("slurm.conf"),
            down: false,
        };
        assert!(
            output.status.success(),
            "local-cluster up {}: {}",
            dir.display(),
            text(&output)
        );
        let stdout = String::from_utf8_lossy(&output.stdout);
        assert_eq!(
            stdout.trim(),
            format!("export SLURM_CONF={}", cluster.conf.display()),
            "local-cluster up prints where its slurm.conf is"
        );
        cluster
    }

    /// A Slurm command of this cluster.
    fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut command = Command::new(program);
        command
            .env("SLURM_CONF", &self.conf)
            .current_dir(workspace_root());
        command
    }

    /// `scontrol show job ID` (every task of an array), one record per job; None when
    /// slurmctld does not know the job.
    fn jobs(&self, id: &str) -> Option<Vec<JobRecord>> {
        let output = self
            .command("scontrol")
            .args(["show", "job", id])
            .output()
            .ok()?;
        if !output.status.success() {
            return None;
        }
        let text = String::from_utf8_lossy(&output.stdout);
        Some(text.split("\n\n").filter_map(JobRecord::parse).collect())
    }

    /// Everything worth seeing when the campaign went wrong.
    fn diagnostics(&self, campaign_dir: &Path, job_ids: &[&str]) -> String {
        let mut out = String::new();
        for id in job_ids {
            let shown = self
                .command("scontrol")
                .args(["show", "job", id])
                .output()
                .map(|o| text(&o))
                .unwrap_or_else(|e| e.to_string());
            out.push_str(&format!("\n----- scontrol show job {id}: {shown}"));
        }
        for log in ["slurmctld.log", "slurmd.log", "munged.log"] {
            let path = self.dir.join("log").join(log);
            out.push_str(&format!(
                "\n----- {} (last 60 lines)\n{}",
                path.display(),
                tail(&path, 60)
            ));
        }
        let mut outputs: Vec<PathBuf> = std::fs::read_dir(campaign_dir.join("slurm"))
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "out"))
            .collect();
        outputs.sort();
        for path in outputs {
            out.push_str(&format!(
                "\n----- {} (last 60 lines)\n{}",
                path.display(),
                tail(&path, 60)
            ));
        }
        out.push_str(&run_logs(campaign_dir));
        out
    }

    fn stop(&mut self) -> Output {
        self.down = true;
        Command::new(tool("local-cluster"))
            .arg("down")
            .arg(&self.dir)
            .output()
            .expect("tools/slurm/local-cluster starts")
    }

    /// Down, and every daemon of it gone.
    fn down(mut self) {
        let output = self.stop();
        assert!(
            output.status.success(),
            "local-cluster down {}: {}",
            self.dir.display(),
            text(&output)
        );
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        if !self.down {
            let output = self.stop();
            if !output.status.success() {
                eprintln!(
                    "local-cluster down {}: {}",
                    self.dir.display(),
                    text(&output)
                );
            }
        }
    }
}

/// The supervisor logs of a campaign's runs that did not pass (by their result.json).
fn run_logs(campaign_dir: &Path) -> String {
    let mut out = String::new();
    for id in RUN_IDS {
        let run = campaign_dir.join("runs").join(id);
        let passed = std::fs::read_to_string(run.join("result.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .is_some_and(|r| r["status"] == "pass");
        if !passed {
            let log = run.join("supervisor.log");
            out.push_str(&format!(
                "\n----- {} (last 40 lines)\n{}",
                log.display(),
                tail(&log, 40)
            ));
        }
    }
    out
}

/// A job of `scontrol show job`: its id, array task, state and exit code.
#[derive(Debug)]
struct JobRecord {
    id: String,
    array_task: Option<String>,
    state: String,
    exit_code: String,
}

impl JobRecord {
    fn parse(record: &str) -> Option<JobRecord> {
        let field = |key: &str| {
            record
                .split_whitespace()
                .find_map(|kv| kv.strip_prefix(key)?.strip_prefix('='))
                .map(str::to_owned)
        };
        Some(JobRecord {
            id: field("JobId")?,
            array_task: field("ArrayTaskId"),
            state: field("JobState")?,
            exit_code: field("ExitCode")?,
        })
    }

    /// Whether the job is over (ended in whatever way).
    fn ended(&self) -> bool {
        !matches!(
            self.state.as_str(),
            "PENDING"
                | "RUNNING"
                | "CONFIGURING"
                | "COMPLETING"
                | "SUSPENDED"
                | "REQUEUED"
                | "RESIZING"
                | "SIGNALING"
                | "STAGE_OUT"
        )
    }
}

/// The `key=value` lines submit-campaign prints.
fn printed(stdout: &str, key: &str) -> String {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix('='))
        .unwrap_or_else(|| panic!("submit-campaign printed no {key}=ID:\n{stdout}"))
        .to_owned()
}

fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{} is not there: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{} is no JSON: {e}", path.display()))
}

/// A results.json's runs without their wall times (the only part that may differ).
fn runs_without_wall_time(results: &Value) -> Vec<Value> {
    let runs = results["runs"].as_array().expect("results.json has runs");
    runs.iter()
        .map(|run| {
            let mut run = run.clone();
            run.as_object_mut()
                .expect("a run is an object")
                .remove("wall_s");
            run
        })
        .collect()
}

/// results.csv without its `wall_s` column.
fn csv_without_wall_time(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{} is not there: {e}", path.display()));
    let rows: Vec<Vec<String>> = text
        .lines()
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    let wall = rows
        .first()
        .and_then(|header| header.iter().position(|h| h == "wall_s"))
        .unwrap_or_else(|| panic!("{} has no wall_s column", path.display()));
    rows.into_iter()
        .map(|mut row| {
            row.remove(wall);
            row
        })
        .collect()
}

/// The first line where two texts differ, for a failure message.
fn first_difference(a: &str, b: &str) -> String {
    match a
        .lines()
        .zip(b.lines())
        .enumerate()
        .find(|(_, (x, y))| x != y)
    {
        Some((i, (x, y))) => format!("line {}:\n  slurm: {x}\n  local: {y}", i + 1),
        None => format!(
            "one is a prefix of the other ({} vs {} lines)",
            a.lines().count(),
            b.lines().count()
        ),
    }
}

/// A child process killed and reaped on drop, so that a failed test leaves no campaign running.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

#[test]
fn a_campaign_in_slurm_shards_reports_byte_identically_to_the_same_campaign_run_locally() {
    let rig = rig();
    let temp = tempfile::Builder::new()
        .prefix("rig-slurm")
        .tempdir()
        .expect("a temporary directory");
    let slurm_dir = temp.path().join("slurm-campaign");
    let local_dir = temp.path().join("local-campaign");

    let started = Instant::now();
    let cluster = Cluster::up(&temp.path().join("cluster"));
    let cluster_start_s = started.elapsed().as_secs_f64();

    // Two shards at a time on this 2-CPU node: one CPU each.
    let submitted = Instant::now();
    let output = cluster
        .command(tool("submit-campaign"))
        .arg(CAMPAIGN)
        .arg(&slurm_dir)
        .arg(SHARDS.to_string())
        .arg("--cpus-per-task=1")
        .env("RIG", &rig)
        .env_remove("CARGO")
        .output()
        .expect("tools/slurm/submit-campaign starts");
    assert!(
        output.status.success(),
        "submit-campaign: {}",
        text(&output)
    );
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    let array_job = printed(&stdout, "array_job");
    let report_job = printed(&stdout, "report_job");
    let job_ids = [array_job.as_str(), report_job.as_str()];

    // The local campaign runs beside the shards, planned right after them: both plans record
    // the checkout's `git describe`, which a commit in between would change. Its runs and the
    // shards' share this machine on prefixes of their own.
    let local_out = temp.path().join("local-campaign.log");
    let log = std::fs::File::create(&local_out).expect("a log file in the temporary directory");
    let local_started = Instant::now();
    let mut local = KillOnDrop(
        common::rig_command()
            .arg("campaign")
            .arg(CAMPAIGN)
            .arg("--out")
            .arg(&local_dir)
            .args(["--jobs", "2"])
            .stdin(Stdio::null())
            .stdout(log.try_clone().expect("the log file"))
            .stderr(log)
            .spawn()
            .expect("rig campaign starts"),
    );

    // The report job ends after every shard has.
    let report = loop {
        let ended = cluster
            .jobs(&report_job)
            .and_then(|jobs| jobs.into_iter().find(|j| j.id == report_job))
            .filter(JobRecord::ended);
        if let Some(report) = ended {
            break report;
        }
        assert!(
            submitted.elapsed() < CAMPAIGN_TIMEOUT,
            "the report job {report_job} has not ended {} s after the submit:{}",
            CAMPAIGN_TIMEOUT.as_secs(),
            cluster.diagnostics(&slurm_dir, &job_ids)
        );
        std::thread::sleep(Duration::from_secs(1));
    };
    let slurm_wall_s = submitted.elapsed().as_secs_f64();
    let shards = cluster.jobs(&array_job).unwrap_or_else(|| {
        panic!(
            "slurmctld no longer knows the array job {array_job}:{}",
            cluster.diagnostics(&slurm_dir, &job_ids)
        )
    });
    let mut tasks: Vec<String> = shards.iter().filter_map(|j| j.array_task.clone()).collect();
    tasks.sort();
    assert_eq!(
        tasks,
        ["1", "2", "3"],
        "one array task per shard:{}",
        cluster.diagnostics(&slurm_dir, &job_ids)
    );
    for job in shards.iter().chain([&report]) {
        assert!(
            job.state == "COMPLETED" && job.exit_code == "0:0",
            "job {} (array task {:?}) ended {} with exit code {}: every run of {CAMPAIGN} \
             passes:{}",
            job.id,
            job.array_task,
            job.state,
            job.exit_code,
            cluster.diagnostics(&slurm_dir, &job_ids)
        );
    }

    // Shard I of N ran the runs with index % N == I - 1, and only those.
    for shard in 1..=SHARDS {
        let path = slurm_dir.join(format!("slurm/shard-{shard}.out"));
        let out = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{} is not there: {e}", path.display()));
        for (index, id) in RUN_IDS.iter().enumerate() {
            assert_eq!(
                out.contains(id),
                index % SHARDS == shard - 1,
                "shard {shard}/{SHARDS} and run {id}:\n{out}"
            );
        }
    }
    cluster.down();

    let status = loop {
        if let Some(status) = local.0.try_wait().expect("waiting for rig campaign") {
            break status;
        }
        assert!(
            local_started.elapsed() < CAMPAIGN_TIMEOUT,
            "the local rig campaign has not ended after {} s:\n{}",
            CAMPAIGN_TIMEOUT.as_secs(),
            tail(&local_out, 60)
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let local_wall_s = local_started.elapsed().as_secs_f64();
    assert_eq!(
        status.code(),
        Some(0),
        "rig campaign {CAMPAIGN}: {status}\n{}{}",
        tail(&local_out, 60),
        run_logs(&local_dir)
    );

    eprintln!(
        "slurm: cluster up in {cluster_start_s:.1} s; side by side on this machine, the \
         campaign ({} runs) took {slurm_wall_s:.1} s in {SHARDS} Slurm shards (submit to the \
         report's end) and {local_wall_s:.1} s locally (--jobs 2)",
        RUN_IDS.len()
    );

    let slurm_results = read_json(&slurm_dir.join("results.json"));
    let local_results = read_json(&local_dir.join("results.json"));
    let revision = |results: &Value| results["campaign"]["git_revision"].clone();
    assert_eq!(
        revision(&slurm_results),
        revision(&local_results),
        "the two plans saw different checkouts: a commit landed between them"
    );
    assert_eq!(
        slurm_results["campaign"], local_results["campaign"],
        "both plans are of the same campaign file, spelled the same"
    );
    let slurm_runs = runs_without_wall_time(&slurm_results);
    let local_runs = runs_without_wall_time(&local_results);
    let ids: Vec<&str> = slurm_runs
        .iter()
        .map(|r| r["id"].as_str().expect("a run has an id"))
        .collect();
    assert_eq!(ids, RUN_IDS, "the Slurm campaign's runs");
    assert_eq!(slurm_runs.len(), local_runs.len(), "as many runs locally");
    for (slurm, local) in slurm_runs.iter().zip(&local_runs) {
        assert_eq!(slurm["status"], "pass", "run {}: {slurm:#}", slurm["id"]);
        assert_eq!(slurm, local, "run {} in Slurm and locally", slurm["id"]);
    }
    assert_eq!(
        csv_without_wall_time(&slurm_dir.join("results.csv")),
        csv_without_wall_time(&local_dir.join("results.csv")),
        "results.csv in Slurm and locally, but for the wall times"
    );

    let slurm_html = std::fs::read_to_string(slurm_dir.join("report.html"))
        .expect("the Slurm report job wrote report.html");
    let local_html = std::fs::read_to_string(local_dir.join("report.html"))
        .expect("rig campaign wrote report.html");
    assert!(
        slurm_html == local_html,
        "report.html from Slurm ({} bytes) and from the local run ({} bytes) differ at {}",
        slurm_html.len(),
        local_html.len(),
        first_difference(&slurm_html, &local_html)
    );
}
