//! `rig replay`: feeds a recording's sensor frames, tick by tick and open
//! loop, to a controller process in lockstep through the rig's own topics,
//! and compares its valve commands with the recorded ones.
//!
//! ```sh
//! rig replay out/abs-stop/recording.mcap --controller slip_regulator
//! rig replay out/abs-stop/recording.mcap --binary target/debug/rig-abs-next --out /tmp/r
//! ```
//!
//! - **The controller** is a process with `rig-brake`'s command line:
//!   `--controller NAME` runs the `rig-brake` beside `rig` with that wheel
//!   controller, `--binary PATH` any such binary (`rig-abs-next`). It gets
//!   the recording's configuration and scenario (the text the logger
//!   embeds in the run's metadata record, written to `OUT/inputs/`; else
//!   the paths recorded there; `--config`, `--scenario` override) with the
//!   recorded `--set` overrides (then any given here), `--clock lockstep`,
//!   and an iceoryx2 prefix and root of the replay's own, so that replays
//!   run beside anything.
//! - **The loop** (`lockstep.rs`): the replay is the tick owner of a set of
//!   one. It publishes a `BrakeSelect` naming the controller's slot (the
//!   recording's applied slot at the first tick) active from the first
//!   tick, then recorded frame k on `rigstack/sensor`, waits for the
//!   controller's `BrakeCommand` k (at most `--tick-timeout-s`; a dead
//!   controller is noticed within 50 ms), and only then publishes frame
//!   k+1; after the last, the run-complete frame, on which it exits.
//! - **Gaps** (`plan.rs`): ticks without a recorded sensor frame are not
//!   replayed. Each run of consecutive ticks (a segment) gets a fresh
//!   controller process; one that starts after tick 0 is first given the
//!   newest recorded `SequenceState` before it (as the other slot's), from
//!   which it resumes the running sequence as a controller joining mid-run
//!   does, its wheel controller starting from the measured state.
//! - **The comparison** (`compare.rs`): at each tick the replayed valve
//!   command (build, hold, dump) against the recorded command of the slot
//!   the watchdog applied (`SafetyState::brake_slot`). Ticks where no slot
//!   applied, without a safety state, or without the applied slot's
//!   command are replayed but not compared, and counted.
//! - **Outputs**, in `--out DIR` (default: `replay-<controller>` beside
//!   the recording, e.g. `out/abs-stop/replay-slip_regulator/`):
//!   `replay.json` ([`ReplayReport`]: agreement overall, per phase and per
//!   segment with tick counts, the first divergence with both commands,
//!   the gaps, the timing), `replay.png` (both valve traces and the
//!   recorded wheel slip), `commands.csv` (both commands per tick),
//!   `inputs/` (the files the controller got) and `logs/` (its output);
//!   `rig-plot`, beside `rig`, draws `replay.png` from `commands.csv`
//!   (`plot.rs`), so that `rig` links no plotting code;
//!   a few lines on stdout (`--json`: the report instead).
//! - **Exit codes**: 0 when the replay ran, whatever the agreement; 1 when
//!   `--require-agreement FRACTION` is given and the agreement is below
//!   it, or when the controller died or stalled mid-replay; 2 for bad
//!   input (not a recording, no sensor frames, an unknown controller, a
//!   missing binary, inputs that do not load, a controller that never
//!   became ready).

mod compare;
mod controller;
mod inputs;
mod lockstep;
mod plan;
mod plot;
mod report;
mod run;

use std::path::PathBuf;
use std::time::Duration;

use rig_config::Override;
use rig_node::ipc::IpcError;
use rig_node::namespace::NamespaceError;
use rig_node::process::StopFlag;

pub use compare::{CommandView, Divergence, NotCompared, Tally};
pub use controller::{BRAKE_BINARY, ControllerSpec, NAMED_CONTROLLERS};
pub use inputs::{CONFIG_TEXT_KEY, InputFlags, InputsOrigin, SCENARIO_TEXT_KEY};
pub use plan::{Gap, PlanError};
pub use report::{
    Outputs, PhaseTally, ReplayReport, ResumedFrom, SegmentReport, TickCounts, Timing,
};
pub use run::replay;

/// The arguments of `rig replay`.
#[derive(Debug, Clone, clap::Args)]
#[command(group(clap::ArgGroup::new("which").required(true).args(["controller", "binary"])))]
pub struct ReplayArgs {
    /// The recording to replay (MCAP, as `rig test` writes it).
    pub recording: PathBuf,
    /// Replays through `rig-brake --controller NAME` (rule_based,
    /// slip_regulator, locked_wheel, none), the rig-brake beside rig.
    #[arg(long, value_name = "NAME")]
    pub controller: Option<String>,
    /// Replays through this binary, which takes rig-brake's command line
    /// (e.g. rig-abs-next); a name is looked up beside rig, then on PATH.
    #[arg(long, value_name = "PATH")]
    pub binary: Option<PathBuf>,
    /// Where the report, plot and logs go (default: `replay-<controller>`
    /// beside the recording).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The rig configuration, instead of the one the recording carries.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The scenario, instead of the one the recording carries.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Overrides a configuration key after the recorded overrides
    /// (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<Override>,
    /// Exits 1 when the valve agreement is below this fraction (0 to 1).
    #[arg(long, value_name = "FRACTION", value_parser = parse_fraction)]
    pub require_agreement: Option<f64>,
    /// How long the controller may take over one tick's command, s.
    #[arg(long, value_name = "S", default_value_t = 10.0, value_parser = parse_timeout_s)]
    pub tick_timeout_s: f64,
    /// Prints replay.json instead of the summary lines.
    #[arg(long)]
    pub json: bool,
}

fn parse_fraction(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(f) if (0.0..=1.0).contains(&f) => Ok(f),
        _ => Err(format!("`{text}` is no fraction from 0 to 1")),
    }
}

fn parse_timeout_s(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && s > 0.0 && s <= 3600.0 => Ok(s),
        _ => Err(format!(
            "`{text}` is no time in seconds from above 0 to 3600"
        )),
    }
}

/// What can go wrong in a replay.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("recording {}", path.display())]
    Recording {
        path: PathBuf,
        /// What reading it met: the OS error when the file could not be
        /// read (a `RecordingError::Io` would name the path again), else
        /// the `RecordingError`. Boxed: it is large, and every other result
        /// carries this enum.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("recording {}", path.display())]
    Unreplayable {
        path: PathBuf,
        #[source]
        source: PlanError,
    },
    #[error(
        "unknown controller `{name}`: --controller takes rule_based, slip_regulator, \
         locked_wheel, none (another controller binary: --binary PATH)"
    )]
    UnknownController { name: String },
    #[error("controller binary `{binary}`: {problem}")]
    Binary { binary: String, problem: String },
    #[error("rig replay needs {tool} (it draws replay.png), {problem}")]
    Tool { tool: String, problem: String },
    #[error("{what}: {detail}")]
    Input { what: String, detail: String },
    #[error("no {what} to replay with: {detail}; give --{what} FILE")]
    NoInput { what: String, detail: String },
    #[error("starting the controller {}", binary.display())]
    Spawn {
        binary: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the controller {controller} (pid {pid}) never became ready: {why}; {log}")]
    ControllerNotReady {
        controller: String,
        pid: u32,
        why: String,
        log: String,
    },
    #[error("the controller {controller} (pid {pid}) died at tick {tick} ({status}); {log}")]
    ControllerDied {
        controller: String,
        pid: u32,
        tick: u64,
        status: String,
        log: String,
    },
    #[error(
        "the controller {controller} (pid {pid}) sent no brake command for tick {tick} within \
         {timeout:?}; {log}"
    )]
    TickTimeout {
        controller: String,
        pid: u32,
        tick: u64,
        timeout: Duration,
        log: String,
    },
    #[error(
        "interrupted by a signal{}",
        tick.map_or_else(String::new, |t| format!(" at tick {t}"))
    )]
    Interrupted { tick: Option<u64> },
    #[error("replay's iceoryx2 ports")]
    Ipc(#[from] IpcError),
    #[error("replay's iceoryx2 prefix")]
    Namespace(#[from] NamespaceError),
    #[error("writing {}", path.display())]
    Output {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("drawing {}: {detail}", path.display())]
    Plot { path: PathBuf, detail: String },
}

impl ReplayError {
    /// Whether the input was at fault (exit 2) rather than the replay's
    /// run (exit 1).
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            ReplayError::Recording { .. }
                | ReplayError::Unreplayable { .. }
                | ReplayError::UnknownController { .. }
                | ReplayError::Binary { .. }
                | ReplayError::Tool { .. }
                | ReplayError::Input { .. }
                | ReplayError::NoInput { .. }
                | ReplayError::Spawn { .. }
                | ReplayError::ControllerNotReady { .. }
        )
    }
}

/// Which controller a replay runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ControllerChoice {
    /// `rig-brake --controller NAME`.
    Named(String),
    /// A binary with rig-brake's command line.
    Binary(PathBuf),
}

/// A replay, as [`replay`] takes it.
#[derive(Debug, Clone)]
pub struct ReplayRequest {
    pub recording: PathBuf,
    pub controller: ControllerChoice,
    /// None: `replay-<controller>` beside the recording.
    pub out_dir: Option<PathBuf>,
    pub inputs: InputFlags,
    pub tick_timeout: Duration,
    /// The `rig` executable: `rig-brake` is found beside it.
    pub launcher: PathBuf,
    /// Raised by SIGINT or SIGTERM: the replay stops and cleans up.
    pub stop: Option<StopFlag>,
}

/// Runs `rig replay`; the process's exit code. `launcher` is the `rig`
/// executable (the controllers' binaries are found beside it). Bad input is
/// an error (the caller exits 2); a replay that failed once running prints
/// its error and exits 1.
pub fn run_cli(args: ReplayArgs, launcher: PathBuf) -> anyhow::Result<u8> {
    let controller = match (args.controller, args.binary) {
        (Some(name), None) => ControllerChoice::Named(name),
        (None, Some(path)) => ControllerChoice::Binary(path),
        _ => anyhow::bail!("give one of --controller NAME and --binary PATH"),
    };
    let request = ReplayRequest {
        recording: args.recording,
        controller,
        out_dir: args.out,
        inputs: InputFlags {
            config: args.config,
            scenario: args.scenario,
            overrides: args.overrides,
        },
        tick_timeout: Duration::from_secs_f64(args.tick_timeout_s),
        launcher,
        // Without it a ^C would leave the replay's shared memory behind.
        stop: Some(StopFlag::install()?),
    };
    let report = match replay(&request) {
        Ok(report) => report,
        Err(e) if e.is_bad_input() => return Err(e.into()),
        Err(e) => {
            rig_node::log::stderr_error(format_args!(
                "rig replay: {}",
                rig_node::process::error_chain(&e)
            ));
            return Ok(1);
        }
    };
    let text = if args.json {
        let json = serde_json::to_string_pretty(&report)?;
        format!("{json}\n")
    } else {
        report::summary_text(&report)
    };
    rig_node::log::stdout_text(&text);
    let agreement = report.agreement.agreement.unwrap_or(0.0);
    if let Some(required) = args.require_agreement
        && agreement < required
    {
        rig_node::log::stderr_line(format_args!(
            "rig replay: agreement {:.2} % is below the required {:.2} %",
            agreement * 100.0,
            required * 100.0
        ));
        return Ok(1);
    }
    Ok(0)
}
