//! `rig`: runs braking tests on the rig or the simulated rig.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use rig_config::scenario::ScenarioError;
use rig_config::{ConfigError, Override};
use rig_node::process::{Clock, ProcessArgs, StopFlag};
use rig_supervisor::{TestRequest, run_test};

#[derive(Debug, Parser)]
#[command(
    name = "rig",
    version,
    about = "Quarter-car braking test rig with sprung-mass emulation"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Runs a scenario through the full process set (plant, emulator, brake,
    /// watchdog, logger) and writes DIR/recording.mcap, DIR/summary.json and
    /// DIR/plot.png. Exits 0 only when the test completed without a trip.
    Test {
        /// Scenario file, e.g. config/scenarios/abs-stop.toml.
        scenario: PathBuf,
        #[arg(long, value_enum, default_value_t = Clock::Lockstep)]
        clock: Clock,
        /// Output directory; default out/<scenario file stem>.
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long, default_value = "config/rig.toml")]
        config: PathBuf,
        /// Override a configuration key, e.g. --set drive.kpv=1.2e6 (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<Override>,
        /// iceoryx2 name prefix for this process set.
        #[arg(long, default_value = "rigstack_")]
        ipc_prefix: String,
        /// iceoryx2 root directory for this process set.
        #[arg(long, default_value = "/tmp/rigstack/")]
        ipc_root: String,
        /// The process set: binaries, roles, death policies, real-time settings.
        #[arg(long, default_value = "config/sets/offline.toml")]
        processes: PathBuf,
        /// The control socket for `rig ctl`; default: the per-user socket for
        /// the default iceoryx2 prefix, else IPC_ROOT/IPC_PREFIXctl.sock.
        #[arg(long)]
        ctl_socket: Option<PathBuf>,
    },
    /// Talks to the running supervisor: status, swap-abs, reset, stop.
    Ctl {
        /// The supervisor's control socket.
        #[arg(long, default_value_os_t = rig_supervisor::ctl::default_socket_path())]
        socket: PathBuf,
        #[command(subcommand)]
        command: rig_supervisor::ctl::CtlCommand,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let (scenario, clock, out, config, overrides, ipc_prefix, ipc_root, processes, ctl_socket) =
        match Cli::parse().command {
            Command::Ctl { socket, command } => {
                return match rig_supervisor::ctl::run_ctl(&socket, command) {
                    Ok(code) => ExitCode::from(u8::try_from(code).unwrap_or(1)),
                    Err(e) => {
                        eprintln!("error: {e:#}");
                        ExitCode::from(2)
                    }
                };
            }
            Command::Test {
                scenario,
                clock,
                out,
                config,
                overrides,
                ipc_prefix,
                ipc_root,
                processes,
                ctl_socket,
            } => (
                scenario, clock, out, config, overrides, ipc_prefix, ipc_root, processes,
                ctl_socket,
            ),
        };
    let out_dir = out.unwrap_or_else(|| {
        PathBuf::from("out").join(
            scenario
                .file_stem()
                .map_or_else(|| "test".into(), |s| s.to_owned()),
        )
    });
    let stop = match StopFlag::install() {
        Ok(stop) => stop,
        Err(e) => {
            eprintln!("error: cannot install signal handlers: {e}");
            return ExitCode::FAILURE;
        }
    };
    let launcher = match std::env::current_exe() {
        Ok(exe) => exe,
        Err(e) => {
            eprintln!("error: locating the rig executable: {e}");
            return ExitCode::FAILURE;
        }
    };
    let process = ProcessArgs {
        config,
        scenario,
        overrides,
        clock,
        ipc_prefix,
        ipc_root,
        realtime: Default::default(),
    };
    let ctl_socket = ctl_socket.unwrap_or_else(|| rig_supervisor::ctl_socket_for(&process.ipc()));
    let request = TestRequest {
        process,
        out_dir,
        launcher,
        processes,
        ctl_socket,
    };
    match run_test(&request, &stop) {
        Ok(summary) => {
            match serde_json::to_string_pretty(&summary) {
                Ok(text) => println!("{text}"),
                Err(e) => eprintln!("error: summary: {e}"),
            }
            eprintln!(
                "wrote {}/{{recording.mcap,summary.json,plot.png}}",
                request.out_dir.display()
            );
            if let Some(who) = &summary.safe_stop {
                eprintln!("SAFE STOP: {who} died; the rig went to its safe state");
                return ExitCode::from(3);
            }
            match &summary.safety_trip {
                None => ExitCode::SUCCESS,
                Some(trip) => {
                    eprintln!(
                        "SAFETY TRIP: {} at tick {} (value {})",
                        trip.reason, trip.tick, trip.value
                    );
                    ExitCode::from(3)
                }
            }
        }
        Err(error) => {
            eprintln!("error: {error:#}");
            let bad_input = error.downcast_ref::<ConfigError>().is_some()
                || error.downcast_ref::<ScenarioError>().is_some()
                || error
                    .downcast_ref::<rig_supervisor::set::SetError>()
                    .is_some();
            ExitCode::from(if bad_input { 2 } else { 1 })
        }
    }
}
