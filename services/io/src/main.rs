use std::process::ExitCode;

use clap::Parser;
use rig_io::{IoArgs, run};
use rig_node::process::service_main;

/// The rigstack hardware I/O process: the rig over SocketCAN (CAN map
/// config/rig.dbc) in place of the simulated plant.
#[derive(Debug, Parser)]
#[command(name = "rig-io", version)]
struct Cli {
    #[command(flatten)]
    io: IoArgs,
}

fn main() -> ExitCode {
    run_main(std::env::args_os())
}

/// The process's entry point with its arguments; `rig` also starts the set
/// through it, as `rig __service rig-io ...`, so one build runs everything.
pub fn run_main(args: impl IntoIterator<Item = std::ffi::OsString>) -> ExitCode {
    let cli = Cli::parse_from(args);
    service_main(
        "rig-io",
        &cli.io.process.realtime,
        |stop| run(&cli.io, stop),
        |e| e.is_bad_input(),
        |report| {
            let io = &report.io;
            tracing::info!(
                ticks = report.owner.ticks,
                degraded_ticks = io.degraded_ticks,
                bus_faults = io.faults.total(),
                late_frames = io.late_frames,
                send_failures = io.send_failures,
                sync_to_frame_p50_us = io.sync_to_frame.quantile_us(0.5),
                sync_to_frame_p99_us = io.sync_to_frame.quantile_us(0.99),
                cpu_us_per_tick = report.cpu_us_per_tick,
                "io done"
            )
        },
    )
}
