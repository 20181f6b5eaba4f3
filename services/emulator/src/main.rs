use std::process::ExitCode;

use clap::Parser;
use rig_emulator::{EmulatorError, run};
use rig_shared::process::{ProcessArgs, StopFlag};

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
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let cli = Cli::parse_from(args);
    let stop = match StopFlag::install() {
        Ok(stop) => stop,
        Err(e) => {
            eprintln!("error: cannot install signal handlers: {e}");
            return ExitCode::FAILURE;
        }
    };
    match run(&cli.process, &stop) {
        Ok(stats) => {
            tracing::info!(
                ticks = stats.ticks,
                lost_frames = stats.lost_frames,
                "emulator done"
            );
            ExitCode::SUCCESS
        }
        Err(error @ EmulatorError::Input(_)) => {
            eprintln!("error: {error}");
            ExitCode::from(2)
        }
        Err(error) => {
            eprintln!("error: {error}");
            ExitCode::FAILURE
        }
    }
}
