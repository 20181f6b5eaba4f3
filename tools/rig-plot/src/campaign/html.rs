//! The page's parts, each a function of the results alone: header, failure
//! list, regressions, the runs' table, the plots and the campaign file.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use super::ReportError;
use super::plots::{self, Metric, Panel, PlotContext, XAxis};
use super::text::{anchor, esc, href, num, signed, slip_pct};
use rig_campaign_results::baseline::{BaselineComparison, BaselineRow};
use rig_campaign_results::results::{CampaignResults, Criteria, RunResult, RunStatus, Runner};

const CSS: &str = include_str!("report.css");

/// What the page is drawn from.
pub(crate) struct Page<'a> {
    pub results: &'a CampaignResults,
    /// The runs in index order.
    pub runs: Vec<&'a RunResult>,
    pub baseline: Option<&'a BaselineComparison>,
    /// The baseline's row of each current run, by id.
    pub baseline_rows: BTreeMap<&'a str, &'a BaselineRow>,
}

impl Page<'_> {
    pub fn render(&self) -> Result<String, ReportError> {
        let c = &self.results.campaign;
        let mut out = String::with_capacity(64 * 1024);
        out.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n");
        out.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n");
        let _ = writeln!(
            out,
            "<title>Campaign {} — rig campaign report</title>",
            esc(&c.name)
        );
        let _ = writeln!(out, "<style>\n{CSS}</style>\n</head>\n<body>");
        self.header(&mut out);
        self.failures(&mut out);
        if let Some(b) = self.baseline {
            self.regressions(&mut out, b);
        }
        self.table(&mut out);
        self.plots(&mut out)?;
        self.campaign_file(&mut out);
        out.push_str(
            "<footer>Written by <code>rig campaign</code>. The page follows from the results \
             alone (no wall times), so a campaign run in shards gives the same page as one run \
             locally.</footer>\n</body>\n</html>\n",
        );
        Ok(out)
    }

    fn header(&self, out: &mut String) {
        let c = &self.results.campaign;
        let counts = Counts::of(&self.runs);
        let _ = writeln!(
            out,
            "<header>\n<h1>Campaign <span class=\"name\">{}</span></h1>",
            esc(&c.name)
        );
        if !c.description.trim().is_empty() {
            let _ = writeln!(out, "<p class=\"description\">{}</p>", esc(&c.description));
        }
        let regressions = self.baseline.map(|b| b.regressions()).unwrap_or(0);
        let not_passed = counts.total - counts.pass;
        let (class, verdict) = if counts.total == 0 {
            ("verdict-empty", "The campaign has no runs.".to_owned())
        } else if not_passed == 0 {
            ("verdict-pass", format!("All {} runs passed.", counts.total))
        } else {
            (
                "verdict-fail",
                format!("{not_passed} of {} runs did not pass.", counts.total),
            )
        };
        let mut verdict = verdict;
        let mut class = class;
        if regressions > 0 {
            let _ = write!(
                verdict,
                " {regressions} regression{} against the baseline.",
                plural(regressions)
            );
            class = "verdict-fail";
        }
        let _ = writeln!(out, "<p class=\"verdict {class}\">{}</p>", esc(&verdict));

        out.push_str("<table class=\"facts\">\n");
        let _ = writeln!(
            out,
            "<tr><th>campaign file</th><td><code>{}</code> (<a href=\"#campaign-file\">its text</a>)</td></tr>",
            esc(&c.file)
        );
        let _ = writeln!(
            out,
            "<tr><th>git revision</th><td><code>{}</code></td></tr>",
            esc(&c.git_revision)
        );
        let _ = writeln!(
            out,
            "<tr><th>runner</th><td><code>{}</code>: {}</td></tr>",
            c.runner.as_str(),
            runner_words(c.runner)
        );
        let _ = writeln!(
            out,
            "<tr><th>runs</th><td>{} runs: {} passed, {} failed, {} errored, {} not run</td></tr>",
            counts.total,
            badge(RunStatus::Pass, counts.pass),
            badge(RunStatus::Fail, counts.fail),
            badge(RunStatus::Error, counts.error),
            badge(RunStatus::NotRun, counts.not_run),
        );
        if !c.axes.is_empty() {
            out.push_str("<tr><th>axes</th><td><ul class=\"axes\">");
            for axis in &c.axes {
                let labels: Vec<String> = axis.labels.iter().map(|l| esc(l)).collect();
                let _ = write!(
                    out,
                    "<li><code>{}</code>: {}</li>",
                    esc(&axis.key),
                    labels.join(", ")
                );
            }
            out.push_str("</ul></td></tr>\n");
        }
        if let Some(b) = self.baseline {
            let _ = writeln!(
                out,
                "<tr><th>baseline</th><td><code>{}</code> at revision <code>{}</code>; a \
                 regression is a stopping distance more than {} % longer than the baseline's, \
                 or a run that passed there and does not now: {} regression{}, {} run{} not in \
                 the baseline, {} baseline run{} not in this campaign</td></tr>",
                esc(&b.file),
                esc(&b.baseline_git_revision),
                b.tolerance_pct,
                regressions,
                plural(regressions),
                b.not_in_baseline(),
                plural(b.not_in_baseline()),
                b.baseline_only.len(),
                plural(b.baseline_only.len()),
            );
        }
        out.push_str("</table>\n<h2>Acceptance criteria</h2>\n<ul class=\"criteria\">\n");
        for line in criteria_words(&c.criteria) {
            let _ = writeln!(out, "<li>{}</li>", esc(&line));
        }
        out.push_str("</ul>\n");
        out.push_str("<nav>On this page: <a href=\"#failures\">runs that did not pass</a> · ");
        if self.baseline.is_some() {
            out.push_str("<a href=\"#regressions\">regressions</a> · ");
        }
        out.push_str(
            "<a href=\"#runs\">all runs</a> · <a href=\"#plots\">plots</a> · \
             <a href=\"#campaign-file\">campaign file</a></nav>\n</header>\n",
        );
    }

    fn failures(&self, out: &mut String) {
        let failing: Vec<&&RunResult> = self.runs.iter().filter(|r| !r.status.passed()).collect();
        let _ = writeln!(
            out,
            "<section id=\"failures\">\n<h2>Runs that did not pass ({})</h2>",
            failing.len()
        );
        if failing.is_empty() {
            out.push_str("<p>None.</p>\n</section>\n");
            return;
        }
        out.push_str("<ul class=\"failures\">\n");
        for run in failing {
            let _ = writeln!(
                out,
                "<li><a href=\"#{}\">{}</a> {} {}</li>",
                anchor(run.index),
                esc(&run.id),
                status_badge(run.status),
                why_not_passed(run)
            );
        }
        out.push_str("</ul>\n</section>\n");
    }

    fn regressions(&self, out: &mut String, b: &BaselineComparison) {
        let regressed: Vec<&BaselineRow> = b.rows.iter().filter(|r| r.regression).collect();
        let _ = writeln!(
            out,
            "<section id=\"regressions\">\n<h2>Regressions against the baseline ({})</h2>",
            regressed.len()
        );
        if regressed.is_empty() {
            let _ = writeln!(
                out,
                "<p>None beyond the {} % tolerance.</p>",
                b.tolerance_pct
            );
        } else {
            out.push_str("<ul class=\"failures\">\n");
            for row in regressed {
                let link = match self.runs.iter().find(|r| r.id == row.id) {
                    Some(run) => format!("<a href=\"#{}\">{}</a>", anchor(run.index), esc(&row.id)),
                    None => esc(&row.id),
                };
                let _ = writeln!(
                    out,
                    "<li>{link} <span class=\"regression\">regression</span> {}</li>",
                    esc(&row.note)
                );
            }
            out.push_str("</ul>\n");
        }
        if !b.baseline_only.is_empty() {
            let ids: Vec<String> = b
                .baseline_only
                .iter()
                .map(|id| format!("<code>{}</code>", esc(id)))
                .collect();
            let _ = writeln!(
                out,
                "<p>Baseline runs this campaign does not have: {}.</p>",
                ids.join(", ")
            );
        }
        out.push_str("</section>\n");
    }

    fn table(&self, out: &mut String) {
        let axes = &self.results.campaign.axes;
        out.push_str("<section id=\"runs\">\n<h2>Runs</h2>\n");
        if self.runs.is_empty() {
            out.push_str("<p>No runs.</p>\n</section>\n");
            return;
        }
        out.push_str("<div class=\"scroll\"><table class=\"runs\">\n<thead><tr><th>#</th><th>run</th><th>scenario</th>");
        for axis in axes {
            let _ = write!(out, "<th>{}</th>", breakable(&axis.key));
        }
        out.push_str(
            "<th>status</th><th>why not passed</th><th>stopping distance, m</th>\
             <th>% of ideal</th><th>max slip above cut-off, %</th><th>lock above cut-off</th>\
             <th>plot</th>",
        );
        if self.baseline.is_some() {
            out.push_str(
                "<th>baseline distance, m</th><th>Δ m</th><th>Δ %</th><th>against the baseline</th>",
            );
        }
        out.push_str("</tr></thead>\n<tbody>\n");
        for run in &self.runs {
            let brow = self.baseline_rows.get(run.id.as_str()).copied();
            let regressed = brow.is_some_and(|r| r.regression);
            let _ = write!(
                out,
                "<tr id=\"{}\" class=\"row-{}{}\">",
                anchor(run.index),
                run.status.as_str(),
                if regressed { " regressed" } else { "" }
            );
            let _ = write!(out, "<td class=\"num\">{}</td>", run.index);
            let _ = write!(out, "<td class=\"id\">{}</td>", dir_link(run));
            let _ = write!(out, "<td>{}</td>", breakable(&run.scenario));
            for axis in axes {
                let label = run.params.get(&axis.key).map(String::as_str).unwrap_or("–");
                let _ = write!(out, "<td>{}</td>", breakable(label));
            }
            let _ = write!(out, "<td>{}</td>", status_badge(run.status));
            let _ = write!(out, "<td class=\"why\">{}</td>", why_not_passed(run));
            let m = run.metrics.as_ref();
            let _ = write!(
                out,
                "<td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>",
                num(m.and_then(|m| m.stopping_distance_m), 2),
                num(m.and_then(|m| m.distance_pct_of_ideal), 1),
                slip_pct(m.and_then(|m| m.max_slip_above_cutoff)),
            );
            let lock = match m.map(|m| m.wheel_locked_above_cutoff) {
                Some(true) => "<span class=\"bad\">locked</span>",
                Some(false) => "no",
                None => "–",
            };
            let _ = write!(out, "<td>{lock}</td>");
            match &run.plot {
                Some(p) => {
                    let _ = write!(out, "<td><a href=\"{}\">plot</a></td>", esc(&href(p)));
                }
                None => out.push_str("<td>–</td>"),
            }
            if self.baseline.is_some() {
                match brow {
                    Some(b) => {
                        let _ = write!(
                            out,
                            "<td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>",
                            num(b.baseline_distance_m, 2),
                            signed(b.diff_m, 2),
                            signed(b.diff_pct, 1),
                        );
                        if b.regression {
                            let _ = write!(
                                out,
                                "<td class=\"vs\"><span class=\"regression\">regression</span> {}</td>",
                                esc(&b.note)
                            );
                        } else {
                            let _ = write!(out, "<td class=\"vs note\">{}</td>", esc(&b.note));
                        }
                    }
                    None => out.push_str(
                        "<td>–</td><td>–</td><td>–</td><td class=\"vs note\">not in the comparison</td>",
                    ),
                }
            }
            out.push_str("</tr>\n");
        }
        out.push_str("</tbody>\n</table></div>\n</section>\n");
    }

    fn plots(&self, out: &mut String) -> Result<(), ReportError> {
        out.push_str("<section id=\"plots\">\n<h2>Plots</h2>\n");
        let mut ctx = PlotContext::new(self.results, &self.runs);
        for (id, row) in &self.baseline_rows {
            if let Some(d) = row.baseline_distance_m {
                ctx.baseline_m.insert(id, d);
            }
        }
        let panels = plots::panels(self.results, &self.runs);
        if panels.is_empty() {
            out.push_str("<p>No runs: nothing to plot.</p>\n</section>\n");
            return Ok(());
        }
        let x_words = match ctx.x {
            XAxis::Speed => "against the initial speed",
            XAxis::Index => "against the run's index (the campaign sweeps no initial speed)",
        };
        let _ = writeln!(
            out,
            "<p class=\"hint\">Stopping distance and its % of the ideal {x_words}, one panel per \
             surface and per value of every other swept axis, one line per controller. A red \
             ring and cross marks a run that did not pass; a red triangle on the bottom edge, a \
             run with no value (it errored, did not run, or did not stop).</p>"
        );
        for panel in &panels {
            self.panel(out, panel, &ctx)?;
        }
        out.push_str("</section>\n");
        Ok(())
    }

    fn panel(
        &self,
        out: &mut String,
        panel: &Panel<'_>,
        ctx: &PlotContext<'_>,
    ) -> Result<(), ReportError> {
        let caption = plots::panel_caption(panel);
        let not_passed = panel.runs.iter().filter(|r| !r.status.passed()).count();
        let _ = writeln!(
            out,
            "<figure class=\"panel\" data-surface=\"{}\" data-panel=\"{}\">\n<figcaption>{} \
             <span class=\"muted\">({} run{}, {} not passed)</span></figcaption>\n<div class=\"pair\">",
            esc(&panel.surface),
            esc(&caption),
            esc(&caption),
            panel.runs.len(),
            plural(panel.runs.len()),
            not_passed,
        );
        for metric in [Metric::StoppingDistance, Metric::PctOfIdeal] {
            out.push_str(&plots::panel_svg(panel, metric, ctx)?);
            out.push('\n');
        }
        out.push_str("</div>\n</figure>\n");
        Ok(())
    }

    fn campaign_file(&self, out: &mut String) {
        let c = &self.results.campaign;
        let _ = writeln!(
            out,
            "<section id=\"campaign-file\">\n<h2>Campaign file</h2>\n<p><code>{}</code>, \
             planned at git revision <code>{}</code>:</p>\n<pre class=\"file\">{}</pre>\n</section>",
            esc(&c.file),
            esc(&c.git_revision),
            esc(&c.file_text)
        );
    }
}

#[derive(Default)]
struct Counts {
    total: usize,
    pass: usize,
    fail: usize,
    error: usize,
    not_run: usize,
}

impl Counts {
    fn of(runs: &[&RunResult]) -> Self {
        let mut c = Counts {
            total: runs.len(),
            ..Counts::default()
        };
        for run in runs {
            match run.status {
                RunStatus::Pass => c.pass += 1,
                RunStatus::Fail => c.fail += 1,
                RunStatus::Error => c.error += 1,
                RunStatus::NotRun => c.not_run += 1,
            }
        }
        c
    }
}

fn plural(n: usize) -> &'static str {
    if n == 1 { "" } else { "s" }
}

fn status_badge(status: RunStatus) -> String {
    format!("<span class=\"status st-{0}\">{0}</span>", status.as_str())
}

fn badge(status: RunStatus, n: usize) -> String {
    if n == 0 {
        "0".to_owned()
    } else {
        format!("<span class=\"status st-{}\">{n}</span>", status.as_str())
    }
}

/// The run's id, linked to its directory.
fn dir_link(run: &RunResult) -> String {
    if run.dir.is_empty() {
        return esc(&run.id);
    }
    let dir = if run.dir.ends_with('/') {
        run.dir.clone()
    } else {
        format!("{}/", run.dir)
    };
    format!(
        "<a href=\"{}\">{}</a>",
        esc(&href(&dir)),
        breakable(&run.id)
    )
}

/// `s` escaped, with a line-break opportunity after each `-`, `_` and `.`:
/// ids and dotted keys are long, and the table has many columns.
fn breakable(s: &str) -> String {
    let mut out = String::new();
    for c in esc(s).chars() {
        out.push(c);
        if matches!(c, '-' | '_' | '.') {
            out.push_str("<wbr>");
        }
    }
    out
}

/// The failed criteria with their values, the error, or why it did not run
/// (HTML).
fn why_not_passed(run: &RunResult) -> String {
    match run.status {
        RunStatus::Pass => String::new(),
        RunStatus::Fail if run.failed.is_empty() => "failed (no criterion named)".to_owned(),
        RunStatus::Fail => {
            let items: Vec<String> = run
                .failed
                .iter()
                .map(|f| format!("<li>{}</li>", esc(f)))
                .collect();
            format!("<ul class=\"crit\">{}</ul>", items.concat())
        }
        RunStatus::Error => format!(
            "error: {}",
            esc(run
                .error
                .as_deref()
                .unwrap_or("no summary (no reason given)"))
        ),
        RunStatus::NotRun => "not run: no shard ran it".to_owned(),
    }
}

fn runner_words(runner: Runner) -> &'static str {
    match runner {
        Runner::Set => "each run through the real process set (<code>rig test</code>), in lockstep",
        Runner::InProcess => {
            "each run in process (<code>rig_analysis::sim</code>): the same models, no processes"
        }
    }
}

/// The criteria in words, one line each.
pub(crate) fn criteria_words(c: &Criteria) -> Vec<String> {
    let mut lines = Vec::new();
    if c.no_lock_above_cutoff {
        lines.push(
            "no_lock_above_cutoff: the wheel never locks above the ABS cut-off speed.".to_owned(),
        );
    }
    if let Some([low, high]) = c.slip_band {
        lines.push(format!(
            "slip_band: above the cut-off, once the brake is applied, the wheel slip stays \
             within {:.1} % to {:.1} % ({low} to {high}).",
            low * 100.0,
            high * 100.0
        ));
    }
    if let Some(pct) = c.max_distance_pct_of_ideal {
        lines.push(format!(
            "max_distance_pct_of_ideal: the stopping distance is at most {pct} % of the ideal \
             (the distance at the surface's peak friction over the same brake schedule)."
        ));
    }
    if c.no_trip {
        lines.push("no_trip: no safety trip, no safe stop, and the test completed.".to_owned());
    }
    if lines.is_empty() {
        lines.push("None: every run that gives a summary passes.".to_owned());
    }
    lines.push("A run that errors or does not run counts as failed.".to_owned());
    lines
}
