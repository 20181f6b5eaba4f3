//! `rig campaign report`: the runs' `result.json`s merged into the
//! campaign's results (written as `results.json` and `results.csv` by
//! `rig_campaign_results::file`), and the verdict.

use std::path::{Path, PathBuf};

use crate::baseline::BaselineComparison;
use crate::execute::RESULT_FILE;
use crate::plan::Plan;
use crate::results::{CampaignResults, RunResult, RunStatus, Timing};

#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("{path}: {message}")]
    BadResult { path: PathBuf, message: String },
}

/// Every planned run's result from its directory; a run with none is
/// `not_run`.
pub fn merge(plan: &Plan, dir: &Path, timing: Timing) -> Result<CampaignResults, MergeError> {
    let mut runs = Vec::with_capacity(plan.runs.len());
    for planned in &plan.runs {
        let path = dir.join(planned.dir()).join(RESULT_FILE);
        let result = match std::fs::read_to_string(&path) {
            Ok(text) => {
                let result: RunResult =
                    serde_json::from_str(&text).map_err(|e| MergeError::BadResult {
                        path: path.clone(),
                        message: e.to_string(),
                    })?;
                if result.id != planned.id {
                    return Err(MergeError::BadResult {
                        path,
                        message: format!(
                            "holds run `{}`, the plan has `{}` there",
                            result.id, planned.id
                        ),
                    });
                }
                result
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => RunResult {
                index: planned.index,
                id: planned.id.clone(),
                scenario: planned.scenario.clone(),
                params: planned.params.clone(),
                controller: planned.controller.clone(),
                surface: planned.surface.clone(),
                initial_speed_kmh: planned.initial_speed_kmh,
                load_transfer: planned.load_transfer,
                status: RunStatus::NotRun,
                failed: vec!["ran: no shard ran it".into()],
                metrics: None,
                error: None,
                dir: planned.dir(),
                plot: None,
                wall_s: 0.0,
            },
            Err(e) => {
                return Err(MergeError::BadResult {
                    path,
                    message: e.to_string(),
                });
            }
        };
        runs.push(result);
    }
    let timing = Timing {
        runs_wall_s: runs.iter().map(|r| r.wall_s).sum(),
        ..timing
    };
    Ok(CampaignResults {
        campaign: plan.campaign.clone(),
        runs,
        timing,
    })
}

/// The lines `rig campaign` prints at the end: the counts, then each run
/// that did not pass with why.
pub fn verdict_lines(results: &CampaignResults, baseline: Option<&BaselineComparison>) -> String {
    let count = |s: RunStatus| results.runs.iter().filter(|r| r.status == s).count();
    let mut text = format!(
        "campaign {}: {} runs, {} passed, {} failed, {} errored, {} not run",
        results.campaign.name,
        results.runs.len(),
        count(RunStatus::Pass),
        count(RunStatus::Fail),
        count(RunStatus::Error),
        count(RunStatus::NotRun),
    );
    if let Some(b) = baseline {
        text.push_str(&format!(
            ", {} regressions against {} (tolerance {} %)",
            b.regressions(),
            b.file,
            b.tolerance_pct
        ));
    }
    text.push('\n');
    for r in results.runs.iter().filter(|r| !r.status.passed()) {
        text.push_str(&format!(
            "  {} {}: {}\n",
            r.status.as_str().to_uppercase(),
            r.id,
            r.error.clone().unwrap_or_else(|| r.failed.join("; "))
        ));
    }
    if let Some(b) = baseline {
        for row in b.rows.iter().filter(|r| r.regression) {
            text.push_str(&format!("  REGRESSION {}: {}\n", row.id, row.note));
        }
    }
    text
}
