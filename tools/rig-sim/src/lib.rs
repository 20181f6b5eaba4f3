//! `rig-sim`: one braking scenario on the simulated rig, in process.
//!
//! The run prints its summary as pretty JSON on stdout and, on request, writes
//! the same JSON to a file, one CSV row per 1 ms tick, and a plot laid out like
//! the paper's Figs. 9 and 10.
//!
//! The simulation itself never reads the wall clock; only the progress bar
//! here does, to decide whether the run is slow enough to deserve one.

use std::fmt;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rig_analysis::sim::Simulation;
use rig_analysis::summary::Summary;
use rig_config::scenario::{Scenario, ScenarioError};
use rig_config::{ConfigError, ConfigSource, Override, ReferenceMode, RigConfig};
use rig_model::record::TickRecord;

use rig_plot::test_plot as plot;

/// Runs one braking scenario on the simulated rig and reports the stop.
#[derive(Debug, Parser)]
#[command(name = "rig-sim", version)]
pub struct Cli {
    /// Scenario file, e.g. config/scenarios/abs-stop.toml.
    pub scenario: PathBuf,
    /// Rig configuration file.
    #[arg(long, default_value = "config/rig.toml")]
    pub config: PathBuf,
    /// Override a configuration key, e.g. --set drive.kpv=1.2e6 (repeatable;
    /// wins over the scenario's `[rig]` settings).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<Override>,
    /// Also write the summary JSON (always printed on stdout) to this file.
    #[arg(long, value_name = "FILE")]
    pub summary_json: Option<PathBuf>,
    /// Write one row per tick, every recorded quantity, units in the header.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Plot the run like the paper's Figs. 9 and 10; .png or .svg.
    #[arg(long, value_name = "FILE.png|FILE.svg")]
    pub plot: Option<PathBuf>,
}

/// A command line that cannot work, found before anything runs.
#[derive(Debug)]
pub struct UsageError(pub String);

impl fmt::Display for UsageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// The process exit code for an error: 2 for input the rig must not or cannot
/// run with (configuration, scenario, command line), 1 for anything else.
pub fn exit_code(error: &anyhow::Error) -> u8 {
    let bad_input = error.downcast_ref::<ConfigError>().is_some()
        || error.downcast_ref::<ScenarioError>().is_some()
        || error.downcast_ref::<UsageError>().is_some();
    if bad_input { 2 } else { 1 }
}

/// The error and its causes on one line, as `{:#}` prints them, but without a
/// cause that the message before it already quotes (errors that print their
/// source and also expose it would otherwise say everything twice).
pub fn error_message(error: &anyhow::Error) -> String {
    let mut message = String::new();
    for cause in error.chain() {
        let text = cause.to_string();
        if message.ends_with(&text) {
            continue;
        }
        if !message.is_empty() {
            message.push_str(": ");
        }
        message.push_str(&text);
    }
    message
}

/// Everything one run produced.
pub struct Outcome {
    pub scenario: Scenario,
    pub config: RigConfig,
    pub records: Vec<TickRecord>,
    pub summary: Summary,
}

/// Loads the scenario and the rig configuration it implies, validated.
pub fn load(cli: &Cli) -> Result<(Scenario, RigConfig)> {
    let scenario = Scenario::load(&cli.scenario)?;
    let source = ConfigSource::read(&cli.config)?;
    let config = scenario
        .rig_config(&source, &cli.overrides)
        .with_context(|| {
            format!(
                "configuring the rig from {} for scenario {}",
                cli.config.display(),
                cli.scenario.display()
            )
        })?;
    for warning in config.warnings() {
        tracing::warn!("{}: {warning}", cli.config.display());
    }
    Ok((scenario, config))
}

/// Runs the scenario to its end, with a progress bar on stderr if it is slow.
pub fn simulate(scenario: Scenario, config: RigConfig) -> Outcome {
    let mut progress = Progress::new();
    let records = Simulation::new(config.clone(), &scenario)
        .run(|tick, max_ticks| progress.update(tick, max_ticks));
    progress.finish();
    let summary = Summary::from_records(&records, &config, &scenario);
    Outcome {
        scenario,
        config,
        records,
        summary,
    }
}

/// The whole command: run, print the summary on `out`, write the files asked for.
pub fn run(cli: &Cli, out: &mut impl Write) -> Result<Outcome> {
    // A plot name that cannot be drawn is refused before the run, not after.
    let plot_format = cli
        .plot
        .as_deref()
        .map(|p| plot::Format::from_path(p).map_err(|e| UsageError(e.to_string())))
        .transpose()?;
    let (scenario, config) = load(cli)?;
    tracing::info!(
        "running {} ({}) from {}",
        scenario.name,
        scenario.description,
        cli.scenario.display()
    );
    let outcome = simulate(scenario, config);
    if outcome.summary.diverged {
        tracing::warn!(
            "{}: the vertical emulation left its stroke or force limits, or blew up",
            outcome.scenario.name
        );
    }

    let json = serde_json::to_string_pretty(&outcome.summary)?;
    writeln!(out, "{json}").context("writing the summary to stdout")?;
    out.flush().context("writing the summary to stdout")?;
    if let Some(path) = &cli.summary_json {
        std::fs::write(path, format!("{json}\n"))
            .with_context(|| format!("writing the summary to {}", path.display()))?;
    }
    if let Some(path) = &cli.csv {
        write_csv_file(
            &outcome.records,
            outcome.config.emulation.reference_mode,
            path,
        )?;
    }
    if let (Some(path), Some(format)) = (&cli.plot, plot_format) {
        let info = plot::PlotInfo::new(&outcome.scenario, &outcome.config, &outcome.summary);
        let data = plot::PlotData::from_records(&outcome.records);
        plot::draw(&data, &info, path, format)?;
    }
    Ok(outcome)
}

/// Shows a progress bar once the run has taken, or looks set to take, more
/// than about two seconds. Hidden when stderr is not a terminal.
struct Progress {
    start: Instant,
    bar: Option<ProgressBar>,
}

impl Progress {
    const SLOW: Duration = Duration::from_secs(2);
    /// Too early to extrapolate before this.
    const SETTLE: Duration = Duration::from_millis(300);

    fn new() -> Self {
        Progress {
            start: Instant::now(),
            bar: None,
        }
    }

    fn update(&mut self, tick: u64, max_ticks: u64) {
        if let Some(bar) = &self.bar {
            bar.set_position(tick);
            return;
        }
        let elapsed = self.start.elapsed();
        let projected = if tick > 0 && elapsed >= Self::SETTLE {
            elapsed.mul_f64(max_ticks as f64 / tick as f64)
        } else {
            Duration::ZERO
        };
        if elapsed < Self::SLOW && projected < Self::SLOW {
            return;
        }
        let bar = ProgressBar::with_draw_target(Some(max_ticks), ProgressDrawTarget::stderr());
        if let Ok(style) =
            ProgressStyle::with_template("simulating [{wide_bar}] {pos}/{len} ticks, {eta} left")
        {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_position(tick);
        self.bar = Some(bar);
    }

    fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}

/// The CSV columns, units in the names. The applied reference is a velocity
/// in velocity mode and a position in position mode.
pub fn csv_header(mode: ReferenceMode) -> Vec<&'static str> {
    vec![
        "tick",
        "time_s",
        "phase",
        "controller",
        "valves",
        "supply_pressure_bar",
        "brake_pressure_bar",
        "pressure_demand_bar",
        "drum_speed_m_per_s",
        "drum_distance_m",
        "wheel_speed_m_per_s",
        "slip",
        "wheel_locked",
        "tire_force_n",
        "tire_normal_force_n",
        "load_cell_force_n",
        "actuator_position_m",
        "actuator_velocity_m_per_s",
        "on_end_stop",
        "force_saturated",
        "emulated_position_m",
        "emulated_velocity_m_per_s",
        "load_transfer_n",
        "drum_decel_m_per_s2",
        match mode {
            ReferenceMode::Velocity => "applied_reference_m_per_s",
            ReferenceMode::Position => "applied_reference_m",
        },
    ]
}

/// Writes the header and one row per record. Numbers are written in Rust's
/// shortest round-trip form (so the file is exact and deterministic), enums
/// as their names, booleans as 0/1, NaN as an empty field.
pub fn write_csv(
    records: &[TickRecord],
    mode: ReferenceMode,
    w: &mut impl Write,
) -> io::Result<()> {
    writeln!(w, "{}", csv_header(mode).join(","))?;
    let mut line = String::new();
    for r in records {
        line.clear();
        line.push_str(&r.tick.to_string());
        push_number(&mut line, r.time_s);
        for text in [r.phase.as_str(), r.controller.as_str(), r.valves.as_str()] {
            line.push(',');
            line.push_str(text);
        }
        for v in [
            r.supply_pressure_bar,
            r.brake_pressure_bar,
            r.pressure_demand_bar,
            r.drum_speed_m_per_s,
            r.drum_distance_m,
            r.wheel_speed_m_per_s,
            r.slip,
        ] {
            push_number(&mut line, v);
        }
        push_bool(&mut line, r.wheel_locked);
        for v in [
            r.tire_force_n,
            r.tire_normal_force_n,
            r.load_cell_force_n,
            r.actuator_position_m,
            r.actuator_velocity_m_per_s,
        ] {
            push_number(&mut line, v);
        }
        push_bool(&mut line, r.on_end_stop);
        push_bool(&mut line, r.force_saturated);
        for v in [
            r.emulated_position_m,
            r.emulated_velocity_m_per_s,
            r.load_transfer_n,
            r.drum_decel_m_per_s2,
            r.applied_reference,
        ] {
            push_number(&mut line, v);
        }
        line.push('\n');
        w.write_all(line.as_bytes())?;
    }
    Ok(())
}

fn push_number(line: &mut String, v: f64) {
    line.push(',');
    if !v.is_nan() {
        line.push_str(&v.to_string());
    }
}

fn push_bool(line: &mut String, b: bool) {
    line.push_str(if b { ",1" } else { ",0" });
}

fn write_csv_file(records: &[TickRecord], mode: ReferenceMode, path: &Path) -> Result<()> {
    let write = || -> io::Result<()> {
        let mut w = BufWriter::new(File::create(path)?);
        write_csv(records, mode, &mut w)?;
        w.flush()
    };
    write().with_context(|| format!("writing the CSV to {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario_and_config() -> (Scenario, RigConfig) {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let cli = Cli::parse_from([
            "rig-sim".as_ref(),
            root.join("config/scenarios/locked-wheel.toml").as_os_str(),
            "--config".as_ref(),
            root.join("config/rig.toml").as_os_str(),
        ]);
        load(&cli).expect("shipped scenario loads")
    }

    #[test]
    fn csv_rows_have_as_many_fields_as_the_header_and_nan_is_empty() {
        let (scenario, config) = scenario_and_config();
        let records: Vec<TickRecord> = Simulation::new(config.clone(), &scenario)
            .run(|_, _| {})
            .into_iter()
            .take(700)
            .collect();
        let mut bytes = Vec::new();
        write_csv(&records, config.emulation.reference_mode, &mut bytes).expect("in memory");
        let text = String::from_utf8(bytes).expect("utf-8");
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().expect("header").split(',').collect();
        assert_eq!(header.len(), csv_header(ReferenceMode::Velocity).len());
        let demand = header
            .iter()
            .position(|h| *h == "pressure_demand_bar")
            .expect("demand column");
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len(), 700);
        for row in &rows {
            assert_eq!(row.len(), header.len(), "{row:?}");
            // The locked-wheel controller has no pressure demand: NaN, empty.
            assert_eq!(row[demand], "");
        }
        assert!(rows.iter().any(|r| r[2] == "apply" || r[2] == "braking"));
    }

    #[test]
    fn error_message_does_not_repeat_a_cause_the_message_already_quotes() {
        let source = io::Error::other("disk full");
        let outer = anyhow::Error::new(io::Error::other(format!("cannot write x: {source}")))
            .context("saving");
        assert_eq!(error_message(&outer), "saving: cannot write x: disk full");
        let Err(err) = ConfigSource::read("/no/such/rig.toml") else {
            panic!("a missing config file is an error");
        };
        let message = error_message(&anyhow::Error::new(err));
        assert_eq!(message.matches("No such file").count(), 1, "{message}");
    }

    #[test]
    fn exit_code_is_2_for_bad_input_and_1_otherwise() {
        let bad = anyhow::Error::new(UsageError("x".into())).context("outer");
        assert_eq!(exit_code(&bad), 2);
        let io = anyhow::Error::new(io::Error::other("disk full"));
        assert_eq!(exit_code(&io), 1);
    }
}
