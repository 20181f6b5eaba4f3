//! `rig test`: loads the process set, runs one scenario through it under the
//! [`supervisor`], then merges the logger's parts into `recording.mcap` and
//! writes `summary.json` and `plot.png`.

use std::cell::Cell;
use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Result;
use rig_analysis::summary::Summary;
use rig_config::Override;
use rig_msgs::ControllerKind;
use rig_msgs::{SensorFrame, safe_state_cause, status};
use rig_node::ipc::IpcSettings;
use rig_node::process::{Clock, ProcessArgs, StopFlag};
use rig_recording::{ControllerSwap, RecordingGap, ShadowComparison};
use rig_tick::LatencySummary;
use serde::Serialize;

use crate::lifecycle::{self, PrepareFailed, Runs, SetPlan};
use crate::preflight::PreflightReport;
use crate::supervisor::session::RunEnded;
use crate::supervisor::{
    DeathRecord, ProcessReport, RunFailed, RunStop, StopBy, SupervisorReport, SwapRecord,
};
use crate::{ctl, supervisor};

mod digest;
mod failed;
mod outcome;
mod sources;
mod summarize;

pub(crate) use summarize::{RunOfSet, summarize};

pub use failed::FailedSummary;
use failed::{Partial, write_failed_summary};

pub use outcome::TestOutcome;
pub use sources::{Source, Sources, TickOwnerView};

/// The arguments of `rig test`.
#[derive(Debug, Clone, clap::Args)]
pub struct TestArgs {
    /// Scenario file, e.g. config/scenarios/abs-stop.toml.
    pub scenario: PathBuf,
    #[arg(long, value_enum, default_value_t = Clock::Lockstep)]
    pub clock: Clock,
    /// Output directory; default `out/<scenario file stem>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, default_value = "config/rig.toml")]
    pub config: PathBuf,
    /// Override a configuration key, e.g. --set drive.kpv=1.2e6 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<Override>,
    /// iceoryx2 name prefix for this process set (A-Z a-z 0-9 _ . -).
    #[arg(long, default_value = "rigstack_", value_parser = rig_node::process::parse_ipc_prefix)]
    pub ipc_prefix: String,
    /// iceoryx2 root directory for this process set.
    #[arg(long, default_value = "/tmp/rigstack/")]
    pub ipc_root: String,
    /// The process set: binaries, roles, death policies, real-time settings.
    #[arg(long, default_value = "config/sets/offline.toml")]
    pub processes: PathBuf,
    /// The control socket for `rig ctl`; default: the per-user socket for
    /// the default iceoryx2 prefix, else IPC_ROOT/IPC_PREFIXctl.sock.
    #[arg(long)]
    pub ctl_socket: Option<PathBuf>,
    /// Start even when the stability preflight finds the loop unstable
    /// (Fig. 8 on the simulated plant); refused in rig mode.
    #[arg(long)]
    pub allow_unstable: bool,
    /// Print the full summary (the JSON of summary.json) to stdout instead
    /// of the short one.
    #[arg(long)]
    pub json: bool,
}

impl TestArgs {
    /// The run these arguments ask for, its set's binaries found beside
    /// `launcher` (the `rig` executable).
    pub fn into_request(self, launcher: PathBuf) -> TestRequest {
        let out_dir = self.out.unwrap_or_else(|| {
            PathBuf::from("out").join(
                self.scenario
                    .file_stem()
                    .map_or_else(|| "test".into(), |s| s.to_owned()),
            )
        });
        let process = ProcessArgs {
            config: self.config,
            scenario: self.scenario,
            overrides: self.overrides,
            clock: self.clock,
            ipc_prefix: self.ipc_prefix,
            ipc_root: self.ipc_root,
            session_runs: None,
            realtime: Default::default(),
        };
        let ctl_socket = self
            .ctl_socket
            .unwrap_or_else(|| ctl_socket_for(&process.ipc()));
        TestRequest {
            process,
            out_dir,
            launcher,
            processes: self.processes,
            ctl_socket,
            allow_unstable: self.allow_unstable,
        }
    }
}

pub use crate::lifecycle::is_bad_input;

#[derive(Debug, Clone)]
pub struct TestRequest {
    pub process: ProcessArgs,
    pub out_dir: PathBuf,
    /// The `rig` executable: the set's binaries are found beside it
    /// ([`crate::binaries`]).
    pub launcher: PathBuf,
    /// The process-set file, e.g. config/sets/offline.toml.
    pub processes: PathBuf,
    /// The control socket `rig ctl` talks to.
    pub ctl_socket: PathBuf,
    /// `--allow-unstable`: start an unstable loop on the simulated plant.
    pub allow_unstable: bool,
}

/// The control socket of a set: the per-user default for the default set,
/// else one in the set's own iceoryx2 root, so parallel sets never meet.
pub fn ctl_socket_for(ipc: &IpcSettings) -> PathBuf {
    if *ipc == IpcSettings::default() {
        ctl::default_socket_path()
    } else {
        supervisor::default_ctl_socket(ipc)
    }
}

/// The summary of `rig test`: the in-process runner's keys plus the set's.
#[derive(Debug, Clone, Serialize)]
pub struct TestSummary {
    #[serde(flatten)]
    pub summary: Summary,
    pub clock: &'static str,
    pub mode: &'static str,
    /// Samples each topic's readers lost, by topic (from the logger).
    pub lost_samples: BTreeMap<String, u64>,
    /// Ticks the tick owner advanced without a command computed from their frame.
    pub deadline_misses: u64,
    /// The latched safety trip, if any.
    pub safety_trip: Option<SafetyTrip>,
    /// The critical process whose death put the rig in its safe state.
    pub safe_stop: Option<String>,
    /// Why: `died`, `hung`, or the tick owner's own fail-safe
    /// (`fail_safe:watchdog_lost`, `fail_safe:stale_actuator_command`,
    /// `fail_safe:safety_timeout`, `fail_safe:backend`), which names the
    /// tick owner in `safe_stop` when no process was found dead or hung.
    pub safe_stop_cause: Option<String>,
    /// When the tick owner first entered its safe state and why, from the
    /// recording's frames: a run stopped before its end ends in it, cause
    /// `stopped` (no safety matter: no `safe_stop`).
    pub safe_state: Option<SafeStateEntry>,
    /// Where each result comes from (`recording`, `tick_owner` or
    /// `not_known`), by its key: the tick owner's own view of the run
    /// stands in when the recording is short (fewer ticks than the owner
    /// ran, or none).
    pub sources: Sources,
    /// The complete ticks the recording holds (null without one); `ticks`
    /// is the ticks the run ran.
    pub recorded_ticks: Option<u64>,
    /// The tick owner's own view of the run, as it sent it at the end (null
    /// if it sent none: it died first).
    pub tick_owner: Option<TickOwnerView>,
    /// Each process: exit status, restarts, real-time settings asked for
    /// and granted (per thread).
    pub processes: BTreeMap<String, ProcessReport>,
    pub deaths: Vec<DeathRecord>,
    /// `rig ctl swap-abs` requests, as the supervisor saw them.
    pub swaps: Vec<SwapRecord>,
    /// Slot changes as the recording shows them (watchdog's applied slot).
    pub controller_swaps: Vec<ControllerSwap>,
    pub shadow_comparison: Vec<ShadowComparison>,
    /// Ticks the recording lacks and why (a restarted logger).
    pub recording_gaps: Vec<RecordingGap>,
    pub recording_parts: usize,
    pub recording_complete: bool,
    /// The recording's size and what it cost the logger, per simulated time
    /// (null without a recording).
    pub recording_cost: Option<RecordingCost>,
    /// Set when the process set says `recording = false`: there is no
    /// recording by choice: the results only a recording gives are null.
    pub no_recording: Option<String>,
    /// Realtime: time from a sensor frame's publication to its actuator
    /// command's arrival at the tick owner, percentiles.
    pub command_latency: Option<LatencySummary>,
    /// Wall time from the start command to the tick owner's exit, s.
    pub run_wall_s: f64,
    /// Wall time of the processes' start, from the first spawn until the
    /// set was ready, s (null if it never was).
    pub start_wall_s: Option<f64>,
    /// Simulated seconds per wall second over the run.
    pub real_time_factor: f64,
    /// Why the recording is incomplete beyond its gaps (a full disk): the
    /// file, the tick, what was kept. Makes the test incomplete (exit 5).
    pub recording_problem: Option<String>,
    /// Log lines each role could not write (its heartbeat's count: a full
    /// disk or a closed pipe under its stderr), by role.
    pub log_drops: BTreeMap<String, u64>,
    /// What became of the test; `rig test` exits with its code.
    pub test_outcome: TestOutcome,
    /// Why the test is incomplete (exit 5): the stop not made, the
    /// recording incomplete. Empty otherwise.
    pub incomplete: Vec<String>,
    /// Who stopped the run before its end (`operator`: `rig ctl stop` or
    /// `down`; else the signal's name), and at which tick; null for a run
    /// that ran to its end. A stopped run's results are those up to then.
    pub stopped_by: Option<RunStop>,
    /// What was cleaned up of an earlier run on the prefix (its supervisor
    /// died) before this one started.
    pub cleaned_at_start: Option<String>,
    /// The stability preflight: the sampled analysis of the configured loop,
    /// its verdict and what became of the run.
    pub preflight: PreflightReport,
    /// Set when `rig recover` made this summary from a dead run's parts
    /// and record: the supervisor's own view (processes, deaths, swaps,
    /// heartbeats) died with it.
    pub recovered: bool,
    /// With `recovered`: the dead supervisor and what is not known.
    pub recovered_from: Option<crate::recover::Recovered>,
    /// Why `rig test` failed: always null here; a failed run's summary is
    /// a [`FailedSummary`].
    pub error: Option<String>,
}

/// A recording's size and the logger's CPU time, per simulated time: the
/// figures the recording format is held to.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingCost {
    pub bytes: u64,
    pub messages: u64,
    /// `bytes` per simulated minute, MB (10^6 bytes).
    pub mb_per_sim_minute: f64,
    /// The logger's CPU time over the run (all its parts), s, if known.
    pub logger_cpu_s: Option<f64>,
    /// `logger_cpu_s` per simulated second: the share of a core the logger
    /// takes at 1 kHz.
    pub logger_core_share: Option<f64>,
}

impl RecordingCost {
    /// From the recording's file size, its logger record and the simulated
    /// time it covers; `None` for no time.
    pub fn new(
        bytes: u64,
        logger: Option<&rig_recording::LoggerMetadata>,
        sim_s: f64,
    ) -> Option<Self> {
        (sim_s > 0.0).then(|| {
            let logger_cpu_s = logger.and_then(|m| m.cpu_ns).map(|ns| ns as f64 * 1e-9);
            RecordingCost {
                bytes,
                messages: logger.map_or(0, |m| m.total_messages()),
                mb_per_sim_minute: bytes as f64 / 1e6 / sim_s * 60.0,
                logger_cpu_s,
                logger_core_share: logger_cpu_s.map(|cpu| cpu / sim_s),
            }
        })
    }
}

/// The tick owner's first tick in its safe state, and its cause
/// (`rig_msgs::safe_state_cause`).
#[derive(Debug, Clone, Serialize)]
pub struct SafeStateEntry {
    pub tick: u64,
    pub cause: &'static str,
}

impl SafeStateEntry {
    /// The safe state a stop of the run entered: no fault, and a session's
    /// next run starts out of it.
    pub fn is_stop(&self) -> bool {
        self.cause == safe_state_cause::name(safe_state_cause::STOPPED)
    }
}

/// The first recorded tick in the safe state.
fn safe_state_entry(frames: &[SensorFrame]) -> Option<SafeStateEntry> {
    frames
        .iter()
        .find(|f| f.status & status::SAFE_STATE != 0)
        .map(|f| SafeStateEntry {
            tick: f.tick,
            cause: safe_state_cause::name(f.safe_state_cause),
        })
}

/// Who put the rig in its safe state and why: the process the supervisor
/// found dead or hung (the root cause), else the tick owner (`owner`) if
/// it went there by its own fail-safe, as its frames record.
fn safe_stop_of(
    supervisor: (Option<String>, Option<String>),
    frames: &[SensorFrame],
    owner: Option<&str>,
) -> (Option<String>, Option<String>) {
    if supervisor.0.is_some() {
        return supervisor;
    }
    frames
        .iter()
        .find(|f| {
            f.status & status::SAFE_STATE != 0 && safe_state_cause::is_fail_safe(f.safe_state_cause)
        })
        .map_or((None, None), |f| {
            (
                owner.map(str::to_owned),
                Some(format!(
                    "fail_safe:{}",
                    safe_state_cause::name(f.safe_state_cause)
                )),
            )
        })
}

#[derive(Debug, Clone, Serialize)]
pub struct SafetyTrip {
    pub reason: &'static str,
    pub tick: u64,
    pub value: f64,
}

/// What `no_recording` says for a set with `recording = false`.
const NO_RECORDING: &str = "the process set says `recording = false`: no logger ran, so there is no recording.mcap; the ticks and the stop are the tick owner's (`sources`), and what only a recording gives (slip, wheel lock, ABS cycles) is null";

/// Runs one test: a session of one run through the
/// [the lifecycle](crate::lifecycle): prepare, up, run, down, collect. A run
/// that fails writes a [`FailedSummary`] saying why, where it can. A signal
/// (`stop`) stops the run as `rig ctl stop` does.
pub fn run_test(request: &TestRequest, stop: &StopFlag) -> Result<TestSummary> {
    // Before anything is written into it: a dead run's parts are not lost.
    crate::run_record::refuse_unrecovered(&request.out_dir)?;
    let prepared = lifecycle::prepare(SetPlan {
        process: request.process.clone(),
        processes: request.processes.clone(),
        launcher: request.launcher.clone(),
        dir: request.out_dir.clone(),
        ctl_socket: request.ctl_socket.clone(),
        runs: Runs::One {
            allow_unstable: request.allow_unstable,
        },
    });
    let prepared = match prepared {
        Ok(prepared) => prepared,
        Err(PrepareFailed {
            error,
            mode,
            preflight,
        }) => {
            let partial = Partial {
                mode,
                report: None,
                preflight: preflight.map(|p| *p),
            };
            write_failed_summary(request, &error, partial);
            return Err(error);
        }
    };
    let collect = Collect::of(&prepared, request.out_dir.join("logs"));
    let fail = |error: anyhow::Error, report: Option<SupervisorReport>| {
        let partial = Partial {
            mode: Some(collect.mode),
            report,
            preflight: Some(prepared.request.preflight.report().clone()),
        };
        write_failed_summary(request, &error, partial);
        error
    };
    let mut supervisor = prepared
        .up(stop)
        .map_err(|RunFailed { error, report }| fail(error, Some(*report)))?;
    let plan = match supervisor.plan_run(
        request.process.scenario.clone(),
        Some(request.out_dir.clone()),
        Vec::new(),
        Some(prepared.request.preflight.report().clone()),
    ) {
        Ok(plan) => plan,
        Err(message) => {
            let down = supervisor.down();
            let report = SupervisorReport {
                processes: down.processes,
                ..SupervisorReport::default()
            };
            return Err(fail(anyhow::anyhow!(message), Some(report)));
        }
    };
    let mut ended = supervisor.run_one(plan, stop);
    let down = supervisor.down();
    // The whole set's start, as a `rig test` has always counted it.
    ended.report.start_wall_s = ended
        .report
        .start_wall_s
        .map(|s| s + ended.report.up_wall_s);
    // The persistent processes as they ended.
    ended.report.processes.extend(down.processes);
    if ended.error.is_none()
        && let Err(e) = down.result
    {
        ended.error = Some(e);
    }
    let stopped_by_signal = ended
        .report
        .stopped_by
        .is_some_and(|s| s.by != StopBy::OPERATOR);
    let second = SecondSignal::new(stop, stopped_by_signal);
    collect.run(request, ended, &|| second.cut())
}

/// A `rig test` stopped by a signal merges its recording as any stopped run
/// does; a second SIGINT or SIGTERM while it merges cuts the merge short
/// (the parts are kept and the summary says so). A first signal that comes
/// only while the merge runs (the run was over, or stopped by `rig ctl
/// stop`) is told what a second would do.
struct SecondSignal<'a> {
    stop: &'a StopFlag,
    signals: Cell<u32>,
}

impl<'a> SecondSignal<'a> {
    fn new(stop: &'a StopFlag, stopped_by_signal: bool) -> Self {
        if stopped_by_signal {
            tracing::warn!(
                "stopped by a signal: merging the recording; a second one cuts the merge short (the parts are kept)"
            );
        }
        SecondSignal {
            stop,
            signals: Cell::new(u32::from(stopped_by_signal)),
        }
    }

    /// Whether the merge is to stop now.
    fn cut(&self) -> bool {
        if let Some(signal) = self.stop.take() {
            self.signals.set(self.signals.get() + 1);
            if self.signals.get() == 1 {
                tracing::warn!(
                    "{signal}: the run is over and its recording is being merged; a second signal cuts the merge short (the parts are kept)"
                );
            } else {
                tracing::warn!("{signal}: the merge is cut short; the parts are kept");
            }
        }
        self.signals.get() >= 2
    }
}

/// What collecting a run needs beside the run: the set's mode and whether it
/// records, and where the persistent processes log (the tick owner's latency
/// line).
pub struct Collect {
    mode: &'static str,
    records: bool,
    logs: PathBuf,
}

impl Collect {
    pub fn of(prepared: &lifecycle::Prepared, logs: PathBuf) -> Self {
        Collect {
            mode: prepared.request.set.mode.as_str(),
            records: prepared.request.set.records(),
            logs,
        }
    }

    /// The last step of a run ([the lifecycle](crate::lifecycle)): the recording
    /// merged, `summary.json` and `plot.png` written into the run's
    /// directory; a failed run's [`FailedSummary`] with what is known.
    pub fn run(
        &self,
        request: &TestRequest,
        ended: RunEnded,
        cut: &dyn Fn() -> bool,
    ) -> Result<TestSummary> {
        let RunEnded {
            plan,
            report,
            error,
            reserve,
            ..
        } = ended;
        if let Some(error) = error {
            let partial = Partial {
                mode: Some(self.mode),
                report: Some(report),
                preflight: Some(plan.preflight.clone()),
            };
            write_failed_summary(request, &error, partial);
            crate::run_record::RunRecord::remove(&plan.dir);
            return Err(error);
        }
        let (config, mut scenario) = plan.process.load()?;
        // A swap between runs chose the controller that ran.
        scenario.controller = controller_kind(&plan.controller, scenario.controller);
        let ran = RunOfSet {
            config: &config,
            scenario: &scenario,
            mode: self.mode,
            records: self.records,
            preflight: plan.preflight.clone(),
            logs: self.logs.clone(),
            cut,
        };
        let summary = summarize(request, &ran, report, reserve, None)?;
        // Only now: a supervisor that dies before leaves a dead run.
        crate::run_record::RunRecord::remove(&plan.dir);
        Ok(summary)
    }
}

/// The controller a run ran, by the name the index gives it: the
/// scenario's, a controller the braking binary knows by that name, or
/// another binary's (`external`).
pub(crate) fn controller_kind(name: &str, scenario: ControllerKind) -> ControllerKind {
    if name == scenario.as_str() {
        return scenario;
    }
    serde_json::from_value(serde_json::Value::String(name.to_owned()))
        .unwrap_or(ControllerKind::External)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn after_a_run_stopped_by_a_signal_the_next_signal_cuts_the_merge_and_before_none_does() {
        let stop = StopFlag::never();
        let second = SecondSignal::new(&stop, true);
        assert!(!second.cut(), "no second signal yet");
        stop.raise(libc::SIGINT);
        assert!(second.cut(), "the second signal cuts");
        assert!(second.cut(), "and the merge stays cut");
    }

    #[test]
    fn a_run_not_stopped_by_a_signal_needs_two_signals_to_cut_its_merge() {
        let stop = StopFlag::never();
        let second = SecondSignal::new(&stop, false);
        stop.raise(libc::SIGINT);
        assert!(!second.cut(), "a first signal during the merge only warns");
        stop.raise(libc::SIGTERM);
        assert!(second.cut(), "the second cuts");
    }

    fn frame(tick: u64, cause: Option<u32>) -> SensorFrame {
        SensorFrame {
            tick,
            status: if cause.is_some() {
                status::SAFE_STATE
            } else {
                0
            },
            safe_state_cause: cause.unwrap_or(safe_state_cause::NONE),
            ..SensorFrame::default()
        }
    }

    #[test]
    fn the_tick_owners_own_fail_safe_names_it_when_no_process_was_found_dead_or_hung() {
        let frames = [
            frame(0, None),
            frame(1, Some(safe_state_cause::WATCHDOG_LOST)),
        ];
        assert_eq!(
            safe_stop_of((None, None), &frames, Some("plant")),
            (
                Some("plant".to_owned()),
                Some("fail_safe:watchdog_lost".to_owned())
            )
        );
        let entry = safe_state_entry(&frames).expect("entered");
        assert_eq!((entry.tick, entry.cause), (1, "watchdog_lost"));
        // The process found hung is the root cause: it is named.
        let hung = (Some("watchdog".to_owned()), Some("hung".to_owned()));
        assert_eq!(safe_stop_of(hung.clone(), &frames, Some("plant")), hung);
        // A trip or a SAFE_STOP is no fail-safe of the owner's own.
        let tripped = [frame(5, Some(safe_state_cause::WATCHDOG_TRIP))];
        assert_eq!(
            safe_stop_of((None, None), &tripped, Some("plant")),
            (None, None)
        );
        assert!(safe_state_entry(&[frame(0, None)]).is_none());
    }

    #[test]
    fn a_stopped_runs_safe_state_is_the_stops_and_names_no_safe_stop() {
        let stopped = Some(safe_state_cause::STOPPED);
        let frames = [frame(0, None), frame(1, stopped), frame(2, stopped)];
        assert_eq!(
            safe_stop_of((None, None), &frames, Some("plant")),
            (None, None)
        );
        let entry = safe_state_entry(&frames).expect("entered");
        assert_eq!((entry.tick, entry.cause), (1, "stopped"));
        assert!(entry.is_stop());
        let tripped = [
            frame(1, Some(safe_state_cause::WATCHDOG_TRIP)),
            frame(2, stopped),
        ];
        let entry = safe_state_entry(&tripped).expect("entered");
        assert!(!entry.is_stop(), "a trip before the stop: the trip's");
    }

    #[test]
    fn a_recordings_cost_is_its_size_and_the_loggers_cpu_per_simulated_time() {
        let logger = rig_recording::LoggerMetadata {
            cpu_ns: Some(30_000_000),
            ..rig_recording::LoggerMetadata::default()
        };
        // 1.5 MB over 3 simulated s: 30 MB a minute; 30 ms of CPU: 1 % of a core.
        let cost = RecordingCost::new(1_500_000, Some(&logger), 3.0).expect("cost");
        assert!((cost.mb_per_sim_minute - 30.0).abs() < 1e-12);
        assert!((cost.logger_cpu_s.expect("cpu") - 0.03).abs() < 1e-15);
        assert!((cost.logger_core_share.expect("share") - 0.01).abs() < 1e-15);
        assert!(
            RecordingCost::new(1, None, 0.0).is_none(),
            "no simulated time"
        );
        assert_eq!(
            RecordingCost::new(1, None, 1.0).expect("cost").logger_cpu_s,
            None
        );
    }
}
