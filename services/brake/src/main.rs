use std::process::ExitCode;

use clap::Parser;
use rig_brake::{BrakeError, run};
use rig_shared::process::{ProcessArgs, service_main};

/// The rigstack brake process: sequencer and wheel controller.
#[derive(Debug, Parser)]
#[command(name = "rig-brake", version)]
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
    let cli = Cli::parse_from(args);
    service_main(
        "rig-brake",
        |stop| run(&cli.process, stop),
        |e| matches!(e, BrakeError::Input(_)),
        |stats| {
            tracing::info!(
                ticks = stats.ticks,
                lost_frames = stats.lost_frames,
                "brake done"
            )
        },
    )
}
