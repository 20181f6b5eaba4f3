//! A replay's `replay.png`: the recorded and the replayed valve command over
//! time, with the ticks where they differ shaded, and the recorded wheel
//! slip below; the gaps are shaded grey in every panel.
//!
//! `rig-plot replay DIR` draws it from the replay's own `DIR/commands.csv`
//! (one row per replayed tick: both valve commands, whether they agree, the
//! recorded slip), so the comparison stays defined in `rig-replay` alone.
//! The ticks without a row are the gaps; the tick period and the texts come
//! from `rig replay` on the command line.

use std::ops::Range;
use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;
use rig_msgs::ValveState;
use serde::Deserialize;

use crate::fonts;

const WIDTH: u32 = 1600;
const HEIGHT: u32 = 1000;
const TITLE_H: u32 = 90;
const RECORDED: RGBColor = RGBColor(31, 119, 180);
const REPLAYED: RGBColor = RGBColor(214, 96, 39);
const SLIP: RGBColor = RGBColor(44, 140, 60);
const DIVERGENT: RGBColor = RGBColor(250, 205, 205);
const GAP: RGBColor = RGBColor(215, 215, 215);

/// The commands of a replay, as `rig replay` writes them.
pub const COMMANDS_FILE: &str = "commands.csv";
/// The plot `rig-plot replay DIR` writes.
pub const PLOT_FILE: &str = "replay.png";

#[derive(Debug, thiserror::Error)]
pub enum ReplayPlotError {
    #[error("reading {}: {detail}", path.display())]
    Read { path: PathBuf, detail: String },
    #[error("drawing {}: {detail}", path.display())]
    Draw { path: PathBuf, detail: String },
}

/// What the plot shows besides the traces.
pub struct PlotText {
    pub title: String,
    pub subtitle: String,
    pub replayed_label: String,
}

/// A trace as lines between its points, broken where it has none.
type Runs = Vec<Vec<(f64, f64)>>;

/// The columns of a `commands.csv` row the plot uses (the file has more).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct CommandRow {
    pub tick: u64,
    pub time_s: f64,
    /// `build`, `hold`, `dump`; empty where nothing was recorded to compare
    /// with, `invalid` for a code that is none of them.
    pub recorded_valves: String,
    pub replayed_valves: String,
    /// 1 agree, 0 differ, empty not compared.
    pub agree: Option<u8>,
    /// The recorded wheel slip; empty where it is not a number.
    pub slip: Option<f64>,
}

/// `dir/commands.csv`'s rows.
pub fn read_commands(dir: &Path) -> Result<Vec<CommandRow>, ReplayPlotError> {
    let path = dir.join(COMMANDS_FILE);
    let bad = |detail: String| ReplayPlotError::Read {
        path: path.clone(),
        detail,
    };
    let mut reader = csv::Reader::from_path(&path).map_err(|e| bad(e.to_string()))?;
    reader
        .deserialize()
        .collect::<Result<Vec<CommandRow>, _>>()
        .map_err(|e| bad(e.to_string()))
}

/// A valve state's name as a y value (its code: build 0, hold 1, dump 2);
/// None for an empty or unknown name, which breaks the trace.
fn valve_y(name: &str) -> Option<f64> {
    ValveState::ALL
        .into_iter()
        .find(|v| v.as_str() == name)
        .map(|v| f64::from(v as u8))
}

/// The data of the plot, in seconds.
pub struct PlotData {
    pub recorded_valves: Runs,
    pub replayed_valves: Runs,
    pub slip: Runs,
    pub divergent_s: Vec<Range<f64>>,
    pub gaps_s: Vec<Range<f64>>,
    pub end_s: f64,
}

impl PlotData {
    /// From the replayed ticks' rows (in tick order) and the tick period.
    pub fn new(rows: &[CommandRow], period_s: f64) -> PlotData {
        let tick_s = |tick: u64| tick as f64 * period_s;
        let recorded = steps(
            rows.iter()
                .map(|r| (r.tick, r.time_s, valve_y(&r.recorded_valves))),
            period_s,
        );
        let replayed = steps(
            rows.iter()
                .map(|r| (r.tick, r.time_s, valve_y(&r.replayed_valves))),
            period_s,
        );
        let slip = lines(rows.iter().map(|r| (r.tick, r.time_s, r.slip)));
        let divergent = spans(rows.iter().filter(|r| r.agree == Some(0)).map(|r| r.tick))
            .into_iter()
            .map(|(a, b)| tick_s(a)..tick_s(b + 1))
            .collect();
        let end_s = rows
            .last()
            .map_or(period_s, |r| r.time_s + period_s)
            .max(period_s);
        PlotData {
            recorded_valves: recorded,
            replayed_valves: replayed,
            slip,
            divergent_s: divergent,
            gaps_s: gaps(rows.iter().map(|r| r.tick))
                .into_iter()
                .map(|(a, b)| tick_s(a)..tick_s(b + 1))
                .collect(),
            end_s,
        }
    }
}

/// The runs of ticks from 0 on that have no row, inclusive: the ticks
/// without a recorded sensor frame, which a replay does not replay.
fn gaps(ticks: impl Iterator<Item = u64>) -> Vec<(u64, u64)> {
    let mut out = Vec::new();
    let mut next = 0u64;
    for tick in ticks {
        if tick > next {
            out.push((next, tick - 1));
        }
        next = next.max(tick + 1);
    }
    out
}

/// Step lines: each value held for its tick; a missing value or a skipped
/// tick breaks the line.
fn steps(points: impl Iterator<Item = (u64, f64, Option<f64>)>, period_s: f64) -> Runs {
    let mut runs: Runs = Vec::new();
    let mut last: Option<u64> = None;
    for (tick, t, value) in points {
        let Some(v) = value else {
            last = None;
            continue;
        };
        if last.is_none_or(|l| l + 1 != tick) {
            runs.push(Vec::new());
        }
        if let Some(run) = runs.last_mut() {
            run.push((t, v));
            run.push((t + period_s, v));
        }
        last = Some(tick);
    }
    runs
}

/// Lines through the points; a non-finite value or a skipped tick breaks
/// the line.
fn lines(points: impl Iterator<Item = (u64, f64, Option<f64>)>) -> Runs {
    let mut runs: Runs = Vec::new();
    let mut last: Option<u64> = None;
    for (tick, t, value) in points {
        let Some(v) = value.filter(|v| v.is_finite()) else {
            last = None;
            continue;
        };
        if last.is_none_or(|l| l + 1 != tick) {
            runs.push(Vec::new());
        }
        if let Some(run) = runs.last_mut() {
            run.push((t, v));
        }
        last = Some(tick);
    }
    runs
}

/// Ascending ticks as inclusive runs of consecutive ticks.
fn spans(ticks: impl Iterator<Item = u64>) -> Vec<(u64, u64)> {
    let mut out: Vec<(u64, u64)> = Vec::new();
    for tick in ticks {
        match out.last_mut() {
            Some((_, last)) if *last + 1 == tick => *last = tick,
            _ => out.push((tick, tick)),
        }
    }
    out
}

/// Draws `data` into the PNG `path`.
pub fn draw(data: &PlotData, text: &PlotText, path: &Path) -> Result<(), ReplayPlotError> {
    let failed = |detail: String| ReplayPlotError::Draw {
        path: path.to_owned(),
        detail,
    };
    fonts::register().map_err(|e| failed(e.to_string()))?;
    let root = BitMapBackend::new(path, (WIDTH, HEIGHT)).into_drawing_area();
    draw_on(data, text, &root)
        .and_then(|()| root.present().map_err(|e| e.to_string()))
        .map_err(failed)
}

/// `dir/replay.png` from `dir/commands.csv`; its path.
pub fn write_plot(dir: &Path, period_s: f64, text: &PlotText) -> Result<PathBuf, ReplayPlotError> {
    let rows = read_commands(dir)?;
    let path = dir.join(PLOT_FILE);
    draw(&PlotData::new(&rows, period_s), text, &path)?;
    Ok(path)
}

fn draw_on<DB: DrawingBackend>(
    data: &PlotData,
    text: &PlotText,
    root: &DrawingArea<DB, Shift>,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let (title, body) = root.split_vertically(TITLE_H);
    fonts::draw_title(&title, &text.title, &text.subtitle).map_err(err)?;
    let panel_h = (HEIGHT - TITLE_H) / 3;
    let areas = body.split_by_breakpoints([] as [u32; 0], [panel_h, 2 * panel_h]);
    let x = 0.0..data.end_s;
    let valve_panels = [
        ("recorded valve command", &data.recorded_valves, RECORDED),
        (
            text.replayed_label.as_str(),
            &data.replayed_valves,
            REPLAYED,
        ),
    ];
    for ((label, runs, color), area) in valve_panels.into_iter().zip(&areas) {
        let panel = Panel {
            label,
            y: -0.25..2.25,
            valves: true,
            bottom: false,
        };
        draw_panel(area, &panel, x.clone(), data, runs, color).map_err(err)?;
    }
    let max_slip = data
        .slip
        .iter()
        .flatten()
        .map(|p| p.1)
        .fold(0.1_f64, f64::max)
        .min(1.0);
    let panel = Panel {
        label: "recorded wheel slip",
        y: -0.02..max_slip * 1.1,
        valves: false,
        bottom: true,
    };
    draw_panel(&areas[2], &panel, x, data, &data.slip, SLIP).map_err(err)?;
    Ok(())
}

struct Panel<'a> {
    label: &'a str,
    y: Range<f64>,
    /// The y axis is the valve state: build, hold, dump.
    valves: bool,
    /// The bottom panel carries the time axis.
    bottom: bool,
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    x: Range<f64>,
    data: &PlotData,
    runs: &Runs,
    color: RGBColor,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let y = panel.y.clone();
    let mut chart = ChartBuilder::on(area)
        .margin_left(20)
        .margin_right(30)
        .margin_top(28)
        .margin_bottom(if panel.bottom { 8 } else { 4 })
        .caption(panel.label, ("sans-serif", 20))
        .x_label_area_size(if panel.bottom { 50 } else { 0 })
        .y_label_area_size(90)
        .build_cartesian_2d(x, y.clone())?;
    let shade = |spans: &[Range<f64>], fill: RGBColor| {
        spans
            .iter()
            .map(|s| Rectangle::new([(s.start, y.start), (s.end, y.end)], fill.filled()))
            .collect::<Vec<_>>()
    };
    chart.draw_series(shade(&data.gaps_s, GAP))?;
    if panel.valves {
        chart.draw_series(shade(&data.divergent_s, DIVERGENT))?;
    }
    let valve_label = |v: &f64| match v.round() as i64 {
        0 => "build".to_owned(),
        1 => "hold".to_owned(),
        2 => "dump".to_owned(),
        _ => String::new(),
    };
    let plain = |v: &f64| format!("{v:.2}");
    let mut mesh = chart.configure_mesh();
    mesh.label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(200, 200, 200))
        .x_labels(16);
    if panel.valves {
        mesh.y_labels(3).y_label_formatter(&valve_label);
    } else {
        mesh.y_labels(6).y_label_formatter(&plain).y_desc("slip");
    }
    if panel.bottom {
        mesh.x_desc("time, s");
    } else {
        mesh.x_label_formatter(&|_| String::new());
    }
    mesh.draw()?;
    for run in runs {
        chart.draw_series(LineSeries::new(run.iter().copied(), color.stroke_width(2)))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_traces_hold_each_value_for_its_tick_and_break_at_holes() {
        let points = [
            (0, 0.0, Some(0.0)),
            (1, 0.5, Some(2.0)),
            (2, 1.0, None),
            (3, 1.5, Some(1.0)),
            (5, 2.5, Some(1.0)),
        ];
        let runs = steps(points.into_iter(), 0.5);
        assert_eq!(
            runs,
            vec![
                vec![(0.0, 0.0), (0.5, 0.0), (0.5, 2.0), (1.0, 2.0)],
                vec![(1.5, 1.0), (2.0, 1.0)],
                vec![(2.5, 1.0), (3.0, 1.0)],
            ]
        );
    }

    #[test]
    fn consecutive_ticks_make_one_span() {
        assert_eq!(
            spans([3, 4, 5, 9, 11, 12].into_iter()),
            vec![(3, 5), (9, 9), (11, 12)]
        );
    }

    /// The header `rig replay` writes (tools/replay/src/report.rs).
    const HEADER: &str = "tick,time_s,segment,recorded_phase,recorded_slot,recorded_valves,\
        replayed_phase,replayed_valves,agree,recorded_supply_bar,replayed_supply_bar,\
        recorded_demand_bar,replayed_demand_bar,brake_pressure_bar,slip\n";

    fn commands_dir(rows: &str) -> tempfile::TempDir {
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::write(dir.path().join(COMMANDS_FILE), format!("{HEADER}{rows}")).expect("csv");
        dir
    }

    #[test]
    fn the_commands_give_the_traces_the_differing_ticks_and_the_gaps() {
        // At 0.5 s a tick: 0 and 1 not recorded, 2 to 4 replayed (3
        // differs, 4 without a slip), 5 not recorded, 6 released.
        let dir = commands_dir(
            "2,1,0,braking,0,build,braking,build,1,120,120,,,10,0.1\n\
             3,1.5,0,braking,0,dump,braking,hold,0,120,120,,,10,0.15\n\
             4,2,0,braking,0,hold,braking,hold,1,120,120,,,10,\n\
             6,3,1,release,,,release,build,,,0,,,0,0.05\n",
        );
        let rows = read_commands(dir.path()).expect("read");
        let data = PlotData::new(&rows, 0.5);
        assert_eq!(
            data.recorded_valves,
            vec![vec![
                (1.0, 0.0),
                (1.5, 0.0),
                (1.5, 2.0),
                (2.0, 2.0),
                (2.0, 1.0),
                (2.5, 1.0)
            ]]
        );
        assert_eq!(
            data.replayed_valves,
            vec![
                vec![
                    (1.0, 0.0),
                    (1.5, 0.0),
                    (1.5, 1.0),
                    (2.0, 1.0),
                    (2.0, 1.0),
                    (2.5, 1.0)
                ],
                vec![(3.0, 0.0), (3.5, 0.0)],
            ]
        );
        assert_eq!(
            data.slip,
            vec![vec![(1.0, 0.1), (1.5, 0.15)], vec![(3.0, 0.05)]]
        );
        assert_eq!(data.divergent_s, vec![1.5..2.0]);
        assert_eq!(data.gaps_s, vec![0.0..1.0, 2.5..3.0]);
        assert_eq!(data.end_s, 3.5);
    }

    #[test]
    fn a_commands_file_that_does_not_read_is_named_with_the_line() {
        let dir = commands_dir("2,1,0,braking,0,build,braking,build,1,120,120,,,10,0.1\nx\n");
        let error = read_commands(dir.path()).expect_err("a bad row");
        let text = error.to_string();
        assert!(text.contains(COMMANDS_FILE), "{text}");
        assert!(text.contains("line: 3"), "{text}");
        let missing = read_commands(&dir.path().join("nonesuch")).expect_err("no file");
        assert!(missing.to_string().contains("nonesuch"), "{missing}");
    }

    #[test]
    fn a_plot_is_drawn_as_a_png() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("replay.png");
        let data = PlotData {
            recorded_valves: vec![vec![(0.0, 0.0), (0.5, 0.0), (0.5, 2.0), (1.0, 2.0)]],
            replayed_valves: vec![vec![(0.0, 0.0), (1.0, 0.0)]],
            slip: vec![vec![(0.0, 0.0), (1.0, 0.2)]],
            divergent_s: vec![0.5..1.0],
            gaps_s: vec![1.0..1.2],
            end_s: 1.5,
        };
        let text = PlotText {
            title: "t".to_owned(),
            subtitle: "s".to_owned(),
            replayed_label: "replayed".to_owned(),
        };
        draw(&data, &text, &path).expect("drawn");
        let bytes = std::fs::read(&path).expect("written");
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    }
}
