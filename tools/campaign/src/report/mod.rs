//! `report.html`: one self-contained page (plots inline as SVG, no script,
//! no fetch) that works offline and can be handed on.

use std::path::Path;

use crate::baseline::BaselineComparison;
use crate::results::CampaignResults;

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("writing {path}: {source}")]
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
    let _ = (results, baseline);
    todo!("report helper")
}

/// Writes `dir/report.html`.
pub fn write_report(
    results: &CampaignResults,
    baseline: Option<&BaselineComparison>,
    dir: &Path,
) -> Result<(), ReportError> {
    let html = render_html(results, baseline)?;
    let path = dir.join("report.html");
    std::fs::write(&path, html).map_err(|source| ReportError::Write {
        path: path.display().to_string(),
        source,
    })
}
