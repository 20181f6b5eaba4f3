//! `rig-viewer`: the live view of a run on a Foxglove WebSocket server
//! (`rig_viewer` has the details). Exit codes: 0 done, 1 failure, 2 bad
//! input, 4 real-time settings refused, 7
//! ([`rig_node::process::ADDRESS_IN_USE`]) `viewer.listen` cannot be
//! listened on (the supervisor does not restart it).

use std::process::ExitCode;

use clap::Parser;
use rig_node::process::{ADDRESS_IN_USE, BAD_INPUT, ProcessArgs, StopFlag, service_main_with};
use rig_viewer::{ViewerError, ViewerReport};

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
    let cli = Cli::parse();
    service_main_with(
        "rig-viewer",
        &cli.process.realtime,
        |stop| run(&cli, stop),
        exit_code,
        done,
    )
}

/// Bad input exits 2; a `viewer.listen` it cannot listen on,
/// [`rig_node::process::ADDRESS_IN_USE`].
fn exit_code(error: &ViewerError) -> u8 {
    match error {
        ViewerError::Input(_) | ViewerError::ListenSetting(_) => BAD_INPUT,
        ViewerError::Bind { .. } => ADDRESS_IN_USE,
        _ => 1,
    }
}

fn run(cli: &Cli, stop: &StopFlag) -> Result<ViewerReport, ViewerError> {
    let (config, _scenario) = cli.process.load()?;
    let settings = rig_viewer::ViewerSettings {
        wall_start_unix_ns: cli.wall_start_unix_ns,
        ..rig_viewer::settings_of(&config)?
    };
    rig_viewer::run(&cli.process.ipc(), &settings, || stop.raised(), |_| {})
}

fn done(report: &ViewerReport) {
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
        cpu_s = ?rig_observe::cpu_seconds(),
        "viewer done"
    );
}
