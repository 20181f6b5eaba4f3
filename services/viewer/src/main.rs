//! `rig-viewer`: the live view of a run on a Foxglove WebSocket server
//! (`rig_viewer` has the details). Exit codes: 0 done, 1 failure, 2 bad
//! input, 4 real-time settings refused, 7
//! ([`rig_node::process::ADDRESS_IN_USE`]) `viewer.listen` cannot be
//! listened on (the supervisor does not restart it).

use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use rig_node::process::{ProcessArgs, StopFlag};
use rig_viewer::ViewerError;

/// The rigstack live view: every topic, thinned, on a Foxglove WebSocket
/// server at `viewer.listen` (config/rig.toml).
#[derive(Debug, Parser)]
#[command(name = "rig-viewer", version)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
    /// The run's wall-clock start, ns since the Unix epoch, as its
    /// recording has it (the supervisor gives it); without it, taken from
    /// the first frame.
    #[arg(long, value_name = "NS")]
    wall_start_unix_ns: Option<u64>,
}

fn main() -> ExitCode {
    rig_node::log::init();
    let cli = Cli::parse();
    if let Err(e) = rig_node::process::apply_realtime(&cli.process.realtime) {
        rig_node::log::stderr_error(format_args!("real-time settings: {e}"));
        return ExitCode::from(rig_node::process::REALTIME_REFUSED);
    }
    let (config, _scenario) = match cli.process.load() {
        Ok(loaded) => loaded,
        Err(e) => {
            rig_node::log::stderr_error(rig_node::process::error_chain(&e));
            return ExitCode::from(2);
        }
    };
    let settings = match rig_viewer::settings_of(&config) {
        Ok(s) => rig_viewer::ViewerSettings {
            wall_start_unix_ns: cli.wall_start_unix_ns,
            ..s
        },
        Err(e) => {
            rig_node::log::stderr_error(rig_node::process::error_chain(&e));
            return ExitCode::from(2);
        }
    };
    match run(&cli, &settings) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            rig_node::log::stderr_error(format_args!("{error:#}"));
            let bind = error
                .chain()
                .any(|e| matches!(e.downcast_ref(), Some(ViewerError::Bind { .. })));
            if bind {
                ExitCode::from(rig_node::process::ADDRESS_IN_USE)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

fn run(cli: &Cli, settings: &rig_viewer::ViewerSettings) -> anyhow::Result<()> {
    let stop = StopFlag::install().context("installing signal handlers")?;
    let report = rig_viewer::run(&cli.process.ipc(), settings, || stop.raised(), |_| {})
        .context("live view")?;
    for (topic, counts) in &report.topics {
        tracing::debug!(
            topic,
            received = counts.received,
            shown = counts.shown,
            lost = counts.lost,
            "viewer topic"
        );
    }
    tracing::info!(
        end = ?report.end,
        listen = %report.listen,
        last_tick = ?report.last_tick,
        lost = report.lost,
        statuses_sent = report.statuses_sent,
        cpu_s = ?cpu_seconds(),
        "viewer done"
    );
    Ok(())
}

/// CPU time of this process so far, every thread (the server's too), from
/// `/proc/self/task/*/schedstat` (ns on the CPU), if the kernel has it.
fn cpu_seconds() -> Option<f64> {
    let mut ns = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let text = std::fs::read_to_string(task.path().join("schedstat")).ok()?;
        ns += text.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(ns as f64 * 1e-9)
}
