//! `rig doctor`'s command line and its table.

use std::fmt::Write as _;
use std::path::PathBuf;

use rig_config::RigConfig;
use rig_node::log::{stderr_error, stderr_line, stdout_text};
use rig_rt::format_cpu_list;

use super::latency::show_us;
use super::{DoctorReport, DoctorRequest, FAIL_FRACTION, Verdict, WARN_FRACTION, check};
use crate::set::ProcessSet;

/// The arguments of `rig doctor`.
#[derive(Debug, Clone, clap::Args)]
pub struct DoctorArgs {
    /// The process set whose CPUs and real-time settings are checked.
    #[arg(long, default_value = "config/sets/rig.toml")]
    pub processes: PathBuf,
    /// The configuration whose `emulation.rate_hz` sets the deadline.
    #[arg(long, default_value = "config/rig.toml")]
    pub config: PathBuf,
    /// Check and time these CPUs (e.g. 1,2) instead of the set's.
    #[arg(long, value_name = "CPU,...", value_delimiter = ',')]
    pub cpus: Vec<usize>,
    /// How long the 1 kHz timer-latency baseline runs per CPU, s (all CPUs
    /// at once); 0 skips it.
    #[arg(long, default_value_t = 10.0, value_parser = parse_latency_s)]
    pub latency_s: f64,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

fn parse_latency_s(text: &str) -> Result<f64, String> {
    let value: f64 = text
        .parse()
        .map_err(|e| format!("{text:?} is no number: {e}"))?;
    if value.is_finite() && (0.0..=3600.0).contains(&value) {
        Ok(value)
    } else {
        Err(format!("{value} is outside 0..=3600 s"))
    }
}

/// Runs `rig doctor`; its exit code: 0 pass or warn, 1 fail, 2 bad input.
pub fn run_cli(args: DoctorArgs) -> u8 {
    let set = match ProcessSet::load(&args.processes) {
        Ok(set) => set,
        Err(e) => {
            stderr_error(rig_node::process::error_chain(&e));
            return 2;
        }
    };
    let config = match RigConfig::load(&args.config, &[]) {
        Ok(config) => config,
        Err(e) => {
            stderr_error(rig_node::process::error_chain(&e));
            return 2;
        }
    };
    let latency_s = (args.latency_s > 0.0).then_some(args.latency_s);
    let mut request = DoctorRequest::for_set(&set, config.sample_period_s(), latency_s);
    request.cpus_source = format!("{} in {}", request.cpus_source, args.processes.display());
    if !args.cpus.is_empty() {
        let mut cpus = args.cpus.clone();
        cpus.sort_unstable();
        cpus.dedup();
        request.cpus = cpus;
        request.cpus_source = "--cpus".to_owned();
    }
    if let Some(latency_s) = latency_s {
        let cpus = if request.cpus.is_empty() {
            "every online CPU".to_owned()
        } else {
            format!("CPUs {}", format_cpu_list(&request.cpus))
        };
        stderr_line(format_args!(
            "rig doctor: timing {:.0} wake-ups at {} on {cpus}, about {latency_s} s ...",
            latency_s / request.period_s,
            show_us(request.period_s * 1e6)
        ));
    }
    let report = check(&request);
    if args.json {
        match serde_json::to_string_pretty(&report) {
            Ok(text) => {
                stdout_text(&format!("{text}\n"));
            }
            Err(e) => {
                stderr_error(format_args!("the report as JSON: {e}"));
                return 1;
            }
        }
    } else {
        stdout_text(&table(&report));
    }
    match report.verdict {
        Verdict::Pass | Verdict::Warn => 0,
        Verdict::Fail => 1,
    }
}

/// The report for a person: one row per check, what to change under each
/// that is not a pass, the deadline line, the verdict.
pub(crate) fn table(report: &DoctorReport) -> String {
    let mut out = String::new();
    let width = report
        .checks
        .iter()
        .map(|c| c.name.len())
        .max()
        .unwrap_or(5)
        .max(5);
    let _ = writeln!(
        out,
        "rig doctor: CPUs {} ({})",
        format_cpu_list(&report.cpus),
        report.cpus_source
    );
    let _ = writeln!(out, "{:width$}  verdict  value", "check");
    for c in &report.checks {
        let _ = writeln!(
            out,
            "{:width$}  {:7}  {}",
            c.name,
            c.verdict.as_str(),
            c.value
        );
        if let Some(fix) = &c.fix {
            let _ = writeln!(out, "{:width$}           -> {fix}", "");
        }
    }
    let d = &report.deadline;
    let thresholds = format!(
        "warn at {} ({:.0} %), fail at {} ({:.0} %)",
        show_us(d.warn_at_us),
        WARN_FRACTION * 100.0,
        show_us(d.fail_at_us),
        FAIL_FRACTION * 100.0
    );
    match (d.worst_cpu, d.worst_max_us, d.worst_fraction, d.verdict) {
        (Some(cpu), Some(max_us), Some(fraction), Some(verdict)) => {
            let _ = writeln!(
                out,
                "deadline: the worst wake-up, {} on CPU {cpu}, takes {:.0} % of the {} emulation period ({thresholds}): {}",
                show_us(max_us),
                fraction * 100.0,
                show_us(d.period_us),
                verdict.as_str()
            );
        }
        _ => {
            let _ = writeln!(
                out,
                "deadline: no latency baseline (--latency-s 0); the {} period is not judged",
                show_us(d.period_us)
            );
        }
    }
    let _ = writeln!(out, "verdict: {}", report.verdict.as_str().to_uppercase());
    out
}
