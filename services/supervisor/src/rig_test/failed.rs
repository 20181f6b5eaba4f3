//! What a `rig test` that failed writes: `summary.json` saying why, with
//! what is known of the run up to then, and the logger's parts merged.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use super::TestRequest;
use crate::lifecycle::{StoppedBeforeStart, exit_code_of};
use crate::preflight::PreflightReport;
use crate::supervisor::{DeathRecord, ProcessReport, SupervisorReport, SwapRecord};

/// The summary a `rig test` that failed writes: why, and what is known of
/// the run up to then.
#[derive(Debug, Clone, Serialize)]
pub struct FailedSummary {
    /// Why `rig test` failed (its error chain).
    pub error: String,
    /// The exit code `rig test` gives it ([`exit_code_of`]): 2 bad input,
    /// 5 stopped before the run started, 1 otherwise.
    pub exit_code: u8,
    /// Who stopped the run before its first tick (`tick` is null: none ran).
    pub stopped_by: Option<StopBeforeStart>,
    pub scenario: String,
    pub clock: &'static str,
    pub mode: Option<&'static str>,
    pub safe_stop: Option<String>,
    pub safe_stop_cause: Option<String>,
    pub processes: BTreeMap<String, ProcessReport>,
    pub deaths: Vec<DeathRecord>,
    pub swaps: Vec<SwapRecord>,
    /// The logger's parts merged into `recording.mcap`, if it wrote any.
    pub recording_parts: usize,
    /// Why they could not be merged (the parts are then kept).
    pub recording_problem: Option<String>,
    pub cleaned_at_start: Option<String>,
    pub run_wall_s: Option<f64>,
    /// The stability preflight, when it ran: a refused run's says why.
    pub preflight: Option<PreflightReport>,
}

/// `stopped_by` of a run stopped before its first tick.
#[derive(Debug, Clone, Serialize)]
pub struct StopBeforeStart {
    pub by: &'static str,
    pub tick: Option<u64>,
}

/// What a `rig test` that fails knows when it fails.
#[derive(Debug, Default)]
pub(super) struct Partial {
    pub(super) mode: Option<&'static str>,
    pub(super) report: Option<SupervisorReport>,
    pub(super) preflight: Option<PreflightReport>,
}

/// `summary.json` of a failed run, with the recording merged from what the
/// logger wrote: best effort, the error is what `rig test` reports.
pub(super) fn write_failed_summary(request: &TestRequest, error: &anyhow::Error, partial: Partial) {
    let dir = &request.out_dir;
    if let Err(e) = std::fs::create_dir_all(dir) {
        tracing::warn!(dir = %dir.display(), error = %e, "no summary: the output directory");
        return;
    }
    let report = partial.report;
    let parts: Vec<PathBuf> = report
        .as_ref()
        .map(|r| {
            r.logger_parts
                .iter()
                .filter(|p| p.exists())
                .cloned()
                .collect()
        })
        .unwrap_or_default();
    let mut recording_problem = None;
    if !parts.is_empty() {
        match rig_recording::merge_segments(&parts, &dir.join("recording.mcap")) {
            Ok(_) => {
                for part in &parts {
                    let _ = std::fs::remove_file(part);
                }
            }
            Err(e) => {
                // No part is removed; on a full disk a single one is
                // renamed into place, which needs no room.
                let kept = if rig_node::process::is_disk_full(&e) {
                    let out = dir.join("recording.mcap");
                    match super::outcome::unmerged_recording(&parts, &out).1 {
                        Some(path) if path == out => {
                            format!("the part is kept as {}, unmerged", out.display())
                        }
                        _ => "the parts are kept".to_owned(),
                    }
                } else {
                    "the parts are kept".to_owned()
                };
                recording_problem = Some(format!(
                    "merging the logger's parts: {}; {kept}",
                    rig_node::process::error_chain(&e)
                ))
            }
        }
    }
    let summary = FailedSummary {
        error: format!("{error:#}"),
        exit_code: exit_code_of(error),
        stopped_by: error
            .downcast_ref::<StoppedBeforeStart>()
            .map(|s| StopBeforeStart {
                by: s.by,
                tick: None,
            }),
        scenario: request.process.scenario.display().to_string(),
        clock: request.process.clock.as_str(),
        mode: partial.mode,
        safe_stop: report.as_ref().and_then(|r| r.safe_stop.clone()),
        safe_stop_cause: report.as_ref().and_then(|r| r.safe_stop_cause.clone()),
        recording_parts: if recording_problem.is_none() {
            parts.len()
        } else {
            0
        },
        recording_problem,
        cleaned_at_start: report.as_ref().and_then(|r| r.cleaned_at_start.clone()),
        run_wall_s: report.as_ref().and_then(|r| r.run_wall_s),
        processes: report
            .as_ref()
            .map(|r| r.processes.clone())
            .unwrap_or_default(),
        deaths: report
            .as_ref()
            .map(|r| r.deaths.clone())
            .unwrap_or_default(),
        swaps: report.map(|r| r.swaps).unwrap_or_default(),
        preflight: partial.preflight,
    };
    let written = serde_json::to_string_pretty(&summary)
        .map_err(std::io::Error::other)
        .and_then(|text| {
            crate::atomic::write_atomically(&dir.join("summary.json"), text.as_bytes())
        });
    if let Err(e) = written {
        tracing::warn!(dir = %dir.display(), error = %e, "no summary");
    }
}
