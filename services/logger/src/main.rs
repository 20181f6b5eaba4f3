//! `rig-logger`: records every rigstack topic to an MCAP file. Exit codes:
//! 0 done, 1 failure, 4 real-time settings refused, 6
//! ([`rig_node::process::DISK_FULL`]) the disk is full: the recording ends
//! at its last complete record, closed as a complete MCAP file.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::Parser;
use rig_logger::{LoggerError, LoggerReport};
use rig_node::process::{DISK_FULL, ProcessArgs, StopFlag, service_main_with};

/// The rigstack logger process: records every topic to MCAP.
#[derive(Debug, Parser)]
#[command(name = "rig-logger", version)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
    /// The recording to write (MCAP); its directory is created if needed.
    #[arg(long, value_name = "FILE.mcap")]
    out: PathBuf,
    /// The run's wall-clock start, ns since the Unix epoch: log times are
    /// this plus the tick time. The supervisor gives every part of a run
    /// the same; without it, the logger's own start.
    #[arg(long, value_name = "NS")]
    wall_start_unix_ns: Option<u64>,
}

fn main() -> ExitCode {
    // Its log may share the full disk: lossy and counted, never a panic
    // (`rig_node::log`, which `service_main_with` sets up).
    let cli = Cli::parse();
    let started = Instant::now();
    service_main_with(
        "rig-logger",
        &cli.process.realtime,
        |stop| run(&cli, stop),
        |e: &RecordingFailed| {
            if e.source.is_disk_full() {
                DISK_FULL
            } else {
                1
            }
        },
        |report| done(&cli, report, started),
    )
}

/// The recording failed: its file, and why.
#[derive(Debug)]
struct RecordingFailed {
    out: PathBuf,
    /// Boxed: a `LoggerError` is large, and this is the `Err` of `run`.
    source: Box<LoggerError>,
}

impl std::error::Error for RecordingFailed {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&*self.source)
    }
}

impl std::fmt::Display for RecordingFailed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.source.is_disk_full() {
            f.write_str("disk full; the recording is closed at its last complete record: ")?;
        }
        write!(f, "recording to {}", self.out.display())
    }
}

fn run(cli: &Cli, stop: &StopFlag) -> Result<LoggerReport, RecordingFailed> {
    let args = &cli.process;
    let mut info = BTreeMap::from([
        ("config".to_owned(), args.config.display().to_string()),
        ("scenario".to_owned(), args.scenario.display().to_string()),
        ("clock".to_owned(), args.clock.as_str().to_owned()),
        ("ipc_prefix".to_owned(), args.ipc_prefix.clone()),
        ("args".to_owned(), args.to_args().join(" ")),
        ("logger_pid".to_owned(), std::process::id().to_string()),
    ]);
    for (i, o) in args.overrides.iter().enumerate() {
        info.insert(format!("set.{i}"), o.raw().to_owned());
    }
    // The files' text too, so that a recording carries what `rig replay`
    // needs after the files have changed or moved. A file that cannot be
    // read costs the replay that text, never the recording.
    for (key, path) in [
        ("scenario_toml", &args.scenario),
        ("config_toml", &args.config),
    ] {
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| {
            tracing::warn!(file = %path.display(), error = %e, "{key} not recorded");
            String::new()
        });
        info.insert(key.to_owned(), text);
    }
    let wall_start_ns = cli
        .wall_start_unix_ns
        .unwrap_or_else(rig_recording::unix_now_ns);
    rig_logger::run(&args.ipc(), &cli.out, wall_start_ns, info, || stop.raised()).map_err(
        |source| RecordingFailed {
            out: cli.out.clone(),
            source: Box::new(source),
        },
    )
}

fn done(cli: &Cli, report: &LoggerReport, started: Instant) {
    let bytes = std::fs::metadata(&cli.out).map(|m| m.len()).unwrap_or(0);
    tracing::info!(
        end = report.end.as_str(),
        last_tick = ?report.last_tick,
        messages = report.counts.total_messages(),
        lost = report.counts.total_lost(),
        bytes,
        wall_s = started.elapsed().as_secs_f64(),
        cpu_s = ?rig_logger::cpu_ns().map(|ns| ns as f64 * 1e-9),
        out = %cli.out.display(),
        "logger done"
    );
}
