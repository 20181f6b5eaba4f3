//! What `fsync` costs where the rig writes files, next to the 1 ms tick:
//!
//! - the logger's chunk flush (a chunk of `chunk_bytes`, the size a 200 ms
//!   chunk of a realtime run has), written and flushed to the page cache
//!   as the logger does, and the same followed by `sync_data`;
//! - `summary.json`: a plain `std::fs::write` against
//!   `rig_supervisor::atomic::write_atomically` (temporary file, fsync,
//!   rename, directory fsync);
//! - a line of `runs.jsonl`: an append, with and without `sync_data`.
//!
//! The two sides of each pair alternate, one sample each in turn, so the
//! disk's and the VM's noise fall on both alike. Percentiles, not a mean:
//! the machine is a noisy VM.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde_json::json;

pub struct Options {
    pub dir: PathBuf,
    pub chunks: usize,
    pub chunk_bytes: usize,
    /// Between two chunks: the disk's write-back runs as it would between
    /// a logger's flushes.
    pub interval: Duration,
    pub summaries: usize,
}

/// The tick the figures are set beside.
const TICK_US: f64 = 1000.0;

/// A summary.json's size (a realtime abs-stop's is ~9 kB; a long one
/// with swaps and deaths more).
const SUMMARY_BYTES: usize = 16 * 1024;

/// A runs.jsonl line's size.
const INDEX_LINE_BYTES: usize = 300;

pub fn report(options: &Options) -> Result<()> {
    std::fs::create_dir_all(&options.dir)
        .with_context(|| format!("creating {}", options.dir.display()))?;
    let chunk = filler(options.chunk_bytes);
    let (flush, synced) = chunks(options, &chunk)?;
    let summary = filler(SUMMARY_BYTES);
    let (plain, atomic) = summaries(&options.dir, options.summaries, &summary)?;
    let line = {
        let mut l = filler(INDEX_LINE_BYTES - 1);
        l.push(b'\n');
        l
    };
    let (append, append_synced) = appends(&options.dir, options.summaries, &line)?;
    let report = json!({
        "dir": options.dir.display().to_string(),
        "file_system": file_system(&options.dir),
        "tick_us": TICK_US,
        "logger_chunk": {
            "bytes": options.chunk_bytes,
            "chunks": options.chunks,
            "interval_ms": options.interval.as_secs_f64() * 1e3,
            "flush_us": stats(&flush),
            "flush_and_sync_data_us": stats(&synced),
        },
        "summary_json": {
            "bytes": SUMMARY_BYTES,
            "writes": options.summaries,
            "fs_write_us": stats(&plain),
            "write_atomically_us": stats(&atomic),
        },
        "runs_jsonl_line": {
            "bytes": INDEX_LINE_BYTES,
            "appends": options.summaries,
            "append_us": stats(&append),
            "append_and_sync_data_us": stats(&append_synced),
        },
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    let _ = std::fs::remove_dir_all(&options.dir);
    Ok(())
}

/// Bytes that do not compress to nothing on a file system that would.
fn filler(len: usize) -> Vec<u8> {
    let mut x: u32 = 0x9e37_79b9;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            b' ' + (x % 90) as u8
        })
        .collect()
}

fn chunks(options: &Options, chunk: &[u8]) -> Result<(Vec<Duration>, Vec<Duration>)> {
    let open = |name: &str| {
        let path = options.dir.join(name);
        std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))
    };
    let mut plain = std::io::BufWriter::new(open("flush.mcap")?);
    let synced_file = open("synced.mcap")?;
    let sync = synced_file.try_clone()?;
    let mut synced = std::io::BufWriter::new(synced_file);
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for _ in 0..options.chunks {
        let t = Instant::now();
        plain.write_all(chunk)?;
        plain.flush()?;
        a.push(t.elapsed());
        std::thread::sleep(options.interval / 2);
        let t = Instant::now();
        synced.write_all(chunk)?;
        synced.flush()?;
        sync.sync_data()?;
        b.push(t.elapsed());
        std::thread::sleep(options.interval / 2);
    }
    Ok((a, b))
}

fn summaries(dir: &Path, n: usize, bytes: &[u8]) -> Result<(Vec<Duration>, Vec<Duration>)> {
    let (plain_path, atomic_path) = (dir.join("plain.json"), dir.join("summary.json"));
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for _ in 0..n {
        let t = Instant::now();
        std::fs::write(&plain_path, bytes)?;
        a.push(t.elapsed());
        let t = Instant::now();
        rig_supervisor::atomic::write_atomically(&atomic_path, bytes)
            .with_context(|| format!("writing {}", atomic_path.display()))?;
        b.push(t.elapsed());
    }
    Ok((a, b))
}

fn appends(dir: &Path, n: usize, line: &[u8]) -> Result<(Vec<Duration>, Vec<Duration>)> {
    let open = |name: &str| {
        std::fs::File::options()
            .create(true)
            .append(true)
            .open(dir.join(name))
    };
    let (mut plain, mut synced) = (open("plain.jsonl")?, open("runs.jsonl")?);
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for _ in 0..n {
        let t = Instant::now();
        plain.write_all(line)?;
        a.push(t.elapsed());
        let t = Instant::now();
        synced.write_all(line)?;
        synced.sync_data()?;
        b.push(t.elapsed());
    }
    Ok((a, b))
}

fn stats(samples: &[Duration]) -> serde_json::Value {
    let mut us: Vec<f64> = samples.iter().map(|d| d.as_secs_f64() * 1e6).collect();
    us.sort_by(f64::total_cmp);
    let at = |q: f64| {
        us.get(((us.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    let round = |v: f64| (v * 10.0).round() / 10.0;
    let ticks = |v: f64| (v / TICK_US * 1000.0).round() / 1000.0;
    json!({
        "p50": round(at(0.5)),
        "p99": round(at(0.99)),
        "max": round(at(1.0)),
        "p50_in_ticks": ticks(at(0.5)),
        "p99_in_ticks": ticks(at(0.99)),
    })
}

/// The file system under `dir`, from /proc/mounts (the longest mount
/// point that holds it): tmpfs syncs nothing.
fn file_system(dir: &Path) -> String {
    let dir = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_owned());
    let mounts = std::fs::read_to_string("/proc/mounts").unwrap_or_default();
    mounts
        .lines()
        .filter_map(|l| {
            let mut f = l.split_whitespace();
            let (device, point, fs) = (f.next()?, f.next()?, f.next()?);
            dir.starts_with(point)
                .then(|| (point.len(), format!("{fs} ({device} on {point})")))
        })
        .max()
        .map_or_else(|| "unknown".to_owned(), |(_, fs)| fs)
}
