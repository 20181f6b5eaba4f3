//! `rig up`: a session on the rig PC. The set comes up once and idles
//! safely; `rig ctl run` runs tests inside it one after another, each into
//! its own directory with `recording.mcap`, `summary.json` and `plot.png`,
//! listed in the session's index `runs.jsonl`; `rig ctl down` ends it. The
//! supervisor's side is [`crate::supervisor::session`].

use std::io::Write as _;
use std::path::PathBuf;
use std::time::SystemTime;

use anyhow::{Context, Result};
use rig_config::Override;
use rig_msgs::ControllerKind;
use rig_node::process::{Clock, ProcessArgs, StopFlag};

use crate::ctl::{RunEntry, RunState};
use crate::doctor::{self, DoctorRequest};
use crate::rig_test::{RunOfSet, TestRequest, TestSummary, summarize};
use crate::supervisor::session::{RunEnded, SessionState};
use crate::supervisor::{SuperviseRequest, Supervisor};
use crate::{binaries, preflight, set};

/// The tick owner a session refuses (see [`up`]).
const NO_SESSION_BINARY: &str = "rig-io-mem";

/// How long `rig up` in rig mode measures the timer latency (`rig doctor`).
pub const DOCTOR_LATENCY_S: f64 = 10.0;

/// `rig up` in rig mode on a host `rig doctor` fails: refused before
/// anything starts (exit 2), naming what to change.
#[derive(Debug, thiserror::Error)]
#[error("rig doctor refuses this host for the rig: {0}")]
pub struct HostRefused(pub String);

/// The arguments of `rig up`.
#[derive(Debug, Clone, clap::Args)]
pub struct UpArgs {
    /// The process set: binaries, roles, death policies, real-time settings.
    #[arg(long, default_value = "config/sets/offline.toml")]
    pub processes: PathBuf,
    #[arg(long, value_enum, default_value_t = Clock::Lockstep)]
    pub clock: Clock,
    #[arg(long, default_value = "config/rig.toml")]
    pub config: PathBuf,
    /// The scenario the set idles with before the first run (the drum at
    /// rest, the brake released); each run brings its own.
    #[arg(long, default_value = "config/scenarios/session-idle.toml")]
    pub scenario: PathBuf,
    /// Override a configuration key for the whole session (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<Override>,
    /// The session's directory: its logs, the runs' directories and
    /// `runs.jsonl`. Default: `out/session-<UTC start time>`.
    #[arg(long)]
    pub session_dir: Option<PathBuf>,
    /// iceoryx2 name prefix for this process set (A-Z a-z 0-9 _ . -).
    #[arg(long, default_value = "rigstack_", value_parser = rig_node::process::parse_ipc_prefix)]
    pub ipc_prefix: String,
    /// iceoryx2 root directory for this process set.
    #[arg(long, default_value = "/tmp/rigstack/")]
    pub ipc_root: String,
    /// The control socket for `rig ctl`; default as for `rig test`.
    #[arg(long)]
    pub ctl_socket: Option<PathBuf>,
}

/// Brings the session up and serves it until `rig ctl down` or a signal.
/// `ready` is called once the set is up (systemd's readiness).
pub fn up(
    args: &UpArgs,
    launcher: PathBuf,
    stop: &StopFlag,
    ready: impl FnOnce(&str),
) -> Result<()> {
    let process = ProcessArgs {
        config: args.config.clone(),
        scenario: args.scenario.clone(),
        overrides: args.overrides.clone(),
        clock: args.clock,
        ipc_prefix: args.ipc_prefix.clone(),
        ipc_root: args.ipc_root.clone(),
        session_runs: None,
        realtime: Default::default(),
    };
    let (config, scenario) = process.load()?;
    let set = set::ProcessSet::load(&args.processes)?;
    if let Some(p) = set
        .processes
        .iter()
        .find(|p| std::path::Path::new(&p.binary).file_name() == Some(NO_SESSION_BINARY.as_ref()))
    {
        return Err(set::SetError::Process {
            path: args.processes.clone(),
            process: p.name.clone(),
            message: format!(
                "a session cannot run on {NO_SESSION_BINARY} yet: its simulated CAN nodes keep the drum at the speed they started with, so no run would start at its scenario's speed; run this set with `rig test`, or a session on rig-plant"
            ),
        }
        .into());
    }
    // In lockstep simulated time stands still between runs: the loop runs
    // only in the runs, each cleared at `rig ctl run`. In realtime it runs
    // while the set idles, for as long as the idle scenario says.
    let mut idle = scenario.clone();
    if args.clock == Clock::Lockstep {
        idle.max_duration_s = 0.0;
    }
    let cleared = preflight::clear(&config, &idle, &process, &set, &args.processes, false)?;
    // The host, before anything starts: in rig mode a host that fails
    // (e.g. a worst timer wake-up past the emulation period) is refused,
    // naming what to change; offline the checks only warn, and the 10 s
    // latency baseline is skipped.
    let rig_mode = preflight::drives_the_rig(&set);
    let latency_s = rig_mode.then_some(DOCTOR_LATENCY_S);
    let doctor = doctor::check(&DoctorRequest::for_set(
        &set,
        config.sample_period_s(),
        latency_s,
    ));
    let warnings = doctor.warnings();
    if rig_mode {
        for warning in &warnings {
            tracing::warn!("rig doctor: {warning}");
        }
    } else if !warnings.is_empty() {
        tracing::info!(
            warnings = warnings.len(),
            "rig doctor: this host is no rig PC (fine offline; `rig doctor` says what a rig needs)"
        );
    }
    if let Some(refusal) = doctor.refusal() {
        if rig_mode {
            return Err(HostRefused(refusal).into());
        }
        tracing::warn!("rig doctor: this host would be refused in rig mode: {refusal}");
    }
    let mut needed: Vec<&str> = set.processes.iter().map(|p| p.binary.as_str()).collect();
    needed.extend(set.controllers.values().map(|c| c.binary.as_str()));
    needed.push(binaries::PLOT_TOOL);
    binaries::build_if_under_cargo(&launcher, &needed)?;
    for p in &set.processes {
        if let Err(problem) = binaries::check(&launcher, &p.binary) {
            return Err(binaries::UnknownBinary {
                set: args.processes.clone(),
                process: p.name.clone(),
                binary: p.binary.clone(),
                problem,
            }
            .into());
        }
    }
    let dir = match &args.session_dir {
        Some(dir) => dir.clone(),
        None => PathBuf::from("out").join(format!(
            "session-{}",
            humantime::format_rfc3339_seconds(SystemTime::now())
                .to_string()
                .replace(':', "")
        )),
    };
    let dir = std::path::absolute(&dir).with_context(|| format!("resolving {}", dir.display()))?;
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    // For iceoryx2's tools: `cd SESSION_DIR && iox2 service list` sees the set.
    crate::ctl::iox2::write_config(&dir, &process.ipc()).with_context(|| {
        format!(
            "writing {}",
            dir.join(crate::ctl::iox2::CONFIG_PATH).display()
        )
    })?;
    let ctl_socket = args
        .ctl_socket
        .clone()
        .unwrap_or_else(|| crate::ctl_socket_for(&process.ipc()));
    let request = SuperviseRequest {
        process,
        out_dir: dir.clone(),
        launcher: launcher.clone(),
        set,
        ctl_socket: ctl_socket.clone(),
        preflight: cleared,
    };
    let mode = request.set.mode.as_str();
    let records = request.set.records();
    let supervisor = Supervisor::new_session(&request, args.processes.clone())?;
    let index_path = dir.join("runs.jsonl");
    let context = RunContext {
        launcher,
        processes: args.processes.clone(),
        ctl_socket: ctl_socket.clone(),
        mode,
        records,
        index_path,
    };
    let outcome = supervisor.run_session(
        stop,
        |_| {
            let message = format!(
                "session up: {} set, {} clock; runs go to {}; rig ctl --socket {} run SCENARIO.toml",
                mode,
                args.clock.as_str(),
                dir.join("runs").display(),
                ctl_socket.display()
            );
            tracing::info!("{message}");
            // systemd's `Type=notify`: the set is up.
            if let Err(e) = crate::notify::ready(&message) {
                tracing::warn!(error = %e, "sd_notify READY");
            }
            ready(&message);
        },
        |session, ended| context.collect(session, ended),
    );
    if let Err(e) = crate::notify::stopping() {
        tracing::warn!(error = %e, "sd_notify STOPPING");
    }
    outcome
}

/// What a finished run is collected with.
struct RunContext {
    launcher: PathBuf,
    processes: PathBuf,
    ctl_socket: PathBuf,
    mode: &'static str,
    records: bool,
    index_path: PathBuf,
}

impl RunContext {
    /// A run is over: its recording merged, `summary.json` and `plot.png`
    /// written, its line in the index, its result for `rig ctl run`.
    fn collect(&self, session: &mut SessionState, ended: RunEnded) {
        let RunEnded {
            plan,
            started,
            report,
            error,
        } = ended;
        let request = TestRequest {
            process: plan.process.clone(),
            out_dir: plan.dir.clone(),
            launcher: self.launcher.clone(),
            processes: self.processes.clone(),
            ctl_socket: self.ctl_socket.clone(),
            allow_unstable: false,
        };
        let result = match error {
            Some(e) => {
                crate::rig_test::write_failed_summary_of(
                    &request,
                    &e,
                    self.mode,
                    report,
                    plan.preflight.clone(),
                );
                Err(e)
            }
            None => plan.process.load().map_err(anyhow::Error::from).and_then(
                |(config, mut scenario)| {
                    // A swap between runs chose the controller that ran.
                    scenario.controller = controller_kind(&plan.controller, scenario.controller);
                    let ran = RunOfSet {
                        config: &config,
                        scenario: &scenario,
                        mode: self.mode,
                        records: self.records,
                        preflight: plan.preflight.clone(),
                        logs: session.dir.join("logs"),
                    };
                    summarize(
                        &request,
                        &ran,
                        report,
                        crate::rig_test::SummaryReserve::hold(&plan.dir),
                    )
                },
            ),
        };
        let (exit_code, text, result_name, distance) = match &result {
            Ok(summary) => (
                summary.test_outcome.exit_code(),
                crate::report::short_summary(summary, &plan.dir),
                result_name(summary),
                summary.summary.stopping_distance_m,
            ),
            Err(e) => (
                if crate::is_bad_input(e) { 2 } else { 1 },
                format!("run {} failed: {e:#}\n", plan.id),
                "failed".to_owned(),
                None,
            ),
        };
        let entry = RunEntry {
            id: plan.id,
            scenario: plan.process.scenario.display().to_string(),
            controller: plan.controller.clone(),
            started: humantime::format_rfc3339_seconds(started).to_string(),
            result: result_name,
            exit_code,
            stopping_distance_m: distance,
            dir: plan.dir.clone(),
        };
        if let Err(e) = append_index(&self.index_path, &entry) {
            tracing::error!(path = %self.index_path.display(), error = %format!("{e:#}"), "run not indexed");
        }
        tracing::info!(run = plan.id, exit_code, result = %entry.result, "run collected");
        session.record(
            RunState {
                id: plan.id,
                dir: plan.dir,
                done: true,
                exit_code: Some(exit_code),
                text: Some(text),
                ipc_prefix: plan.process.ipc_prefix.clone(),
                ipc_root: plan.process.ipc_root.clone(),
                realtime: plan.process.clock == Clock::Realtime,
                wheel_radius_m: Some(plan.wheel_radius_m),
            },
            entry,
        );
    }
}

/// The controller a run ran, by the name the index gives it: the
/// scenario's, a controller the braking binary knows by that name, or
/// another binary's (`external`).
fn controller_kind(name: &str, scenario: ControllerKind) -> ControllerKind {
    if name == scenario.as_str() {
        return scenario;
    }
    serde_json::from_value(serde_json::Value::String(name.to_owned()))
        .unwrap_or(ControllerKind::External)
}

/// The index's one-word result of a run.
fn result_name(summary: &TestSummary) -> String {
    if let Some(trip) = &summary.safety_trip {
        return trip.reason.to_owned();
    }
    if let Some(who) = &summary.safe_stop {
        return format!("safe_stop:{who}");
    }
    match summary.test_outcome.exit_code() {
        0 => "completed".to_owned(),
        5 => "incomplete".to_owned(),
        _ => "failed".to_owned(),
    }
}

/// One line more in `runs.jsonl`, flushed: the index survives a killed
/// supervisor up to its last run.
fn append_index(path: &std::path::Path, entry: &RunEntry) -> Result<()> {
    let mut file = std::fs::File::options()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    let mut line = serde_json::to_string(entry)?;
    line.push('\n');
    file.write_all(line.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// `rig ctl runs`: the index as a table.
pub fn format_runs(runs: &[RunEntry]) -> String {
    let header = [
        "RUN",
        "STARTED",
        "SCENARIO",
        "CONTROLLER",
        "RESULT",
        "EXIT",
        "DISTANCE_M",
        "DIR",
    ];
    let rows: Vec<[String; 8]> = runs
        .iter()
        .map(|r| {
            [
                r.id.to_string(),
                r.started.clone(),
                std::path::Path::new(&r.scenario)
                    .file_name()
                    .map_or_else(|| r.scenario.clone(), |n| n.to_string_lossy().into_owned()),
                r.controller.clone(),
                r.result.clone(),
                r.exit_code.to_string(),
                r.stopping_distance_m
                    .map_or_else(|| "-".to_owned(), |d| format!("{d:.3}")),
                r.dir.display().to_string(),
            ]
        })
        .collect();
    let mut widths = header.map(str::len);
    for row in &rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.len());
        }
    }
    let mut out = String::new();
    let mut line = |cells: &[&str]| {
        let text: Vec<String> = cells
            .iter()
            .zip(widths)
            .map(|(c, w)| format!("{c:<w$}"))
            .collect();
        out.push_str(text.join("  ").trim_end());
        out.push('\n');
    };
    line(&header);
    for row in &rows {
        let cells: Vec<&str> = row.iter().map(String::as_str).collect();
        line(&cells);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_runs_table_has_a_header_and_one_aligned_line_per_run() {
        let entry = |id: u16, result: &str, d: Option<f64>| RunEntry {
            id,
            scenario: "/opt/rig/config/scenarios/abs-stop.toml".to_owned(),
            controller: "rule_based".to_owned(),
            started: "2026-12-18T21:00:00Z".to_owned(),
            result: result.to_owned(),
            exit_code: if d.is_some() { 0 } else { 3 },
            stopping_distance_m: d,
            dir: PathBuf::from("/s/runs/001-abs-stop"),
        };
        let table = format_runs(&[
            entry(1, "completed", Some(36.5589)),
            entry(12, "wheel_lock", None),
        ]);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 3, "{table}");
        assert!(lines[0].starts_with("RUN  STARTED"), "{table}");
        assert!(
            lines[1].contains("abs-stop.toml") && lines[1].contains("36.559"),
            "{table}"
        );
        assert!(
            lines[2].contains("wheel_lock") && lines[2].contains("  -  "),
            "{table}"
        );
        let column = |l: &str| l.find("rule_based");
        assert_eq!(column(lines[1]), column(lines[2]), "aligned:\n{table}");
    }
}
