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
use rig_node::process::{Clock, ProcessArgs, StopFlag};

use crate::ctl::{RunEntry, RunState};
use crate::lifecycle::{self, Runs, SetPlan};
use crate::rig_test::{Collect, TestRequest, TestSummary};
use crate::supervisor::session::{RunEnded, SessionState};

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

/// Brings the session up and serves it until `rig ctl down` or a signal
/// (SIGTERM, systemd's stop, is `rig ctl down`): the
/// [the lifecycle](crate::lifecycle)'s prepare and up, its runs as `rig ctl
/// run` asks, and down. `ready` is called once the set is up (systemd's
/// readiness).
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
    let dir = match &args.session_dir {
        Some(dir) => dir.clone(),
        None => PathBuf::from("out").join(format!(
            "session-{}",
            humantime::format_rfc3339_seconds(SystemTime::now())
                .to_string()
                .replace(':', "")
        )),
    };
    let ctl_socket = args
        .ctl_socket
        .clone()
        .unwrap_or_else(|| crate::ctl_socket_for(&process.ipc()));
    let prepared = lifecycle::prepare(SetPlan {
        process,
        processes: args.processes.clone(),
        launcher: launcher.clone(),
        dir,
        ctl_socket: ctl_socket.clone(),
        runs: Runs::Many,
    })
    .map_err(|failed| failed.error)?;
    let dir = prepared.request.out_dir.clone();
    let mode = prepared.request.set.mode.as_str();
    let mut supervisor = prepared.up(stop).map_err(|failed| failed.error)?;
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
    let context = RunContext {
        collect: Collect::of(&prepared, dir.join("logs")),
        launcher,
        processes: args.processes.clone(),
        ctl_socket,
        index_path: dir.join("runs.jsonl"),
    };
    let outcome = supervisor.serve(stop, |session, ended| context.collect(session, ended));
    if let Err(e) = crate::notify::stopping() {
        tracing::warn!(error = %e, "sd_notify STOPPING");
    }
    let down = supervisor.down();
    outcome.and(down.result)
}

/// What a finished run is collected with.
struct RunContext {
    collect: Collect,
    launcher: PathBuf,
    processes: PathBuf,
    ctl_socket: PathBuf,
    index_path: PathBuf,
}

impl RunContext {
    /// A run is over: collected ([`Collect::run`]), its line in the index,
    /// its result for `rig ctl run`.
    fn collect(&self, session: &mut SessionState, ended: RunEnded) {
        let plan = ended.plan.clone();
        let started = ended.started;
        let request = TestRequest {
            process: plan.process.clone(),
            out_dir: plan.dir.clone(),
            launcher: self.launcher.clone(),
            processes: self.processes.clone(),
            ctl_socket: self.ctl_socket.clone(),
            allow_unstable: false,
        };
        // A session's runs are not cut: its SIGTERM is `down`, after the run.
        let result = self.collect.run(&request, ended, &|| false);
        let (exit_code, text, result_name, distance) = match &result {
            Ok(summary) => (
                summary.test_outcome.exit_code(),
                crate::report::short_summary(summary, &plan.dir),
                result_name(summary),
                summary.summary.stopping_distance_m,
            ),
            Err(e) => (
                lifecycle::exit_code_of(e),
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

/// One line more in `runs.jsonl`, on the disk (`sync_data`) before the
/// run counts as collected: the index survives a killed supervisor or a
/// power loss up to its last run. An append, not a temporary copy renamed:
/// a copy costs the whole index per run (quadratic over a long session),
/// while an append can tear only its own last line. A line a crash tore is
/// ended first, so it stays one bad line a reader skips and never merges
/// with the next run's.
fn append_index(path: &std::path::Path, entry: &RunEntry) -> Result<()> {
    use std::io::{Read as _, Seek as _, SeekFrom};
    let mut file = std::fs::File::options()
        .create(true)
        .read(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    let mut line = String::new();
    let len = file.metadata().map_or(0, |m| m.len());
    if len > 0 {
        let mut last = [0u8; 1];
        let torn = file
            .seek(SeekFrom::Start(len - 1))
            .and_then(|_| file.read_exact(&mut last))
            .is_ok_and(|()| last[0] != b'\n');
        if torn {
            tracing::warn!(path = %path.display(), "the index's last line was torn (a crash while it was written): ended before this run's");
            line.push('\n');
        }
    }
    line.push_str(&serde_json::to_string(entry)?);
    line.push('\n');
    file.write_all(line.as_bytes())
        .and_then(|()| file.sync_data())
        .with_context(|| format!("writing {}", path.display()))?;
    if len == 0 {
        // A new file's name is durable only once its directory is.
        crate::atomic::sync_dir_of(path)
            .with_context(|| format!("syncing the directory of {}", path.display()))?;
    }
    Ok(())
}
