//! The campaign's plots: stopping distance and % of ideal against initial
//! speed, one panel per surface (and per value of every other swept axis
//! but speed and controller), one series per controller; inline SVG drawn
//! with plotters.
//!
//! Every text is placed by hand (plotters' own tick labels, captions and
//! legends measure their text in a font): so the SVG needs no font to be
//! drawn, and is the same bytes on every machine and with any font built
//! in (the browser draws the text).

use std::collections::BTreeMap;
use std::fmt::Display;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::ReportError;
use super::axes::{distance_range, nice_ticks, padded_range, x_range, x_ticks};
use super::legend::{LegendItem, draw_legend, legend_rows};
use rig_campaign_results::results::{CampaignResults, RunResult};

/// The axis keys the plots treat specially.
pub(crate) const SPEED_KEY: &str = "initial_speed_kmh";
pub(crate) const CONTROLLER_KEY: &str = "controller";
pub(crate) const SURFACE_KEY: &str = "surface";

pub(super) const WIDTH_PX: u32 = 640;
const PLOT_HEIGHT_PX: u32 = 330;
pub(super) const MARGIN_LEFT_PX: u32 = 62;
pub(super) const MARGIN_RIGHT_PX: u32 = 16;
const MARGIN_TOP_PX: u32 = 12;
const MARGIN_BOTTOM_PX: u32 = 50;
pub(super) const LEGEND_ROW_PX: u32 = 20;
/// A rough width of one character of the 11 px legend text, px; only for
/// wrapping the legend.
pub(super) const CHAR_PX: u32 = 7;
const FONT: &str = "sans-serif";

/// Series colours (no red: red marks what did not pass).
const PALETTE: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
];
pub(super) const FAIL: RGBColor = RGBColor(214, 39, 40);
const GRID: RGBColor = RGBColor(225, 225, 225);
const FRAME: RGBColor = RGBColor(120, 120, 120);
pub(super) const IDEAL: RGBColor = RGBColor(90, 90, 90);
const TEXT: RGBColor = RGBColor(30, 30, 30);

/// What a plot's x axis is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum XAxis {
    /// The initial speed, km/h.
    Speed,
    /// The run's index (a campaign that sweeps no speed and runs them all
    /// at one).
    Index,
}

impl XAxis {
    fn of(&self, run: &RunResult) -> f64 {
        match self {
            XAxis::Speed => run.initial_speed_kmh,
            // Indices are small: exact in an f64.
            XAxis::Index => run.index as f64,
        }
    }

    fn label(&self) -> &'static str {
        match self {
            XAxis::Speed => "initial speed, km/h",
            XAxis::Index => "run index",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Metric {
    StoppingDistance,
    PctOfIdeal,
}

impl Metric {
    fn of(&self, run: &RunResult) -> Option<f64> {
        let m = run.metrics.as_ref()?;
        match self {
            Metric::StoppingDistance => m.stopping_distance_m,
            Metric::PctOfIdeal => m.distance_pct_of_ideal,
        }
        .filter(|v| v.is_finite())
    }

    fn label(&self) -> &'static str {
        match self {
            Metric::StoppingDistance => "stopping distance, m",
            Metric::PctOfIdeal => "stopping distance, % of ideal",
        }
    }

    fn what(&self) -> &'static str {
        match self {
            Metric::StoppingDistance => "stopping distance",
            Metric::PctOfIdeal => "% of ideal",
        }
    }
}

/// One panel: the runs that share everything but speed and controller.
#[derive(Debug)]
pub(crate) struct Panel<'a> {
    /// (key, label) of what the panel's runs share: `scenario` (when the
    /// campaign has several), `surface`, then the other swept axes.
    pub keys: Vec<(String, String)>,
    pub surface: String,
    pub runs: Vec<&'a RunResult>,
}

/// What every panel of a campaign shares.
pub(crate) struct PlotContext<'a> {
    pub x: XAxis,
    /// Every controller, in order of first run: its colour is its place.
    pub controllers: Vec<&'a str>,
    /// The `max_distance_pct_of_ideal` criterion, drawn on the % plot.
    pub limit_pct: Option<f64>,
    /// Run id → the baseline's stopping distance, drawn on the distance
    /// plot.
    pub baseline_m: BTreeMap<&'a str, f64>,
}

impl<'a> PlotContext<'a> {
    pub fn new(results: &'a CampaignResults, runs: &[&'a RunResult]) -> Self {
        let has_speed_axis = results.campaign.axes.iter().any(|a| a.key == SPEED_KEY);
        let first_speed = runs.first().map(|r| r.initial_speed_kmh);
        let speeds_vary = runs
            .iter()
            .any(|r| Some(r.initial_speed_kmh) != first_speed);
        let x = if has_speed_axis || speeds_vary {
            XAxis::Speed
        } else {
            XAxis::Index
        };
        let mut controllers: Vec<&str> = Vec::new();
        for run in runs {
            if !controllers.contains(&run.controller.as_str()) {
                controllers.push(&run.controller);
            }
        }
        Self {
            x,
            controllers,
            limit_pct: results
                .campaign
                .criteria
                .max_distance_pct_of_ideal
                .filter(|v| v.is_finite()),
            baseline_m: BTreeMap::new(),
        }
    }

    fn colour(&self, controller: &str) -> RGBColor {
        let i = self
            .controllers
            .iter()
            .position(|c| *c == controller)
            .unwrap_or(0);
        PALETTE[i % PALETTE.len()]
    }
}

/// The runs grouped into panels, in order of first run.
pub(crate) fn panels<'a>(results: &CampaignResults, runs: &[&'a RunResult]) -> Vec<Panel<'a>> {
    let first_scenario = runs.first().map(|r| r.scenario.as_str());
    let several_scenarios = runs
        .iter()
        .any(|r| Some(r.scenario.as_str()) != first_scenario);
    let other_axes: Vec<&str> = results
        .campaign
        .axes
        .iter()
        .map(|a| a.key.as_str())
        .filter(|k| ![SPEED_KEY, CONTROLLER_KEY, SURFACE_KEY].contains(k))
        .collect();
    let mut out: Vec<Panel<'a>> = Vec::new();
    for run in runs {
        let mut keys = Vec::new();
        if several_scenarios {
            keys.push(("scenario".to_owned(), run.scenario.clone()));
        }
        keys.push((SURFACE_KEY.to_owned(), run.surface.clone()));
        for axis in &other_axes {
            let label = run
                .params
                .get(*axis)
                .cloned()
                .unwrap_or_else(|| "–".to_owned());
            keys.push(((*axis).to_owned(), label));
        }
        match out.iter_mut().find(|p| p.keys == keys) {
            Some(panel) => panel.runs.push(run),
            None => out.push(Panel {
                keys,
                surface: run.surface.clone(),
                runs: vec![run],
            }),
        }
    }
    out
}

/// One point of a series: a run's x and its value, if it has one.
struct Point<'a> {
    x: f64,
    y: Option<f64>,
    run: &'a RunResult,
}

/// The SVG of one plot of `panel`, without the `xmlns` attribute (inline in
/// HTML it needs none, and the page carries no URL).
pub(crate) fn panel_svg(
    panel: &Panel<'_>,
    metric: Metric,
    ctx: &PlotContext<'_>,
) -> Result<String, ReportError> {
    let what = format!("{} of {}", metric.what(), panel_caption(panel));
    let err = |e: &dyn Display| ReportError::Plot {
        what: what.clone(),
        message: e.to_string(),
    };

    // Series per controller, sorted by x; runs whose x is not a number
    // cannot be placed.
    let mut series: Vec<(&str, Vec<Point<'_>>)> = Vec::new();
    for controller in &ctx.controllers {
        let mut points: Vec<Point<'_>> = panel
            .runs
            .iter()
            .filter(|r| r.controller == *controller)
            .map(|r| Point {
                x: ctx.x.of(r),
                y: metric.of(r),
                run: r,
            })
            .filter(|p| p.x.is_finite())
            .collect();
        if points.is_empty() {
            continue;
        }
        points.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.run.index.cmp(&b.run.index)));
        series.push((controller, points));
    }

    // References: the ideal distance, or 100 % and the criterion's limit.
    let mut ideal: Vec<(f64, f64)> = Vec::new();
    if metric == Metric::StoppingDistance {
        for run in &panel.runs {
            let x = ctx.x.of(run);
            let Some(y) = run
                .metrics
                .as_ref()
                .and_then(|m| m.ideal_stopping_distance_m)
                .filter(|v| v.is_finite())
            else {
                continue;
            };
            if x.is_finite() && !ideal.iter().any(|(ix, _)| *ix == x) {
                ideal.push((x, y));
            }
        }
        ideal.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    let baseline: Vec<(f64, f64, RGBColor)> = if metric == Metric::StoppingDistance {
        series
            .iter()
            .flat_map(|(c, pts)| {
                pts.iter().filter_map(move |p| {
                    ctx.baseline_m
                        .get(p.run.id.as_str())
                        .filter(|b| b.is_finite())
                        .map(|b| (p.x, *b, ctx.colour(c)))
                })
            })
            .collect()
    } else {
        Vec::new()
    };
    let limit = match metric {
        Metric::PctOfIdeal => ctx.limit_pct,
        Metric::StoppingDistance => None,
    };

    let xs: Vec<f64> = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|p| p.x))
        .collect();
    let mut ys: Vec<f64> = series
        .iter()
        .flat_map(|(_, p)| p.iter().filter_map(|p| p.y))
        .collect();
    ys.extend(ideal.iter().map(|(_, y)| *y));
    ys.extend(baseline.iter().map(|(_, y, _)| *y));
    let has_values = !ys.is_empty();
    if metric == Metric::PctOfIdeal {
        ys.push(100.0);
        ys.extend(limit);
    }
    let (x0, x1) = x_range(&xs, ctx.x);
    let (y0, y1) = match metric {
        Metric::StoppingDistance => distance_range(&ys),
        Metric::PctOfIdeal => padded_range(&ys, 5.0),
    };
    let x_ticks = x_ticks(&xs, x0, x1);
    let y_ticks = nice_ticks(y0, y1);

    let any_failed_point = series
        .iter()
        .any(|(_, p)| p.iter().any(|p| p.y.is_some() && !p.run.status.passed()));
    let any_missing = series.iter().any(|(_, p)| p.iter().any(|p| p.y.is_none()));
    let mut legend: Vec<LegendItem> = series
        .iter()
        .map(|(c, _)| LegendItem::Series((*c).to_owned(), ctx.colour(c)))
        .collect();
    if !ideal.is_empty() {
        legend.push(LegendItem::Dashed("ideal".to_owned(), IDEAL));
    }
    if let Some(l) = limit {
        legend.push(LegendItem::Dashed(format!("limit {l} %"), FAIL));
    }
    if !baseline.is_empty() {
        legend.push(LegendItem::Baseline);
    }
    if any_failed_point {
        legend.push(LegendItem::Failed);
    }
    if any_missing {
        legend.push(LegendItem::Missing);
    }
    let rows = legend_rows(&legend);
    let height = PLOT_HEIGHT_PX + LEGEND_ROW_PX * rows.len() as u32;

    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH_PX, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let (plot_area, legend_area) = root.split_vertically(PLOT_HEIGHT_PX);
        let mut chart = ChartBuilder::on(&plot_area)
            .margin_left(MARGIN_LEFT_PX)
            .margin_right(MARGIN_RIGHT_PX)
            .margin_top(MARGIN_TOP_PX)
            .margin_bottom(MARGIN_BOTTOM_PX)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| err(&e))?;

        // Grid and tick labels.
        let small = TextStyle::from((FONT, 13).into_font()).color(&TEXT);
        for (x, label) in &x_ticks {
            chart
                .draw_series(LineSeries::new([(*x, y0), (*x, y1)], GRID))
                .map_err(|e| err(&e))?;
            let (px, py) = chart.backend_coord(&(*x, y0));
            plot_area
                .draw(&Text::new(
                    label.clone(),
                    (px, py + 6),
                    small.pos(Pos::new(HPos::Center, VPos::Top)),
                ))
                .map_err(|e| err(&e))?;
        }
        for (y, label) in &y_ticks {
            chart
                .draw_series(LineSeries::new([(x0, *y), (x1, *y)], GRID))
                .map_err(|e| err(&e))?;
            let (px, py) = chart.backend_coord(&(x0, *y));
            plot_area
                .draw(&Text::new(
                    label.clone(),
                    (px - 6, py),
                    small.pos(Pos::new(HPos::Right, VPos::Center)),
                ))
                .map_err(|e| err(&e))?;
        }
        let (left, bottom) = chart.backend_coord(&(x0, y0));
        let (right, top) = chart.backend_coord(&(x1, y1));
        let axis_text = TextStyle::from((FONT, 14).into_font()).color(&TEXT);
        plot_area
            .draw(&Text::new(
                ctx.x.label(),
                ((left + right) / 2, bottom + 26),
                axis_text.pos(Pos::new(HPos::Center, VPos::Top)),
            ))
            .map_err(|e| err(&e))?;
        plot_area
            .draw(&Text::new(
                metric.label(),
                (16, (top + bottom) / 2),
                axis_text
                    .transform(FontTransform::Rotate270)
                    .pos(Pos::new(HPos::Center, VPos::Center)),
            ))
            .map_err(|e| err(&e))?;

        // References under the series.
        if ideal.len() > 1 {
            chart
                .draw_series(DashedLineSeries::new(
                    ideal.iter().copied(),
                    6,
                    4,
                    IDEAL.stroke_width(1),
                ))
                .map_err(|e| err(&e))?;
        }
        chart
            .draw_series(
                ideal
                    .iter()
                    .map(|&(x, y)| Cross::new((x, y), 3, IDEAL.stroke_width(1))),
            )
            .map_err(|e| err(&e))?;
        if metric == Metric::PctOfIdeal {
            chart
                .draw_series(LineSeries::new(
                    [(x0, 100.0), (x1, 100.0)],
                    IDEAL.stroke_width(1),
                ))
                .map_err(|e| err(&e))?;
        }
        if let Some(l) = limit {
            chart
                .draw_series(DashedLineSeries::new(
                    [(x0, l), (x1, l)],
                    8,
                    5,
                    FAIL.stroke_width(1),
                ))
                .map_err(|e| err(&e))?;
        }
        chart
            .draw_series(
                baseline
                    .iter()
                    .map(|&(x, y, c)| Circle::new((x, y), 6, c.stroke_width(1))),
            )
            .map_err(|e| err(&e))?;

        // The series: lines broken where a run has no value, so that a
        // missing run is not bridged over.
        let missing_y = y0 + (y1 - y0) * 0.03;
        for (controller, points) in &series {
            let colour = ctx.colour(controller);
            for segment in points.split(|p| p.y.is_none()) {
                let line: Vec<(f64, f64)> = segment
                    .iter()
                    .filter_map(|p| p.y.map(|y| (p.x, y)))
                    .collect();
                if line.len() > 1 {
                    chart
                        .draw_series(LineSeries::new(line, colour.stroke_width(2)))
                        .map_err(|e| err(&e))?;
                }
            }
            for p in points {
                match p.y {
                    Some(y) => {
                        chart
                            .draw_series([Circle::new((p.x, y), 4, colour.filled())])
                            .map_err(|e| err(&e))?;
                        if !p.run.status.passed() {
                            chart
                                .draw_series([Circle::new((p.x, y), 8, FAIL.stroke_width(2))])
                                .map_err(|e| err(&e))?;
                            chart
                                .draw_series([Cross::new((p.x, y), 5, FAIL.stroke_width(2))])
                                .map_err(|e| err(&e))?;
                        }
                    }
                    None => {
                        chart
                            .draw_series([TriangleMarker::new((p.x, missing_y), 6, FAIL.filled())])
                            .map_err(|e| err(&e))?;
                    }
                }
            }
        }
        if !has_values {
            plot_area
                .draw(&Text::new(
                    "no values to plot",
                    ((left + right) / 2, (top + bottom) / 2),
                    axis_text.pos(Pos::new(HPos::Center, VPos::Center)),
                ))
                .map_err(|e| err(&e))?;
        }
        chart
            .draw_series([Rectangle::new([(x0, y0), (x1, y1)], FRAME.stroke_width(1))])
            .map_err(|e| err(&e))?;

        draw_legend(&legend_area, &rows, &small).map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    Ok(svg.replacen(" xmlns=\"http://www.w3.org/2000/svg\"", "", 1))
}

/// The panel's name: `surface dry · emulation.load_transfer on`.
pub(crate) fn panel_caption(panel: &Panel<'_>) -> String {
    panel
        .keys
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(" · ")
}
