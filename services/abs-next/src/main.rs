use std::process::ExitCode;

use clap::Parser;
use rig_abs_next::DampedSlipRegulator;
use rig_brake::{BrakeError, BrakeOptions, Fault, run_with};
use rig_node::process::{ProcessArgs, service_main};

/// rig-abs-next: a braking-controller process with its own slip regulator.
#[derive(Debug, Parser)]
#[command(name = "rig-abs-next", version)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
    /// The slot this controller publishes on (0 or 1).
    #[arg(long, default_value_t = 0)]
    slot: u8,
    /// Injects a fault (tests).
    #[arg(long, value_enum)]
    fault: Option<Fault>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    service_main(
        "rig-abs-next",
        &cli.process.realtime,
        |stop| {
            let options = BrakeOptions {
                slot: cli.slot,
                controller: None,
                fault: cli.fault,
            };
            run_with(&cli.process, options, stop, |config, _| {
                Box::new(DampedSlipRegulator::new(config))
            })
        },
        |e| matches!(e, BrakeError::Input(_)),
        |stats| tracing::info!(ticks = stats.ticks, "rig-abs-next done"),
    )
}
