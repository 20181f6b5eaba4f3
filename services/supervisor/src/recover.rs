//! `rig recover OUT`: a dead run's directory (its supervisor killed, or the
//! machine lost power, before the summary was written) made into what a
//! finished run leaves: the logger's parts merged into `recording.mcap`
//! (torn parts up to their last complete chunk; a part is removed only once
//! the merged file is complete, synced and renamed into place),
//! `summary.json` built by the same code as `rig test`'s from the recording
//! and the run's record ([`crate::run_record`]), and `plot.png`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::preflight;
use crate::reserve::SummaryReserve;
use crate::rig_test::{RunOfSet, TestOutcome, TestRequest, TestSummary, summarize};
use crate::run_record::RunRecord;
use crate::set::ProcessSet;
use crate::supervisor::SupervisorReport;

/// The arguments of `rig recover`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecoverArgs {
    /// The dead run's output directory (its `--out`).
    pub out: PathBuf,
    /// Print the full summary (the JSON of summary.json) to stdout instead
    /// of the short one.
    #[arg(long)]
    pub json: bool,
}

/// Nothing `rig recover` may do in the directory (exit 2); it is left as
/// it is.
#[derive(Debug, thiserror::Error)]
pub enum NotRecoverable {
    #[error(
        "nothing to recover in {dir}: no {record} (the run there finished, or none started there)"
    )]
    NoRecord { dir: PathBuf, record: &'static str },
    #[error(
        "nothing to recover in {dir}: its run died before its logger wrote a part (no recording.partNN.mcap)"
    )]
    NoParts { dir: PathBuf },
    #[error(
        "the run in {dir} is still going (supervisor pid {pid} since {started}): stop it with `rig ctl stop`, or wait for it"
    )]
    Running {
        dir: PathBuf,
        pid: u32,
        started: String,
    },
}

/// What the summary says of its recovery.
#[derive(Debug, Clone, Serialize)]
pub struct Recovered {
    /// The dead supervisor, and when its run started.
    pub supervisor_pid: u32,
    pub started: String,
    /// What the summary cannot know.
    pub unknown: &'static str,
}

const UNKNOWN: &str = "the supervisor died with the run: its processes' exits, deaths, restarts, swaps and heartbeats are not known; every result comes from the recording";

impl Recovered {
    fn of(record: &RunRecord) -> Self {
        Recovered {
            supervisor_pid: record.supervisor_pid,
            started: record.started.clone(),
            unknown: UNKNOWN,
        }
    }

    /// A recovered run did not end as planned, whatever its recording
    /// holds: incomplete (a trip or safe stop it recorded stays a safety
    /// outcome).
    pub(crate) fn mark(self, test: &mut TestSummary) {
        let last_tick = test.summary.ticks.checked_sub(1);
        test.incomplete.push(format!(
            "the run died (its supervisor killed, or the machine lost power) and was recovered \
             by `rig recover`; the recording ends at tick {}",
            last_tick.map_or("none".to_owned(), |t| t.to_string())
        ));
        if test.test_outcome != TestOutcome::Safety {
            test.test_outcome = TestOutcome::Incomplete;
        }
        test.recovered = true;
        test.recovered_from = Some(self);
    }
}

/// Recovers the dead run in `out`: refuses (bad input, exit 2, nothing
/// touched) a directory without a record or parts, or whose run still
/// goes. `launcher` is the `rig` executable (`rig-plot` is beside it).
pub fn recover(out: &Path, launcher: PathBuf) -> Result<TestSummary> {
    let record = RunRecord::read(out)?.ok_or_else(|| NotRecoverable::NoRecord {
        dir: out.to_owned(),
        record: crate::run_record::RUN_RECORD,
    })?;
    if record.supervisor_alive() {
        return Err(NotRecoverable::Running {
            dir: out.to_owned(),
            pid: record.supervisor_pid,
            started: record.started.clone(),
        }
        .into());
    }
    let parts = rig_recording::find_parts(out)?;
    if parts.is_empty() {
        return Err(NotRecoverable::NoParts {
            dir: out.to_owned(),
        }
        .into());
    }
    let process = record.process();
    let (config, mut scenario) = process.load()?;
    scenario.controller = crate::rig_test::controller_kind(&record.controller, scenario.controller);
    let set = ProcessSet::load(&record.processes)?;
    // The preflight is a pure function of the input: its report again.
    let preflight_report = match preflight::clear(
        &config,
        &scenario,
        &process,
        &set,
        &record.processes,
        record.allow_unstable,
    ) {
        Ok(cleared) => cleared.report().clone(),
        Err(refused) => *refused.report,
    };
    tracing::info!(dir = %out.display(), parts = parts.len(), pid = record.supervisor_pid, "recovering a dead run");
    let request = TestRequest {
        process,
        out_dir: out.to_owned(),
        launcher,
        processes: record.processes.clone(),
        ctl_socket: PathBuf::new(),
        allow_unstable: record.allow_unstable,
    };
    let ran = RunOfSet {
        config: &config,
        scenario: &scenario,
        mode: set.mode.as_str(),
        records: true,
        preflight: preflight_report,
        logs: out.join("logs"),
        cut: &|| false,
    };
    // The supervisor's view died with it: no processes, no heartbeats.
    let report = SupervisorReport {
        logger_parts: parts,
        ..SupervisorReport::default()
    };
    let reserve = SummaryReserve::hold(out);
    let summary = summarize(
        &request,
        &ran,
        report,
        reserve,
        Some(Recovered::of(&record)),
    )
    .with_context(|| format!("recovering {}", out.display()))?;
    RunRecord::remove(out);
    Ok(summary)
}
