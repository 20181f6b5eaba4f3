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

/// The campaign's wall time and its rate, counting only the runs made
/// (those that ran to their end): a campaign stopped after 17 of 48 runs
/// made 17 in its time, not 48. None without a wall time.
pub fn rate_line(results: &CampaignResults) -> Option<String> {
    let wall_s = results.timing.campaign_wall_s?;
    let made = results
        .runs
        .iter()
        .filter(|r| r.status != RunStatus::NotRun)
        .count();
    let planned = results.runs.len();
    let of = if made == planned {
        String::new()
    } else {
        format!(" ({made} of {planned} runs made)")
    };
    Some(format!(
        "wall time {wall_s:.1} s, {:.1} runs/min{of} at {} jobs\n",
        made as f64 / wall_s * 60.0,
        results.timing.jobs.unwrap_or(1)
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::results::{CampaignInfo, Criteria, Runner};

    fn run(index: usize, status: RunStatus) -> RunResult {
        RunResult {
            index,
            id: format!("{index:04}-abs-stop"),
            scenario: "abs-stop".into(),
            params: Default::default(),
            controller: "rule_based".into(),
            surface: "dry".into(),
            initial_speed_kmh: 100.0,
            load_transfer: false,
            status,
            failed: Vec::new(),
            metrics: None,
            error: None,
            dir: format!("runs/{index:04}-abs-stop"),
            plot: None,
            wall_s: 0.2,
        }
    }

    fn campaign(runs: Vec<RunResult>, wall_s: Option<f64>) -> CampaignResults {
        CampaignResults {
            campaign: CampaignInfo {
                name: "rate".into(),
                description: String::new(),
                file: "rate.toml".into(),
                file_text: String::new(),
                git_revision: "unknown".into(),
                runner: Runner::Set,
                axes: Vec::new(),
                criteria: Criteria::default(),
                baseline_tolerance_pct: 2.0,
            },
            runs,
            timing: Timing {
                campaign_wall_s: wall_s,
                jobs: Some(2),
                ..Timing::default()
            },
        }
    }

    #[test]
    fn a_campaign_stopped_after_17_of_48_runs_counts_17_runs_in_its_rate() {
        // 17 made (passed, failed or errored: each ran to its end), 31 not.
        let runs = (0..48)
            .map(|i| {
                let status = match i {
                    0..=14 => RunStatus::Pass,
                    15 => RunStatus::Fail,
                    16 => RunStatus::Error,
                    _ => RunStatus::NotRun,
                };
                run(i, status)
            })
            .collect();
        let line = rate_line(&campaign(runs, Some(6.0))).expect("a wall time");
        // 17 runs in 6 s: 170 a minute (48 would have been 480).
        assert_eq!(
            line,
            "wall time 6.0 s, 170.0 runs/min (17 of 48 runs made) at 2 jobs\n"
        );
    }

    #[test]
    fn a_campaign_that_made_every_run_reports_its_rate_plainly_and_none_without_a_wall_time() {
        let runs: Vec<RunResult> = (0..4).map(|i| run(i, RunStatus::Pass)).collect();
        assert_eq!(
            rate_line(&campaign(runs.clone(), Some(2.0))).as_deref(),
            Some("wall time 2.0 s, 120.0 runs/min at 2 jobs\n")
        );
        assert_eq!(rate_line(&campaign(runs, None)), None);
        let none_made = vec![run(0, RunStatus::NotRun)];
        assert_eq!(
            rate_line(&campaign(none_made, Some(1.0))).as_deref(),
            Some("wall time 1.0 s, 0.0 runs/min (0 of 1 runs made) at 2 jobs\n")
        );
    }
}
