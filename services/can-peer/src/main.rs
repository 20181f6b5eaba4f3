use std::process::ExitCode;

use clap::Parser;
use rig_can_peer::{PeerArgs, PeerError, run};
use rig_node::process::service_main;

/// The rig's CAN nodes simulated (drive, DAQ, valve driver): the plant
/// models behind config/rig.dbc on a SocketCAN interface, for tests.
#[derive(Debug, Parser)]
#[command(name = "rig-can-peer", version)]
struct Cli {
    #[command(flatten)]
    peer: PeerArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    service_main(
        "rig-can-peer",
        &cli.peer.process.realtime,
        |stop| run(&cli.peer, stop),
        |e| matches!(e, PeerError::Input(_) | PeerError::Map(_)),
        |stats| {
            tracing::info!(
                syncs = stats.syncs,
                faults_injected = stats.faults_injected,
                stale_drive_commands = stats.stale_drive_commands,
                "peer done"
            )
        },
    )
}
