//! Frames per second on a CAN interface, three ways:
//! - `write_read`: one socket writes a frame, another reads it, one frame at a time;
//! - `round_trips`: ping-pong, a frame out and an echo back from a second thread;
//! - `one_way`: a writer thread streams frames while a reader thread drains them, with at
//!   most `window` frames in flight so the reader's queue never overflows (nothing dropped).
//!
//! Every received frame's payload is checked against the sequence number it should carry,
//! so a rate is only reported for frames that arrived intact and in order.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread;
use std::time::{Duration, Instant};

use serde::Serialize;
use socketcan::{
    CanFilter, CanFrame, CanSocket, EmbeddedFrame, Id, Socket, SocketOptions, StandardId,
};

use crate::{VcanError, open};

/// Ids the bench uses; filters keep each socket to its own stream.
const PING_ID: u16 = 0x601;
const PONG_ID: u16 = 0x581;
/// How long a reader waits before it declares a frame lost.
const LOST_AFTER: Duration = Duration::from_secs(2);
/// ENOBUFS: the socket's send buffer is full; retry after a yield.
const ENOBUFS: i32 = 105;

#[derive(Debug, Serialize)]
pub struct BenchReport {
    pub interface: String,
    pub frames: u64,
    pub write_read_frames_per_s: f64,
    pub round_trips_per_s: f64,
    pub one_way_frames_per_s: f64,
    pub one_way_window: u64,
    pub cpus: usize,
}

fn bench_err(what: impl std::fmt::Display) -> VcanError {
    VcanError::Bench(what.to_string())
}

fn frame(id: u16, seq: u64) -> Result<CanFrame, VcanError> {
    let id = StandardId::new(id).ok_or_else(|| bench_err(format!("{id:#x} is not 11-bit")))?;
    CanFrame::new(Id::Standard(id), &seq.to_le_bytes()).ok_or_else(|| bench_err("build frame"))
}

fn seq_of(f: &CanFrame) -> Option<u64> {
    f.data().try_into().ok().map(u64::from_le_bytes)
}

fn only(s: &CanSocket, id: u16) -> Result<(), VcanError> {
    s.set_filters(&[CanFilter::new(u32::from(id), 0x7ff)])
        .map_err(|e| bench_err(format!("set_filters: {e}")))
}

fn write(s: &CanSocket, f: &CanFrame) -> Result<(), VcanError> {
    loop {
        match s.write_frame(f) {
            Ok(()) => return Ok(()),
            Err(e) if e.raw_os_error() == Some(ENOBUFS) => thread::yield_now(),
            Err(e) => return Err(bench_err(format!("write: {e}"))),
        }
    }
}

fn read_seq(s: &CanSocket, want: u64, what: &str) -> Result<(), VcanError> {
    let f = s
        .read_frame_timeout(LOST_AFTER)
        .map_err(|e| bench_err(format!("{what}: frame {want} lost ({e})")))?;
    match seq_of(&f) {
        Some(got) if got == want => Ok(()),
        got => Err(bench_err(format!(
            "{what}: frame {want} arrived as {got:?}"
        ))),
    }
}

fn per_s(frames: u64, since: Instant) -> f64 {
    frames as f64 / since.elapsed().as_secs_f64().max(1e-9)
}

pub fn run(interface: &str, frames: u64, window: u64) -> Result<BenchReport, VcanError> {
    if frames == 0 || window == 0 {
        return Err(bench_err("--frames and --window must be at least 1"));
    }
    Ok(BenchReport {
        interface: interface.to_owned(),
        frames,
        write_read_frames_per_s: write_read(interface, frames)?,
        round_trips_per_s: round_trips(interface, frames)?,
        one_way_frames_per_s: one_way(interface, frames, window)?,
        one_way_window: window,
        cpus: thread::available_parallelism().map_or(1, |n| n.get()),
    })
}

fn write_read(interface: &str, frames: u64) -> Result<f64, VcanError> {
    let tx = open(interface)?;
    let rx = open(interface)?;
    only(&rx, PING_ID)?;
    let start = Instant::now();
    for seq in 0..frames {
        write(&tx, &frame(PING_ID, seq)?)?;
        read_seq(&rx, seq, "write_read")?;
    }
    Ok(per_s(frames, start))
}

fn round_trips(interface: &str, frames: u64) -> Result<f64, VcanError> {
    let ping = open(interface)?;
    only(&ping, PONG_ID)?;
    let pong = open(interface)?;
    only(&pong, PING_ID)?;
    let echo = thread::spawn(move || -> Result<(), VcanError> {
        for seq in 0..frames {
            read_seq(&pong, seq, "round_trips echo")?;
            write(&pong, &frame(PONG_ID, seq)?)?;
        }
        Ok(())
    });
    let start = Instant::now();
    let mut result = Ok(());
    for seq in 0..frames {
        result =
            write(&ping, &frame(PING_ID, seq)?).and_then(|()| read_seq(&ping, seq, "round_trips"));
        if result.is_err() {
            break;
        }
    }
    let rate = per_s(frames, start);
    let echoed = echo
        .join()
        .map_err(|_| bench_err("round_trips echo thread panicked"))?;
    result.and(echoed).map(|()| rate)
}

fn one_way(interface: &str, frames: u64, window: u64) -> Result<f64, VcanError> {
    let tx = open(interface)?;
    let rx = open(interface)?;
    only(&rx, PING_ID)?;
    let received = Arc::new(AtomicU64::new(0));
    let reader_count = Arc::clone(&received);
    let reader = thread::spawn(move || -> Result<(), VcanError> {
        for seq in 0..frames {
            read_seq(&rx, seq, "one_way")?;
            reader_count.store(seq + 1, Ordering::Release);
        }
        Ok(())
    });
    let start = Instant::now();
    for seq in 0..frames {
        // Stay within the window; give up if the reader stopped (it reports why).
        while seq - received.load(Ordering::Acquire) >= window {
            if reader.is_finished() {
                break;
            }
            thread::yield_now();
        }
        if reader.is_finished() {
            break;
        }
        write(&tx, &frame(PING_ID, seq)?)?;
    }
    reader
        .join()
        .map_err(|_| bench_err("one_way reader thread panicked"))??;
    Ok(per_s(frames, start))
}
