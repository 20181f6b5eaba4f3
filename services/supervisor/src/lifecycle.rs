//! The run lifecycle, named once. Every front end goes through these steps,
//! in this order: `rig test`, `rig up` with `rig ctl run` and `rig ctl
//! down`, and a campaign's workers.
//!
//! 1. **prepare** ([`prepare`]): the input and the process set loaded, the
//!    stability preflight, the host check, the binaries built and checked,
//!    the directory and its iceoryx2 config. Nothing runs yet; a refusal
//!    here is bad input (exit 2, [`is_bad_input`]) and names what to change.
//! 2. **up** ([`Supervisor::up`]): the prefix claimed, `rig ctl` bound, the
//!    persistent processes (tick owner, emulator, watchdog, peers) started
//!    in session mode and ready; the set idles (brake released, the emulation holding the corner).
//! 3. **run** ([`Supervisor::run_one`]), once or as often as asked: the
//!    run's spec written, PREPARE, the per-run processes (controllers,
//!    logger, viewer) started, START, supervised until the tick owner is
//!    done with the run or it is stopped ([`crate::supervisor::StopBy`]),
//!    their exits; then **collect** ([`crate::rig_test::Collect::run`]): the
//!    recording merged, `summary.json` and `plot.png` written.
//! 4. **down** ([`Supervisor::down`]): STOP to the set, the exits, the
//!    prefix released.
//!
//! `rig test` is a session of one run: prepare, up, run, down, collect.
//! The processes' side of it is in the book, `docs/src/architecture.md`,
//! "Sessions".

use std::path::{Path, PathBuf};

use anyhow::Context;
use rig_config::scenario::ScenarioError;
use rig_config::{ConfigError, RigConfig, scenario::Scenario};
use rig_node::namespace::NamespaceError;
use rig_node::process::{Clock, ProcessArgs};

use crate::doctor::{self, DoctorRequest};
use crate::preflight::{self, PreflightRefused, PreflightReport};
use crate::supervisor::{SuperviseRequest, Supervisor};
use crate::{binaries, ctl, set};

/// How long `rig up` in rig mode measures the timer latency (`rig doctor`).
pub const DOCTOR_LATENCY_S: f64 = 10.0;

/// The tick owner a session of many runs refuses: its simulated CAN nodes
/// keep the drum at the speed they started with, so only a session of one
/// run (whose set starts with that run's scenario) starts at its speed.
const ONE_RUN_ONLY_BINARY: &str = "rig-io-mem";

/// A host unfit for the set, found before anything starts (exit 2): what
/// `rig doctor` refuses in rig mode, or real-time settings the host does not
/// grant. The text names what to change.
#[derive(Debug, thiserror::Error)]
#[error("this host is unfit for the set: {0}")]
pub struct HostRefused(pub String);

/// Whether an error is a refusal before the start: bad input (configuration,
/// scenario, process set, preflight, a taken prefix) or a host unfit for the
/// set. Every such refusal exits 2.
pub fn is_bad_input(error: &anyhow::Error) -> bool {
    error.downcast_ref::<ConfigError>().is_some()
        || error.downcast_ref::<ScenarioError>().is_some()
        || error.downcast_ref::<set::SetError>().is_some()
        // Another run holds --ipc-prefix, or it is no valid name.
        || error
            .downcast_ref::<NamespaceError>()
            .is_some_and(NamespaceError::is_bad_input)
        || error
            .downcast_ref::<ctl::CtlError>()
            .is_some_and(|e| matches!(e, ctl::CtlError::PathTooLong { .. }))
        || error.downcast_ref::<binaries::UnknownBinary>().is_some()
        || error.downcast_ref::<PreflightRefused>().is_some()
        || error.downcast_ref::<HostRefused>().is_some()
        || error.downcast_ref::<crate::room::NoRoom>().is_some()
        // A dead run's parts in --out, or nothing for `rig recover` to do.
        || error.downcast_ref::<crate::run_record::Unrecovered>().is_some()
        || error.downcast_ref::<crate::run_record::RunRecordError>().is_some()
        || error.downcast_ref::<crate::recover::NotRecoverable>().is_some()
}

pub use crate::supervisor::Runs;

/// A stop (a signal, `rig ctl stop` or `down`) that came before the run's
/// first tick: nothing moved and nothing was recorded. A stop, as one
/// during the run is (exit 5), not a failure of the stack.
#[derive(Debug, thiserror::Error)]
#[error("stopped by {by} before the run started: nothing ran")]
pub struct StoppedBeforeStart {
    pub by: &'static str,
}

/// The exit code of a run that ended in `error`: 2 a refusal before the
/// start (bad input, a host unfit for the set), 5 a stop before the run
/// started, 1 the stack failed.
pub fn exit_code_of(error: &anyhow::Error) -> u8 {
    if is_bad_input(error) {
        2
    } else if error.downcast_ref::<StoppedBeforeStart>().is_some() {
        5
    } else {
        1
    }
}

/// What to prepare: a set, the arguments it starts with, where it writes.
#[derive(Debug, Clone)]
pub struct SetPlan {
    /// The persistent processes' arguments: the configuration, the
    /// session's `--set`, the scenario the set starts (and idles) with.
    pub process: ProcessArgs,
    /// The process-set file.
    pub processes: PathBuf,
    /// The `rig` executable: the set's binaries are found beside it.
    pub launcher: PathBuf,
    /// The set's directory: its logs, its iceoryx2 config (a session's
    /// runs go below it; a `rig test`'s one run is in it).
    pub dir: PathBuf,
    pub ctl_socket: PathBuf,
    pub runs: Runs,
}

/// A prepared set: cleared, its binaries there, its directory made.
#[derive(Debug)]
pub struct Prepared {
    pub request: SuperviseRequest,
    pub set_path: PathBuf,
    pub runs: Runs,
    /// The input the set starts with (a `rig test`'s run's).
    pub config: RigConfig,
    pub scenario: Scenario,
}

impl Prepared {
    /// Step 2: the set up ([`Supervisor::up`]).
    pub fn up(
        &self,
        stop: &rig_node::process::StopFlag,
    ) -> Result<Supervisor<'_>, crate::supervisor::RunFailed> {
        Supervisor::up(&self.request, self.set_path.clone(), self.runs, stop)
    }
}

/// A preparation refused: why, and what was known by then (for the failed
/// run's summary).
#[derive(Debug)]
pub struct PrepareFailed {
    pub error: anyhow::Error,
    pub mode: Option<&'static str>,
    pub preflight: Option<Box<PreflightReport>>,
}

/// Step 1: everything before anything starts. A refusal names its cause.
pub fn prepare(plan: SetPlan) -> Result<Prepared, PrepareFailed> {
    let mut mode = None;
    let mut preflight = None;
    prepare_into(plan, &mut mode, &mut preflight).map_err(|error| PrepareFailed {
        error,
        mode,
        preflight: preflight.map(Box::new),
    })
}

fn prepare_into(
    plan: SetPlan,
    mode: &mut Option<&'static str>,
    preflight_report: &mut Option<PreflightReport>,
) -> anyhow::Result<Prepared> {
    let (config, scenario) = plan.process.load()?;
    let set = set::ProcessSet::load(&plan.processes)?;
    *mode = Some(set.mode.as_str());
    let allow_unstable = match plan.runs {
        Runs::One { allow_unstable } => allow_unstable,
        Runs::Many => {
            refuse_one_run_only(&set, &plan.processes)?;
            false
        }
    };
    // In lockstep simulated time stands still between a session's runs:
    // its loop runs only in the runs, each cleared when asked for. In
    // realtime it runs while the set idles, for as long as the idle
    // scenario says. A `rig test`'s set is cleared by its run's preflight.
    let mut cleared_for = scenario.clone();
    if plan.runs == Runs::Many && plan.process.clock == Clock::Lockstep {
        cleared_for.max_duration_s = 0.0;
    }
    // Before anything is built or started: an unstable loop never moves
    // the actuator (bad input, exit 2).
    let cleared = preflight::clear(
        &config,
        &cleared_for,
        &plan.process,
        &set,
        &plan.processes,
        allow_unstable,
    )
    .inspect_err(|refused| *preflight_report = Some((*refused.report).clone()))?;
    *preflight_report = Some(cleared.report().clone());
    // The host, before anything starts. A `rig test` offline skips it (no
    // actuator moves, and its speed is the campaigns'); one that drives the
    // rig is refused on an unfit host as `rig up` is, without the 10 s
    // latency baseline.
    match plan.runs {
        Runs::Many => check_host(&set, config.sample_period_s(), true)?,
        Runs::One { .. } if preflight::drives_the_rig(&set) => {
            check_host(&set, config.sample_period_s(), false)?
        }
        Runs::One { .. } => {}
    }
    // The disk, before anything starts: a `rig test`'s run must fit, a
    // session must have its reserve (each of its runs is checked as asked).
    match plan.runs {
        Runs::One { .. } => crate::room::check(&plan.dir, &config, &scenario, &set)?,
        Runs::Many => crate::room::check_reserve(&plan.dir, &set)?,
    }
    check_binaries(&set, &plan.processes, &plan.launcher)?;
    // A session's directory is named absolutely in what it prints and
    // indexes; a `rig test`'s as given, as its summary has always named it.
    let dir = match plan.runs {
        Runs::Many => std::path::absolute(&plan.dir)
            .with_context(|| format!("resolving {}", plan.dir.display()))?,
        Runs::One { .. } => plan.dir.clone(),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    // For iceoryx2's tools: `cd DIR && iox2 service list` sees the set.
    ctl::iox2::write_config(&dir, &plan.process.ipc())
        .with_context(|| format!("writing {}", dir.join(ctl::iox2::CONFIG_PATH).display()))?;
    Ok(Prepared {
        request: SuperviseRequest {
            process: plan.process,
            out_dir: dir,
            launcher: plan.launcher,
            set,
            ctl_socket: plan.ctl_socket,
            preflight: cleared,
        },
        set_path: plan.processes,
        runs: plan.runs,
        config,
        scenario,
    })
}

/// Whether a session of many runs can run on `set`: not on
/// `rig-io-mem` (a campaign runs each run of such a set as a
/// session of one).
pub fn takes_many_runs(set: &set::ProcessSet) -> bool {
    one_run_only(set).is_none()
}

fn one_run_only(set: &set::ProcessSet) -> Option<&set::ProcessSpec> {
    set.processes
        .iter()
        .find(|p| Path::new(&p.binary).file_name() == Some(ONE_RUN_ONLY_BINARY.as_ref()))
}

/// A session of many runs cannot run on [`ONE_RUN_ONLY_BINARY`].
fn refuse_one_run_only(set: &set::ProcessSet, path: &Path) -> Result<(), set::SetError> {
    match one_run_only(set) {
        Some(p) => Err(set::SetError::Process {
            path: path.to_owned(),
            process: p.name.clone(),
            message: format!(
                "a session of many runs cannot run on {ONE_RUN_ONLY_BINARY} yet: its simulated CAN nodes keep the drum at the speed they started with, so no later run would start at its scenario's speed; run this set with `rig test`, or a session on rig-plant"
            ),
        }),
        None => Ok(()),
    }
}

/// The host: in rig mode a host that fails (e.g. a worst timer wake-up past
/// the emulation period, an rtprio or memlock limit below the set's needs
/// without CAP_SYS_NICE / CAP_IPC_LOCK) is refused, each failed check with
/// its fix; offline the checks only warn, and the 10 s latency baseline
/// (`latency_baseline`) is skipped.
fn check_host(
    set: &set::ProcessSet,
    sample_period_s: f64,
    latency_baseline: bool,
) -> Result<(), HostRefused> {
    let rig_mode = preflight::drives_the_rig(set);
    let latency_s = (rig_mode && latency_baseline).then_some(DOCTOR_LATENCY_S);
    let doctor = doctor::check(&DoctorRequest::for_set(set, sample_period_s, latency_s));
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
            return Err(HostRefused(format!("rig doctor: {refusal}")));
        }
        tracing::warn!("rig doctor: this host would be refused in rig mode: {refusal}");
    }
    Ok(())
}

/// The set's binaries, built under cargo, then each looked for. A set naming
/// a binary that is not there is bad input, not a failure of the run. A
/// controller is started only by a swap, which reports its own failure: a
/// missing one is a warning.
fn check_binaries(set: &set::ProcessSet, path: &Path, launcher: &Path) -> anyhow::Result<()> {
    let mut needed: Vec<&str> = set.processes.iter().map(|p| p.binary.as_str()).collect();
    needed.extend(set.controllers.values().map(|c| c.binary.as_str()));
    needed.push(binaries::PLOT_TOOL);
    binaries::build_if_under_cargo(launcher, &needed)?;
    for p in &set.processes {
        if let Err(problem) = binaries::check(launcher, &p.binary) {
            return Err(binaries::UnknownBinary {
                set: path.to_owned(),
                process: p.name.clone(),
                binary: p.binary.clone(),
                problem,
            }
            .into());
        }
    }
    for (name, c) in &set.controllers {
        if let Err(problem) = binaries::check(launcher, &c.binary) {
            tracing::warn!(
                controller = %name,
                binary = %c.binary,
                problem,
                "a swap to this controller will fail"
            );
        }
    }
    Ok(())
}
