//! Drawing a root locus: real parts against the swept parameter, one labelled
//! line per trace, the stable half-plane shaded. Two panels: every trace, and a
//! zoom on the axis where the slow, nearly undamped modes decide stability.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::locus::Locus;

const STABLE_FILL: RGBColor = RGBColor(214, 240, 214);

pub fn draw_locus(locus: &Locus, path: &Path) -> Result<()> {
    rig_plot::fonts::register()?;
    let extension = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let size = (1100, 900);
    match extension.as_deref() {
        Some("svg") => draw(locus, SVGBackend::new(path, size).into_drawing_area()),
        Some("png") => draw(locus, BitMapBackend::new(path, size).into_drawing_area()),
        _ => bail!("--out {} must end in .svg or .png", path.display()),
    }
    .with_context(|| format!("drawing {}", path.display()))
}

fn draw<DB: DrawingBackend>(locus: &Locus, root: DrawingArea<DB, Shift>) -> Result<()> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e}");
    root.fill(&WHITE).map_err(err)?;
    let (top, bottom) = root.split_vertically(450);
    let (x0, x1) = match (locus.values.first(), locus.values.last()) {
        (Some(&a), Some(&b)) if a < b => (a, b),
        (Some(&a), Some(&b)) if a > b => (b, a),
        (Some(&a), _) => (a - 0.5 * a.abs().max(1.0), a + 0.5 * a.abs().max(1.0)),
        _ => bail!("empty sweep"),
    };
    let re = |t: &Vec<nalgebra::Complex<f64>>| t.iter().map(|e| e.re).collect::<Vec<f64>>();
    let all: Vec<f64> = locus.traces.iter().flat_map(re).collect();
    let (lo, hi) = bounds(&all);
    // The zoom shows the traces that stay within 100 1/s of the axis.
    let slow: Vec<f64> = locus
        .traces
        .iter()
        .map(re)
        .filter(|r| r.iter().all(|v| v.abs() < 100.0))
        .flatten()
        .collect();
    let zoom = slow.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-3) * 1.25;

    let mode = locus.mode.as_str();
    panel(
        &top,
        locus,
        (x0, x1),
        (lo, hi),
        &format!(
            "Real parts of the {mode}-mode eigenvalues vs {}",
            locus.param
        ),
    )
    .map_err(err)?;
    panel(
        &bottom,
        locus,
        (x0, x1),
        (-zoom, zoom),
        &format!("Zoom on the imaginary axis (|Re| < {zoom:.3} 1/s); shaded: stable"),
    )
    .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

fn bounds(values: &[f64]) -> (f64, f64) {
    let lo = values
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
        .min(0.0);
    let hi = values
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max)
        .max(0.0);
    let pad = 0.05 * (hi - lo).max(1e-3);
    (lo - pad, hi + pad)
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    locus: &Locus,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
    caption: &str,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(locus.param.as_str())
        .y_desc("Re(λ), 1/s")
        .draw()?;
    chart.draw_series(std::iter::once(Rectangle::new(
        [(x0, y0), (x1, 0.0_f64.min(y1))],
        STABLE_FILL.filled(),
    )))?;
    // The stability boundary.
    chart.draw_series(LineSeries::new(
        [(x0, 0.0), (x1, 0.0)],
        BLACK.stroke_width(1),
    ))?;
    for (i, trace) in locus.traces.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        // Only the parts inside this panel's range are drawn; a trace that
        // leaves it is broken, not pinned to the edge.
        let mut segments: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
        for (&x, e) in locus.values.iter().zip(trace) {
            if (y0..=y1).contains(&e.re) {
                if let Some(segment) = segments.last_mut() {
                    segment.push((x, e.re));
                }
            } else if segments.last().is_some_and(|s| !s.is_empty()) {
                segments.push(Vec::new());
            }
        }
        segments.retain(|s| !s.is_empty());
        if segments.is_empty() {
            continue;
        }
        let first = trace.first().copied().unwrap_or_default();
        let mut label = Some(format!(
            "trace {}: {:.4} {:+.4}i at start",
            i + 1,
            first.re,
            first.im
        ));
        for segment in segments {
            let series = chart.draw_series(LineSeries::new(segment, color.stroke_width(2)))?;
            if let Some(label) = label.take() {
                series.label(label).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
            }
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}
