//! The page from hand-built results: 2 controllers × 2 surfaces × 3 speeds,
//! one run failing a criterion, one erroring, one not run.

use std::collections::BTreeMap;

use super::{render_html, write_report};
use rig_campaign_results::baseline::{compare, compare_with_tolerance};
use rig_campaign_results::results::{
    AxisInfo, CampaignInfo, CampaignResults, Criteria, RunMetrics, RunResult, RunStatus, Runner,
    Timing,
};

const CONTROLLERS: [&str; 2] = ["rule_based", "slip_pid"];
const SURFACES: [&str; 2] = ["dry", "wet"];
const SPEEDS: [&str; 3] = ["60", "100", "130"];
const FAILED_CRITERION: &str = "max_distance_pct_of_ideal: 131.2 % > 120 %";
const FAILED_CRITERION_HTML: &str = "max_distance_pct_of_ideal: 131.2 % &gt; 120 %";
const ERROR: &str = "rig test exited 3: the emulator died";
const FILE_TEXT: &str =
    "name = \"brake-regression\"\n# speeds < 150 & > 50\n[axes]\nsurface = [\"dry\", \"wet\"]\n";

fn metrics(distance_m: f64, ideal_m: f64) -> RunMetrics {
    RunMetrics {
        stopping_distance_m: Some(distance_m),
        ideal_stopping_distance_m: Some(ideal_m),
        distance_pct_of_ideal: Some(distance_m / ideal_m * 100.0),
        stop_time_s: Some(2.5),
        mean_decel_g: Some(1.1),
        max_slip_above_cutoff: Some(0.164),
        min_slip_above_cutoff: Some(0.05),
        wheel_locked_above_cutoff: false,
        abs_cycles_per_s: Some(8.0),
        safety_trip: None,
        safe_stop: None,
        test_outcome: "completed".to_owned(),
        exit_code: 0,
    }
}

fn info() -> CampaignInfo {
    let labels = |l: &[&str]| l.iter().map(|s| (*s).to_owned()).collect();
    CampaignInfo {
        name: "brake-regression".to_owned(),
        description: "ABS stops on dry and wet, two controllers".to_owned(),
        file: "campaigns/brake-regression.toml".to_owned(),
        file_text: FILE_TEXT.to_owned(),
        git_revision: "d7af325-dirty".to_owned(),
        runner: Runner::InProcess,
        axes: vec![
            AxisInfo {
                key: "surface".to_owned(),
                labels: labels(&SURFACES),
            },
            AxisInfo {
                key: "initial_speed_kmh".to_owned(),
                labels: labels(&SPEEDS),
            },
            AxisInfo {
                key: "controller".to_owned(),
                labels: labels(&CONTROLLERS),
            },
        ],
        criteria: Criteria {
            no_lock_above_cutoff: true,
            slip_band: Some([0.02, 0.25]),
            max_distance_pct_of_ideal: Some(120.0),
            no_trip: true,
        },
        baseline_tolerance_pct: 2.0,
    }
}

/// The matrix; the failing run is wet/130/slip_pid, the erroring one
/// dry/100/rule_based, the one not run wet/60/rule_based.
fn results() -> CampaignResults {
    let mut runs = Vec::new();
    for surface in SURFACES {
        for speed in SPEEDS {
            for controller in CONTROLLERS {
                let index = runs.len();
                let id = format!("{index:04}-abs-stop-{surface}-{speed}kmh-{controller}");
                let speed_kmh: f64 = speed.parse().unwrap_or(f64::NAN);
                let mu = if surface == "dry" { 1.0 } else { 0.6 };
                let ideal_m = (speed_kmh / 3.6).powi(2) / (2.0 * 9.81 * mu);
                let factor = if controller == "rule_based" {
                    1.08
                } else {
                    1.05
                };
                let mut run = RunResult {
                    index,
                    id: id.clone(),
                    scenario: "abs-stop".to_owned(),
                    params: BTreeMap::from([
                        ("surface".to_owned(), surface.to_owned()),
                        ("initial_speed_kmh".to_owned(), speed.to_owned()),
                        ("controller".to_owned(), controller.to_owned()),
                    ]),
                    controller: controller.to_owned(),
                    surface: surface.to_owned(),
                    initial_speed_kmh: speed_kmh,
                    load_transfer: false,
                    status: RunStatus::Pass,
                    failed: Vec::new(),
                    metrics: Some(metrics(ideal_m * factor, ideal_m)),
                    error: None,
                    dir: format!("runs/{id}"),
                    plot: Some(format!("runs/{id}/plot.png")),
                    wall_s: 3.0 + index as f64,
                };
                match (surface, speed, controller) {
                    ("wet", "130", "slip_pid") => {
                        run.status = RunStatus::Fail;
                        run.failed = vec![FAILED_CRITERION.to_owned()];
                        run.metrics = Some(metrics(ideal_m * 1.312, ideal_m));
                    }
                    ("dry", "100", "rule_based") => {
                        run.status = RunStatus::Error;
                        run.error = Some(ERROR.to_owned());
                        run.metrics = None;
                        run.plot = None;
                    }
                    ("wet", "60", "rule_based") => {
                        run.status = RunStatus::NotRun;
                        run.metrics = None;
                        run.plot = None;
                    }
                    _ => {}
                }
                runs.push(run);
            }
        }
    }
    CampaignResults {
        campaign: info(),
        runs,
        timing: Timing {
            runs_wall_s: 100.0,
            campaign_wall_s: Some(60.0),
            jobs: Some(2),
        },
    }
}

fn render(results: &CampaignResults) -> String {
    match render_html(results, None) {
        Ok(html) => html,
        Err(e) => panic!("render: {e}"),
    }
}

fn find_run<'a>(
    results: &'a CampaignResults,
    surface: &str,
    speed: f64,
    controller: &str,
) -> &'a RunResult {
    results
        .runs
        .iter()
        .find(|r| {
            r.surface == surface && r.initial_speed_kmh == speed && r.controller == controller
        })
        .unwrap_or_else(|| panic!("no run {surface} {speed} {controller} in the fixture"))
}

/// The table row of run `index`.
fn row(html: &str, index: usize) -> &str {
    let start = html
        .find(&format!("<tr id=\"run-{index}\""))
        .unwrap_or_else(|| panic!("no row for run {index}"));
    let len = html[start..]
        .find("</tr>")
        .unwrap_or_else(|| panic!("row {index} not closed"));
    &html[start..start + len]
}

/// The plot panel of `surface`.
fn figure<'a>(html: &'a str, surface: &str) -> &'a str {
    let start = html
        .find(&format!(
            "<figure class=\"panel\" data-surface=\"{surface}\""
        ))
        .unwrap_or_else(|| panic!("no panel for {surface}"));
    let len = html[start..]
        .find("</figure>")
        .unwrap_or_else(|| panic!("panel {surface} not closed"));
    &html[start..start + len]
}

/// The SVGs in `html`.
fn svgs(html: &str) -> Vec<&str> {
    html.split("<svg")
        .skip(1)
        .map(|s| s.split("</svg>").next().unwrap_or(""))
        .collect()
}

#[test]
fn the_table_names_the_failing_criterion_with_its_value_in_the_failing_runs_row() {
    let results = results();
    let html = render(&results);
    let failing = find_run(&results, "wet", 130.0, "slip_pid");
    let r = row(&html, failing.index);
    assert!(r.contains(FAILED_CRITERION_HTML), "{r}");
    assert!(r.contains(">fail<"), "{r}");
    // And only there, and in the summary list at the top.
    assert_eq!(html.matches(FAILED_CRITERION_HTML).count(), 2);
    let summary_at = html.find("id=\"failures\"").unwrap_or(usize::MAX);
    let table_at = html.find("id=\"runs\"").unwrap_or(0);
    let first = html.find(FAILED_CRITERION_HTML).unwrap_or(usize::MAX);
    assert!(
        summary_at < first && first < table_at,
        "the failure is listed above the table"
    );
}

#[test]
fn the_erroring_and_the_unrun_runs_say_so_in_their_rows() {
    let results = results();
    let html = render(&results);
    let erroring = find_run(&results, "dry", 100.0, "rule_based");
    let r = row(&html, erroring.index);
    assert!(r.contains(ERROR), "{r}");
    assert!(r.contains(">error<"), "{r}");
    let unrun = find_run(&results, "wet", 60.0, "rule_based");
    let r = row(&html, unrun.index);
    assert!(r.contains(">not_run<"), "{r}");
    assert!(r.contains("not run"), "{r}");
    let passing = find_run(&results, "dry", 60.0, "rule_based");
    assert!(row(&html, passing.index).contains(">pass<"));
}

#[test]
fn the_header_counts_the_runs_by_status_and_names_the_revision() {
    let html = render(&results());
    assert!(html.contains("12 runs: "), "12 = 2 × 2 × 3");
    assert!(html.contains("9</span> passed"));
    assert!(html.contains("1</span> failed"));
    assert!(html.contains("1</span> errored"));
    assert!(html.contains("1</span> not run"));
    assert!(html.contains("3 of 12 runs did not pass."));
    assert!(html.contains("d7af325-dirty"));
    assert!(html.contains("at most 120 % of the ideal"));
}

#[test]
fn every_runs_directory_and_plot_are_linked_relative() {
    let results = results();
    let html = render(&results);
    let mut plots = 0;
    for run in &results.runs {
        let r = row(&html, run.index);
        assert!(
            r.replace("<wbr>", "")
                .contains(&format!("<a href=\"runs/{}/\">{}</a>", run.id, run.id)),
            "{r}"
        );
        if let Some(plot) = &run.plot {
            assert!(r.contains(&format!("<a href=\"{plot}\">")), "{r}");
            plots += 1;
        }
    }
    assert_eq!(plots, 10, "12 runs less the erroring and the unrun");
}

#[test]
fn the_page_has_no_external_reference() {
    let mut results = results();
    let b = compare(&results, &results.clone(), "old/results.json");
    results.runs.truncate(7);
    for html in [
        render(&results),
        render_html(&results, Some(&b)).unwrap_or_default(),
    ] {
        assert!(html.len() > 1000);
        let lower = html.to_lowercase();
        for needle in [
            "http", "src=", "<link", "<script", "url(", "@import", "<img", "<iframe",
        ] {
            assert!(!lower.contains(needle), "found {needle:?}");
        }
        assert!(lower.contains("<style>"));
    }
}

#[test]
fn the_same_results_give_the_same_bytes_whatever_the_wall_times() {
    let results = results();
    let first = render(&results);
    assert_eq!(first, render(&results.clone()));
    let mut slower = results.clone();
    for run in &mut slower.runs {
        run.wall_s *= 7.3;
    }
    slower.timing = Timing {
        runs_wall_s: 1234.5,
        campaign_wall_s: None,
        jobs: Some(16),
    };
    assert_eq!(first, render(&slower));
    assert!(!first.contains("1234.5"));
}

#[test]
fn user_text_is_escaped_everywhere() {
    let mut results = results();
    results.campaign.name = "<b>brakes & co</b>".to_owned();
    results.campaign.description = "x < y".to_owned();
    results.campaign.git_revision = "abc<def>".to_owned();
    results.runs[0].scenario = "stop\"<&>'".to_owned();
    results.runs[0].failed = vec!["<script>alert(1)</script>".to_owned()];
    results.runs[0].status = RunStatus::Fail;
    results.runs[1]
        .params
        .insert("surface".to_owned(), "<dry>".to_owned());
    let html = render(&results);
    assert!(html.contains("&lt;b&gt;brakes &amp; co&lt;/b&gt;"));
    assert!(!html.contains("<b>brakes"));
    assert!(html.contains("x &lt; y"));
    assert!(html.contains("abc&lt;def&gt;"));
    assert!(html.contains("stop&quot;&lt;&amp;&gt;&#39;"));
    assert!(html.contains("&lt;script&gt;alert(1)&lt;/script&gt;"));
    assert!(!html.contains("<script"));
    assert!(html.contains("&lt;dry&gt;"));
    // The campaign file verbatim, escaped, in a <pre>.
    assert!(html.contains("# speeds &lt; 150 &amp; &gt; 50\n[axes]\nsurface = [&quot;dry&quot;, &quot;wet&quot;]\n</pre>"));
}

#[test]
fn each_surface_has_its_panel_with_both_plots_and_a_series_per_controller() {
    let html = render(&results());
    for surface in SURFACES {
        let fig = figure(&html, surface);
        let plots = svgs(fig);
        assert_eq!(plots.len(), 2, "distance and % of ideal for {surface}");
        for svg in plots {
            for controller in CONTROLLERS {
                assert!(
                    svg.contains(&format!(">\n{controller}\n<"))
                        || svg.contains(&format!(">{controller}<")),
                    "{controller} in the legend of {surface}"
                );
            }
            // Series lines are the only 2 px polylines; one colour each.
            let mut colours: Vec<&str> = svg
                .split("<polyline")
                .skip(1)
                .map(|p| p.split("/>").next().unwrap_or(""))
                .filter(|p| p.contains("stroke-width=\"2\""))
                .filter_map(|p| p.split("stroke=\"").nth(1)?.split('"').next())
                .collect();
            colours.sort_unstable();
            colours.dedup();
            assert_eq!(colours.len(), CONTROLLERS.len(), "{surface}: {colours:?}");
        }
    }
    assert_eq!(
        html.matches("<figure class=\"panel\"").count(),
        SURFACES.len()
    );
}

#[test]
fn a_failed_point_is_marked_in_its_panel_only() {
    let html = render(&results());
    // wet has the failing run (it has a value); dry only the erroring one.
    assert!(figure(&html, "wet").contains("did not pass"));
    assert!(!figure(&html, "dry").contains("did not pass"));
    assert!(figure(&html, "dry").contains("no value"));
}

#[test]
fn a_second_axis_splits_the_panels() {
    let mut results = results();
    results.campaign.axes.push(AxisInfo {
        key: "emulation.load_transfer".to_owned(),
        labels: vec!["off".to_owned(), "on".to_owned()],
    });
    for run in &mut results.runs {
        let on = run.initial_speed_kmh > 80.0;
        run.load_transfer = on;
        run.params.insert(
            "emulation.load_transfer".to_owned(),
            if on { "on" } else { "off" }.to_owned(),
        );
    }
    let html = render(&results);
    assert_eq!(
        html.matches("<figure class=\"panel\"").count(),
        4,
        "2 surfaces × 2"
    );
    assert!(html.contains("data-panel=\"surface wet · emulation.load_transfer on\""));
}

#[test]
fn odd_input_gives_a_page_not_a_panic() {
    // No runs.
    let mut empty = results();
    empty.runs.clear();
    let html = render(&empty);
    assert!(html.contains("No runs"));

    // Missing and non-finite metrics, a single speed, no speed axis.
    let mut odd = results();
    odd.campaign.axes.retain(|a| a.key != "initial_speed_kmh");
    odd.runs.retain(|r| r.initial_speed_kmh == 100.0);
    for run in &mut odd.runs {
        run.params.remove("initial_speed_kmh");
    }
    if let Some(m) = odd.runs[1].metrics.as_mut() {
        m.stopping_distance_m = Some(f64::NAN);
        m.distance_pct_of_ideal = None;
        m.ideal_stopping_distance_m = Some(f64::INFINITY);
    }
    let html = render(&odd);
    assert!(
        html.contains("against the run's index"),
        "no speed axis: x is the index"
    );
    assert!(html.contains(">\nrun index\n<"));
    assert_eq!(svgs(&html).len(), 4);

    // A single run with no metrics at all.
    let mut one = results();
    one.runs.truncate(1);
    one.runs[0].metrics = None;
    one.runs[0].status = RunStatus::Error;
    let html = render(&one);
    assert!(html.contains("no values to plot"));

    // Values at the ends of f64, and below zero.
    let mut huge = results();
    for (i, run) in huge.runs.iter_mut().enumerate() {
        if let Some(m) = run.metrics.as_mut() {
            let v = if i % 2 == 0 { f64::MAX } else { -f64::MAX };
            m.stopping_distance_m = Some(v);
            m.ideal_stopping_distance_m = Some(-1.0);
            m.distance_pct_of_ideal = Some(v);
        }
    }
    assert_eq!(svgs(&render(&huge)).len(), 4);

    // Runs whose speed is not a number.
    let mut nan = results();
    for run in &mut nan.runs {
        run.initial_speed_kmh = f64::NAN;
    }
    assert_eq!(svgs(&render(&nan)).len(), 4);
}

#[test]
fn a_baseline_adds_the_differences_and_flags_the_regressions() {
    let current = results();
    let mut base = results();
    base.campaign.git_revision = "0ld0ne".to_owned();
    // dry/130/rule_based was 5 % shorter in the baseline: now 5.26 % longer.
    let longer = find_run(&current, "dry", 130.0, "rule_based");
    let b = base
        .runs
        .iter_mut()
        .find(|r| r.id == longer.id)
        .unwrap_or_else(|| panic!("fixture"));
    let now_m = longer
        .metrics
        .as_ref()
        .and_then(|m| m.stopping_distance_m)
        .unwrap_or(f64::NAN);
    let was_m = now_m / 1.05;
    if let Some(m) = b.metrics.as_mut() {
        m.stopping_distance_m = Some(was_m);
    }
    // wet/130/slip_pid passed in the baseline.
    let failing = find_run(&current, "wet", 130.0, "slip_pid");
    let b = base
        .runs
        .iter_mut()
        .find(|r| r.id == failing.id)
        .unwrap_or_else(|| panic!("fixture"));
    b.status = RunStatus::Pass;
    b.failed.clear();
    // dry/60/slip_pid is new.
    let new = find_run(&current, "dry", 60.0, "slip_pid");
    base.runs.retain(|r| r.id != new.id);

    let cmp = compare_with_tolerance(&current, &base, "old/results.json", 2.0);
    let html = match render_html(&current, Some(&cmp)) {
        Ok(h) => h,
        Err(e) => panic!("{e}"),
    };
    assert!(html.contains("old/results.json"));
    assert!(html.contains("0ld0ne"));
    let r = row(&html, longer.index);
    assert!(r.contains("regressed"), "{r}");
    assert!(r.contains(&format!("{was_m:.2}")), "{r}");
    assert!(r.contains(&format!("{:+.2}", now_m - was_m)), "{r}");
    assert!(r.contains("+5.0"), "{r}");
    assert!(row(&html, failing.index).contains("regressed"));
    let r = row(&html, new.index);
    assert!(
        r.contains("not in the baseline") && !r.contains("regressed"),
        "{r}"
    );
    let unchanged = find_run(&current, "wet", 100.0, "rule_based");
    assert!(!row(&html, unchanged.index).contains("regressed"));
    assert!(html.contains("2 regressions against the baseline"));
    // The baseline's distances are drawn too.
    assert!(figure(&html, "dry").contains("baseline"));
    assert_eq!(cmp.regressions(), 2);
}

#[test]
fn the_report_drawn_from_results_json_is_the_page_of_the_results_it_holds() {
    let results = results();
    // A baseline 3.4 % shorter: differences without a short decimal form.
    let mut old = results.clone();
    for m in old.runs.iter_mut().filter_map(|r| r.metrics.as_mut()) {
        m.stopping_distance_m = m.stopping_distance_m.map(|d| d / 1.034);
    }
    let comparison = compare(&results, &old, "old/results.json");
    assert!(comparison.regressions() > 0);
    let dir = tempfile::tempdir().expect("tempdir");
    rig_campaign_results::file::write_results(&results, Some(&comparison), dir.path())
        .expect("written");
    let path = write_report(dir.path()).expect("drawn");
    let from_file = std::fs::read_to_string(&path).expect("report.html");
    let in_memory = render_html(&results, Some(&comparison)).expect("rendered");
    assert!(
        from_file == in_memory,
        "the page from results.json differs from the page of the results"
    );
    assert!(
        in_memory.contains("old/results.json"),
        "the comparison is on the page"
    );
}
