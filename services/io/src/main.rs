use std::process::ExitCode;

use clap::Parser;
use rig_io::{IoArgs, log_report, run};
use rig_node::process::service_main;

/// The rigstack hardware I/O process: the rig over SocketCAN (CAN map
/// config/rig.dbc) in place of the simulated plant.
#[derive(Debug, Parser)]
#[command(name = "rig-io", version)]
struct Cli {
    /// SocketCAN interface of the rig's bus (`can0` on the rig, `vcan0` in
    /// the test VM); bring it up first (`ip link set can0 up type can
    /// bitrate 1000000`). Without any CAN: the binary rig-io-mem.
    #[arg(long, default_value = "can0")]
    can_interface: String,
    #[command(flatten)]
    io: IoArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    service_main(
        "rig-io",
        &cli.io.process.realtime,
        |stop| run(&cli.io, &cli.can_interface, stop),
        |e| e.is_bad_input(),
        log_report,
    )
}
