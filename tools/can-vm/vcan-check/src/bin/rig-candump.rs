//! `rig-candump`: a minimal `candump -L` for the SocketCAN guest of `tools/can-vm/` (busybox
//! has no can-utils; why not Debian's: tools/can-vm/README.md). It logs the frames of one
//! interface, optionally only some identifiers (kernel filters, so the rest never wake it), one
//! line per frame in candump's log format:
//!
//! ```text
//! (1735270496.916858) vcan0 203#0102030405060708
//! (1735270496.917001) vcan0 20000088#0000000000000000     error frame (CAN_ERR_FLAG | class)
//! ```
//!
//! It runs until SIGINT or SIGTERM, then prints the number of frames on stdout. The log is
//! flushed at least every 100 ms, so a script can follow the run in it (the guest script
//! waits for the braking phase and then for the e-stop that way: cheaper than asking the
//! supervisor, which under TCG takes a second of the guest's one CPU per call).
//! `tests/can_vm.rs` reads the log on the host to see what went over the bus, e.g. that the
//! I/O process raised the e-stop bit of the valve driver's RPDO.

use std::fs::File;
use std::io::{BufWriter, ErrorKind, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use clap::Parser;
use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, sigaction};
use socketcan::{CanFilter, CanSocket, Socket, SocketOptions};

const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_RTR_FLAG: u32 = 0x4000_0000;
const CAN_ERR_FLAG: u32 = 0x2000_0000;
const CAN_SFF_MASK: u32 = 0x7FF;
const CAN_EFF_MASK: u32 = 0x1FFF_FFFF;
/// How stale the log file may be behind the bus.
const FLUSH_PERIOD: Duration = Duration::from_millis(100);
/// Matches the identifier and the EFF/RTR flags, so a filter for 0x203 passes standard data
/// frames with that identifier only.
const FILTER_MASK: u32 = CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_SFF_MASK;

/// Logs the frames of a SocketCAN interface in candump's log format until SIGINT/SIGTERM.
#[derive(Debug, Parser)]
#[command(name = "rig-candump")]
struct Cli {
    /// The interface, e.g. vcan0.
    interface: String,
    /// The log file to write.
    #[arg(long)]
    out: PathBuf,
    /// Only standard frames with this identifier (hex, e.g. 203 or 0x203); repeatable.
    /// Without any, every frame.
    #[arg(long = "id", value_parser = parse_hex_id)]
    ids: Vec<u32>,
    /// Log error frames too.
    #[arg(long)]
    errors: bool,
}

fn parse_hex_id(text: &str) -> Result<u32, String> {
    let digits = text.trim_start_matches("0x").trim_start_matches("0X");
    match u32::from_str_radix(digits, 16) {
        Ok(id) if id <= CAN_SFF_MASK => Ok(id),
        _ => Err(format!("not an 11-bit hex identifier: {text}")),
    }
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: nix::libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// One frame as candump -L writes it (without the timestamp and interface).
fn format_frame(can_id: u32, dlc: u8, data: &[u8; 8]) -> String {
    let len = usize::from(dlc.min(8));
    let id = if can_id & CAN_ERR_FLAG != 0 {
        format!("{:08X}", can_id & (CAN_ERR_FLAG | CAN_EFF_MASK))
    } else if can_id & CAN_EFF_FLAG != 0 {
        format!("{:08X}", can_id & CAN_EFF_MASK)
    } else {
        format!("{:03X}", can_id & CAN_SFF_MASK)
    };
    if can_id & CAN_RTR_FLAG != 0 && can_id & CAN_ERR_FLAG == 0 {
        return format!("{id}#R");
    }
    let payload: String = data[..len].iter().map(|b| format!("{b:02X}")).collect();
    format!("{id}#{payload}")
}

fn run(cli: &Cli) -> Result<u64> {
    let action = SigAction::new(
        SigHandler::Handler(on_signal),
        SaFlags::empty(),
        SigSet::empty(),
    );
    for signal in [Signal::SIGINT, Signal::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe { sigaction(signal, &action) }.context("installing the signal handler")?;
    }
    let socket = CanSocket::open(&cli.interface)
        .with_context(|| format!("opening a CAN_RAW socket on {}", cli.interface))?;
    if !cli.ids.is_empty() {
        let filters: Vec<CanFilter> = cli
            .ids
            .iter()
            .map(|id| CanFilter::new(*id, FILTER_MASK))
            .collect();
        socket.set_filters(&filters).context("setting filters")?;
    }
    if cli.errors {
        socket
            .set_error_filter_accept_all()
            .context("enabling error frames")?;
    }
    // A bounded wait, so a signal is seen within 100 ms even on a quiet bus.
    socket
        .set_read_timeout(Duration::from_millis(100))
        .context("setting the read timeout")?;
    let file = File::create(&cli.out).with_context(|| format!("creating {}", cli.out.display()))?;
    let mut log = BufWriter::with_capacity(1 << 16, file);
    let mut frames = 0u64;
    let mut flushed_at = Instant::now();
    while !STOP.load(Ordering::Relaxed) {
        if flushed_at.elapsed() >= FLUSH_PERIOD {
            log.flush().context("writing the log")?;
            flushed_at = Instant::now();
        }
        match socket.read_raw_frame() {
            Ok(raw) => {
                let now = SystemTime::now()
                    .duration_since(UNIX_EPOCH)
                    .unwrap_or_default();
                writeln!(
                    log,
                    "({}.{:06}) {} {}",
                    now.as_secs(),
                    now.subsec_micros(),
                    cli.interface,
                    format_frame(raw.can_id, raw.can_dlc, &raw.data)
                )
                .context("writing the log")?;
                frames += 1;
            }
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) => {}
            Err(e) => bail!("reading {}: {e}", cli.interface),
        }
    }
    log.flush().context("writing the log")?;
    Ok(frames)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(frames) => {
            println!("rig-candump: {frames} frames to {}", cli.out.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("rig-candump: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
