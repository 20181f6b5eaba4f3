//! The command line of `rig campaign`. Exit codes: 0 every run passed (and
//! none regressed against `--baseline`), 1 a run failed its criteria,
//! errored, was not run, or regressed, 2 bad input.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rig_config::Override;
use rig_supervisor::binaries::{self, PLOT_TOOL};

use crate::baseline::{self, BaselineComparison};
use crate::execute::{self, Execution, SIM_TOOL, Shard};
use crate::merge;
use crate::plan::{self, PlanOptions};
use crate::report;
use crate::results::{CampaignResults, Runner, Timing};

/// The arguments of `rig campaign`.
#[derive(Debug, Clone, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct CampaignArgs {
    #[command(subcommand)]
    pub step: Option<Step>,
    /// The campaign file, e.g. config/campaigns/abs-regression.toml: plan,
    /// run every run here, report.
    #[arg(required = true)]
    pub campaign: Option<PathBuf>,
    /// The campaign directory; default `out/campaigns/<campaign name>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub plan: PlanArgs,
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub report: ReportArgs,
}

/// The steps, for running the middle one in shards (Slurm: see
/// tools/slurm/campaign.sbatch).
#[derive(Debug, Clone, clap::Subcommand)]
pub enum Step {
    /// Writes the run list (DIR/plan.json) and each run's scenario.
    Plan {
        campaign: PathBuf,
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        plan: PlanArgs,
    },
    /// Runs the planned runs of one shard (all without --shard).
    Run {
        dir: PathBuf,
        /// The runs whose index is I-1 modulo N, I from 1 to N.
        #[arg(long, default_value = "1/1", value_parser = parse_shard)]
        shard: Shard,
        #[command(flatten)]
        run: RunArgs,
    },
    /// Merges the runs' results into results.json, results.csv and
    /// report.html.
    Report {
        dir: PathBuf,
        #[command(flatten)]
        report: ReportArgs,
    },
}

#[derive(Debug, Clone, Default, clap::Args)]
pub struct PlanArgs {
    /// How each run is made (default: the file's `runner`, else `set`).
    #[arg(long, value_enum)]
    pub runner: Option<Runner>,
    /// The rig configuration (default: the file's `config`, else
    /// config/rig.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The process set (default: the file's `processes`, else
    /// config/sets/offline.toml).
    #[arg(long)]
    pub processes: Option<PathBuf>,
    /// Override a configuration key in every run (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<Override>,
}

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Runs at a time; default one per CPU (the measured best on this
    /// machine, see `execute::default_jobs`).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// A run that takes longer is killed and counts as errored, s.
    #[arg(long, default_value_t = 600.0)]
    pub run_timeout_s: f64,
}

#[derive(Debug, Clone, Default, clap::Args)]
pub struct ReportArgs {
    /// An earlier campaign's results.json: adds the differences and flags
    /// regressions beyond the campaign's `baseline.tolerance_pct`.
    #[arg(long)]
    pub baseline: Option<PathBuf>,
}

fn parse_shard(s: &str) -> Result<Shard, String> {
    s.parse().map_err(|e: execute::ExecuteError| e.to_string())
}

/// Bad input: exit 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(String);

/// Runs `rig campaign`; the process's exit code. `launcher` is the `rig`
/// executable, which runs each test.
pub fn run_cli(args: CampaignArgs, launcher: PathBuf) -> Result<u8> {
    match args.step {
        Some(Step::Plan {
            campaign,
            out,
            plan,
        }) => {
            let (dir, plan) = make_plan(&campaign, out, &plan)?;
            say(&format!(
                "planned {} runs of campaign {} in {}",
                plan.runs.len(),
                plan.campaign.name,
                dir.display()
            ));
            Ok(0)
        }
        Some(Step::Run { dir, shard, run }) => {
            let plan = plan::read_plan(&dir)?;
            ensure_tools(&launcher, &tools_for(&plan, false))?;
            let execution = execution(&run, launcher)?;
            let stop = execute::stop_flag();
            let ran = execute::run_shard(&plan, &dir, shard, &execution, &stop)?;
            let failed = ran.results.iter().filter(|r| !r.status.passed()).count();
            say(&format!(
                "shard {}/{}: {} runs, {failed} did not pass{}",
                shard.index,
                shard.count,
                ran.results.len(),
                ran.stopped_by
                    .map_or_else(String::new, |s| format!("; stopped by {s}"))
            ));
            Ok(u8::from(failed > 0 || ran.stopped_by.is_some()))
        }
        Some(Step::Report { dir, report }) => {
            let plan = plan::read_plan(&dir)?;
            ensure_tools(&launcher, &[PLOT])?;
            let results = merge::merge(&plan, &dir, Timing::default())?;
            finish(&results, &report, &dir, &launcher)
        }
        None => {
            let Some(campaign) = args.campaign else {
                return Err(
                    BadInput("name a campaign file, or a step: plan, run, report".into()).into(),
                );
            };
            let started = Instant::now();
            let (dir, plan) = make_plan(&campaign, args.out, &args.plan)?;
            // Before any run: a campaign that cannot write its report
            // should not take an hour to say so.
            ensure_tools(&launcher, &tools_for(&plan, true))?;
            let execution = execution(&args.run, launcher.clone())?;
            say(&format!(
                "campaign {}: {} runs, {} at a time, {} runner, in {}",
                plan.campaign.name,
                plan.runs.len(),
                execution.jobs,
                plan.campaign.runner.as_str(),
                dir.display()
            ));
            let stop = execute::stop_flag();
            execute::run_shard(&plan, &dir, Shard::ALL, &execution, &stop)?;
            let results = merge::merge(
                &plan,
                &dir,
                Timing {
                    campaign_wall_s: Some(started.elapsed().as_secs_f64()),
                    jobs: Some(execution.jobs),
                    ..Timing::default()
                },
            )?;
            finish(&results, &args.report, &dir, &launcher)
        }
    }
}

/// A binary beside `rig` a step needs, and what for.
type Tool = (&'static str, &'static str);
const PLOT: Tool = (PLOT_TOOL, "it draws report.html");
const SIM: Tool = (SIM_TOOL, "it makes the in-process runs");

/// What running `plan` needs: rig-plot when the report follows, rig-sim
/// for in-process runs.
fn tools_for(plan: &plan::Plan, report: bool) -> Vec<Tool> {
    let mut tools = Vec::new();
    if report {
        tools.push(PLOT);
    }
    if plan.campaign.runner == Runner::InProcess {
        tools.push(SIM);
    }
    tools
}

/// Checks that `tools` are there, beside `rig` as a set's binaries are
/// (under cargo built first); a missing one is bad input naming it.
fn ensure_tools(launcher: &Path, tools: &[Tool]) -> Result<()> {
    let names: Vec<&str> = tools.iter().map(|(name, _)| *name).collect();
    binaries::build_if_under_cargo(launcher, &names)?;
    for (name, what) in tools {
        binaries::check(launcher, name).map_err(|problem| {
            BadInput(format!("rig campaign needs {name} ({what}), {problem}"))
        })?;
    }
    Ok(())
}

fn make_plan(
    campaign: &Path,
    out: Option<PathBuf>,
    args: &PlanArgs,
) -> Result<(PathBuf, plan::Plan)> {
    let options = PlanOptions {
        runner: args.runner,
        config: args.config.clone(),
        processes: args.processes.clone(),
        overrides: args.overrides.clone(),
    };
    let dir = match out {
        Some(dir) => dir,
        None => PathBuf::from("out/campaigns").join(campaign_name(campaign)?),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let plan = plan::plan(campaign, &options, &dir)
        .map_err(|e| BadInput(rig_node::process::error_chain(&e)))?;
    Ok((dir, plan))
}

/// The `name` of a campaign file, for its default directory.
fn campaign_name(campaign: &Path) -> Result<String> {
    let text = std::fs::read_to_string(campaign)
        .map_err(|e| BadInput(format!("cannot read campaign {}: {e}", campaign.display())))?;
    let table: toml::Table = toml::from_str(&text)
        .map_err(|e| BadInput(format!("invalid campaign {}: {e}", campaign.display())))?;
    Ok(table
        .get("name")
        .and_then(toml::Value::as_str)
        .map(|n| {
            n.replace(
                |c: char| !(c.is_ascii_alphanumeric() || c == '-' || c == '_'),
                "_",
            )
        })
        .unwrap_or_else(|| "campaign".into()))
}

fn execution(args: &RunArgs, launcher: PathBuf) -> Result<Execution> {
    if args.jobs == Some(0) {
        return Err(BadInput("--jobs 0: at least one run at a time".into()).into());
    }
    if !(args.run_timeout_s.is_finite() && args.run_timeout_s > 0.0) {
        return Err(BadInput(format!(
            "--run-timeout-s {}: a finite number of seconds > 0",
            args.run_timeout_s
        ))
        .into());
    }
    Ok(Execution {
        jobs: args.jobs.unwrap_or_else(execute::default_jobs),
        sim: binaries::resolve(&launcher, SIM_TOOL),
        launcher,
        run_timeout: Duration::from_secs_f64(args.run_timeout_s),
    })
}

/// The baseline comparison, results.json, results.csv, report.html (by the
/// rig-plot beside `launcher`), the verdict on stdout, and the exit code.
fn finish(results: &CampaignResults, args: &ReportArgs, dir: &Path, launcher: &Path) -> Result<u8> {
    let comparison: Option<BaselineComparison> = match &args.baseline {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| BadInput(format!("cannot read baseline {}: {e}", path.display())))?;
            let old: CampaignResults = serde_json::from_str(&text).map_err(|e| {
                BadInput(format!(
                    "baseline {} is no campaign results.json: {e}",
                    path.display()
                ))
            })?;
            Some(baseline::compare(
                results,
                &old,
                &path.display().to_string(),
            ))
        }
        None => None,
    };
    rig_campaign_results::file::write_results(results, comparison.as_ref(), dir)?;
    report::write_report(launcher, dir)?;
    let mut text = merge::verdict_lines(results, comparison.as_ref());
    if let Some(line) = merge::rate_line(results) {
        text.push_str(&line);
    }
    text.push_str(&format!(
        "wrote {}/{{results.csv,results.json,report.html}}\n",
        dir.display()
    ));
    print(&text);
    let failed = results.runs.iter().any(|r| !r.status.passed());
    let regressed = comparison.as_ref().is_some_and(|c| c.regressions() > 0);
    Ok(u8::from(failed || regressed))
}

/// To stderr: progress and notes; stdout keeps the verdict.
fn say(line: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "{line}");
}

fn print(text: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = out.write_all(text.as_bytes());
    let _ = out.flush();
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt;

    use super::*;

    #[test]
    fn a_missing_rig_plot_or_rig_sim_is_bad_input_naming_it_and_what_it_is_for() {
        let dir = tempfile::tempdir().expect("tempdir");
        let launcher = dir.path().join("rig");
        let message = |tools: &[Tool]| {
            let error = ensure_tools(&launcher, tools).expect_err("a tool is missing");
            error
                .downcast_ref::<BadInput>()
                .map(|bad| bad.0.clone())
                .unwrap_or_else(|| panic!("not bad input (exit 2): {error:#}"))
        };
        let text = message(&[PLOT, SIM]);
        assert!(text.contains("rig-plot (it draws report.html)"), "{text}");
        assert!(text.contains("neither beside rig"), "{text}");
        let plot = dir.path().join(PLOT_TOOL);
        std::fs::write(&plot, b"").expect("write");
        std::fs::set_permissions(&plot, std::fs::Permissions::from_mode(0o755)).expect("chmod");
        let text = message(&[PLOT, SIM]);
        assert!(
            text.contains("rig-sim (it makes the in-process runs)"),
            "{text}"
        );
        assert!(ensure_tools(&launcher, &[PLOT]).is_ok());
    }
}
