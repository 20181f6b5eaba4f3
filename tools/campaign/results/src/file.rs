//! The campaign's files: `results.json` (the results, and under `baseline`
//! the comparison with a baseline) and `results.csv` (one row per run),
//! written by `rig campaign`, read back by `rig-plot campaign` for the
//! report.

use std::path::{Path, PathBuf};

use crate::baseline::BaselineComparison;
use crate::results::CampaignResults;

#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("cannot write {path}: {message}")]
    Write { path: PathBuf, message: String },
    #[error("cannot read {path}: {message}")]
    Read { path: PathBuf, message: String },
}

/// The key of `results.json` that holds the baseline comparison.
const BASELINE_KEY: &str = "baseline";

/// Writes `results.json` (with the baseline comparison, if any, under
/// `baseline`) and `results.csv`.
pub fn write_results(
    results: &CampaignResults,
    baseline: Option<&BaselineComparison>,
    dir: &Path,
) -> Result<(), FileError> {
    let path = dir.join("results.json");
    let mut value = serde_json::to_value(results).map_err(|e| FileError::Write {
        path: path.clone(),
        message: e.to_string(),
    })?;
    if let Some(b) = baseline {
        value[BASELINE_KEY] = serde_json::to_value(b).map_err(|e| FileError::Write {
            path: path.clone(),
            message: e.to_string(),
        })?;
    }
    let text = serde_json::to_string_pretty(&value).map_err(|e| FileError::Write {
        path: path.clone(),
        message: e.to_string(),
    })?;
    std::fs::write(&path, format!("{text}\n")).map_err(|e| FileError::Write {
        path,
        message: e.to_string(),
    })?;
    let path = dir.join("results.csv");
    write_csv(results, baseline, &path).map_err(|message| FileError::Write { path, message })
}

/// `results.json` as [`write_results`] wrote it: the results and the
/// baseline comparison, if any. Every finite number reads back as the same `f64`
/// (serde_json's `float_roundtrip`), so what is drawn from the file is what
/// was drawn from the results in memory.
pub fn read_results(
    dir: &Path,
) -> Result<(CampaignResults, Option<BaselineComparison>), FileError> {
    let path = dir.join("results.json");
    let bad = |message: String| FileError::Read {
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

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::baseline::compare;
    use crate::results::{
        AxisInfo, CampaignInfo, Criteria, RunMetrics, RunResult, RunStatus, Runner, Timing,
    };

    fn results(distance_m: f64) -> CampaignResults {
        let id = "0000-abs-stop-dry".to_owned();
        CampaignResults {
            campaign: CampaignInfo {
                name: "c".to_owned(),
                description: String::new(),
                file: "c.toml".to_owned(),
                file_text: "name = \"c\"\n".to_owned(),
                git_revision: "v1".to_owned(),
                runner: Runner::InProcess,
                axes: vec![AxisInfo {
                    key: "surface".to_owned(),
                    labels: vec!["dry".to_owned()],
                }],
                criteria: Criteria::default(),
                baseline_tolerance_pct: 2.0,
            },
            runs: vec![RunResult {
                index: 0,
                id: id.clone(),
                scenario: "abs-stop".to_owned(),
                params: BTreeMap::from([("surface".to_owned(), "dry".to_owned())]),
                controller: "rule_based".to_owned(),
                surface: "dry".to_owned(),
                initial_speed_kmh: 100.0,
                load_transfer: false,
                status: RunStatus::Pass,
                failed: Vec::new(),
                metrics: Some(RunMetrics {
                    stopping_distance_m: Some(distance_m),
                    ideal_stopping_distance_m: Some(distance_m / 1.07),
                    distance_pct_of_ideal: Some(107.0),
                    stop_time_s: Some(2.0 / 3.0),
                    mean_decel_g: Some(0.1 + 0.2),
                    max_slip_above_cutoff: Some(0.16),
                    min_slip_above_cutoff: None,
                    wheel_locked_above_cutoff: false,
                    abs_cycles_per_s: Some(11.0),
                    safety_trip: None,
                    safe_stop: None,
                    test_outcome: "completed".to_owned(),
                    exit_code: 0,
                }),
                error: None,
                dir: format!("runs/{id}"),
                plot: Some(format!("runs/{id}/plot.png")),
                wall_s: 1.5,
            }],
            timing: Timing::default(),
        }
    }

    #[test]
    fn results_json_reads_back_as_the_results_and_the_comparison_written() {
        let dir = tempfile::tempdir().expect("tempdir");
        let current = results(36.561_234_567_891_23);
        write_results(&current, None, dir.path()).expect("written");
        assert_eq!(
            read_results(dir.path()).expect("read"),
            (current.clone(), None)
        );
        let comparison = compare(&current, &results(35.0 / 1.03), "old/results.json");
        write_results(&current, Some(&comparison), dir.path()).expect("written");
        assert_eq!(
            read_results(dir.path()).expect("read"),
            (current, Some(comparison))
        );
        assert!(dir.path().join("results.csv").is_file());
    }

    #[test]
    fn a_file_that_is_no_results_is_named_with_what_is_wrong() {
        let dir = tempfile::tempdir().expect("tempdir");
        let missing = read_results(dir.path()).expect_err("no file");
        assert!(missing.to_string().contains("results.json"), "{missing}");
        std::fs::write(dir.path().join("results.json"), "{\"runs\": []}").expect("write");
        let text = read_results(dir.path())
            .expect_err("no campaign")
            .to_string();
        assert!(text.contains("results.json"), "{text}");
        assert!(text.contains("no campaign results"), "{text}");
        assert!(text.contains("missing field `campaign`"), "{text}");
    }
}
