//! `rig`: runs braking tests on the rig or the simulated rig. Parses the
//! command line ([`cli`]) and hands it to `rig_supervisor`. Exit codes,
//! each command's own in its `--help` and man page (the tables in
//! [`cli`]): 0 done (a test completed as planned, recorded complete), 1
//! failed (a `rig ctl` command refused, or the run failed), 2 bad input or
//! no supervisor to ask, 3 a safety trip or safe stop, 5 the run ended but
//! the test is incomplete (the stop was not made, or the recording is
//! incomplete: the summary's `incomplete` says which). An unstable
//! emulation loop is bad input: the stability preflight refuses it before
//! anything starts (exit 2).
//!
//! Its own output never panics: a closed pipe under stdout or a full disk
//! under stderr loses the text, not the exit code.

mod cli;
mod manual;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::SystemTime;

use clap::FromArgMatches;
use rig_node::log::{Level, stderr_error, stderr_line, stderr_line_at, stdout_text};
use rig_node::process::{Clock, StopFlag};
use rig_supervisor::ctl;
use rig_supervisor::lifecycle::{StoppedBeforeStart, exit_code_of};
use rig_supervisor::live::{self, LiveOutput, LiveSettings};
use rig_supervisor::report::{self, Style};
use rig_supervisor::rig_test::FailedSummary;
use rig_supervisor::session::UpArgs;
use rig_supervisor::{TestArgs, TestRequest, run_test};

use cli::{Cli, Command};

fn main() -> ExitCode {
    rig_node::log::init();
    let matches = cli::command().get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    match cli.command {
        Command::Ctl { socket, command } => match ctl::run_ctl(&socket, command) {
            Ok(code) => ExitCode::from(u8::try_from(code).unwrap_or(1)),
            Err(e) => {
                stderr_error(format_args!("{e:#}"));
                ExitCode::from(2)
            }
        },
        Command::Test(args) => test(args),
        Command::Recover(args) => recover(&args),
        Command::Up(args) => up(&args),
        Command::Doctor(args) => ExitCode::from(rig_supervisor::doctor::run_cli(args)),
        Command::Campaign(args) => with_launcher(|exe| rig_campaign::cli::run_cli(args, exe)),
        Command::Replay(args) => with_launcher(|exe| rig_replay::run_cli(args, exe)),
        Command::Completions { shell } => {
            let script = manual::completions(shell);
            let written = String::from_utf8(script).is_ok_and(|text| stdout_text(&text));
            ExitCode::from(if written { 0 } else { 1 })
        }
        Command::Man { out } => man(&out),
    }
}

fn man(dir: &Path) -> ExitCode {
    match manual::write_man_pages(dir) {
        Ok(pages) => {
            stderr_line(format_args!(
                "wrote {} man pages to {}",
                pages.len(),
                dir.display()
            ));
            ExitCode::SUCCESS
        }
        Err(error) => {
            stderr_error(format_args!("{error:#}"));
            ExitCode::FAILURE
        }
    }
}

/// Runs a command that starts `rig` itself (or binaries beside it); errors
/// are exit 2 (bad input or no run at all).
fn with_launcher(f: impl FnOnce(PathBuf) -> anyhow::Result<u8>) -> ExitCode {
    let launcher = match std::env::current_exe() {
        Ok(exe) => exe,
        Err(e) => {
            stderr_error(format_args!("locating the rig executable: {e}"));
            return ExitCode::FAILURE;
        }
    };
    match f(launcher) {
        Ok(code) => ExitCode::from(code),
        Err(error) => {
            stderr_error(format_args!("{error:#}"));
            ExitCode::from(2)
        }
    }
}

fn up(args: &UpArgs) -> ExitCode {
    let stop = match StopFlag::install() {
        Ok(stop) => stop,
        Err(e) => {
            stderr_error(format_args!("cannot install signal handlers: {e}"));
            return ExitCode::FAILURE;
        }
    };
    let launcher = match std::env::current_exe() {
        Ok(exe) => exe,
        Err(e) => {
            stderr_error(format_args!("locating the rig executable: {e}"));
            return ExitCode::FAILURE;
        }
    };
    match rig_supervisor::session::up(args, launcher, &stop, |message| {
        stderr_line(message);
    }) {
        Ok(()) => ExitCode::SUCCESS,
        // SIGINT or SIGTERM while it comes up is a down, as it is later.
        Err(error) if error.downcast_ref::<StoppedBeforeStart>().is_some() => {
            stderr_line(format_args!("{error:#}: the session is down"));
            ExitCode::SUCCESS
        }
        Err(error) => {
            stderr_error(format_args!("{error:#}"));
            ExitCode::from(exit_code_of(&error))
        }
    }
}

fn recover(args: &rig_supervisor::recover::RecoverArgs) -> ExitCode {
    let launcher = match std::env::current_exe() {
        Ok(exe) => exe,
        Err(e) => {
            stderr_error(format_args!("locating the rig executable: {e}"));
            return ExitCode::FAILURE;
        }
    };
    let summary = match rig_supervisor::recover::recover(&args.out, launcher) {
        Ok(summary) => summary,
        Err(error) => {
            stderr_error(format_args!("{error:#}"));
            return ExitCode::from(exit_code_of(&error));
        }
    };
    for reason in &summary.incomplete {
        stderr_line_at(Level::WARN, format_args!("INCOMPLETE: {reason}"));
    }
    print_summary(&summary, args.json, &args.out);
    ExitCode::SUCCESS
}

fn test(args: TestArgs) -> ExitCode {
    let stop = match StopFlag::install() {
        Ok(stop) => stop,
        Err(e) => {
            stderr_error(format_args!("cannot install signal handlers: {e}"));
            return ExitCode::FAILURE;
        }
    };
    let launcher = match std::env::current_exe() {
        Ok(exe) => exe,
        Err(e) => {
            stderr_error(format_args!("locating the rig executable: {e}"));
            return ExitCode::FAILURE;
        }
    };
    let json = args.json;
    let request = args.into_request(launcher);
    let started = SystemTime::now();
    // Lockstep runs need no live status: they are fast, and deterministic
    // whatever anyone reads. Nor does a run whose status nobody would see.
    let output = LiveOutput::for_stderr();
    let live = (request.process.clock == Clock::Realtime && output != LiveOutput::Off).then(|| {
        live::spawn(
            request.process.ipc(),
            LiveSettings {
                wheel_radius_m: request
                    .process
                    .load()
                    .ok()
                    .map(|(config, _)| config.wheel.rolling_radius_m),
                output,
            },
        )
    });
    let result = run_test(&request, &stop);
    // Its line is erased before anything else is printed.
    drop(live);
    let summary = match result {
        Ok(summary) => summary,
        Err(error) => {
            let message = format!("{error:#}");
            let code = exit_code_of(&error);
            if code == 5 {
                stderr_line_at(Level::WARN, format_args!("INCOMPLETE: {message}"));
            } else {
                stderr_error(&message);
            }
            print_failure(&request, message, code, json, started);
            return ExitCode::from(code);
        }
    };
    if let Some(warning) = &summary.preflight.warning {
        stderr_line_at(Level::WARN, format_args!("PREFLIGHT: {warning}"));
    }
    if let Some(who) = &summary.safe_stop {
        let cause = summary.safe_stop_cause.as_deref().unwrap_or("unknown");
        stderr_line_at(Level::WARN, format_args!("SAFE STOP: {who} ({cause})"));
    }
    if let Some(trip) = &summary.safety_trip {
        stderr_line_at(
            Level::WARN,
            format_args!(
                "SAFETY TRIP: {} at tick {} (value {})",
                trip.reason, trip.tick, trip.value
            ),
        );
    }
    for reason in &summary.incomplete {
        stderr_line_at(Level::WARN, format_args!("INCOMPLETE: {reason}"));
    }
    if json {
        // The short summary names the files; the JSON does not. Only the
        // files that are there (a full disk leaves some out).
        let written: Vec<&str> = ["recording.mcap", "summary.json", "plot.png"]
            .into_iter()
            .filter(|f| request.out_dir.join(f).is_file())
            .collect();
        let no_recording = if summary.no_recording.is_some() {
            " (recording = false: no recording)"
        } else {
            ""
        };
        let files = match written.as_slice() {
            [one] => (*one).to_owned(),
            many => format!("{{{}}}", many.join(",")),
        };
        stderr_line(format_args!(
            "wrote {}/{files}{no_recording}",
            request.out_dir.display()
        ));
    }
    print_summary(&summary, json, &request.out_dir);
    ExitCode::from(summary.test_outcome.exit_code())
}

/// The summary on stdout: as in summary.json with `--json`, else the short
/// one a person reads.
fn print_summary(
    summary: &rig_supervisor::rig_test::TestSummary,
    json: bool,
    out_dir: &std::path::Path,
) {
    if json {
        match serde_json::to_string_pretty(summary) {
            Ok(text) => {
                stdout_text(&format!("{text}\n"));
            }
            Err(e) => {
                stderr_error(format_args!("summary: {e}"));
            }
        }
    } else {
        stdout_text(&report::short_summary_styled(
            summary,
            out_dir,
            stdout_style(),
        ));
    }
}

/// A run that failed: its `summary.json` as JSON (if this run wrote one),
/// or the short summary of the error.
fn print_failure(
    request: &TestRequest,
    error: String,
    exit_code: u8,
    json: bool,
    started: SystemTime,
) {
    let path = request.out_dir.join("summary.json");
    if json {
        // A file from an earlier run is not this run's summary.
        let ours = std::fs::metadata(&path)
            .and_then(|m| m.modified())
            .is_ok_and(|modified| modified >= started);
        if let Some(text) = ours.then(|| std::fs::read_to_string(&path).ok()).flatten() {
            stdout_text(&format!("{text}\n"));
        }
        return;
    }
    // What `rig` knows of the failure here; summary.json has the rest.
    let failed = FailedSummary {
        error,
        exit_code,
        stopped_by: None,
        scenario: request.process.scenario.display().to_string(),
        clock: request.process.clock.as_str(),
        mode: None,
        safe_stop: None,
        safe_stop_cause: None,
        processes: Default::default(),
        deaths: Vec::new(),
        swaps: Vec::new(),
        recording_parts: 0,
        recording_problem: None,
        cleaned_at_start: None,
        run_wall_s: None,
        preflight: None,
    };
    stdout_text(&report::failed_summary_styled(
        &failed,
        &request.out_dir,
        stdout_style(),
    ));
}

/// Colour only for a person at a terminal.
fn stdout_style() -> Style {
    if rig_node::log::colour_for(std::io::stdout().is_terminal()) {
        Style::Colour
    } else {
        Style::Plain
    }
}
