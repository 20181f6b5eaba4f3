//! How a `rig test` ended: its outcome and exit code, what makes a test
//! incomplete (the stop not made, a recording cut short by a full disk),
//! and the space held for the summary on a disk that fills.

use std::path::PathBuf;

use rig_analysis::summary::Summary;
use rig_recording::Recording;
use serde::Serialize;

use super::sources::Source;
use crate::supervisor::SupervisorReport;

/// What became of a test, and the exit code of `rig test` for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TestOutcome {
    /// Exit 0: the test made what it was meant to, recorded complete.
    Completed,
    /// Exit 3: a trip or a safe stop put the rig in its safe state.
    Safety,
    /// Exit 5: the run ended safely, but the stop it was meant to make was
    /// not made, or the recording is incomplete (`incomplete` says which).
    Incomplete,
}

impl TestOutcome {
    /// As the summary's `test_outcome` spells it.
    pub fn as_str(self) -> &'static str {
        match self {
            TestOutcome::Completed => "completed",
            TestOutcome::Safety => "safety",
            TestOutcome::Incomplete => "incomplete",
        }
    }

    pub fn exit_code(self) -> u8 {
        match self {
            TestOutcome::Completed => 0,
            TestOutcome::Safety => 3,
            TestOutcome::Incomplete => 5,
        }
    }
}

/// A full disk under the logger, from the deaths the supervisor recorded;
/// `ends_at` is the recording's last sensor tick.
pub(super) fn disk_full_problem(report: &SupervisorReport, ends_at: Option<u64>) -> Option<String> {
    let death = report
        .deaths
        .iter()
        .find(|d| d.action == crate::supervisor::DISK_FULL_ACTION)?;
    let file = report
        .logger_parts
        .last()
        .map_or("its recording".to_owned(), |p| p.display().to_string());
    let end = ends_at.map_or("no tick".to_owned(), |t| format!("tick {t}"));
    Some(format!(
        "disk full (ENOSPC/EDQUOT): {} could not write {file} at tick {} ({}); not restarted, \
         the recording ends at {end}, its last complete flush",
        death.process, death.tick, death.status
    ))
}

/// The recording when the parts could not be merged (a full disk), and
/// where it is: a single part is renamed into place (no space needed), else
/// the first part is read where it is. No part is removed.
pub(super) fn unmerged_recording(
    parts: &[PathBuf],
    out: &std::path::Path,
) -> (Recording, Option<PathBuf>) {
    let Some(first) = parts.first() else {
        return (Recording::default(), None);
    };
    let path = if parts.len() == 1 && std::fs::rename(first, out).is_ok() {
        out
    } else {
        first.as_path()
    };
    let recording = Recording::read(path).unwrap_or_else(|e| {
        tracing::error!(path = %path.display(), error = %e, "the recording cannot be read");
        Recording::default()
    });
    (recording, Some(path.to_owned()))
}

/// How far the run and its recording came.
pub(super) struct RunEnd {
    pub(super) last_speed_kmh: Option<f64>,
    pub(super) recorded_last_tick: Option<u64>,
    /// The tick owner's last tick, from its heartbeat.
    pub(super) run_last_tick: Option<u64>,
    /// False when the set said `recording = false`: whether the stop was
    /// made is then not known, and the summary's `no_recording` says so.
    pub(super) recorded: bool,
    /// The watchdog's trip, if it tripped: it ends the run after its hold.
    pub(super) trip_tick: Option<u64>,
    /// Where the stop's result comes from (`sources.stopping_distance_m`).
    pub(super) stop_source: Source,
}

impl RunEnd {
    /// The recording ends before the run did, by the tick owner's beats (a
    /// logger lost before the end).
    pub(super) fn cut_short(&self) -> bool {
        match (self.recorded_last_tick, self.run_last_tick) {
            (Some(recorded), Some(run)) => recorded + 1 < run,
            (None, Some(_)) => true,
            _ => false,
        }
    }
}

/// The outcome and, if incomplete, why.
pub(super) fn outcome(
    summary: &Summary,
    scenario: &rig_config::scenario::Scenario,
    safety: bool,
    recording_problem: Option<&String>,
    end: &RunEnd,
) -> (TestOutcome, Vec<String>) {
    let mut incomplete = Vec::new();
    let brakes = scenario.brake.is_some();
    // Not made, as the recording or the tick owner knows it.
    let stop_missing =
        brakes && summary.stopping_distance_m.is_none() && end.stop_source != Source::NotKnown;
    // The recording ends before the run did (a logger lost near the end):
    // the stop may have been made, but it is not in the data (the tick
    // owner's view may have it).
    let stop_not_recorded = brakes && end.stop_source != Source::Recording;
    if let Some(problem) = recording_problem {
        incomplete.push(format!("the recording is incomplete: {problem}"));
    } else if end.recorded && end.cut_short() && stop_not_recorded {
        let stop = match (end.stop_source, summary.stopping_distance_m) {
            (Source::TickOwner, Some(_)) => {
                "the stop is not in it (its distance and time are the tick owner's)"
            }
            (Source::TickOwner, None) => "the tick owner says the stop was not made",
            _ => "the stop is not in it",
        };
        incomplete.push(format!(
            "the recording ends at tick {} of the run's {}: {stop} \
             (see deaths and recording_gaps)",
            end.recorded_last_tick
                .map_or("none".to_owned(), |t| t.to_string()),
            end.run_last_tick.unwrap_or(0),
        ));
    } else if stop_missing {
        // A trip ends the run early, after its hold in the safe state.
        let limit = match end.trip_tick {
            Some(tick) if summary.simulated_s < scenario.max_duration_s => format!(
                "hold_after_trip_s = {} s after the safety trip at tick {tick}",
                scenario.hold_after_trip_s
            ),
            _ => format!("max_duration_s = {} s", scenario.max_duration_s),
        };
        incomplete.push(format!(
            "the stop it was meant to make was not made: the run ended at {:.3} s \
             ({limit}) with the drum at {}",
            summary.simulated_s,
            end.last_speed_kmh
                .map_or("an unknown speed".to_owned(), |v| format!("{v:.1} km/h")),
        ));
    }
    let outcome = if safety {
        TestOutcome::Safety
    } else if incomplete.is_empty() {
        TestOutcome::Completed
    } else {
        TestOutcome::Incomplete
    };
    (outcome, incomplete)
}
