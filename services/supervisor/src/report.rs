//! The short summary a person reads after a test: about ten aligned
//! `key: value` lines on what the test was, how it ended, the stop it made
//! and where the files are. `rig test` prints it to stdout (`--json` prints
//! the whole `summary.json` instead), and so does `rig ctl run` for a run in
//! a session.
//!
//! The text is plain; [`Style::Colour`] only colours the result, for a
//! terminal (the caller decides, [`rig_node::log::colour_for`]).

use std::fmt::Write as _;
use std::path::Path;

use rig_analysis::preflight::Verdict;
use rig_msgs::slot;

use crate::rig_test::{FailedSummary, Source, TestOutcome, TestSummary};

/// Whether the summary may carry ANSI colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    Plain,
    /// The result in green (completed), red (safety, failed) or yellow
    /// (incomplete).
    Colour,
}

/// The short summary of a run, plain text, one `key: value` per line with
/// the values aligned; `out_dir` is where the run wrote its files (each is
/// named only if it is there).
pub fn short_summary(summary: &TestSummary, out_dir: &Path) -> String {
    short_summary_styled(summary, out_dir, Style::Plain)
}

/// [`short_summary`], coloured when `style` says so.
pub fn short_summary_styled(summary: &TestSummary, out_dir: &Path, style: Style) -> String {
    short_summary_of(summary, out_dir, style, &|p| p.is_file())
}

/// The short summary, naming the files `exists` says are there.
fn short_summary_of(
    summary: &TestSummary,
    out_dir: &Path,
    style: Style,
    exists: &dyn Fn(&Path) -> bool,
) -> String {
    let s = &summary.summary;
    let mut lines = Lines::default();
    lines.push(
        "test",
        format!(
            "{} on {}, controller {} ({}, {})",
            s.scenario,
            s.surface,
            controller(summary),
            summary.clock,
            summary.mode
        ),
    );
    let (result, colour) = result(summary);
    lines.push_coloured("result", result, style, colour);
    if let Some(line) = preflight_line(summary) {
        lines.push("preflight", line);
    }
    if let Some(recorded) = summary.recorded_ticks.filter(|r| *r != s.ticks) {
        lines.push("ticks", format!("{} run, {recorded} recorded", s.ticks));
    }
    let owner_stop = summary.sources.stopping_distance_m == Source::TickOwner;
    if summary.no_recording.is_some() && !owner_stop {
        lines.push(
            "stop",
            "not known: the set has no logger (recording = false)".to_owned(),
        );
    } else if s.ideal_stopping_distance_m.is_none() && s.stopping_distance_m.is_none() {
        lines.push(
            "stop",
            format!("none in this scenario ({:.3} s simulated)", s.simulated_s),
        );
    } else {
        stop_lines(summary, &mut lines);
    }
    lines.push("lost samples", lost_samples(summary));
    for (key, file) in [
        ("recording", "recording.mcap"),
        ("summary", "summary.json"),
        ("plot", "plot.png"),
    ] {
        lines.push_file(key, &out_dir.join(file), exists);
    }
    lines.render()
}

/// The short summary of a run that failed: what it was, the error, and
/// where its `summary.json` (and any recording merged from the logger's
/// parts) is.
pub fn failed_summary(failed: &FailedSummary, out_dir: &Path) -> String {
    failed_summary_styled(failed, out_dir, Style::Plain)
}

/// [`failed_summary`], coloured when `style` says so.
pub fn failed_summary_styled(failed: &FailedSummary, out_dir: &Path, style: Style) -> String {
    failed_summary_of(failed, out_dir, style, &|p| p.is_file())
}

/// The failed run's summary, naming the files `exists` says are there.
fn failed_summary_of(
    failed: &FailedSummary,
    out_dir: &Path,
    style: Style,
    exists: &dyn Fn(&Path) -> bool,
) -> String {
    let mut lines = Lines::default();
    let mode = failed.mode.map_or(String::new(), |m| format!(", {m}"));
    lines.push(
        "test",
        format!("{} ({}{mode})", failed.scenario, failed.clock),
    );
    let what = match failed.exit_code {
        2 => "refused, bad input",
        5 => "incomplete",
        _ => "failed",
    };
    lines.push_coloured(
        "result",
        format!("{what} (exit {}): {}", failed.exit_code, failed.error),
        style,
        Colour::Red,
    );
    if let Some(who) = &failed.safe_stop {
        lines.push(
            "safe stop",
            safe_stop(who, failed.safe_stop_cause.as_deref()),
        );
    }
    if failed.recording_parts > 0 {
        lines.push_file("recording", &out_dir.join("recording.mcap"), exists);
    }
    lines.push_file("summary", &out_dir.join("summary.json"), exists);
    lines.render()
}

/// The controller that ran, and the one a swap left in control.
/// Only a change to another slot is a swap: a realtime run's brake
/// released for a late command (no slot) and back to the same slot is none.
fn controller(summary: &TestSummary) -> String {
    let first = summary.summary.controller;
    let mut applied = summary
        .controller_swaps
        .first()
        .map(|s| s.from_slot)
        .filter(|s| *s != slot::NONE)
        .unwrap_or(0);
    let mut swaps = Vec::new();
    for change in &summary.controller_swaps {
        if change.to_slot != slot::NONE && change.to_slot != applied {
            applied = change.to_slot;
            swaps.push(change);
        }
    }
    match swaps.as_slice() {
        [] => first.to_owned(),
        [only] => format!(
            "{first}, then {} from tick {}",
            only.to_controller, only.tick
        ),
        [.., last] => format!(
            "{first}, {} swaps, the last to {} at tick {}",
            swaps.len(),
            last.to_controller,
            last.tick
        ),
    }
}

fn result(summary: &TestSummary) -> (String, Colour) {
    let code = summary.test_outcome.exit_code();
    match summary.test_outcome {
        TestOutcome::Completed => {
            let gaps = match summary.recording_gaps.len() {
                0 => String::new(),
                1 => ", the recording has 1 gap (recording_gaps)".to_owned(),
                n => format!(", the recording has {n} gaps (recording_gaps)"),
            };
            (format!("completed (exit {code}){gaps}"), Colour::Green)
        }
        TestOutcome::Safety => {
            let mut what = Vec::new();
            if let Some(trip) = &summary.safety_trip {
                what.push(format!(
                    "safety trip {} at tick {} (value {})",
                    trip.reason,
                    trip.tick,
                    number(trip.value)
                ));
            }
            if let Some(who) = &summary.safe_stop {
                what.push(format!(
                    "safe stop: {}",
                    safe_stop(who, summary.safe_stop_cause.as_deref())
                ));
            }
            if what.is_empty() {
                what.push("safe state".to_owned());
            }
            (format!("{} (exit {code})", what.join("; ")), Colour::Red)
        }
        TestOutcome::Incomplete => (
            format!(
                "incomplete (exit {code}): {}",
                summary.incomplete.join("; ")
            ),
            Colour::Yellow,
        ),
    }
}

/// Who stopped the rig and why, in words.
fn safe_stop(who: &str, cause: Option<&str>) -> String {
    match cause {
        Some(cause) => match cause.strip_prefix("fail_safe:") {
            Some(why) => format!("{who}'s own fail-safe ({why})"),
            None => format!("{who} {cause}"),
        },
        None => who.to_owned(),
    }
}

/// The preflight's verdict when it is not plainly stable.
fn preflight_line(summary: &TestSummary) -> Option<String> {
    let p = &summary.preflight;
    if p.analysis.verdict == Verdict::Stable {
        return None;
    }
    let growth = p
        .analysis
        .e_folding_time_s
        .map_or(String::new(), |t| format!(", grows by e in {t:.1} s"));
    let decision = match p.decision {
        "run_marginal" => "ran with a warning",
        "run_overridden" => "started with --allow-unstable",
        other => other,
    };
    Some(format!(
        "{} (spectral radius {:.6}{growth}), {decision}",
        p.analysis.verdict.as_str(),
        p.analysis.spectral_radius
    ))
}

fn stop_lines(summary: &TestSummary, lines: &mut Lines) {
    let s = &summary.summary;
    let sources = &summary.sources;
    // "not made" only from a source that saw the whole run.
    let made = match sources.stopping_distance_m {
        Source::NotKnown => "not known (the recording is short and does not hold it)",
        Source::Recording | Source::TickOwner => "not made",
    };
    let from = match sources.stopping_distance_m {
        Source::TickOwner => " (the tick owner's: the recording is short)",
        Source::Recording | Source::NotKnown => "",
    };
    let distance = match (s.stopping_distance_m, s.ideal_stopping_distance_m) {
        (Some(d), Some(ideal)) if ideal > 0.0 => format!(
            "{d:.2} m, {:.1} % of the ideal {ideal:.2} m{from}",
            100.0 * d / ideal
        ),
        (Some(d), _) => format!("{d:.2} m{from}"),
        (None, Some(ideal)) => format!("{made} (the ideal stop: {ideal:.2} m)"),
        (None, None) => made.to_owned(),
    };
    lines.push("stopping distance", distance);
    if let Some(t) = s.stop_time_s {
        lines.push("stop time", format!("{t:.3} s"));
    }
    if sources.max_slip_above_cutoff == Source::NotKnown {
        let why = "not known (the recording does not hold the stop)";
        lines.push("slip above cut-off", why.to_owned());
        lines.push("wheel lock", why.to_owned());
        return;
    }
    if let Some(a) = s.mean_decel_g {
        lines.push(
            "mean deceleration",
            format!("{a:.3} g (fully developed, 80 % to 10 % of the initial speed)"),
        );
    }
    let slip = match (s.min_slip_above_cutoff, s.max_slip_above_cutoff) {
        (Some(min), Some(max)) => format!("{:.1} % to {:.1} %", 100.0 * min, 100.0 * max),
        (None, Some(max)) => format!("at most {:.1} %", 100.0 * max),
        _ => "none (no braking above the cut-off speed)".to_owned(),
    };
    lines.push("slip above cut-off", slip);
    let lock = match s.wheel_locked_above_cutoff {
        Some(true) => "yes, above the cut-off speed",
        Some(false) => "no, not above the cut-off speed",
        None => "not known (no braking above the cut-off speed)",
    };
    lines.push("wheel lock", lock.to_owned());
}

/// The total, the topics that lost any, and the deadline misses.
fn lost_samples(summary: &TestSummary) -> String {
    let total: u64 = summary.lost_samples.values().sum();
    let topics: Vec<String> = summary
        .lost_samples
        .iter()
        .filter(|(_, n)| **n > 0)
        .map(|(topic, n)| format!("{topic} {n}"))
        .collect();
    let by_topic = if topics.is_empty() {
        String::new()
    } else {
        format!(" ({})", topics.join(", "))
    };
    format!(
        "{total}{by_topic}; deadline misses: {}",
        summary.deadline_misses
    )
}

/// A value of unknown scale, to four significant digits or so.
fn number(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let digits = (3 - v.abs().log10().floor() as i32).clamp(0, 9) as usize;
    format!("{v:.digits$}")
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Colour {
    Green,
    Red,
    Yellow,
}

impl Colour {
    fn code(self) -> &'static str {
        match self {
            Colour::Green => "32",
            Colour::Red => "31",
            Colour::Yellow => "33",
        }
    }
}

/// `key: value` lines, the values aligned after the longest key.
#[derive(Default)]
struct Lines(Vec<(&'static str, String)>);

impl Lines {
    fn push(&mut self, key: &'static str, value: String) {
        self.0.push((key, value));
    }

    /// `key: path`, if the file is there.
    fn push_file(&mut self, key: &'static str, path: &Path, exists: &dyn Fn(&Path) -> bool) {
        if exists(path) {
            self.push(key, path.display().to_string());
        }
    }

    fn push_coloured(&mut self, key: &'static str, value: String, style: Style, colour: Colour) {
        let value = match style {
            Style::Plain => value,
            Style::Colour => format!("\x1b[1;{}m{value}\x1b[0m", colour.code()),
        };
        self.push(key, value);
    }

    fn render(&self) -> String {
        let width = self.0.iter().map(|(k, _)| k.len()).max().unwrap_or(0) + 1;
        let mut out = String::new();
        for (key, value) in &self.0 {
            let key = format!("{key}:");
            let _ = writeln!(out, "{key:<width$} {value}");
        }
        out
    }
}

#[cfg(test)]
#[path = "report/tests.rs"]
mod tests;
