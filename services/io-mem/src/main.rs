//! `rig-io-mem`: the I/O process of `rig-io` (CAN map, cycle, fail-safe)
//! with the rig's nodes simulated (`rig-can-peer`'s [`CanPeer`]) in a
//! thread of this process, on an in-memory bus. So a set runs with the I/O
//! process in place of the plant on a machine without CAN
//! (`config/sets/offline-can-mem.toml`). It takes `rig-io`'s options except
//! `--can-interface`, and the simulated nodes' fault and plate options
//! (`--drive-fault-at-tick`, `--stuck-switch-on-disabled`,
//! `--load-cell-offset-n`, ...; see `rig-can-peer`).

use std::process::ExitCode;

use clap::Parser;
use rig_can::{BusError, MemoryBus};
use rig_can_peer::{CanPeer, PeerFaults, PlateSetup, serve};
use rig_io::{IoArgs, IoError, IoReport, Setup, log_report, run_with, setup};
use rig_node::process::{StopFlag, service_main};

/// rig-io on an in-memory CAN bus, the rig's drive, DAQ and valve driver
/// simulated in the same process (no CAN interface needed).
#[derive(Debug, Parser)]
#[command(name = "rig-io-mem", version)]
struct Cli {
    #[command(flatten)]
    io: IoArgs,
    /// Faults the simulated nodes inject (`rig-can-peer`'s options).
    #[command(flatten)]
    faults: PeerFaults,
    /// How the simulated plate starts (`rig-can-peer`'s options).
    #[command(flatten)]
    plate: PlateSetup,
}

#[derive(Debug, thiserror::Error)]
enum MemError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("cannot start the simulated nodes: {0}")]
    Nodes(std::io::Error),
}

fn run(
    args: &IoArgs,
    faults: &PeerFaults,
    plate: &PlateSetup,
    stop: &StopFlag,
) -> Result<IoReport, MemError> {
    let Setup {
        config,
        scenario,
        map,
        opts,
    } = setup(args)?;
    tracing::warn!("no CAN interface: the rig's nodes are simulated in this process");
    let (io_end, mut peer_end) = MemoryBus::pair();
    let mut peer =
        CanPeer::new(map.clone(), &config, &scenario, faults.clone()).with_plate(&config, plate);
    let peer_stop = stop.clone();
    let nodes = std::thread::Builder::new()
        .name("can-peer".into())
        .spawn(move || serve(&mut peer, &mut peer_end, &peer_stop, None))
        .map_err(MemError::Nodes)?;
    let report = run_with(args, stop, map, opts, io_end);
    // The I/O end is gone now: the peer ends on NMT stop or a closed bus.
    match nodes.join() {
        Ok(Ok(()) | Err(BusError::Closed)) => {}
        Ok(Err(e)) => tracing::warn!(error = %e, "simulated nodes"),
        Err(_) => tracing::error!("simulated nodes panicked"),
    }
    Ok(report?)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    service_main(
        "rig-io-mem",
        &cli.io.process.realtime,
        |stop| run(&cli.io, &cli.faults, &cli.plate, stop),
        |e| matches!(e, MemError::Io(e) if e.is_bad_input()),
        log_report,
    )
}
