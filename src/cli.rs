//! `rig`'s command line: the commands, each command's exit codes (one table
//! per command, shown in its `--help` and its man page), and the version
//! with the git revision (build.rs).

use std::path::PathBuf;

use clap::builder::styling::Style;
use clap::{CommandFactory, Parser, Subcommand};
use rig_supervisor::TestArgs;
use rig_supervisor::ctl::{self, CtlCommand};
use rig_supervisor::recover::RecoverArgs;
use rig_supervisor::session::UpArgs;

/// `0.1.0 (b2a136f)`, `0.1.0 (b2a136f, dirty)` or `0.1.0 (no git revision)`.
pub const VERSION: &str = env!("RIG_VERSION");

/// The variable `rig ctl` reads its socket from when `--socket` is not given.
pub const CTL_SOCKET_ENV: &str = "RIG_CTL_SOCKET";

#[derive(Debug, Parser)]
#[command(
    name = "rig",
    version = VERSION,
    propagate_version = true,
    about = "Quarter-car braking test rig with sprung-mass emulation"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Runs a scenario through the full process set
    ///
    /// The set (plant, emulator, brake, watchdog, logger) runs the scenario
    /// and `rig test` writes DIR/recording.mcap, DIR/summary.json and
    /// DIR/plot.png, then prints a short summary (`--json`: all of
    /// summary.json).
    Test(TestArgs),
    /// Recovers a dead run: its recording and summary from the parts
    ///
    /// A run whose supervisor was killed (or whose machine lost power)
    /// leaves its logger's parts and its record OUT/run.lock; `rig recover
    /// OUT` merges the parts into OUT/recording.mcap and writes
    /// OUT/summary.json (`recovered`: true) and OUT/plot.png, as `rig test`
    /// would have.
    Recover(RecoverArgs),
    /// Brings a session up: the set idles safely between tests
    ///
    /// The set starts and idles safely (the corner held, the brake
    /// released) until `rig ctl down`; `rig ctl run` runs tests inside it.
    Up(UpArgs),
    /// Talks to the running supervisor
    ///
    /// status, run, runs, swap-abs, trip-reset, stop, down, iox2-config.
    Ctl {
        /// The supervisor's control socket (before or after the subcommand).
        #[arg(
            long,
            global = true,
            env = CTL_SOCKET_ENV,
            default_value_os_t = ctl::default_socket_path()
        )]
        socket: PathBuf,
        #[command(subcommand)]
        command: CtlCommand,
    },
    /// Checks this host before a rig session
    ///
    /// Preemption, RT throttling, CPU isolation and governors, limits, and
    /// a 1 kHz timer-latency baseline against the emulation period.
    Doctor(rig_supervisor::doctor::DoctorArgs),
    /// Runs a campaign: a matrix of tests judged against acceptance criteria
    ///
    /// Writes results.csv, results.json and report.html; `plan`, `run
    /// --shard I/N` and `report` split it for Slurm.
    Campaign(rig_campaign::cli::CampaignArgs),
    /// Replays a recording through a controller and compares its commands
    ///
    /// Feeds a recording's sensor frames to a controller process and
    /// compares its valve commands with the recorded ones.
    Replay(rig_replay::ReplayArgs),
    /// Prints the completion script for a shell
    ///
    /// e.g. `rig completions bash >
    /// ~/.local/share/bash-completion/completions/rig`.
    Completions {
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
    /// Writes a man page per command
    ///
    /// rig.1, rig-test.1, rig-ctl.1, rig-ctl-status.1, ... into DIR (`man
    /// -l DIR/rig-test.1`).
    Man {
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
}

/// One exit code of a command and what it means.
#[derive(Debug, Clone, Copy)]
pub struct Exit {
    pub code: u8,
    pub meaning: &'static str,
}

const fn exit(code: u8, meaning: &'static str) -> Exit {
    Exit { code, meaning }
}

const RIG: &[Exit] = &[
    exit(0, "done"),
    exit(
        1,
        "failed: the run or the stack failed, a `rig ctl` command was refused, a campaign's run did not pass",
    ),
    exit(
        2,
        "bad input (configuration, scenario, process set, command line), refused before anything starts; or no supervisor to ask",
    ),
    exit(3, "`rig test`, `rig ctl run`: a safety trip or safe stop"),
    exit(
        5,
        "`rig test`, `rig ctl run`: the run ended but the test is incomplete",
    ),
];

const TEST: &[Exit] = &[
    exit(
        0,
        "the test made the stop it was meant to, recorded complete",
    ),
    exit(
        1,
        "the stack failed; summary.json has `error` and what is known of the run",
    ),
    exit(
        2,
        "bad input (configuration, scenario, process set, command line, an --ipc-prefix another run holds, an emulation loop the stability preflight finds unstable, a dead run's parts in --out not yet recovered by `rig recover`), refused before anything starts",
    ),
    exit(
        3,
        "safety: a trip, a safe stop (a critical process died or hung) or the tick owner's own fail-safe; `safety_trip`, `safe_stop` and `safe_stop_cause` say which",
    ),
    exit(
        5,
        "the run ended safely but the test is incomplete: the stop was not made, or the recording is cut short by a full disk; `incomplete` says why",
    ),
];

const RECOVER: &[Exit] = &[
    exit(
        0,
        "recovered: recording.mcap, summary.json (`recovered`: true, `test_outcome` incomplete or safety) and plot.png written, the parts removed",
    ),
    exit(
        1,
        "the recovery failed (e.g. a disk too full to merge); the parts and OUT/run.lock are kept",
    ),
    exit(
        2,
        "nothing to recover (no OUT/run.lock: a finished run; or no parts), its run still going, or a bad record or input; nothing is touched",
    ),
];

const UP: &[Exit] = &[
    exit(0, "the session ended: `rig ctl down`, SIGTERM or SIGINT"),
    exit(1, "the session failed; the error says why"),
    exit(
        2,
        "bad input (configuration, process set, command line, a prefix another session holds) or, in rig mode, a host `rig doctor` fails; refused before anything starts",
    ),
];

const CTL: &[Exit] = &[
    exit(0, "the supervisor did it (`run`: the test completed)"),
    exit(
        1,
        "the supervisor refused, saying why (`run`: or the stack failed)",
    ),
    exit(
        2,
        "no supervisor to ask (none listening on the socket, no answer) or a bad command line (`run`: or the run's input is bad)",
    ),
    exit(3, "`run`: a safety trip or safe stop"),
    exit(5, "`run`: the run ended but the test is incomplete"),
];

/// Every `rig ctl` command but `run`.
const CTL_COMMAND: &[Exit] = &[
    exit(0, "the supervisor did it"),
    exit(1, "the supervisor refused; the message says why"),
    exit(
        2,
        "no supervisor to ask (none listening on the socket, no answer, a bad answer) or a bad command line",
    ),
];

/// `rig test`'s codes, for a run in a session.
const CTL_RUN: &[Exit] = &[
    exit(
        0,
        "the test made the stop it was meant to, recorded complete",
    ),
    exit(
        1,
        "refused (another run goes, a trip is latched: the message says why) or the stack failed",
    ),
    exit(
        2,
        "bad input (a configuration key, an unstable loop), refused before the run starts; no supervisor to ask; or a bad command line",
    ),
    exit(3, "safety: a trip or a safe stop"),
    exit(
        5,
        "the run ended safely but the test is incomplete: the stop was not made, or the recording is cut short",
    ),
];

const DOCTOR: &[Exit] = &[
    exit(0, "every check passes or only warns (the warnings printed)"),
    exit(1, "a check fails; the report says what to change"),
    exit(
        2,
        "bad input: the process set or the configuration does not load, or a bad command line",
    ),
];

const CAMPAIGN: &[Exit] = &[
    exit(
        0,
        "every run passed its criteria (and none regressed against --baseline)",
    ),
    exit(
        1,
        "a run failed its criteria, errored or was not run, or regressed against --baseline",
    ),
    exit(
        2,
        "bad input (a bad campaign file, named with the key) or the campaign could not run; the error says why",
    ),
];

const CAMPAIGN_PLAN: &[Exit] = &[
    exit(0, "the plan is written"),
    exit(
        2,
        "bad input (a bad campaign file, named with the key) or the plan could not be written",
    ),
];

const CAMPAIGN_RUN: &[Exit] = &[
    exit(0, "every run of the shard passed its criteria"),
    exit(
        1,
        "a run of the shard did not pass, or the shard was stopped",
    ),
    exit(
        2,
        "bad input (no plan in DIR, a bad --shard) or the runs could not start",
    ),
];

const CAMPAIGN_REPORT: &[Exit] = &[
    exit(
        0,
        "every run passed its criteria (and none regressed against --baseline)",
    ),
    exit(
        1,
        "a run failed its criteria, errored or was not run, or regressed against --baseline",
    ),
    exit(
        2,
        "bad input (no plan in DIR, an unreadable baseline) or the report could not be written",
    ),
];

const REPLAY: &[Exit] = &[
    exit(0, "the replay ran, whatever the agreement"),
    exit(
        1,
        "the agreement is below --require-agreement, or the controller died or stalled mid-replay",
    ),
    exit(
        2,
        "bad input (not a recording, no sensor frames, an unknown controller, a missing binary, inputs that do not load, a controller that never became ready) or a bad command line",
    ),
];

const COMPLETIONS: &[Exit] = &[
    exit(0, "the script is printed"),
    exit(1, "stdout could not be written"),
    exit(
        2,
        "a bad command line (a shell clap_complete does not know)",
    ),
];

const MAN: &[Exit] = &[
    exit(0, "the pages are written"),
    exit(1, "a page could not be written; the error names it"),
    exit(2, "a bad command line"),
];

/// Each command's exit codes, by its path under `rig` (`""`: `rig` itself).
/// A unit test checks that every command has its table.
const EXIT_CODES: &[(&str, &[Exit])] = &[
    ("", RIG),
    ("test", TEST),
    ("recover", RECOVER),
    ("up", UP),
    ("ctl", CTL),
    ("ctl status", CTL_COMMAND),
    ("ctl swap-abs", CTL_COMMAND),
    ("ctl reset", CTL_COMMAND),
    ("ctl stop", CTL_COMMAND),
    ("ctl run", CTL_RUN),
    ("ctl runs", CTL_COMMAND),
    ("ctl down", CTL_COMMAND),
    ("ctl iox2-config", CTL_COMMAND),
    ("doctor", DOCTOR),
    ("campaign", CAMPAIGN),
    ("campaign plan", CAMPAIGN_PLAN),
    ("campaign run", CAMPAIGN_RUN),
    ("campaign report", CAMPAIGN_REPORT),
    ("replay", REPLAY),
    ("completions", COMPLETIONS),
    ("man", MAN),
];

/// The exit codes of the command at `path` (`"ctl status"`).
pub fn exit_codes(path: &str) -> Option<&'static [Exit]> {
    EXIT_CODES
        .iter()
        .find(|(p, _)| *p == path)
        .map(|(_, table)| *table)
}

/// `rig`'s command: the derived one, each command with its exit codes after
/// its help.
pub fn command() -> clap::Command {
    let cmd = Cli::command();
    let header = *cmd.get_styles().get_header();
    with_exit_codes(cmd, "", header)
}

fn with_exit_codes(cmd: clap::Command, path: &str, header: Style) -> clap::Command {
    let cmd = match exit_codes(path) {
        Some(table) => cmd.after_help(exit_help(table, header)),
        None => cmd,
    };
    let names: Vec<String> = cmd
        .get_subcommands()
        .map(|sub| sub.get_name().to_owned())
        .collect();
    names.into_iter().fold(cmd, |cmd, name| {
        let sub_path = subcommand_path(path, &name);
        cmd.mut_subcommand(&name, |sub| with_exit_codes(sub, &sub_path, header))
    })
}

/// `"ctl"` and `"status"` → `"ctl status"`.
pub fn subcommand_path(path: &str, name: &str) -> String {
    if path.is_empty() {
        name.to_owned()
    } else {
        format!("{path} {name}")
    }
}

/// The help's columns: the code, then its meaning wrapped under itself.
const HELP_WIDTH: usize = 80;
const MEANING_INDENT: usize = 5;

/// "Exit status:" and one entry per code, as clap styles its own headings.
fn exit_help(table: &[Exit], header: Style) -> String {
    let mut text = format!("{header}Exit status:{header:#}");
    for exit in table {
        let mut line = format!("  {:<2} ", exit.code);
        for (i, word) in exit.meaning.split(' ').enumerate() {
            if i > 0 && line.len() + 1 + word.len() > HELP_WIDTH {
                text.push('\n');
                text.push_str(&line);
                line = " ".repeat(MEANING_INDENT);
            } else if i > 0 {
                line.push(' ');
            }
            line.push_str(word);
        }
        text.push('\n');
        text.push_str(&line);
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paths(cmd: &clap::Command, path: &str, out: &mut Vec<String>) {
        out.push(path.to_owned());
        for sub in cmd.get_subcommands() {
            paths(sub, &subcommand_path(path, sub.get_name()), out);
        }
    }

    #[test]
    fn every_command_has_its_exit_codes_and_every_table_a_command() {
        let cmd = Cli::command();
        let mut all = Vec::new();
        paths(&cmd, "", &mut all);
        for path in &all {
            assert!(exit_codes(path).is_some(), "`rig {path}` has no exit codes");
        }
        for (path, _) in EXIT_CODES {
            assert!(all.iter().any(|p| p == path), "no command `rig {path}`");
        }
    }

    #[test]
    fn the_exit_help_wraps_each_meaning_under_itself() {
        let text = exit_help(TEST, Style::new());
        assert!(text.starts_with("Exit status:\n  0  the test made the stop"));
        for line in text.lines() {
            assert!(line.len() <= HELP_WIDTH, "{line:?}");
        }
        let continued: Vec<&str> = text.lines().filter(|l| l.starts_with("     ")).collect();
        assert!(!continued.is_empty(), "{text}");
        assert!(continued.iter().all(|l| !l.starts_with("      ")), "{text}");
    }

    #[test]
    fn the_command_line_is_consistent() {
        command().debug_assert();
    }
}
