use std::process::ExitCode;

use clap::Parser;
use rig_emulator::{EmulatorError, run};
use rig_node::process::{ProcessArgs, service_main};

/// The rigstack emulator process: the 1 kHz emulation law.
#[derive(Debug, Parser)]
#[command(name = "rig-emulator", version)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    service_main(
        "rig-emulator",
        &cli.process.realtime,
        |stop| run(&cli.process, stop),
        |e| matches!(e, EmulatorError::Input(_)),
        |stats| {
            tracing::info!(
                ticks = stats.ticks,
                lost_frames = stats.lost_frames,
                "emulator done"
            )
        },
    )
}
