//! `rig-watchdog`: staleness and limit checks on every tick; latches the
//! safe state.

use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use rig_node::process::{ProcessArgs, StopFlag};
use rig_watchdog::{WatchdogError, run};

/// The rigstack watchdog process: staleness and limit checks, latches the
/// safe state.
#[derive(Debug, Parser)]
#[command(name = "rig-watchdog", version)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
}

fn main() -> ExitCode {
    run_main(std::env::args_os())
}

/// The process's entry point with its arguments; `rig` also starts the set
/// through it, as `rig __service <name> ...`, so one build runs everything.
pub fn run_main(args: impl IntoIterator<Item = std::ffi::OsString>) -> ExitCode {
    // First of all, so that a stop request during start-up is not fatal.
    let stop = StopFlag::install();
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let cli = Cli::parse_from(args);
    if let Err(e) = rig_node::process::apply_realtime(&cli.process.realtime) {
        eprintln!("error: real-time settings: {e}");
        return ExitCode::from(rig_node::process::REALTIME_REFUSED);
    }
    match watch(&cli, stop) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            tracing::error!("{error:#}");
            // Bad configuration or scenario: exit 2, like the other services.
            if error
                .downcast_ref::<WatchdogError>()
                .is_some_and(|e| matches!(e, WatchdogError::Input(_)))
            {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

fn watch(cli: &Cli, stop: std::io::Result<StopFlag>) -> anyhow::Result<()> {
    let stop = stop.context("cannot install signal handlers")?;
    let stats = run(&cli.process, &stop)?;
    tracing::info!(
        ticks = stats.ticks,
        lost_frames = stats.lost_frames,
        deadline_misses = stats.deadline_misses,
        tripped = stats.trip.is_some(),
        "watchdog done"
    );
    Ok(())
}
