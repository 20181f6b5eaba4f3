//! The plots' legend: its items, wrapped into rows to the plot's width and
//! drawn by hand like every text of the plots (see [`super::plots`]).

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::plots::{
    CHAR_PX, FAIL, IDEAL, LEGEND_ROW_PX, MARGIN_LEFT_PX, MARGIN_RIGHT_PX, WIDTH_PX,
};

/// One entry of a plot's legend.
pub(super) enum LegendItem {
    Series(String, RGBColor),
    Dashed(String, RGBColor),
    Baseline,
    Failed,
    Missing,
}

impl LegendItem {
    fn text(&self) -> &str {
        match self {
            LegendItem::Series(t, _) | LegendItem::Dashed(t, _) => t,
            LegendItem::Baseline => "baseline",
            LegendItem::Failed => "did not pass",
            LegendItem::Missing => "no value (error, not run, no stop)",
        }
    }

    /// Its width, px: the symbol, the text (roughly) and a gap.
    fn width_px(&self) -> u32 {
        28 + CHAR_PX * self.text().chars().count() as u32 + 18
    }
}

/// The legend's items, row by row, wrapped to the plot's width.
pub(super) fn legend_rows(items: &[LegendItem]) -> Vec<Vec<&LegendItem>> {
    let usable = WIDTH_PX - MARGIN_LEFT_PX - MARGIN_RIGHT_PX;
    let mut rows: Vec<Vec<&LegendItem>> = Vec::new();
    let mut used = 0;
    for item in items {
        let w = item.width_px();
        match rows.last_mut() {
            Some(row) if used + w <= usable => {
                row.push(item);
                used += w;
            }
            _ => {
                rows.push(vec![item]);
                used = w;
            }
        }
    }
    rows
}

pub(super) fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    rows: &[Vec<&LegendItem>],
    text: &TextStyle<'_>,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let text = text.pos(Pos::new(HPos::Left, VPos::Center));
    for (r, row) in rows.iter().enumerate() {
        let y = (LEGEND_ROW_PX as i32) * r as i32 + LEGEND_ROW_PX as i32 / 2;
        let mut x = MARGIN_LEFT_PX as i32;
        for item in row {
            match item {
                LegendItem::Series(_, c) => {
                    area.draw(&PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2)))?;
                    area.draw(&Circle::new((x + 10, y), 4, c.filled()))?;
                }
                LegendItem::Dashed(_, c) => {
                    area.draw(&PathElement::new([(x, y), (x + 7, y)], c.stroke_width(1)))?;
                    area.draw(&PathElement::new(
                        [(x + 13, y), (x + 20, y)],
                        c.stroke_width(1),
                    ))?;
                }
                LegendItem::Baseline => {
                    area.draw(&Circle::new((x + 10, y), 6, IDEAL.stroke_width(1)))?;
                }
                LegendItem::Failed => {
                    area.draw(&Circle::new((x + 10, y), 7, FAIL.stroke_width(2)))?;
                    area.draw(&Cross::new((x + 10, y), 4, FAIL.stroke_width(2)))?;
                }
                LegendItem::Missing => {
                    area.draw(&TriangleMarker::new((x + 10, y), 6, FAIL.filled()))?;
                }
            }
            area.draw(&Text::new(
                item.text().to_owned(),
                (x + 28, y),
                text.clone(),
            ))?;
            x += item.width_px() as i32;
        }
    }
    Ok(())
}
