//! `rig-watchdog`: staleness and limit checks on every tick; latches the
//! safe state and publishes the brake-slot decision.

use std::process::ExitCode;

use clap::Parser;
use rig_node::process::{ProcessArgs, service_main};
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
    let cli = Cli::parse();
    service_main(
        "rig-watchdog",
        &cli.process.realtime,
        |stop| run(&cli.process, stop),
        |e| matches!(e, WatchdogError::Input(_)),
        |stats| {
            tracing::info!(
                ticks = stats.ticks,
                lost_frames = stats.lost_frames,
                deadline_misses = stats.deadline_misses,
                tripped = stats.trip.is_some(),
                "watchdog done"
            )
        },
    )
}
