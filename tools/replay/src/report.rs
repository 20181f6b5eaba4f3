//! What a replay writes: `replay.json` ([`ReplayReport`]), `commands.csv`
//! (both commands per replayed tick) and the lines on stdout.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::ReplayError;
use crate::compare::{Comparison, Divergence, NotCompared, Tally, phase_name};
use crate::controller::ControllerSpec;
use crate::inputs::InputsOrigin;
use crate::plan::Gap;

/// `replay.json`.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    pub recording: PathBuf,
    /// The scenario's name.
    pub scenario: String,
    /// The controllers whose commands applied in the recording.
    pub recorded_controllers: Vec<String>,
    /// The replayed controller and how it was started.
    pub controller: ControllerSpec,
    pub inputs: InputsOrigin,
    pub ticks: TickCounts,
    /// The valve agreement over every compared tick.
    pub agreement: Tally,
    /// By recorded phase, in the sequence's order.
    pub per_phase: Vec<PhaseTally>,
    /// The first tick whose valve commands differ, with both commands;
    /// null when none does.
    pub first_divergence: Option<Divergence>,
    /// Compared ticks whose replayed phase differs from the recorded one.
    pub phase_mismatches: u64,
    /// Ticks without a recorded sensor frame, which were not replayed.
    pub gaps: Vec<Gap>,
    /// The recording's own gap records, on every topic.
    pub recorded_gaps: Vec<rig_recording::RecordingGap>,
    /// The recording ends without its footer (a killed logger).
    pub torn_tail: bool,
    pub segments: Vec<SegmentReport>,
    pub timing: Timing,
    pub outputs: Outputs,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct TickCounts {
    /// Ticks from 0 to the last recorded one.
    pub run: u64,
    pub replayed: u64,
    pub compared: u64,
    pub in_gaps: u64,
    pub not_compared: NotCompared,
}

#[derive(Debug, Clone, Serialize)]
pub struct PhaseTally {
    pub phase: &'static str,
    #[serde(flatten)]
    pub tally: Tally,
}

/// One controller process's stretch of consecutive ticks.
#[derive(Debug, Clone, Serialize)]
pub struct SegmentReport {
    pub first_tick: u64,
    pub last_tick: u64,
    pub ticks: u64,
    pub slot: u8,
    /// The recorded sequence state the controller resumed from (segments
    /// after tick 0): its tick, phase and slot.
    pub resumed_from: Option<ResumedFrom>,
    #[serde(flatten)]
    pub tally: Tally,
    pub first_divergence_tick: Option<u64>,
    pub controller_pid: u32,
    pub controller_exit: String,
    pub controller_log: PathBuf,
}

#[derive(Debug, Clone, Serialize)]
pub struct ResumedFrom {
    pub tick: u64,
    pub phase: &'static str,
    pub slot: u8,
    pub supply_pressure_bar: f64,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct Timing {
    /// The whole replay, reading the recording to the last output
    /// (`replay.json` is written last, this is its time until then).
    pub wall_s: f64,
    /// Reading the recording and planning the replay.
    pub read_s: f64,
    /// Starting the controller processes, each until its first beat.
    pub controller_start_s: f64,
    /// The frames' lockstep alone, over every segment.
    pub lockstep_s: f64,
    /// The CSV and the plot.
    pub outputs_s: f64,
    /// `lockstep_s` per replayed tick, µs.
    pub us_per_tick: f64,
    /// The build of this `rig` (`debug` or `release`).
    pub build: &'static str,
}

#[derive(Debug, Clone, Serialize)]
pub struct Outputs {
    pub dir: PathBuf,
    pub json: PathBuf,
    pub png: PathBuf,
    pub csv: PathBuf,
}

impl Outputs {
    pub fn in_dir(dir: &Path) -> Outputs {
        Outputs {
            dir: dir.to_owned(),
            json: dir.join("replay.json"),
            png: dir.join("replay.png"),
            csv: dir.join("commands.csv"),
        }
    }
}

pub fn per_phase(cmp: &Comparison) -> Vec<PhaseTally> {
    cmp.per_phase
        .values()
        .map(|(phase, tally)| PhaseTally {
            phase: phase_name(*phase),
            tally: *tally,
        })
        .collect()
}

pub fn write_json(report: &ReplayReport) -> Result<(), ReplayError> {
    let path = &report.outputs.json;
    let text = serde_json::to_string_pretty(report).map_err(|e| ReplayError::Output {
        path: path.clone(),
        source: std::io::Error::other(e),
    })?;
    write_file(path, format!("{text}\n").as_bytes())
}

/// What the recording measured at a tick, for the CSV: wheel slip and
/// brake pressure.
pub struct Measured {
    pub slip: f64,
    pub brake_pressure_bar: f64,
}

/// One line per replayed tick: both commands, whether they agree, and what
/// the recording measured.
pub fn write_csv(
    path: &Path,
    cmp: &Comparison,
    measured: &dyn Fn(u64) -> Option<Measured>,
) -> Result<(), ReplayError> {
    let mut text = String::from(
        "tick,time_s,segment,recorded_phase,recorded_slot,recorded_valves,replayed_phase,\
         replayed_valves,agree,recorded_supply_bar,replayed_supply_bar,recorded_demand_bar,\
         replayed_demand_bar,brake_pressure_bar,slip\n",
    );
    let valves = |code: u8| rig_msgs::valves_from_code(code).map_or("invalid", |v| v.as_str());
    let phase = |code: u8| rig_msgs::phase_from_code(code).map_or("invalid", |p| p.as_str());
    for row in &cmp.rows {
        // Empty for what is not there: no recorded command, no demand (NaN).
        let number = |v: f64| {
            if v.is_finite() {
                v.to_string()
            } else {
                String::new()
            }
        };
        let (slot, recorded_valves, supply, demand) = match row.recorded() {
            Some(c) => (
                c.slot.to_string(),
                valves(c.valves),
                number(c.supply_pressure_bar),
                number(c.pressure_demand_bar),
            ),
            None => (String::new(), "", String::new(), String::new()),
        };
        let m = measured(row.tick);
        let (pressure, slip) = m.map_or((String::new(), String::new()), |m| {
            (number(m.brake_pressure_bar), number(m.slip))
        });
        let agree = row.agrees().map_or("", |a| if a { "1" } else { "0" });
        // Infallible: writing to a String.
        let _ = writeln!(
            text,
            "{},{},{},{},{slot},{recorded_valves},{},{},{agree},{supply},{},{demand},{},{pressure},{slip}",
            row.tick,
            row.time_s,
            row.segment,
            phase_name(row.phase),
            phase(row.replayed.phase),
            valves(row.replayed.valves),
            number(row.replayed.supply_pressure_bar),
            number(row.replayed.pressure_demand_bar),
        );
    }
    write_file(path, text.as_bytes())
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ReplayError> {
    std::fs::File::create(path)
        .and_then(|mut f| f.write_all(bytes))
        .map_err(|source| ReplayError::Output {
            path: path.to_owned(),
            source,
        })
}

fn percent(tally: &Tally) -> String {
    tally
        .agreement
        .map_or_else(|| "-".to_owned(), |a| format!("{:.1} %", a * 100.0))
}

/// The lines a person reads on stdout.
pub fn summary_text(report: &ReplayReport) -> String {
    let mut s = String::new();
    let mut line = |label: &str, value: String| {
        let _ = writeln!(s, "{:<19} {value}", format!("{label}:"));
    };
    line(
        "replay",
        format!(
            "{} ({}, recorded {}) through {} ({})",
            report.recording.display(),
            report.scenario,
            report.recorded_controllers.join(", "),
            report.controller.label,
            report.controller.binary.display(),
        ),
    );
    let t = &report.ticks;
    let n = &t.not_compared;
    let mut ticks = format!("{} replayed, {} compared", t.replayed, t.compared);
    if t.in_gaps > 0 {
        let _ = write!(ticks, ", {} in gaps", t.in_gaps);
    }
    let uncompared = n.released + n.no_decision + n.missing_command;
    if uncompared > 0 {
        let _ = write!(
            ticks,
            "; not compared: {} released, {} without a slot decision, {} without the applied command",
            n.released, n.no_decision, n.missing_command
        );
    }
    line("ticks", ticks);
    line(
        "agreement",
        format!(
            "{} ({} of {} ticks' valve commands)",
            percent(&report.agreement),
            report.agreement.agreeing,
            report.agreement.ticks
        ),
    );
    line(
        "per phase",
        report
            .per_phase
            .iter()
            .map(|p| format!("{} {} of {}", p.phase, percent(&p.tally), p.tally.ticks))
            .collect::<Vec<_>>()
            .join(", "),
    );
    line(
        "first divergence",
        match &report.first_divergence {
            None => "none".to_owned(),
            Some(d) => format!(
                "tick {} ({:.3} s, {}): recorded {}, replayed {}",
                d.tick, d.time_s, d.phase, d.recorded.valves, d.replayed.valves
            ),
        },
    );
    line(
        "gaps",
        if report.gaps.is_empty() {
            "none".to_owned()
        } else {
            report
                .gaps
                .iter()
                .map(|g| {
                    format!(
                        "{}..={} ({} ticks: {})",
                        g.first_tick, g.last_tick, g.ticks, g.reason
                    )
                })
                .collect::<Vec<_>>()
                .join("; ")
        },
    );
    if report.segments.len() > 1 {
        line(
            "segments",
            report
                .segments
                .iter()
                .map(|g| format!("{}..={} {}", g.first_tick, g.last_tick, percent(&g.tally)))
                .collect::<Vec<_>>()
                .join(", "),
        );
    }
    let timing = &report.timing;
    line(
        "wall time",
        format!(
            "{:.2} s ({} build): reading {:.2} s, controller start {:.2} s, lockstep {:.2} s \
             ({:.1} µs per tick), outputs {:.2} s",
            timing.wall_s,
            timing.build,
            timing.read_s,
            timing.controller_start_s,
            timing.lockstep_s,
            timing.us_per_tick,
            timing.outputs_s
        ),
    );
    let o = &report.outputs;
    line("report", o.json.display().to_string());
    line("plot", o.png.display().to_string());
    line("commands", o.csv.display().to_string());
    s
}
