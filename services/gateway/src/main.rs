//! `rig-gateway`: the run's topics on zenoh for other machines
//! (`rig_gateway` has the details). Exit codes: 0 done, 1 failure, 2 bad
//! input (the configuration, zenoh's configuration file), 4 real-time
//! settings refused, 7 ([`rig_node::process::ADDRESS_IN_USE`]) a listen
//! endpoint of zenoh's configuration cannot be bound (the supervisor does
//! not restart it).

use std::process::ExitCode;

use clap::Parser;
use rig_gateway::{GatewayError, GatewayReport};
use rig_node::process::{ADDRESS_IN_USE, BAD_INPUT, ProcessArgs, StopFlag, service_main_with};

/// The rigstack zenoh gateway: every topic, read-only, under
/// `rigstack/<gateway.rig_id>/<topic>` in CDR, zenoh configured by
/// `gateway.zenoh_config` (config/rig.toml).
#[derive(Debug, Parser)]
#[command(name = "rig-gateway", version)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
    /// The run's wall-clock start, ns since the Unix epoch, as its
    /// recording has it (the supervisor gives it); in the status.
    #[arg(long, value_name = "NS")]
    wall_start_unix_ns: Option<u64>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let started = std::time::Instant::now();
    service_main_with(
        "rig-gateway",
        &cli.process.realtime,
        |stop| run(&cli, stop),
        exit_code,
        |report| done(report, started),
    )
}

/// Bad input (the configuration, zenoh's configuration file) exits 2; a
/// listen endpoint it cannot bind, [`rig_node::process::ADDRESS_IN_USE`].
fn exit_code(error: &GatewayError) -> u8 {
    match error {
        GatewayError::Input(_) | GatewayError::ZenohConfig { .. } => BAD_INPUT,
        GatewayError::Listen { .. } => ADDRESS_IN_USE,
        _ => 1,
    }
}

fn run(cli: &Cli, stop: &StopFlag) -> Result<GatewayReport, GatewayError> {
    let (config, _scenario) = cli.process.load()?;
    let settings = rig_gateway::GatewaySettings {
        wall_start_unix_ns: cli.wall_start_unix_ns,
        ..rig_gateway::GatewaySettings::from_config(&config, &cli.process.config)
    };
    rig_gateway::run(&cli.process.ipc(), &settings, || stop.raised())
}

fn done(report: &GatewayReport, started: std::time::Instant) {
    for (topic, counts) in &report.topics {
        tracing::info!(
            topic,
            received = counts.received,
            published = counts.published,
            lost = counts.lost,
            upstream_gaps = counts.upstream_gaps,
            "gateway topic"
        );
    }
    tracing::info!(
        end = ?report.end,
        last_tick = ?report.last_tick,
        lost = report.lost,
        wall_s = started.elapsed().as_secs_f64(),
        cpu_s = ?rig_observe::cpu_seconds(),
        "gateway done"
    );
}
