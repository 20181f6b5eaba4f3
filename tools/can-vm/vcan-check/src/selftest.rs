//! The self-test: each check opens its own sockets, so frames left over from one check never
//! reach the next (a socket only sees frames sent after it was bound).

use std::io::ErrorKind;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail, ensure};
use socketcan::{
    CanErrorFrame, CanFilter, CanFrame, CanSocket, EmbeddedFrame, ExtendedId, Frame, Id, Socket,
    SocketOptions, StandardId,
};

use crate::open;

/// `CAN_ERR_BUSOFF` and `CAN_ERR_CRTL` from `<linux/can/error.h>`: error classes in the id word.
const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
const CAN_ERR_CRTL: u32 = 0x0000_0004;

pub struct CheckResult {
    pub name: &'static str,
    pub outcome: Result<()>,
}

type Check = fn(&str, Duration) -> Result<()>;

/// What the checks run against.
pub struct Target<'a> {
    pub interface: &'a str,
    /// A second interface that must not see `interface`'s frames (`vcan.isolation`).
    pub isolated_from: Option<&'a str>,
    /// How long to wait for a frame that should arrive, and for silence where none should.
    pub wait: Duration,
}

/// Every check, in the order it runs; names are prefixed with `vcan.` in the report.
const CHECKS: &[(&str, Check)] = &[
    ("vcan.open", check_open),
    ("vcan.send_recv_standard", check_send_recv_standard),
    ("vcan.send_recv_extended", check_send_recv_extended),
    ("vcan.remote_frame", check_remote_frame),
    ("vcan.filter", check_filter),
    ("vcan.recv_own_msgs", check_recv_own_msgs),
    ("vcan.error_frame", check_error_frame),
    ("vcan.read_timeout", check_read_timeout),
];

const ISOLATION: &str = "vcan.isolation";

/// The names of every check `run_all` reports, for callers that assert on all of them.
pub fn check_names(with_isolation: bool) -> Vec<&'static str> {
    let mut names: Vec<_> = CHECKS.iter().map(|(name, _)| *name).collect();
    if with_isolation {
        names.push(ISOLATION);
    }
    names
}

pub fn run_all(target: &Target) -> Vec<CheckResult> {
    let mut results: Vec<CheckResult> = CHECKS
        .iter()
        .map(|(name, check)| CheckResult {
            name,
            outcome: check(target.interface, target.wait),
        })
        .collect();
    if let Some(other) = target.isolated_from {
        results.push(CheckResult {
            name: ISOLATION,
            outcome: check_isolation(target.interface, other, target.wait),
        });
    }
    for r in &results {
        match &r.outcome {
            Ok(()) => tracing::debug!(check = r.name, "ok"),
            Err(e) => tracing::warn!(check = r.name, "failed: {e:#}"),
        }
    }
    results
}

fn sock(interface: &str) -> Result<CanSocket> {
    Ok(open(interface)?)
}

fn std_id(raw: u16) -> Result<Id> {
    StandardId::new(raw)
        .map(Id::Standard)
        .ok_or_else(|| anyhow!("{raw:#x} is not an 11-bit id"))
}

fn data_frame(id: Id, data: &[u8]) -> Result<CanFrame> {
    CanFrame::new(id, data).ok_or_else(|| anyhow!("cannot build a frame of {} bytes", data.len()))
}

/// Reads one frame, failing after `wait`.
fn expect_frame(s: &CanSocket, wait: Duration, what: &str) -> Result<CanFrame> {
    s.read_frame_timeout(wait)
        .with_context(|| format!("no {what} within {wait:?}"))
}

/// Fails if any frame arrives within `wait`.
fn expect_silence(s: &CanSocket, wait: Duration, why: &str) -> Result<()> {
    match s.read_frame_timeout(wait) {
        Ok(f) => bail!("{why}, but got id word {:#x}", f.id_word()),
        Err(e) if e.kind() == ErrorKind::TimedOut => Ok(()),
        Err(e) => Err(e).context("read while expecting silence"),
    }
}

fn same_frame(got: &CanFrame, want: &CanFrame) -> Result<()> {
    ensure!(
        got.id_word() == want.id_word() && got.dlc() == want.dlc() && got.data() == want.data(),
        "received id word {:#x} dlc {} data {:02x?}, sent {:#x} dlc {} data {:02x?}",
        got.id_word(),
        got.dlc(),
        got.data(),
        want.id_word(),
        want.dlc(),
        want.data()
    );
    Ok(())
}

fn check_open(interface: &str, _wait: Duration) -> Result<()> {
    let s = sock(interface)?;
    // Defaults the I/O process relies on: loopback to other sockets on, own frames off.
    ensure!(s.loopback()?, "loopback is off by default");
    ensure!(!s.recv_own_msgs()?, "recv_own_msgs is on by default");
    Ok(())
}

/// A frame written on one socket arrives unchanged on another socket on the same interface.
fn round_trip(interface: &str, wait: Duration, frame: &CanFrame) -> Result<()> {
    let tx = sock(interface)?;
    let rx = sock(interface)?;
    tx.write_frame(frame).context("write")?;
    let got = expect_frame(&rx, wait, "frame")?;
    same_frame(&got, frame)
}

fn check_send_recv_standard(interface: &str, wait: Duration) -> Result<()> {
    let frame = data_frame(std_id(0x123)?, &[0xde, 0xad, 0xbe, 0xef, 0, 1, 2, 3])?;
    round_trip(interface, wait, &frame)
}

fn check_send_recv_extended(interface: &str, wait: Duration) -> Result<()> {
    let id = ExtendedId::new(0x1abc_de0f).ok_or_else(|| anyhow!("not a 29-bit id"))?;
    let frame = data_frame(Id::Extended(id), &[0x55, 0xaa])?;
    round_trip(interface, wait, &frame)?;
    ensure!(frame.is_extended(), "frame lost its extended flag");
    Ok(())
}

fn check_remote_frame(interface: &str, wait: Duration) -> Result<()> {
    let frame = CanFrame::new_remote(std_id(0x321)?, 4).ok_or_else(|| anyhow!("remote frame"))?;
    let tx = sock(interface)?;
    let rx = sock(interface)?;
    tx.write_frame(&frame).context("write")?;
    let got = expect_frame(&rx, wait, "remote frame")?;
    ensure!(got.is_remote_frame(), "received a non-remote frame");
    ensure!(got.dlc() == 4, "remote frame dlc {} != 4", got.dlc());
    Ok(())
}

/// A receive filter passes the matching id and drops the other.
fn check_filter(interface: &str, wait: Duration) -> Result<()> {
    let tx = sock(interface)?;
    let rx = sock(interface)?;
    rx.set_filters(&[CanFilter::new(0x100, 0x7ff)])
        .context("set_filters")?;
    tx.write_frame(&data_frame(std_id(0x200)?, &[2])?)?;
    tx.write_frame(&data_frame(std_id(0x100)?, &[1])?)?;
    let got = expect_frame(&rx, wait, "filtered frame")?;
    ensure!(
        got.id() == std_id(0x100)?,
        "filter passed id word {:#x}",
        got.id_word()
    );
    expect_silence(&rx, wait, "the filter should have dropped id 0x200")
}

/// recv_own_msgs on: the writer sees its frame; off (default): it does not.
fn check_recv_own_msgs(interface: &str, wait: Duration) -> Result<()> {
    let frame = data_frame(std_id(0x42)?, &[4, 2])?;
    let own = sock(interface)?;
    own.set_recv_own_msgs(true).context("set_recv_own_msgs")?;
    own.write_frame(&frame)?;
    same_frame(&expect_frame(&own, wait, "own frame")?, &frame)?;

    let plain = sock(interface)?;
    plain.write_frame(&frame)?;
    expect_silence(&plain, wait, "recv_own_msgs is off")
}

/// vcan makes no error frames of its own, so a test writes one; sockets see it only when
/// their error filter has its class.
fn check_error_frame(interface: &str, wait: Duration) -> Result<()> {
    let err = CanErrorFrame::new_error(CAN_ERR_BUSOFF, &[])
        .map_err(|e| anyhow!("build an error frame: {e}"))?;
    let writer = sock(interface)?;
    writer.set_recv_own_msgs(true)?;
    writer.set_error_filter(CAN_ERR_BUSOFF)?;
    let all = sock(interface)?;
    all.set_error_filter_accept_all()?;
    let other_class = sock(interface)?;
    other_class.set_error_filter(CAN_ERR_CRTL)?;
    let none = sock(interface)?; // default error filter: none

    writer.write_frame(&err).context("write an error frame")?;
    for (s, who) in [
        (&writer, "writer (own, BUSOFF mask)"),
        (&all, "accept-all socket"),
    ] {
        match expect_frame(s, wait, "error frame")? {
            CanFrame::Error(e) => ensure!(
                e.error_bits() == CAN_ERR_BUSOFF,
                "{who}: error bits {:#x}",
                e.error_bits()
            ),
            f => bail!("{who}: got a non-error frame, id word {:#x}", f.id_word()),
        }
    }
    expect_silence(&other_class, wait, "a CRTL-only error filter")?;
    expect_silence(&none, wait, "the default error filter")
}

/// An idle socket times out instead of blocking, both through poll and SO_RCVTIMEO.
fn check_read_timeout(interface: &str, wait: Duration) -> Result<()> {
    let s = sock(interface)?;
    s.set_filters(&[CanFilter::new(0x7ff, 0x7ff)])?; // nothing else sends 0x7ff
    match s.read_frame_timeout(wait) {
        Err(e) if e.kind() == ErrorKind::TimedOut => {}
        other => bail!("read_frame_timeout on an idle socket returned {other:?}"),
    }
    s.set_read_timeout(wait)?;
    match s.read_frame() {
        Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(()),
        other => bail!("read_frame with SO_RCVTIMEO on an idle socket returned {other:?}"),
    }
}

/// Two interfaces are two buses: a frame on one reaches the other's sockets only if it is
/// written there.
fn check_isolation(interface: &str, other: &str, wait: Duration) -> Result<()> {
    ensure!(
        interface != other,
        "--isolated-from names {interface} itself"
    );
    let tx = sock(interface)?;
    let here = sock(interface)?;
    let there = sock(other).with_context(|| format!("open {other}"))?;
    let frame = data_frame(std_id(0x77)?, &[7])?;
    tx.write_frame(&frame)?;
    same_frame(
        &expect_frame(&here, wait, "frame on the same interface")?,
        &frame,
    )?;
    expect_silence(&there, wait, &format!("{other} is a different bus"))
}
