//! `rig campaign report`: the runs' `result.json`s merged into
//! `results.json` and `results.csv`, beside `report.html` (which `rig-plot`
//! draws from `results.json`, read back by [`read_results`]).

use std::path::{Path, PathBuf};

use crate::baseline::BaselineComparison;
use crate::execute::RESULT_FILE;
use crate::plan::Plan;
use crate::results::{CampaignResults, RunResult, RunStatus, Timing};

#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("{path}: {message}")]
    BadResult { path: PathBuf, message: String },
    #[error("cannot write {path}: {message}")]
    Write { path: PathBuf, message: String },
    #[error("cannot read {path}: {message}")]
    Read { path: PathBuf, message: String },
}

/// The key of `results.json` that holds the baseline comparison.
const BASELINE_KEY: &str = "baseline";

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

/// Writes `results.json` (with the baseline comparison, if any, under
/// `baseline`) and `results.csv`.
pub fn write_results(
    results: &CampaignResults,
    baseline: Option<&BaselineComparison>,
    dir: &Path,
) -> Result<(), MergeError> {
    let path = dir.join("results.json");
    let mut value = serde_json::to_value(results).map_err(|e| MergeError::Write {
        path: path.clone(),
        message: e.to_string(),
    })?;
    if let Some(b) = baseline {
        value[BASELINE_KEY] = serde_json::to_value(b).map_err(|e| MergeError::Write {
            path: path.clone(),
            message: e.to_string(),
        })?;
    }
    let text = serde_json::to_string_pretty(&value).map_err(|e| MergeError::Write {
        path: path.clone(),
        message: e.to_string(),
    })?;
    std::fs::write(&path, format!("{text}\n")).map_err(|e| MergeError::Write {
        path,
        message: e.to_string(),
    })?;
    let path = dir.join("results.csv");
    write_csv(results, baseline, &path).map_err(|message| MergeError::Write { path, message })
}

/// `results.json` as [`write_results`] wrote it: the results and the
/// baseline comparison, if any. Every finite number reads back as the same `f64`
/// (serde_json's `float_roundtrip`), so what is drawn from the file is what
/// was drawn from the results in memory.
pub fn read_results(
    dir: &Path,
) -> Result<(CampaignResults, Option<BaselineComparison>), MergeError> {
    let path = dir.join("results.json");
    let bad = |message: String| MergeError::Read {
        path: path.clone(),
        message,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| bad(e.to_string()))?;
    let mut value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
    let baseline = value
        .as_object_mut()
        .and_then(|fields| fields.remove(BASELINE_KEY))
        .map(serde_json::from_value::<BaselineComparison>)
        .transpose()
        .map_err(|e| bad(format!("`{BASELINE_KEY}` is no baseline comparison: {e}")))?;
    let results =
        serde_json::from_value(value).map_err(|e| bad(format!("no campaign results: {e}")))?;
    Ok((results, baseline))
}

fn write_csv(
    results: &CampaignResults,
    baseline: Option<&BaselineComparison>,
    path: &Path,
) -> Result<(), String> {
    let mut csv = csv::Writer::from_path(path).map_err(|e| e.to_string())?;
    let axes: Vec<&str> = results
        .campaign
        .axes
        .iter()
        .map(|a| a.key.as_str())
        .collect();
    let mut header: Vec<String> = ["index", "id", "scenario"].map(String::from).to_vec();
    header.extend(axes.iter().map(|a| format!("axis:{a}")));
    header.extend(
        [
            "controller",
            "surface",
            "initial_speed_kmh",
            "load_transfer",
            "status",
            "failed",
            "stopping_distance_m",
            "ideal_stopping_distance_m",
            "distance_pct_of_ideal",
            "stop_time_s",
            "mean_decel_g",
            "max_slip_above_cutoff",
            "min_slip_above_cutoff",
            "wheel_locked_above_cutoff",
            "abs_cycles_per_s",
            "safety_trip",
            "test_outcome",
            "exit_code",
            "error",
            "wall_s",
        ]
        .map(String::from),
    );
    if baseline.is_some() {
        header.extend(
            [
                "baseline_distance_m",
                "baseline_diff_m",
                "baseline_diff_pct",
                "regression",
            ]
            .map(String::from),
        );
    }
    csv.write_record(&header).map_err(|e| e.to_string())?;
    let num = |v: Option<f64>| v.map_or_else(String::new, |v| v.to_string());
    for (i, r) in results.runs.iter().enumerate() {
        let m = r.metrics.as_ref();
        let mut row = vec![r.index.to_string(), r.id.clone(), r.scenario.clone()];
        row.extend(
            axes.iter()
                .map(|a| r.params.get(*a).cloned().unwrap_or_default()),
        );
        row.extend([
            r.controller.clone(),
            r.surface.clone(),
            r.initial_speed_kmh.to_string(),
            r.load_transfer.to_string(),
            r.status.as_str().to_owned(),
            r.failed.join("; "),
            num(m.and_then(|m| m.stopping_distance_m)),
            num(m.and_then(|m| m.ideal_stopping_distance_m)),
            num(m.and_then(|m| m.distance_pct_of_ideal)),
            num(m.and_then(|m| m.stop_time_s)),
            num(m.and_then(|m| m.mean_decel_g)),
            num(m.and_then(|m| m.max_slip_above_cutoff)),
            num(m.and_then(|m| m.min_slip_above_cutoff)),
            m.map_or_else(String::new, |m| m.wheel_locked_above_cutoff.to_string()),
            num(m.and_then(|m| m.abs_cycles_per_s)),
            m.and_then(|m| m.safety_trip.clone()).unwrap_or_default(),
            m.map_or_else(String::new, |m| m.test_outcome.clone()),
            m.map_or_else(String::new, |m| m.exit_code.to_string()),
            r.error.clone().unwrap_or_default(),
            r.wall_s.to_string(),
        ]);
        if let Some(b) = baseline {
            let row_b = b.rows.get(i).filter(|row| row.id == r.id);
            row.extend([
                num(row_b.and_then(|b| b.baseline_distance_m)),
                num(row_b.and_then(|b| b.diff_m)),
                num(row_b.and_then(|b| b.diff_pct)),
                row_b.map_or_else(String::new, |b| b.regression.to_string()),
            ]);
        }
        csv.write_record(&row).map_err(|e| e.to_string())?;
    }
    csv.flush().map_err(|e| e.to_string())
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
