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
    run_main(std::env::args_os())
}

/// The process's entry point with its arguments; `rig` also starts the set
/// through it, as `rig __service <name> ...`, so one build runs everything.
pub fn run_main(args: impl IntoIterator<Item = std::ffi::OsString>) -> ExitCode {
    let cli = Cli::parse_from(args);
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
