//! A braking test as the paper shows one (Figs. 9 and 10): stacked panels
//! on one time axis: dyno and wheel speed, load-cell force, actuator
//! position, brake pressure, slip. The braking interval is shaded in every
//! panel. `rig test`'s and the in-process runner's `plot.png`.

use std::ops::Range;
use std::path::Path;

use anyhow::{Context, Result};
use plotters::prelude::*;
use rig_analysis::summary::Summary;
use rig_config::RigConfig;
use rig_config::scenario::Scenario;
use rig_model::record::TickRecord;

mod render;

use render::draw_on;
use rig_msgs::ControllerKind;

use crate::fonts;

/// A plot file name that is neither `.png` nor `.svg`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--plot {0} must end in .png or .svg")]
pub struct UnknownFormat(pub String);

const WIDTH: u32 = 1400;
const TITLE_H: u32 = 96;
const PANEL_H: u32 = 310;
/// The bottom panel also carries the time axis labels.
const AXIS_H: u32 = 64;
const HEIGHT: u32 = TITLE_H + 5 * PANEL_H + AXIS_H;
const Y_LABEL_AREA: u32 = 110;

const BRAKING_FILL: RGBColor = RGBColor(255, 234, 196);
const DRUM: RGBColor = RGBColor(20, 20, 20);
const WHEEL: RGBColor = RGBColor(214, 39, 40);
const FORCE: RGBColor = RGBColor(31, 119, 180);
const POSITION: RGBColor = RGBColor(44, 160, 44);
const PRESSURE: RGBColor = RGBColor(214, 39, 40);
const SUPPLY: RGBColor = RGBColor(140, 140, 140);
const DEMAND: RGBColor = RGBColor(255, 127, 14);
const SLIP: RGBColor = RGBColor(148, 103, 189);
const GUIDE: RGBColor = RGBColor(110, 110, 110);

/// The plot file's format, from its extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Png,
    Svg,
}

impl Format {
    pub fn from_path(path: &Path) -> Result<Format, UnknownFormat> {
        let extension = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match extension.as_deref() {
            Some("png") => Ok(Format::Png),
            Some("svg") => Ok(Format::Svg),
            _ => Err(UnknownFormat(path.display().to_string())),
        }
    }
}

/// What the plot says about the run besides the traces.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotInfo {
    pub title: String,
    pub subtitle: String,
    /// Below this drum speed the ABS is off, km/h (ABS controllers only).
    pub abs_cutoff_kmh: Option<f64>,
    /// The slip the controller works to, with its name (ABS controllers only).
    pub slip_guide: Option<(f64, &'static str)>,
    /// The emulated mass's weight, N: the load cell's target is this plus W_T.
    pub emulated_weight_n: f64,
    pub load_transfer: bool,
}

impl PlotInfo {
    pub fn new(scenario: &Scenario, config: &RigConfig, summary: &Summary) -> Self {
        let controller = match scenario.controller {
            ControllerKind::None => "no wheel controller".to_owned(),
            kind if kind.is_abs() => format!("ABS controller {}", kind.as_str()),
            kind => format!("controller {}", kind.as_str()),
        };
        let title = format!(
            "{}: {controller}, {} surface, {} tracking, load transfer {}",
            scenario.name,
            summary.surface,
            summary.reference_mode,
            if summary.load_transfer { "on" } else { "off" }
        );
        let mut facts = vec![format!("from {:.0} km/h", scenario.initial_speed_kmh)];
        if let (Some(d), Some(t)) = (summary.stopping_distance_m, summary.stop_time_s) {
            facts.push(format!("stop {d:.2} m in {t:.2} s"));
        }
        if let Some(g) = summary.mean_decel_g {
            facts.push(format!("MFDD {g:.2} g"));
        }
        if let Some(c) = summary.abs_cycles_per_s {
            facts.push(format!("{c:.1} ABS cycles/s"));
        }
        if let Some(w) = summary.peak_load_transfer_n {
            facts.push(format!("peak W_T {w:.0} N"));
        }
        if summary.diverged {
            facts.push("DIVERGED".to_owned());
        }
        let subtitle = format!("{}  |  {}", scenario.description, facts.join(", "));
        let is_abs = scenario.controller.is_abs();
        PlotInfo {
            title,
            subtitle,
            abs_cutoff_kmh: is_abs.then_some(config.abs.cutoff_speed_m_per_s * 3.6),
            slip_guide: match scenario.controller {
                ControllerKind::RuleBased => {
                    Some((config.abs.rule_based.slip_threshold, "dump threshold"))
                }
                ControllerKind::SlipRegulator => {
                    Some((config.abs.slip_regulator.target_slip, "target slip"))
                }
                _ => None,
            },
            emulated_weight_n: config.emulated_mass_kg() * config.physics.gravity_m_per_s2,
            load_transfer: config.emulation.load_transfer,
        }
    }
}

/// Draws the run into `path`.
pub fn draw(records: &[TickRecord], info: &PlotInfo, path: &Path, format: Format) -> Result<()> {
    fonts::register()?;
    let size = (WIDTH, HEIGHT);
    match format {
        Format::Svg => draw_on(
            records,
            info,
            SVGBackend::new(path, size).into_drawing_area(),
        ),
        Format::Png => draw_on(
            records,
            info,
            BitMapBackend::new(path, size).into_drawing_area(),
        ),
    }
    .with_context(|| format!("drawing the plot {}", path.display()))
}

/// One trace of a panel.
struct Trace {
    label: String,
    color: RGBColor,
    width: u32,
    style: Stroke,
    points: Vec<(f64, f64)>,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Stroke {
    Solid,
    Dashed,
}

impl Trace {
    fn new(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Self {
        Trace {
            label: label.into(),
            color,
            width: 2,
            style: Stroke::Solid,
            points,
        }
    }

    fn dashed(mut self) -> Self {
        self.style = Stroke::Dashed;
        self
    }

    fn width(mut self, width: u32) -> Self {
        self.width = width;
        self
    }
}

struct Panel {
    y_desc: String,
    traces: Vec<Trace>,
    /// Always show 0 on the y axis.
    include_zero: bool,
    /// At least this much y range.
    min_span: f64,
}

fn series(records: &[TickRecord], f: impl Fn(&TickRecord) -> f64) -> Vec<(f64, f64)> {
    records.iter().map(|r| (r.time_s, f(r))).collect()
}

/// Time intervals during which `pred` holds, s.
fn intervals(
    records: &[TickRecord],
    period_s: f64,
    pred: impl Fn(&TickRecord) -> bool,
) -> Vec<Range<f64>> {
    let mut out: Vec<Range<f64>> = Vec::new();
    let mut open: Option<f64> = None;
    for r in records {
        match (pred(r), open) {
            (true, None) => open = Some(r.time_s),
            (false, Some(start)) => {
                out.push(start..r.time_s);
                open = None;
            }
            _ => {}
        }
    }
    if let (Some(start), Some(last)) = (open, records.last()) {
        out.push(start..last.time_s + period_s);
    }
    out
}

fn panels(records: &[TickRecord], info: &PlotInfo) -> Vec<Panel> {
    let kmh = |v: f64| v * 3.6;
    let mut speed = vec![
        Trace::new(
            "dyno (drum) speed",
            DRUM,
            series(records, |r| kmh(r.drum_speed_m_per_s)),
        ),
        Trace::new(
            "wheel speed ωr",
            WHEEL,
            series(records, |r| kmh(r.wheel_speed_m_per_s)),
        ),
    ];
    if let Some(cutoff) = info.abs_cutoff_kmh {
        speed.push(
            Trace::new(
                format!("ABS cut-off {cutoff:.1} km/h"),
                GUIDE,
                horizontal(records, cutoff),
            )
            .width(1)
            .dashed(),
        );
    }

    let target_label = if info.load_transfer {
        "steady state (M_sprung − M_AP) g + W_T"
    } else {
        "steady state (M_sprung − M_AP) g"
    };
    let force = vec![
        Trace::new("load cell", FORCE, series(records, |r| r.load_cell_force_n)),
        Trace::new(
            target_label,
            GUIDE,
            series(records, |r| info.emulated_weight_n + r.load_transfer_n),
        )
        .dashed(),
    ];

    let (z0, e0) = records.first().map_or((0.0, 0.0), |r| {
        (r.actuator_position_m, r.emulated_position_m)
    });
    let position = vec![
        Trace::new(
            "actuator Z_SP",
            POSITION,
            series(records, |r| (r.actuator_position_m - z0) * 1e3),
        ),
        Trace::new(
            "emulated sprung mass Z*",
            GUIDE,
            series(records, |r| (r.emulated_position_m - e0) * 1e3),
        )
        .dashed(),
    ];

    let mut pressure = vec![
        Trace::new(
            "supply (brake robot)",
            SUPPLY,
            series(records, |r| r.supply_pressure_bar),
        )
        .dashed(),
        Trace::new(
            "wheel cylinder",
            PRESSURE,
            series(records, |r| r.brake_pressure_bar),
        ),
    ];
    if records.iter().any(|r| r.pressure_demand_bar.is_finite()) {
        pressure.push(
            Trace::new(
                "controller demand",
                DEMAND,
                series(records, |r| r.pressure_demand_bar),
            )
            .width(1),
        );
    }

    let mut slip = vec![Trace::new(
        "slip (from measured speeds)",
        SLIP,
        series(records, |r| r.slip),
    )];
    if let Some((value, name)) = info.slip_guide {
        slip.push(
            Trace::new(format!("{name} {value}"), GUIDE, horizontal(records, value))
                .width(1)
                .dashed(),
        );
    }

    vec![
        Panel {
            y_desc: "speed, km/h".to_owned(),
            traces: speed,
            include_zero: true,
            min_span: 1.0,
        },
        Panel {
            y_desc: "load-cell force, N".to_owned(),
            traces: force,
            include_zero: false,
            min_span: 50.0,
        },
        Panel {
            y_desc: "actuator position, mm (rel. t = 0)".to_owned(),
            traces: position,
            include_zero: false,
            min_span: 1.0,
        },
        Panel {
            y_desc: "brake pressure, bar".to_owned(),
            traces: pressure,
            include_zero: true,
            min_span: 5.0,
        },
        Panel {
            y_desc: "slip".to_owned(),
            traces: slip,
            include_zero: true,
            min_span: 0.1,
        },
    ]
}

fn horizontal(records: &[TickRecord], y: f64) -> Vec<(f64, f64)> {
    match (records.first(), records.last()) {
        (Some(a), Some(b)) => vec![(a.time_s, y), (b.time_s, y)],
        _ => Vec::new(),
    }
}

/// The y range holding every finite value, padded.
fn y_range(panel: &Panel) -> Range<f64> {
    let (mut lo, mut hi) = panel
        .traces
        .iter()
        .flat_map(|t| t.points.iter().map(|p| p.1))
        .filter(|y| y.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| {
            (lo.min(y), hi.max(y))
        });
    if !lo.is_finite() {
        (lo, hi) = (0.0, 0.0);
    }
    if panel.include_zero {
        lo = lo.min(0.0);
        hi = hi.max(0.0);
    }
    if hi - lo < panel.min_span {
        let mid = 0.5 * (hi + lo);
        let half = 0.5 * panel.min_span;
        (lo, hi) = if panel.include_zero && lo >= 0.0 {
            (0.0, hi.max(panel.min_span))
        } else {
            (mid - half, mid + half)
        };
    }
    let pad = 0.06 * (hi - lo);
    (lo - pad)..(hi + pad)
}
