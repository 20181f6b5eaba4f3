//! The CAN side of the rig, simulated: [`rig_model::cores::PlantCore`] behind
//! the rig's CAN map, answering as the drive (node 1), the DAQ (node 2) and
//! the valve driver (node 3) would. With it the full set runs over CAN with
//! the I/O process in place of the plant process.
//!
//! - **NMT**: it sends the three boot-up frames when it starts and after an
//!   NMT reset; it answers SYNC only while operational (NMT start), and
//!   ends its run on NMT stop.
//! - **SYNC k**: it first advances the plant one tick under the last RPDOs
//!   received (the commands of tick k-1; none before the first, as the
//!   plant process does), then sends the drive's and the DAQ's TPDOs for
//!   tick k, each carrying SYNC k's counter. So the I/O process sees
//!   exactly the frames the plant process would publish, quantised by the
//!   map. A SYNC counter that skips ticks advances the plant once per tick
//!   skipped (counted).
//! - **The drive** is a CiA 402 power state machine ([`Drive402`]): it powers
//!   up in Switch On Disabled, changes state only on the right controlword
//!   from the right state (applied at SYNC), follows its target only in
//!   Operation Enabled (otherwise the plate is held), and latches a fault
//!   until the fault-reset bit rises.
//! - **Before the run** the plate hangs above the corner ([`PlateApproach`]):
//!   SYNCs move it as the drive is told, and the load cell reads its offset
//!   less the plate's weight until contact. The run, and the plant, begin
//!   at the first SYNC with the drive enabled in velocity mode.
//! - **E-stop** (valve RPDO) puts the plant in its safe state, as the rig's
//!   e-stop relay would; lowering it leaves it.
//! - **Scripted faults** for tests ([`PeerFaults`]): lost DAQ frames, error
//!   frames, bus-off, a wrong DLC, an out-of-range signal, an unknown id, a
//!   drive that falls silent, a drive fault at a tick, a drive stuck in
//!   Switch On Disabled.
//!
//! It runs on any [`CanBus`]: a real socket ([`run`]), an in-memory bus in
//! another thread, or in the same thread as the I/O side through
//! [`InlinePeerBus`], which makes the whole cycle deterministic.
//!
//! By concern: `peer` (the nodes, their fault script and counts), `drive`
//! (the drive's power state machine), `plate` (the plate before the run),
//! `inline` (the peer in the I/O side's thread); this file has the process
//! around them ([`serve`], [`run`]).

mod drive;
mod inline;
mod peer;
mod plate;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use rig_can::{BusError, CanBus, DbcError, RigCanMap, SocketCanBus};
use rig_config::scenario::ScenarioError;
use rig_node::process::{ProcessArgs, StopFlag};

pub use drive::Drive402;
pub use inline::InlinePeerBus;
pub use peer::{CanPeer, PeerFaults, PeerStats, UNKNOWN_ID};
pub use plate::{PlateApproach, PlateSetup};

/// The peer's arguments: the common ones (config, scenario) plus the bus.
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    #[command(flatten)]
    pub process: ProcessArgs,
    /// SocketCAN interface (`vcan0` in the test VM).
    #[arg(long, default_value = "vcan0")]
    pub can_interface: String,
    /// The rig's CAN map.
    #[arg(long, default_value = "config/rig.dbc")]
    pub dbc: PathBuf,
    #[command(flatten)]
    pub faults: PeerFaults,
    #[command(flatten)]
    pub plate: PlateSetup,
    /// Ends the run after this long without a frame once it started (0: never).
    #[arg(long, default_value_t = 30.0)]
    pub idle_timeout_s: f64,
    /// Writes the peer's counts as JSON here at the end.
    #[arg(long)]
    pub stats_json: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum PeerError {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Map(#[from] DbcError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("cannot write {path}")]
    Stats {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Serves a bus until NMT stop, the stop flag, or `idle` without a frame.
pub fn serve(
    peer: &mut CanPeer,
    bus: &mut impl CanBus,
    stop: &StopFlag,
    idle: Option<Duration>,
) -> Result<(), BusError> {
    peer.boot(bus)?;
    let mut last = Instant::now();
    while !peer.finished() && !stop.raised() {
        match bus.recv_timeout(Duration::from_millis(50))? {
            Some(frame) => {
                last = Instant::now();
                peer.handle(&frame, bus)?;
            }
            None => {
                if idle.is_some_and(|d| last.elapsed() >= d) {
                    tracing::warn!("peer: no frame for {idle:?}: ending");
                    break;
                }
            }
        }
    }
    Ok(())
}

/// The peer on a SocketCAN interface.
pub fn run(args: &PeerArgs, stop: &StopFlag) -> Result<PeerStats, PeerError> {
    let (config, scenario) = args.process.load()?;
    let map = RigCanMap::from_dbc_file(&args.dbc)?;
    let mut bus = SocketCanBus::open(&args.can_interface)?;
    let mut peer =
        CanPeer::new(map, &config, &scenario, args.faults.clone()).with_plate(&config, &args.plate);
    let idle = (args.idle_timeout_s > 0.0).then(|| Duration::from_secs_f64(args.idle_timeout_s));
    tracing::info!(interface = %args.can_interface, "peer: serving");
    serve(&mut peer, &mut bus, stop, idle)?;
    let stats = *peer.stats();
    if let Some(path) = &args.stats_json {
        let mut json = serde_json::to_value(stats).unwrap_or_default();
        // The drive's states in the order it entered them: what the
        // bring-up, a fault and its reset, and the shutdown did to it.
        let states: Vec<&str> = peer.drive().history().iter().map(|s| s.name()).collect();
        json["drive_states"] = states.into();
        json["handover_position_m"] = peer.handover().map(|h| h.position_m).into();
        json["contact_position_m"] = peer.approach().contact_position_m.into();
        let text = serde_json::to_string_pretty(&json).unwrap_or_default();
        std::fs::write(path, text + "\n").map_err(|source| PeerError::Stats {
            path: path.clone(),
            source,
        })?;
    }
    Ok(stats)
}
