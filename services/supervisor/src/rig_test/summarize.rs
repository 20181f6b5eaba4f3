//! A finished run collected: the logger's parts merged into
//! `recording.mcap`, the summary built from it and the supervisor's report,
//! `summary.json` and `plot.png` written. `rig test` and each run of a
//! session (`crate::session`) end here.

use std::path::PathBuf;

use anyhow::{Context, Result};
use rig_msgs::{role, trip};
use rig_recording::MergeReport;
use rig_tick::{LATENCY_LINE_MARKER, LatencySummary};

use super::digest::Digest;
use super::outcome::{RunEnd, disk_full_problem, outcome, unmerged_recording};
use super::sources::{Coverage, take_from_owner};
use super::{
    NO_RECORDING, RecordingCost, SafetyTrip, TestRequest, TestSummary, safe_state_entry,
    safe_stop_of,
};
use crate::binaries;
use crate::preflight::PreflightReport;
use crate::reserve::SummaryReserve;
use crate::supervisor::SupervisorReport;

/// What a finished run of a set is summarised from, besides the
/// supervisor's report.
pub(crate) struct RunOfSet<'a> {
    pub config: &'a rig_config::RigConfig,
    pub scenario: &'a rig_config::scenario::Scenario,
    pub mode: &'static str,
    /// Whether the set records (a logger ran).
    pub records: bool,
    pub preflight: PreflightReport,
    /// Where the tick owner's log is (its latency line).
    pub logs: PathBuf,
    /// Asked while the parts are merged: true cuts the merge short
    /// (`rig test`'s second signal, [`super::SecondSignal`]).
    pub cut: &'a dyn Fn() -> bool,
}

/// After a run (of `rig test`, or one `rig ctl run` of a session): the
/// logger's parts merged into `recording.mcap`, the summary built from it
/// and the supervisor's report, `summary.json` and `plot.png` written into
/// `request.out_dir`.
pub(crate) fn summarize(
    request: &TestRequest,
    ran: &RunOfSet<'_>,
    report: SupervisorReport,
    mut reserve: SummaryReserve,
    recovered: Option<crate::recover::Recovered>,
) -> Result<TestSummary> {
    let recording_path = request.out_dir.join("recording.mcap");
    let read = read_recording(ran, &report, &recording_path)?;
    let mut test = summary_of(request, ran, report, &read, &recording_path);
    if let Some(recovered) = recovered {
        recovered.mark(&mut test);
    }
    reserve.release();
    let plotted = read.merge.is_some() && !read.cut;
    write_outputs(request, &mut test, plotted, &recording_path)?;
    Ok(test)
}

/// The run's recording as the summary reads it.
struct RunRead {
    /// What the summary takes from the recording, read as a stream.
    digest: Digest,
    /// None: no logger ran (`recording = false`).
    merge: Option<MergeReport>,
    recording_problem: Option<String>,
    no_recording: Option<String>,
    /// The merge was cut short: the parts are kept, nothing was read.
    cut: bool,
}

/// The logger's parts merged and read (nothing to read without a logger).
fn read_recording(
    ran: &RunOfSet<'_>,
    report: &SupervisorReport,
    recording_path: &std::path::Path,
) -> Result<RunRead> {
    let mut merge_problem = None;
    let no_recording = (!ran.records).then(|| NO_RECORDING.to_owned());
    let mut cut = false;
    let (config, scenario) = (ran.config, ran.scenario);
    let (digest, merge) = if no_recording.is_some() {
        // No logger ran: nothing to merge, read or plot.
        (Digest::empty(config, scenario), None)
    } else {
        let parts = &report.logger_parts;
        for part in parts {
            // A killed logger's room for closing its part.
            let _ = std::fs::remove_file(rig_recording::reserve_path(part));
        }
        match rig_recording::merge_segments_until(parts, recording_path, ran.cut) {
            Err(rig_recording::RecordingError::MergeCut) => {
                cut = true;
                merge_problem = Some(cut_problem(parts, None));
                (
                    Digest::empty(config, scenario),
                    Some(unmerged_report(parts)),
                )
            }
            merged => {
                let (digest, merge) =
                    merged_recording(merged, parts, recording_path, ran, &mut merge_problem)?;
                (digest, Some(merge))
            }
        }
    };
    let ends_at = digest.last_sensor_tick;
    let problems: Vec<String> = [disk_full_problem(report, ends_at), merge_problem]
        .into_iter()
        .flatten()
        .collect();
    Ok(RunRead {
        digest,
        merge,
        recording_problem: (!problems.is_empty()).then(|| problems.join("; ")),
        no_recording,
        cut,
    })
}

/// The summary of a run from its recording and the supervisor's report.
fn summary_of(
    request: &TestRequest,
    ran: &RunOfSet<'_>,
    report: SupervisorReport,
    read: &RunRead,
    recording_path: &std::path::Path,
) -> TestSummary {
    let (config, scenario) = (ran.config, ran.scenario);
    let digest = &read.digest;
    let mut summary = digest.summary.clone();
    let mut safe_state = safe_state_entry(&digest.sensor);
    let safety_trip = safety_trip(digest, &report);
    let run_wall_s = report.run_wall_s.unwrap_or(0.0);
    let owner = Owner::of(&report, ran);
    let (safe_stop, safe_stop_cause) = safe_stop_of(
        (report.safe_stop.clone(), report.safe_stop_cause.clone()),
        &digest.sensor,
        owner.name.as_deref(),
    );
    let log_drops = report
        .last_beats
        .values()
        .map(|b| (role::name(b.role).to_owned(), b.log_drops))
        .collect();
    let safety = safe_stop.is_some() || safety_trip.is_some();
    let mut end = RunEnd {
        last_speed_kmh: digest.last_record.map(|(_, speed)| speed * 3.6),
        recorded_last_tick: digest.last_record.map(|(tick, _)| tick),
        run_last_tick: report.last_beats.get(&owner.role).map(|b| b.tick),
        recorded: read.no_recording.is_none(),
        trip_tick: safety_trip.as_ref().map(|t| t.tick),
        stop_source: Default::default(),
    };
    // A short recording (or none): the results the tick owner knows are
    // its own view's, and each says where it comes from.
    let recorded_ticks = end.recorded.then_some(digest.ticks);
    let coverage = Coverage {
        recorded_ticks,
        cut_short: end.cut_short(),
    };
    let owner_result = report.owner_result.as_ref();
    let sources = take_from_owner(
        &mut summary,
        &mut safe_state,
        owner_result,
        &coverage,
        config,
    );
    end.stop_source = sources.stopping_distance_m;
    let (test_outcome, incomplete) = outcome(
        &summary,
        scenario,
        safety,
        read.recording_problem.as_ref(),
        &end,
    );
    // The recording's cost and pace are per simulated second it holds.
    let sim_s = digest.ticks as f64 * config.sample_period_s();
    // The run's pace is of the ticks it ran (the owner's, if it is short).
    let run_sim_s = summary.simulated_s;
    let merge = read.merge.as_ref();
    TestSummary {
        safe_stop,
        safe_stop_cause,
        safe_state,
        sources,
        recorded_ticks,
        tick_owner: owner_result.map(Into::into),
        command_latency: owner.command_latency,
        summary,
        clock: request.process.clock.as_str(),
        mode: ran.mode,
        lost_samples: digest
            .logger
            .as_ref()
            .map(|m| {
                m.topics
                    .iter()
                    .map(|(topic, counts)| (topic.clone(), counts.lost))
                    .collect()
            })
            .unwrap_or_default(),
        deadline_misses: report
            .last_beats
            .get(&owner.role)
            .map_or(0, |b| b.deadline_misses),
        safety_trip,
        processes: report.processes,
        deaths: report.deaths,
        swaps: report.swaps,
        controller_swaps: digest.controller_swaps(),
        shadow_comparison: digest.shadow_comparison(),
        recording_gaps: digest.gaps.clone(),
        recording_parts: merge.map_or(0, |m| m.parts),
        // A file closed after a full disk is whole, but not the run's record.
        recording_complete: merge.is_some_and(|m| !digest.torn_tail && m.torn_parts.is_empty())
            && read.recording_problem.is_none(),
        recording_cost: merge.and_then(|_| {
            let bytes = std::fs::metadata(recording_path).ok()?.len();
            RecordingCost::new(bytes, digest.logger.as_ref(), sim_s)
        }),
        no_recording: read.no_recording.clone(),
        run_wall_s,
        start_wall_s: report.start_wall_s,
        real_time_factor: if run_wall_s > 0.0 {
            run_sim_s / run_wall_s
        } else {
            0.0
        },
        recording_problem: read.recording_problem.clone(),
        log_drops,
        test_outcome,
        incomplete,
        stopped_by: report.stopped_by,
        cleaned_at_start: report.cleaned_at_start,
        preflight: ran.preflight.clone(),
        recovered: false,
        recovered_from: None,
        error: None,
    }
}

/// The recording's first trip; else the watchdog's latched one, which the
/// recording may not hold (it ended first, or there is none).
fn safety_trip(digest: &Digest, report: &SupervisorReport) -> Option<SafetyTrip> {
    digest
        .safety
        .iter()
        .find(|s| s.tripped != 0)
        .or(report.last_safety.as_ref().filter(|s| s.tripped != 0))
        .map(|s| SafetyTrip {
            reason: trip::name(s.trip_reason),
            tick: s.trip_tick,
            value: s.trip_value,
        })
}

/// The tick owner as the summary names it: its role, its process's name,
/// and the command latency from its log's line.
struct Owner {
    role: u8,
    name: Option<String>,
    command_latency: Option<LatencySummary>,
}

impl Owner {
    fn of(report: &SupervisorReport, ran: &RunOfSet<'_>) -> Self {
        let role = [role::PLANT, role::IO]
            .into_iter()
            .find(|r| report.last_beats.contains_key(r))
            .unwrap_or(role::PLANT);
        let name = report
            .processes
            .iter()
            .find(|(_, p)| p.role.owns_tick())
            .map(|(name, _)| name.clone());
        let command_latency = name
            .as_ref()
            .and_then(|name| owner_latency(&ran.logs.join(format!("{name}.log"))));
        Owner {
            role,
            name,
            command_latency,
        }
    }
}

/// `summary.json`, then `plot.png` (with a recording). On a full disk the
/// summary that could not be written still reaches stdout, and the plot is
/// given up.
fn write_outputs(
    request: &TestRequest,
    test: &mut TestSummary,
    recorded: bool,
    recording_path: &std::path::Path,
) -> Result<()> {
    let summary_path = request.out_dir.join("summary.json");
    let text = serde_json::to_string_pretty(&*test)?;
    if let Err(e) = crate::atomic::write_atomically(&summary_path, text.as_bytes()) {
        if test.recording_problem.is_none() {
            return Err(e).with_context(|| format!("writing {}", summary_path.display()));
        }
        tracing::error!(path = %summary_path.display(), error = %e, "summary not written");
        test.incomplete
            .push(format!("{} not written: {e}", summary_path.display()));
    }
    if !recorded {
        // No recording, no plot.
    } else if let Err(e) = draw_plot(request, recording_path, &request.out_dir.join("plot.png")) {
        if test.recording_problem.is_none() {
            return Err(e);
        }
        // What the plotter left on the full disk is no plot.
        let _ = std::fs::remove_file(request.out_dir.join("plot.png"));
        tracing::warn!(error = %format!("{e:#}"), "no plot of an incomplete recording");
    }
    Ok(())
}

/// What the summary says of a merge cut short: the parts kept, by name.
fn cut_problem(parts: &[PathBuf], before: Option<String>) -> String {
    let names: Vec<String> = parts.iter().map(|p| p.display().to_string()).collect();
    let problem = format!(
        "the merge was cut short by a second signal: no recording.mcap, no plot and no \
         result taken from the recording; the parts are kept: {}",
        names.join(", ")
    );
    match before {
        Some(first) => format!("{first}; {problem}"),
        None => problem,
    }
}

/// The report of parts left as they are.
fn unmerged_report(parts: &[PathBuf]) -> MergeReport {
    MergeReport {
        parts: parts.len(),
        torn_parts: Vec::new(),
        gaps: Vec::new(),
        messages: 0,
    }
}

/// The logger's parts merged into `recording_path` (`merged`: the merge's
/// result). On a full disk the parts are kept, read as they are, and
/// `recording_problem` says so.
fn merged_recording(
    merged: Result<MergeReport, rig_recording::RecordingError>,
    parts: &[PathBuf],
    recording_path: &std::path::Path,
    ran: &RunOfSet<'_>,
    recording_problem: &mut Option<String>,
) -> Result<(Digest, MergeReport)> {
    match merged {
        Ok(merge) => {
            for part in parts {
                // The merged file has everything the parts had.
                let _ = std::fs::remove_file(part);
            }
            let digest = Digest::read(recording_path, ran.config, ran.scenario)?;
            Ok((digest, merge))
        }
        Err(e) if rig_node::process::is_disk_full(&e) => {
            tracing::error!(error = %e, "disk full: the parts are not merged");
            let (recording, kept) = unmerged_recording(parts, recording_path);
            let kept = match kept {
                Some(path) if path == recording_path && parts.len() == 1 => {
                    format!("the part is kept as {}, unmerged", recording_path.display())
                }
                _ => "the parts are kept".to_owned(),
            };
            let problem = format!(
                "disk full merging the parts into {}: {}; {kept}",
                recording_path.display(),
                rig_node::process::error_chain(&e)
            );
            *recording_problem = Some(match recording_problem.take() {
                Some(first) => format!("{first}; {problem}"),
                None => problem,
            });
            Ok((
                Digest::of_recording(recording, ran.config, ran.scenario),
                unmerged_report(parts),
            ))
        }
        Err(e) => Err(e.into()),
    }
}

/// `plot.png` by `rig-plot test`, beside `rig` ([`binaries::PLOT_TOOL`]).
fn draw_plot(
    request: &TestRequest,
    recording: &std::path::Path,
    out: &std::path::Path,
) -> Result<()> {
    let tool = binaries::check(&request.launcher, binaries::PLOT_TOOL).map_err(|problem| {
        anyhow::anyhow!(
            "plot.png not drawn: {} (it draws the plot), {problem}",
            binaries::PLOT_TOOL
        )
    })?;
    let mut command = std::process::Command::new(&tool);
    command
        .arg("test")
        .arg(recording)
        .arg("--config")
        .arg(&request.process.config)
        .arg("--scenario")
        .arg(&request.process.scenario)
        .arg("--out")
        .arg(out);
    for o in &request.process.overrides {
        command.args(["--set", o.raw()]);
    }
    let status = command
        .status()
        .with_context(|| format!("running {}", tool.display()))?;
    anyhow::ensure!(status.success(), "{} failed ({status})", tool.display());
    Ok(())
}

/// How much of the end of the tick owner's log is searched for its
/// latency line (its last line, bar a few).
const LATENCY_LINE_SEARCH_BYTES: u64 = 64 * 1024;

/// The tick owner's latency line from its log (the last one: a restarted
/// set appends). Only the end of a regular file is read: the log may be
/// large, or something else entirely (a symlink to `/dev/full` reads as
/// endless zeros, a pipe blocks).
fn owner_latency(log: &std::path::Path) -> Option<LatencySummary> {
    use std::io::{Read, Seek, SeekFrom};
    // Before opening: opening a pipe's reader would wait for a writer.
    let len = std::fs::metadata(log).ok().filter(|m| m.is_file())?.len();
    let mut file = std::fs::File::open(log).ok()?;
    file.seek(SeekFrom::Start(
        len.saturating_sub(LATENCY_LINE_SEARCH_BYTES),
    ))
    .ok()?;
    let mut bytes = Vec::new();
    file.take(LATENCY_LINE_SEARCH_BYTES)
        .read_to_end(&mut bytes)
        .ok()?;
    let text = String::from_utf8_lossy(&bytes);
    text.lines()
        .rev()
        .find_map(|line| line.strip_prefix(LATENCY_LINE_MARKER))
        .and_then(|json| serde_json::from_str(json.trim()).ok())
}
