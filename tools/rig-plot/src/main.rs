//! `rig-plot`: draws every figure, so that the `rig` supervisor links no
//! plotting, font or image code. `rig test` calls `rig-plot test` for
//! `plot.png`, `rig campaign` calls `rig-plot campaign` for `report.html`,
//! `rig replay` calls `rig-plot replay` for `replay.png`; each can be run by
//! hand on a run's outputs too.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use rig_analysis::summary::SummaryBuilder;
use rig_config::scenario::Scenario;
use rig_config::{ConfigSource, Override};
use rig_plot::{campaign, replay, test_plot};
use rig_recording::Recording;

/// Draws rigstack's figures from a run's outputs.
#[derive(Debug, Parser)]
#[command(name = "rig-plot", version)]
struct Cli {
    #[command(subcommand)]
    figure: Figure,
}

#[derive(Debug, Subcommand)]
enum Figure {
    /// A recorded braking test as stacked panels on one time axis (the
    /// paper's Figs. 9 and 10): `rig test`'s plot.png.
    Test {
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
    },
    /// A campaign's DIR/report.html from its DIR/results.json (with the
    /// baseline comparison `rig campaign --baseline` put there).
    Campaign {
        /// The campaign directory.
        dir: PathBuf,
    },
    /// A replay's DIR/replay.png from its DIR/commands.csv.
    Replay {
        /// The replay's output directory.
        dir: PathBuf,
        /// The tick period of the replayed run, s.
        #[arg(long, value_parser = parse_period_s)]
        period_s: f64,
        #[arg(long, default_value = "")]
        title: String,
        #[arg(long, default_value = "")]
        subtitle: String,
        /// The name of the replayed command's panel.
        #[arg(long, default_value = "replayed valve command")]
        replayed_label: String,
    },
}

fn parse_period_s(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && s > 0.0 => Ok(s),
        _ => Err(format!("`{text}` is no period in seconds above 0")),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match draw(cli.figure) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

fn draw(figure: Figure) -> Result<()> {
    match figure {
        Figure::Test {
            recording,
            scenario,
            config,
            overrides,
            out,
        } => {
            let format = test_plot::Format::from_path(&out)?;
            let scenario = Scenario::load(&scenario)?;
            let source = ConfigSource::read(&config)?;
            let config = scenario.rig_config(&source, &overrides)?;
            // One pass through the recording, holding a window of its
            // ticks and an envelope of each trace: a long run costs no
            // more memory than a short one. Its error names the file.
            let mut summary = SummaryBuilder::new(&config, &scenario);
            let mut data = test_plot::PlotData::default();
            Recording::stream_ticks(
                &recording,
                &config,
                |_| {},
                |record| {
                    summary.push(&record);
                    data.push(&record);
                },
            )?;
            let info = test_plot::PlotInfo::new(&scenario, &config, &summary.finish());
            test_plot::draw(&data, &info, &out, format)
        }
        Figure::Campaign { dir } => {
            campaign::write_report(&dir)?;
            Ok(())
        }
        Figure::Replay {
            dir,
            period_s,
            title,
            subtitle,
            replayed_label,
        } => {
            let text = replay::PlotText {
                title,
                subtitle,
                replayed_label,
            };
            replay::write_plot(&dir, period_s, &text)?;
            Ok(())
        }
    }
}
