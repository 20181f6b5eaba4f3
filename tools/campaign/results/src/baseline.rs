//! `--baseline OTHER/results.json`: each run against the same run of an
//! earlier campaign.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::results::{CampaignResults, RunResult, RunStatus};

/// The note of a run the baseline has no match for.
pub const NOT_IN_BASELINE: &str = "not in the baseline";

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
    /// The baseline's runs no current run matches (by id, in the baseline's
    /// order): what the campaign no longer tests.
    #[serde(default)]
    pub baseline_only: Vec<String>,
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

    /// The current runs the baseline has no match for.
    pub fn not_in_baseline(&self) -> usize {
        self.rows.iter().filter(|r| r.baseline_id.is_none()).count()
    }

    /// The row of the current run `id`.
    pub fn row(&self, id: &str) -> Option<&BaselineRow> {
        self.rows.iter().find(|r| r.id == id)
    }
}

/// Compares `current` with `baseline` run by run, matching runs by scenario
/// and axis labels (not by index or id, so a campaign that gained an axis
/// value still matches the runs it shares with the baseline), with the
/// current campaign's `baseline_tolerance_pct`.
pub fn compare(
    current: &CampaignResults,
    baseline: &CampaignResults,
    baseline_file: &str,
) -> BaselineComparison {
    compare_with_tolerance(
        current,
        baseline,
        baseline_file,
        current.campaign.baseline_tolerance_pct,
    )
}

/// [`compare`] with a given tolerance, % of the baseline's distance. A
/// tolerance that is not a number counts as 0 (the strictest), so that a bad
/// value cannot hide regressions.
pub fn compare_with_tolerance(
    current: &CampaignResults,
    baseline: &CampaignResults,
    baseline_file: &str,
    tolerance_pct: f64,
) -> BaselineComparison {
    let tolerance_pct = if tolerance_pct.is_nan() {
        0.0
    } else {
        tolerance_pct
    };
    // Keyed by (scenario, axis labels); the first run of a key wins, in
    // index order, should a baseline hold the same run twice.
    let mut by_key: BTreeMap<RunKey<'_>, &RunResult> = BTreeMap::new();
    for run in sorted(&baseline.runs) {
        by_key.entry(key(run)).or_insert(run);
    }
    let mut matched: BTreeMap<RunKey<'_>, ()> = BTreeMap::new();
    let rows = sorted(&current.runs)
        .map(|run| {
            let k = key(run);
            let base = by_key.get(&k).copied();
            if base.is_some() {
                matched.insert(k, ());
            }
            row(run, base, tolerance_pct)
        })
        .collect();
    let baseline_only = by_key
        .iter()
        .filter(|(k, _)| !matched.contains_key(*k))
        .map(|(_, run)| (run.index, run.id.clone()))
        .collect::<BTreeMap<_, _>>()
        .into_values()
        .collect();
    BaselineComparison {
        file: baseline_file.to_owned(),
        baseline_git_revision: baseline.campaign.git_revision.clone(),
        tolerance_pct,
        rows,
        baseline_only,
    }
}

type RunKey<'a> = (&'a str, &'a BTreeMap<String, String>);

fn key(run: &RunResult) -> RunKey<'_> {
    (run.scenario.as_str(), &run.params)
}

/// The runs in index order (they are, in a well-formed file; a hand-edited
/// or merged one may not be).
fn sorted(runs: &[RunResult]) -> impl Iterator<Item = &RunResult> {
    let mut v: Vec<&RunResult> = runs.iter().collect();
    v.sort_by_key(|r| r.index);
    v.into_iter()
}

/// A run's stopping distance, when it has a usable one.
pub(crate) fn distance_m(run: &RunResult) -> Option<f64> {
    run.metrics
        .as_ref()
        .and_then(|m| m.stopping_distance_m)
        .filter(|d| d.is_finite())
}

fn row(run: &RunResult, base: Option<&RunResult>, tolerance_pct: f64) -> BaselineRow {
    let distance = distance_m(run);
    let Some(base) = base else {
        return BaselineRow {
            id: run.id.clone(),
            baseline_id: None,
            baseline_status: None,
            status: run.status,
            baseline_distance_m: None,
            distance_m: distance,
            diff_m: None,
            diff_pct: None,
            regression: false,
            note: NOT_IN_BASELINE.to_owned(),
        };
    };
    let base_distance = distance_m(base);
    let diff_m = match (distance, base_distance) {
        (Some(d), Some(b)) => Some(d - b),
        _ => None,
    };
    let diff_pct = match (diff_m, base_distance) {
        (Some(diff), Some(b)) if b > 0.0 => Some(diff / b * 100.0),
        _ => None,
    };

    let mut regressions = Vec::new();
    let mut notes = Vec::new();
    if base.status.passed() && !run.status.passed() {
        regressions.push(format!(
            "passed in the baseline, {} now",
            status_words(run.status)
        ));
    } else if !base.status.passed() && run.status.passed() {
        notes.push(format!(
            "{} in the baseline, passes now",
            status_words(base.status)
        ));
    }
    match (base_distance, distance, diff_pct) {
        (Some(b), None, _) => regressions.push(format!(
            "stopping distance {b:.2} m in the baseline, none now"
        )),
        (None, Some(_), _) => notes.push("no stopping distance in the baseline".to_owned()),
        (Some(b), Some(d), Some(pct)) if pct > tolerance_pct => regressions.push(format!(
            "stopping distance {pct:+.1} % ({b:.2} m → {d:.2} m), beyond the {tolerance_pct} % tolerance"
        )),
        // Within the tolerance: nothing to say, the row has the figures.
        _ => {}
    }
    let regression = !regressions.is_empty();
    regressions.extend(notes);
    BaselineRow {
        id: run.id.clone(),
        baseline_id: Some(base.id.clone()),
        baseline_status: Some(base.status),
        status: run.status,
        baseline_distance_m: base_distance,
        distance_m: distance,
        diff_m,
        diff_pct,
        regression,
        note: regressions.join("; "),
    }
}

fn status_words(status: RunStatus) -> &'static str {
    match status {
        RunStatus::Pass => "passes",
        RunStatus::Fail => "fails",
        RunStatus::Error => "errors",
        RunStatus::NotRun => "not run",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::results::{AxisInfo, CampaignInfo, Criteria, RunMetrics, Runner, Timing};

    fn campaign(tolerance_pct: f64, revision: &str) -> CampaignInfo {
        CampaignInfo {
            name: "brake-regression".to_owned(),
            description: String::new(),
            file: "campaign.toml".to_owned(),
            file_text: String::new(),
            git_revision: revision.to_owned(),
            runner: Runner::InProcess,
            axes: vec![
                AxisInfo {
                    key: "surface".to_owned(),
                    labels: vec!["dry".to_owned(), "wet".to_owned()],
                },
                AxisInfo {
                    key: "initial_speed_kmh".to_owned(),
                    labels: vec!["60".to_owned(), "100".to_owned()],
                },
            ],
            criteria: Criteria::default(),
            baseline_tolerance_pct: tolerance_pct,
        }
    }

    fn run(
        index: usize,
        surface: &str,
        speed: &str,
        status: RunStatus,
        distance_m: Option<f64>,
    ) -> RunResult {
        let id = format!("{index:04}-abs-stop-{surface}-{speed}kmh");
        RunResult {
            index,
            id: id.clone(),
            scenario: "abs-stop".to_owned(),
            params: BTreeMap::from([
                ("surface".to_owned(), surface.to_owned()),
                ("initial_speed_kmh".to_owned(), speed.to_owned()),
            ]),
            controller: "rule_based".to_owned(),
            surface: surface.to_owned(),
            initial_speed_kmh: speed.parse().unwrap_or(0.0),
            load_transfer: false,
            status,
            failed: Vec::new(),
            metrics: distance_m.map(|d| RunMetrics {
                stopping_distance_m: Some(d),
                ideal_stopping_distance_m: Some(d * 0.9),
                distance_pct_of_ideal: Some(100.0 / 0.9),
                stop_time_s: Some(2.5),
                mean_decel_g: Some(1.0),
                max_slip_above_cutoff: Some(0.15),
                min_slip_above_cutoff: Some(0.05),
                wheel_locked_above_cutoff: false,
                abs_cycles_per_s: Some(8.0),
                safety_trip: None,
                safe_stop: None,
                test_outcome: "completed".to_owned(),
                exit_code: 0,
            }),
            error: None,
            dir: format!("runs/{id}"),
            plot: None,
            wall_s: 1.0,
        }
    }

    fn results(tolerance_pct: f64, revision: &str, runs: Vec<RunResult>) -> CampaignResults {
        CampaignResults {
            campaign: campaign(tolerance_pct, revision),
            runs,
            timing: Timing::default(),
        }
    }

    #[test]
    fn a_run_five_percent_longer_with_a_two_percent_tolerance_is_a_regression() {
        let base = results(
            2.0,
            "v1",
            vec![run(0, "dry", "100", RunStatus::Pass, Some(40.0))],
        );
        let cur = results(
            2.0,
            "v2",
            vec![run(0, "dry", "100", RunStatus::Pass, Some(42.0))],
        );
        let cmp = compare(&cur, &base, "old/results.json");
        let row = &cmp.rows[0];
        assert!(row.regression, "{row:?}");
        assert_eq!(cmp.regressions(), 1);
        assert_eq!(row.baseline_distance_m, Some(40.0));
        assert_eq!(row.distance_m, Some(42.0));
        assert!((row.diff_m.unwrap_or(f64::NAN) - 2.0).abs() < 1e-12);
        assert!((row.diff_pct.unwrap_or(f64::NAN) - 5.0).abs() < 1e-9);
        assert!(row.note.contains("stopping distance"), "{}", row.note);
        assert_eq!(cmp.tolerance_pct, 2.0);
        assert_eq!(cmp.baseline_git_revision, "v1");
        assert_eq!(cmp.file, "old/results.json");
    }

    #[test]
    fn a_run_one_percent_longer_with_a_two_percent_tolerance_is_not_a_regression() {
        let base = results(
            2.0,
            "v1",
            vec![run(0, "dry", "100", RunStatus::Pass, Some(40.0))],
        );
        let cur = results(
            2.0,
            "v2",
            vec![run(0, "dry", "100", RunStatus::Pass, Some(40.4))],
        );
        let cmp = compare(&cur, &base, "old/results.json");
        assert!(!cmp.rows[0].regression, "{:?}", cmp.rows[0]);
        assert_eq!(cmp.regressions(), 0);
        assert!((cmp.rows[0].diff_pct.unwrap_or(f64::NAN) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn the_tolerance_given_overrides_the_campaigns() {
        let base = results(
            2.0,
            "v1",
            vec![run(0, "dry", "100", RunStatus::Pass, Some(40.0))],
        );
        let cur = results(
            2.0,
            "v2",
            vec![run(0, "dry", "100", RunStatus::Pass, Some(42.0))],
        );
        let cmp = compare_with_tolerance(&cur, &base, "b.json", 10.0);
        assert!(!cmp.rows[0].regression);
        assert_eq!(cmp.tolerance_pct, 10.0);
    }

    #[test]
    fn a_run_that_passed_in_the_baseline_and_fails_now_is_a_regression_even_when_shorter() {
        let base = results(
            2.0,
            "v1",
            vec![run(0, "dry", "100", RunStatus::Pass, Some(40.0))],
        );
        let mut failing = run(0, "dry", "100", RunStatus::Fail, Some(39.0));
        failing.failed = vec!["no_lock_above_cutoff: locked at 80.0 km/h".to_owned()];
        let cur = results(2.0, "v2", vec![failing]);
        let cmp = compare(&cur, &base, "b.json");
        assert!(cmp.rows[0].regression);
        assert_eq!(cmp.rows[0].baseline_status, Some(RunStatus::Pass));
        assert_eq!(cmp.rows[0].status, RunStatus::Fail);
        assert!(cmp.rows[0].note.contains("passed in the baseline"));
    }

    #[test]
    fn a_run_that_had_a_distance_and_now_has_none_is_a_regression() {
        let base = results(
            2.0,
            "v1",
            vec![run(0, "dry", "100", RunStatus::Fail, Some(40.0))],
        );
        let cur = results(
            2.0,
            "v2",
            vec![run(0, "dry", "100", RunStatus::Error, None)],
        );
        let cmp = compare(&cur, &base, "b.json");
        assert!(cmp.rows[0].regression);
        assert_eq!(cmp.rows[0].diff_m, None);
        assert!(
            cmp.rows[0].note.contains("none now"),
            "{}",
            cmp.rows[0].note
        );
    }

    #[test]
    fn a_run_missing_from_the_baseline_is_reported_as_such_and_not_as_a_regression() {
        let base = results(
            2.0,
            "v1",
            vec![run(0, "dry", "100", RunStatus::Pass, Some(40.0))],
        );
        let cur = results(
            2.0,
            "v2",
            vec![
                run(0, "dry", "100", RunStatus::Pass, Some(40.0)),
                run(1, "wet", "100", RunStatus::Pass, Some(60.0)),
            ],
        );
        let cmp = compare(&cur, &base, "b.json");
        assert_eq!(cmp.rows.len(), 2);
        let missing = &cmp.rows[1];
        assert_eq!(missing.id, cur.runs[1].id);
        assert_eq!(missing.baseline_id, None);
        assert!(!missing.regression);
        assert_eq!(missing.note, "not in the baseline");
        assert_eq!(cmp.not_in_baseline(), 1);
    }

    #[test]
    fn runs_match_by_scenario_and_axis_labels_not_by_index_or_id() {
        // The baseline had only the wet runs, so its indices and ids differ.
        let mut b0 = run(0, "wet", "60", RunStatus::Pass, Some(30.0));
        b0.id = "0000-old-name".to_owned();
        let b1 = run(1, "wet", "100", RunStatus::Pass, Some(60.0));
        let base = results(2.0, "v1", vec![b0, b1]);
        let cur = results(
            2.0,
            "v2",
            vec![
                run(0, "dry", "60", RunStatus::Pass, Some(20.0)),
                run(1, "dry", "100", RunStatus::Pass, Some(40.0)),
                run(2, "wet", "60", RunStatus::Pass, Some(30.0)),
                run(3, "wet", "100", RunStatus::Pass, Some(66.0)),
            ],
        );
        let cmp = compare(&cur, &base, "b.json");
        let ids: Vec<Option<&str>> = cmp.rows.iter().map(|r| r.baseline_id.as_deref()).collect();
        assert_eq!(
            ids,
            vec![
                None,
                None,
                Some("0000-old-name"),
                Some(base.runs[1].id.as_str())
            ]
        );
        assert!(!cmp.rows[2].regression);
        assert!(cmp.rows[3].regression, "60 → 66 m is +10 %");
    }

    #[test]
    fn baseline_runs_the_campaign_no_longer_has_are_listed() {
        let base = results(
            2.0,
            "v1",
            vec![
                run(0, "dry", "100", RunStatus::Pass, Some(40.0)),
                run(1, "snow", "100", RunStatus::Pass, Some(90.0)),
            ],
        );
        let cur = results(
            2.0,
            "v2",
            vec![run(0, "dry", "100", RunStatus::Pass, Some(40.0))],
        );
        let cmp = compare(&cur, &base, "b.json");
        assert_eq!(cmp.baseline_only, vec![base.runs[1].id.clone()]);
    }

    #[test]
    fn a_tolerance_that_is_not_a_number_flags_any_growth() {
        let base = results(
            f64::NAN,
            "v1",
            vec![run(0, "dry", "100", RunStatus::Pass, Some(40.0))],
        );
        let cur = results(
            f64::NAN,
            "v2",
            vec![run(0, "dry", "100", RunStatus::Pass, Some(40.2))],
        );
        let cmp = compare(&cur, &base, "b.json");
        assert!(cmp.rows[0].regression);
    }
}
