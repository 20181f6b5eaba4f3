//! `rig`: runs braking tests on the rig or the simulated rig. Parses the
//! command line and hands it to `rig_supervisor`. Exit codes: 0 done (a test
//! completed as planned, recorded complete), 1 failed (a `rig ctl` command
//! refused, or the run failed), 2 bad input or no supervisor to ask, 3 a
//! safety trip or safe stop, 5 the run ended but the test is incomplete (the
//! stop was not made, or the recording is incomplete: the summary's
//! `incomplete` says which). An unstable emulation loop is bad input: the
//! stability preflight refuses it before anything starts (exit 2).
//!
//! Its own output never panics: a closed pipe under stdout or a full disk
//! under stderr loses the text, not the exit code.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use rig_node::log::{stderr_line, stdout_text};
use rig_node::process::StopFlag;
use rig_supervisor::ctl::{self, CtlCommand};
use rig_supervisor::session::UpArgs;
use rig_supervisor::{TestArgs, is_bad_input, run_test};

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
    Test(TestArgs),
    /// Brings a session up: the set starts and idles safely (the corner
    /// held, the brake released) until `rig ctl down`; `rig ctl run` runs
    /// tests inside it.
    Up(UpArgs),
    /// Talks to the running supervisor: status, run, runs, swap-abs,
    /// trip-reset, stop, down.
    Ctl {
        /// The supervisor's control socket.
        #[arg(long, default_value_os_t = ctl::default_socket_path())]
        socket: PathBuf,
        #[command(subcommand)]
        command: CtlCommand,
    },
    /// Checks this host before a rig session: preemption, RT throttling,
    /// CPU isolation and governors, limits, a 1 kHz timer-latency baseline
    /// against the emulation period. Exits 0 pass or warn, 1 fail.
    Doctor(rig_supervisor::doctor::DoctorArgs),
}

fn main() -> ExitCode {
    rig_node::log::init();
    match Cli::parse().command {
        Command::Ctl { socket, command } => match ctl::run_ctl(&socket, command) {
            Ok(code) => ExitCode::from(u8::try_from(code).unwrap_or(1)),
            Err(e) => {
                stderr_line(format_args!("error: {e:#}"));
                ExitCode::from(2)
            }
        },
        Command::Test(args) => test(args),
        Command::Up(args) => up(&args),
        Command::Doctor(args) => ExitCode::from(rig_supervisor::doctor::run_cli(args)),
    }
}

fn up(args: &UpArgs) -> ExitCode {
    let stop = match StopFlag::install() {
        Ok(stop) => stop,
        Err(e) => {
            stderr_line(format_args!("error: cannot install signal handlers: {e}"));
            return ExitCode::FAILURE;
        }
    };
    let launcher = match std::env::current_exe() {
        Ok(exe) => exe,
        Err(e) => {
            stderr_line(format_args!("error: locating the rig executable: {e}"));
            return ExitCode::FAILURE;
        }
    };
    match rig_supervisor::session::up(args, launcher, &stop, |message| {
        stderr_line(message);
    }) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            stderr_line(format_args!("error: {error:#}"));
            ExitCode::from(if is_bad_input(&error) { 2 } else { 1 })
        }
    }
}

fn test(args: TestArgs) -> ExitCode {
    let stop = match StopFlag::install() {
        Ok(stop) => stop,
        Err(e) => {
            stderr_line(format_args!("error: cannot install signal handlers: {e}"));
            return ExitCode::FAILURE;
        }
    };
    let launcher = match std::env::current_exe() {
        Ok(exe) => exe,
        Err(e) => {
            stderr_line(format_args!("error: locating the rig executable: {e}"));
            return ExitCode::FAILURE;
        }
    };
    let request = args.into_request(launcher);
    let summary = match run_test(&request, &stop) {
        Ok(summary) => summary,
        Err(error) => {
            stderr_line(format_args!("error: {error:#}"));
            return ExitCode::from(if is_bad_input(&error) { 2 } else { 1 });
        }
    };
    match serde_json::to_string_pretty(&summary) {
        Ok(text) => {
            stdout_text(&format!("{text}\n"));
        }
        Err(e) => {
            stderr_line(format_args!("error: summary: {e}"));
        }
    }
    if summary.no_recording.is_some() {
        stderr_line(format_args!(
            "wrote {}/summary.json (recording = false: no recording)",
            request.out_dir.display()
        ));
    } else {
        stderr_line(format_args!(
            "wrote {}/{{recording.mcap,summary.json,plot.png}}",
            request.out_dir.display()
        ));
    }
    if let Some(warning) = &summary.preflight.warning {
        stderr_line(format_args!("PREFLIGHT: {warning}"));
    }
    if let Some(who) = &summary.safe_stop {
        let cause = summary.safe_stop_cause.as_deref().unwrap_or("unknown");
        stderr_line(format_args!("SAFE STOP: {who} ({cause})"));
    }
    if let Some(trip) = &summary.safety_trip {
        stderr_line(format_args!(
            "SAFETY TRIP: {} at tick {} (value {})",
            trip.reason, trip.tick, trip.value
        ));
    }
    for reason in &summary.incomplete {
        stderr_line(format_args!("INCOMPLETE: {reason}"));
    }
    ExitCode::from(summary.test_outcome.exit_code())
}
