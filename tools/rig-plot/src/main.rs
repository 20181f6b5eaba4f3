//! `rig-plot`: draws a recorded braking test the way the paper shows one
//! (Figs. 9 and 10). `rig test` calls it for `plot.png`, so that the `rig`
//! supervisor itself links no plotting or font code.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use rig_analysis::summary::Summary;
use rig_config::scenario::Scenario;
use rig_config::{ConfigSource, Override};
use rig_recording::Recording;

/// Draws a recording of a braking test as stacked panels on one time axis.
#[derive(Debug, Parser)]
#[command(name = "rig-plot", version)]
struct Cli {
    /// The recording (MCAP) of the test.
    recording: PathBuf,
    /// The scenario the test ran.
    #[arg(long)]
    scenario: PathBuf,
    /// The rig configuration it ran with.
    #[arg(long, default_value = "config/rig.toml")]
    config: PathBuf,
    /// A configuration override it ran with (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<Override>,
    /// The plot to write: `.png` or `.svg`.
    #[arg(long)]
    out: PathBuf,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match plot(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

fn plot(cli: &Cli) -> Result<()> {
    let format = rig_plot::Format::from_path(&cli.out)?;
    let scenario = Scenario::load(&cli.scenario)?;
    let source = ConfigSource::read(&cli.config)?;
    let config = scenario.rig_config(&source, &cli.overrides)?;
    let recording = Recording::read(&cli.recording)
        .with_context(|| format!("reading {}", cli.recording.display()))?;
    let records = recording.tick_records(&config);
    let summary = Summary::from_records(&records, &config, &scenario);
    let info = rig_plot::PlotInfo::new(&scenario, &config, &summary);
    rig_plot::draw(&records, &info, &cli.out, format)
}
