use std::process::ExitCode;

use clap::Parser;
use rig_brake::{BrakeError, BrakeOptions, Fault, run};
use rig_msgs::ControllerKind;
use rig_node::process::{ProcessArgs, service_main};

/// The rigstack brake process: sequencer and wheel controller.
#[derive(Debug, Parser)]
#[command(name = "rig-brake", version)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
    /// The slot this controller publishes on (0 or 1).
    #[arg(long, default_value_t = 0)]
    slot: u8,
    /// The wheel controller, instead of the scenario's.
    #[arg(long, value_parser = parse_controller)]
    controller: Option<ControllerKind>,
    /// Injects a fault (tests).
    #[arg(long, value_enum)]
    fault: Option<Fault>,
}

fn parse_controller(name: &str) -> Result<ControllerKind, String> {
    ControllerKind::from_name(name).ok_or_else(|| {
        format!("unknown controller `{name}`: rule_based, slip_regulator, locked_wheel or none")
    })
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    service_main(
        "rig-brake",
        &cli.process.realtime,
        |stop| {
            let options = BrakeOptions {
                slot: cli.slot,
                controller: cli.controller,
                fault: cli.fault,
            };
            run(&cli.process, options, stop)
        },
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
