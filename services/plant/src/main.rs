use std::process::ExitCode;

use clap::Parser;
use rig_node::process::{ProcessArgs, service_main};
use rig_plant::{PlantError, run};

/// The rigstack plant process: the simulated rig in place of the hardware I/O.
#[derive(Debug, Parser)]
#[command(name = "rig-plant", version)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    service_main(
        "rig-plant",
        &cli.process.realtime,
        |stop| run(&cli.process, stop),
        |e| matches!(e, PlantError::Input(_)),
        |stats| {
            tracing::info!(
                ticks = stats.ticks,
                deadline_misses = stats.deadline_misses,
                "plant done"
            )
        },
    )
}
