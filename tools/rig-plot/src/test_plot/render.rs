//! Drawing the panels: axes, traces (decimated to the pixel columns, split
//! at non-finite values), the shaded braking interval and the legends.

use std::ops::Range;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{
    AXIS_H, BRAKING_FILL, PANEL_H, Panel, PlotData, PlotInfo, Stroke, TITLE_H, Y_LABEL_AREA,
    panels, y_range,
};
use anyhow::{Result, anyhow};

pub(crate) fn draw_on<DB: DrawingBackend>(
    records: &PlotData,
    info: &PlotInfo,
    root: DrawingArea<DB, Shift>,
) -> Result<()> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e}");
    root.fill(&WHITE).map_err(err)?;
    let period_s = records.period_s();
    let t_end = records.last_time_s.map_or(1.0, |t| t + period_s).max(1e-3);
    let braking = records.braking();

    let (title, body) = root.split_vertically(TITLE_H);
    crate::fonts::draw_title(&title, &info.title, &info.subtitle).map_err(err)?;

    let breaks: Vec<u32> = (1..5).map(|i| i * PANEL_H).collect();
    let areas = body.split_by_breakpoints([] as [u32; 0], breaks);
    let panels = panels(records, info);
    let last = panels.len() - 1;
    for (i, (panel, area)) in panels.iter().zip(&areas).enumerate() {
        draw_panel(area, panel, 0.0..t_end, &braking, i == last, i == 0).map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    x: Range<f64>,
    braking: &[Range<f64>],
    bottom: bool,
    label_braking: bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    // A legend strip above each panel keeps the legend off the traces.
    let (legend, plot) = area.split_vertically(LEGEND_H);
    let y = y_range(panel);
    let mut chart = ChartBuilder::on(&plot)
        .margin_left(MARGIN_LEFT)
        .margin_right(24)
        .margin_top(0)
        .margin_bottom(if bottom { 8 } else { 4 })
        .x_label_area_size(if bottom { AXIS_H } else { 0 })
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x.clone(), y.clone())?;

    // The braking interval first, under the grid and traces.
    chart.draw_series(braking.iter().map(|span| {
        Rectangle::new(
            [(span.start, y.start), (span.end, y.end)],
            BRAKING_FILL.filled(),
        )
    }))?;

    // Enough decimals for the tick step, no more: 100, 2.5, 0.25.
    let decimals = decimals_for(y.end - y.start);
    let y_format = move |v: &f64| {
        let text = format!("{v:.decimals$}");
        // A tick a rounding error below zero is zero, not "-0.0".
        match text.strip_prefix('-') {
            Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_owned(),
            _ => text,
        }
    };
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(panel.y_desc.as_str())
        .y_label_formatter(&y_format)
        .label_style(("sans-serif", 18))
        .axis_desc_style(("sans-serif", 20))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(200, 200, 200))
        .y_labels(6)
        .x_labels(16);
    if bottom {
        mesh.x_desc("time, s");
    } else {
        mesh.x_label_formatter(&|_| String::new());
    }
    mesh.draw()?;

    for trace in &panel.traces {
        let style = trace.color.stroke_width(trace.width);
        for segment in finite_segments(&trace.points) {
            let segment = decimate(&segment, &x, PLOT_COLUMNS);
            match trace.style {
                Stroke::Solid => {
                    let pixels: Vec<(i32, i32)> =
                        segment.iter().map(|p| chart.backend_coord(p)).collect();
                    for run in smooth_runs(&segment, &pixels) {
                        chart.draw_series(std::iter::once(PathElement::new(run, style)))?;
                    }
                    continue;
                }
                Stroke::Dashed => chart.draw_series(DashedLineSeries::new(segment, 8, 5, style))?,
            };
        }
    }

    let mut entries: Vec<(Sample, &str)> = Vec::new();
    if label_braking && !braking.is_empty() {
        entries.push((Sample::Fill(BRAKING_FILL), "brake applied"));
    }
    for trace in &panel.traces {
        let sample = match trace.style {
            Stroke::Solid => Sample::Line(trace.color, trace.width),
            Stroke::Dashed => Sample::Dashed(trace.color, trace.width),
        };
        entries.push((sample, trace.label.as_str()));
    }
    draw_legend(&legend, &entries)
}

const LEGEND_H: u32 = 30;
const MARGIN_LEFT: u32 = 12;

#[derive(Clone, Copy)]
enum Sample {
    Line(RGBColor, u32),
    Dashed(RGBColor, u32),
    Fill(RGBColor),
}

/// One row of legend entries, left to right from the plot's left edge.
fn draw_legend<DB: DrawingBackend>(
    strip: &DrawingArea<DB, Shift>,
    entries: &[(Sample, &str)],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let font = ("sans-serif", 18).into_font();
    let text = TextStyle::from(font).pos(Pos::new(HPos::Left, VPos::Center));
    let y = (LEGEND_H / 2) as i32;
    let mut x = (MARGIN_LEFT + Y_LABEL_AREA) as i32 + 4;
    for (sample, label) in entries {
        match *sample {
            Sample::Line(color, width) => {
                strip.draw(&PathElement::new(
                    vec![(x, y), (x + 30, y)],
                    color.stroke_width(width.max(2)),
                ))?;
            }
            Sample::Dashed(color, width) => {
                for dash in [0, 12, 24] {
                    strip.draw(&PathElement::new(
                        vec![(x + dash, y), (x + dash + 7, y)],
                        color.stroke_width(width.max(2)),
                    ))?;
                }
            }
            Sample::Fill(color) => {
                strip.draw(&Rectangle::new(
                    [(x, y - 8), (x + 30, y + 8)],
                    color.filled(),
                ))?;
            }
        }
        strip.draw_text(label, &text, (x + 38, y))?;
        let (w, _) = strip.estimate_text_size(label, &text)?;
        x += 38 + w as i32 + 36;
    }
    Ok(())
}

/// Decimals that tell ~6 ticks over `span` apart.
fn decimals_for(span: f64) -> usize {
    let step = span / 6.0;
    if !step.is_finite() || step >= 5.0 {
        0
    } else {
        (-(step.log10().floor()) + 0.5).max(0.0) as usize
    }
}

/// Runs of finite points; a NaN or infinite value breaks the line.
fn finite_segments(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut current: Vec<(f64, f64)> = Vec::new();
    for &p in points {
        if p.1.is_finite() {
            current.push(p);
        } else if !current.is_empty() {
            out.push(std::mem::take(&mut current));
        }
    }
    if !current.is_empty() {
        out.push(current);
    }
    out
}

/// Horizontal resolution the traces are reduced to before drawing. Plotters
/// draws a wide line segment by segment; at several points per pixel the
/// overlapping joints make a smooth line look thick and ragged.
pub(super) const PLOT_COLUMNS: usize = 640;

/// Keeps, in each of `columns` time buckets, the first, lowest, highest and
/// last point (in time order), so no peak or step is lost.
fn decimate(points: &[(f64, f64)], x: &Range<f64>, columns: usize) -> Vec<(f64, f64)> {
    if points.len() <= 2 * columns {
        return points.to_vec();
    }
    let span = (x.end - x.start).max(f64::MIN_POSITIVE);
    let bucket = |t: f64| ((t - x.start) / span * columns as f64).floor() as i64;
    let mut out = Vec::with_capacity(4 * columns);
    let mut start = 0;
    while start < points.len() {
        let b = bucket(points[start].0);
        let mut end = start + 1;
        while end < points.len() && bucket(points[end].0) == b {
            end += 1;
        }
        let group = &points[start..end];
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in group.iter().enumerate() {
            if p.1 < group[lo].1 {
                lo = i;
            }
            if p.1 > group[hi].1 {
                hi = i;
            }
        }
        let mut keep = [0, lo.min(hi), lo.max(hi), group.len() - 1];
        keep.sort_unstable();
        let mut last = None;
        for k in keep {
            if last != Some(k) {
                out.push(group[k]);
                last = Some(k);
            }
        }
        start = end;
    }
    out
}

/// Splits a polyline where it turns by more than 60 degrees on screen.
///
/// Plotters fills a wide line as one polygon round the whole path; where the
/// path doubles back (a step, a spike, a column of decimated points) that
/// polygon crosses itself and leaves gaps or draws spikes. Each run turns
/// gently, so its polygon is clean; neighbouring runs share their end point.
fn smooth_runs(points: &[(f64, f64)], pixels: &[(i32, i32)]) -> Vec<Vec<(f64, f64)>> {
    let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut run: Vec<(f64, f64)> = Vec::new();
    let mut last_pixel: Option<(i32, i32)> = None;
    let mut heading: Option<(f64, f64)> = None;
    for (&p, &px) in points.iter().zip(pixels) {
        let Some(prev) = last_pixel else {
            run.push(p);
            last_pixel = Some(px);
            continue;
        };
        if px == prev {
            continue;
        }
        let d = (f64::from(px.0 - prev.0), f64::from(px.1 - prev.1));
        let len = d.0.hypot(d.1);
        let d = (d.0 / len, d.1 / len);
        if let Some(h) = heading
            && h.0 * d.0 + h.1 * d.1 < 0.5
            && let Some(&corner) = run.last()
        {
            runs.push(std::mem::replace(&mut run, vec![corner]));
        }
        run.push(p);
        heading = Some(d);
        last_pixel = Some(px);
    }
    if run.len() == 1 {
        // A single point: a dot of the line's width.
        run.push(run[0]);
    }
    if !run.is_empty() {
        runs.push(run);
    }
    runs
}
