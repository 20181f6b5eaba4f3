//! `rig-vcan-check`: proves that a SocketCAN interface works the way the rig's I/O process
//! uses it (frames, filters, error frames, read timeouts), and measures how many frames a
//! second it carries. It runs inside the QEMU guest of `tools/can-vm/` on `vcan0`; on a kernel
//! without AF_CAN (the development host) it fails and says so, it never pretends.
//!
//! `selftest` prints one `CHECK <name> ok|FAIL <reason>` line per check on stdout (the format
//! `tests/can_vm.rs` parses); `bench` prints one JSON object.

pub mod bench;
pub mod selftest;

use std::io;

use clap::{Parser, Subcommand};
use socketcan::{CanSocket, Socket};

/// Linux errno values the messages name (identical on every Linux architecture the rig runs on).
const EAFNOSUPPORT: i32 = 97;
const ENODEV: i32 = 19;
const ENETDOWN: i32 = 100;

#[derive(Debug, Parser)]
#[command(
    name = "rig-vcan-check",
    about = "Checks and benchmarks a SocketCAN interface"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Open, send/receive, filters, own messages, error frames and read timeouts.
    Selftest {
        #[arg(long, default_value = "vcan0")]
        interface: String,
        /// How long a check waits for a frame that should arrive, and for silence where none should.
        #[arg(long, default_value_t = 200)]
        wait_ms: u64,
        /// Also check that this second interface does not see the first one's frames.
        #[arg(long)]
        isolated_from: Option<String>,
    },
    /// Frames per second: write+read, ping-pong round trips, and one-way throughput.
    Bench {
        #[arg(long, default_value = "vcan0")]
        interface: String,
        /// Frames per measurement.
        #[arg(long, default_value_t = 20_000)]
        frames: u64,
        /// Frames the one-way writer may have in flight before it waits for the reader
        /// (keeps the reader's socket queue from overflowing, so nothing is dropped).
        #[arg(long, default_value_t = 64)]
        window: u64,
    },
}

#[derive(Debug, thiserror::Error)]
pub enum VcanError {
    #[error(
        "this kernel has no SocketCAN: socket(AF_CAN, SOCK_RAW, CAN_RAW) failed with \
         EAFNOSUPPORT (os error 97). Run this inside the QEMU guest (`bash tools/can-vm/setup.sh \
         target/vm`, then see tools/can-vm/README.md) or on a Linux host with CONFIG_CAN and vcan"
    )]
    NoAfCan,
    #[error(
        "CAN interface {interface} does not exist (ENODEV); create it with `ip link add dev \
         {interface} type vcan && ip link set {interface} up`"
    )]
    NoInterface { interface: String },
    #[error("CAN interface {interface} is down (ENETDOWN); `ip link set {interface} up`")]
    InterfaceDown { interface: String },
    #[error("{what}")]
    Io { what: String, source: io::Error },
    #[error("{failed} of {total} checks failed")]
    ChecksFailed { failed: usize, total: usize },
    #[error("bench: {0}")]
    Bench(String),
}

impl VcanError {
    /// The process exit code: 3 when there is no CAN stack or interface to test at all,
    /// 1 when something was tested and failed.
    pub fn exit_code(&self) -> u8 {
        match self {
            VcanError::NoAfCan
            | VcanError::NoInterface { .. }
            | VcanError::InterfaceDown { .. } => 3,
            _ => 1,
        }
    }

    /// Classifies an error from opening a socket on `interface`.
    pub fn from_open(interface: &str, source: io::Error) -> Self {
        match source.raw_os_error() {
            Some(EAFNOSUPPORT) => VcanError::NoAfCan,
            Some(ENODEV) => VcanError::NoInterface {
                interface: interface.to_owned(),
            },
            Some(ENETDOWN) => VcanError::InterfaceDown {
                interface: interface.to_owned(),
            },
            _ => VcanError::Io {
                what: format!("open a CAN_RAW socket on {interface}"),
                source,
            },
        }
    }
}

/// Fails with [`VcanError::NoAfCan`] when the kernel has no AF_CAN. Binding to ifindex 0
/// ("any interface") creates the socket without looking up a name, so a missing interface is
/// not mistaken for a missing protocol.
pub fn probe_af_can() -> Result<(), VcanError> {
    CanSocket::open_iface(0)
        .map(drop)
        .map_err(|e| VcanError::from_open("any", e))
}

/// Opens a raw CAN socket on `interface`, after checking that the kernel has AF_CAN at all.
pub fn open(interface: &str) -> Result<CanSocket, VcanError> {
    CanSocket::open(interface).map_err(|e| VcanError::from_open(interface, e))
}

/// Runs the command, writing its report to `out`.
pub fn run(cli: &Cli, out: &mut dyn io::Write) -> Result<(), VcanError> {
    probe_af_can()?;
    match &cli.command {
        Command::Selftest {
            interface,
            wait_ms,
            isolated_from,
        } => {
            // Fail before printing checks when there is nothing to test.
            drop(open(interface)?);
            let results = selftest::run_all(&selftest::Target {
                interface,
                isolated_from: isolated_from.as_deref(),
                wait: std::time::Duration::from_millis(*wait_ms),
            });
            let failed = results.iter().filter(|r| r.outcome.is_err()).count();
            for r in &results {
                let line = match &r.outcome {
                    Ok(()) => format!("CHECK {} ok", r.name),
                    Err(reason) => format!("CHECK {} FAIL {reason:#}", r.name),
                };
                writeln!(out, "{line}").map_err(|source| VcanError::Io {
                    what: "write the report".into(),
                    source,
                })?;
            }
            if failed > 0 {
                return Err(VcanError::ChecksFailed {
                    failed,
                    total: results.len(),
                });
            }
            Ok(())
        }
        Command::Bench {
            interface,
            frames,
            window,
        } => {
            let report = bench::run(interface, *frames, *window)?;
            let json = serde_json::to_string(&report)
                .map_err(|e| VcanError::Bench(format!("serialize the report: {e}")))?;
            writeln!(out, "{json}").map_err(|source| VcanError::Io {
                what: "write the report".into(),
                source,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_af_can_is_reported_as_eafnosupport_with_the_way_out() {
        let e = VcanError::from_open("vcan0", io::Error::from_raw_os_error(EAFNOSUPPORT));
        let msg = e.to_string();
        assert!(matches!(e, VcanError::NoAfCan));
        assert!(msg.contains("EAFNOSUPPORT"), "{msg}");
        assert!(msg.contains("tools/can-vm/setup.sh"), "{msg}");
        assert_eq!(e.exit_code(), 3);
    }

    #[test]
    fn a_missing_interface_names_the_interface_and_how_to_create_it() {
        let e = VcanError::from_open("vcan7", io::Error::from_raw_os_error(ENODEV));
        let msg = e.to_string();
        assert!(msg.contains("vcan7 does not exist"), "{msg}");
        assert!(msg.contains("type vcan"), "{msg}");
        assert_eq!(e.exit_code(), 3);
    }

    #[test]
    fn failed_checks_exit_with_one() {
        let e = VcanError::ChecksFailed {
            failed: 1,
            total: 7,
        };
        assert_eq!(e.exit_code(), 1);
        assert_eq!(e.to_string(), "1 of 7 checks failed");
    }

    #[test]
    fn the_bench_defaults_to_vcan0_and_a_bounded_window() {
        let cli = Cli::try_parse_from(["rig-vcan-check", "bench", "--frames", "10"])
            .expect("valid command line");
        match cli.command {
            Command::Bench {
                interface,
                frames,
                window,
            } => {
                assert_eq!(interface, "vcan0");
                assert_eq!(frames, 10);
                assert!(window > 0);
            }
            other => panic!("parsed as {other:?}"),
        }
    }
}
