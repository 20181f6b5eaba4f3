//! A campaign's `report.html`: one self-contained page (plots inline as
//! SVG, no script, no fetch) that works offline and can be handed on;
//! `rig-plot campaign DIR` writes it from `DIR/results.json`.
//!
//! The page follows from the results alone: no wall times, no date, every
//! iteration in a fixed order, so the same results give the same bytes (and
//! a campaign run in Slurm shards the same page as one run locally). Every
//! user-provided text is HTML-escaped; links are relative (a run's
//! directory and plot, beside the report).

use std::path::{Path, PathBuf};

use rig_campaign_results::baseline::BaselineComparison;
use rig_campaign_results::file::FileError;
use rig_campaign_results::results::{CampaignResults, RunResult};

mod axes;
mod html;
mod legend;
mod plots;
mod text;

#[cfg(test)]
mod tests;

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Results(#[from] FileError),
    /// Its cause is its `source()` alone, so that a chain names it once.
    #[error("writing {path}")]
    Write {
        path: String,
        source: std::io::Error,
    },
    #[error("drawing the plot of {what}: {message}")]
    Plot { what: String, message: String },
}

/// The page for `results` (and its comparison with a baseline). The same
/// results give the same bytes.
pub fn render_html(
    results: &CampaignResults,
    baseline: Option<&BaselineComparison>,
) -> Result<String, ReportError> {
    let mut runs: Vec<&RunResult> = results.runs.iter().collect();
    runs.sort_by_key(|r| r.index);
    let baseline_rows = baseline
        .map(|b| b.rows.iter().map(|r| (r.id.as_str(), r)).collect())
        .unwrap_or_default();
    html::Page {
        results,
        runs,
        baseline,
        baseline_rows,
    }
    .render()
}

/// Writes `dir/report.html` from `dir/results.json` (the results and the
/// baseline comparison `rig campaign` wrote there); its path.
pub fn write_report(dir: &Path) -> Result<PathBuf, ReportError> {
    let (results, baseline) = rig_campaign_results::file::read_results(dir)?;
    let html = render_html(&results, baseline.as_ref())?;
    let path = dir.join("report.html");
    std::fs::write(&path, html).map_err(|source| ReportError::Write {
        path: path.display().to_string(),
        source,
    })?;
    Ok(path)
}
