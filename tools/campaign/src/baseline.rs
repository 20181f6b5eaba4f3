//! `--baseline OTHER/results.json`: each run against the same run of an
//! earlier campaign.

use serde::{Deserialize, Serialize};

use crate::results::{CampaignResults, RunStatus};

/// The comparison of a campaign's results with a baseline's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineComparison {
    /// The baseline's results file, as given.
    pub file: String,
    pub baseline_git_revision: String,
    /// A run is a regression when its stopping distance grew by more than
    /// this, % of the baseline's, or when it passed in the baseline and
    /// fails now.
    pub tolerance_pct: f64,
    /// One row per run of the current campaign, in its order.
    pub rows: Vec<BaselineRow>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineRow {
    /// The current run's id.
    pub id: String,
    /// The baseline run with the same scenario and axis labels, if any.
    pub baseline_id: Option<String>,
    pub baseline_status: Option<RunStatus>,
    pub status: RunStatus,
    pub baseline_distance_m: Option<f64>,
    pub distance_m: Option<f64>,
    pub diff_m: Option<f64>,
    /// (current - baseline) / baseline, %.
    pub diff_pct: Option<f64>,
    pub regression: bool,
    /// Why it is a regression, or what is missing (`not in the baseline`).
    pub note: String,
}

impl BaselineComparison {
    pub fn regressions(&self) -> usize {
        self.rows.iter().filter(|r| r.regression).count()
    }
}

/// Compares `current` with `baseline` run by run, matching runs by scenario
/// and axis labels (not by index or id, so a campaign that gained an axis
/// value still matches the runs it shares with the baseline).
pub fn compare(
    current: &CampaignResults,
    baseline: &CampaignResults,
    baseline_file: &str,
) -> BaselineComparison {
    let _ = (current, baseline, baseline_file);
    todo!("report helper")
}
