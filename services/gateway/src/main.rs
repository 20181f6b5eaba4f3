//! `rig-gateway`: the run's topics on zenoh for other machines
//! (`rig_gateway` has the details). Exit codes: 0 done, 1 failure, 2 bad
//! input (the configuration, zenoh's configuration file), 4 real-time
//! settings refused, 7 ([`rig_node::process::ADDRESS_IN_USE`]) a listen
//! endpoint of zenoh's configuration cannot be bound (the supervisor does
//! not restart it).

use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use rig_gateway::GatewayError;
use rig_node::process::{ProcessArgs, StopFlag};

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
    let settings = rig_gateway::GatewaySettings {
        wall_start_unix_ns: cli.wall_start_unix_ns,
        ..rig_gateway::GatewaySettings::from_config(&config, &cli.process.config)
    };
    match run(&cli, &settings) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            rig_node::log::stderr_error(format_args!("{error:#}"));
            let cause = error.chain().find_map(|e| e.downcast_ref::<GatewayError>());
            match cause {
                Some(GatewayError::Listen { .. }) => {
                    ExitCode::from(rig_node::process::ADDRESS_IN_USE)
                }
                Some(GatewayError::ZenohConfig { .. }) => ExitCode::from(2),
                _ => ExitCode::FAILURE,
            }
        }
    }
}

fn run(cli: &Cli, settings: &rig_gateway::GatewaySettings) -> anyhow::Result<()> {
    let stop = StopFlag::install().context("installing signal handlers")?;
    let started = std::time::Instant::now();
    let report =
        rig_gateway::run(&cli.process.ipc(), settings, || stop.raised()).context("gateway")?;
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
        cpu_s = ?cpu_seconds(),
        "gateway done"
    );
    Ok(())
}

/// CPU time of this process so far, every thread (zenoh's too), from
/// `/proc/self/task/*/schedstat` (ns on the CPU), if the kernel has it.
fn cpu_seconds() -> Option<f64> {
    let mut ns = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let text = std::fs::read_to_string(task.path().join("schedstat")).ok()?;
        ns += text.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(ns as f64 * 1e-9)
}
