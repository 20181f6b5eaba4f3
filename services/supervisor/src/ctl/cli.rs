//! The `rig ctl` subcommands and how their answers are printed.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rig_node::log::{stderr_error, stderr_line, stdout_text};

use super::client::{CLIENT_TIMEOUT, request};
use super::protocol::{Request, StatusReport};

/// `rig ctl <command>`.
#[derive(Debug, Clone, PartialEq, clap::Subcommand)]
pub enum CtlCommand {
    /// Shows every process: pid, state, restarts, tick rate, lost samples,
    /// deadline misses and the real-time settings granted.
    Status {
        /// Print the supervisor's whole response as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Swaps the ABS controller to a named controller or to another binary.
    /// The supervisor refuses while unsafe (e.g. tripped) and says why.
    #[command(group(
        clap::ArgGroup::new("target")
            .required(true)
            .args(["controller", "binary"])
    ))]
    SwapAbs {
        /// A controller the braking-controller binary knows by name.
        #[arg(long, value_name = "NAME")]
        controller: Option<String>,
        /// Another braking-controller binary, e.g. a newer build.
        #[arg(long, value_name = "PATH")]
        binary: Option<PathBuf>,
        /// Switch at this plant tick instead of as soon as the new
        /// controller is ready.
        #[arg(long, value_name = "N")]
        at_tick: Option<u64>,
        /// Arguments for the binary, after `--`.
        #[arg(last = true, conflicts_with = "controller", value_name = "ARGS")]
        args: Vec<String>,
    },
    /// Clears a latched trip after its checks pass.
    #[command(visible_alias = "trip-reset")]
    Reset,
    /// Stops the run (`rig test`: and the process set; in a session only
    /// the run: `down` ends the session).
    Stop,
    /// In a session (`rig up`): runs one test and returns when it is over,
    /// with `rig test`'s exit code, printing its short summary.
    Run {
        /// Scenario file, e.g. config/scenarios/abs-stop.toml.
        scenario: PathBuf,
        /// The run's directory; default: the session's `runs/NNN-SCENARIO`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override a configuration key for this run (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Print the run's full summary (its `summary.json`) instead.
        #[arg(long)]
        json: bool,
    },
    /// In a session: the runs so far, as a table.
    Runs {
        /// Print the index as JSON lines.
        #[arg(long)]
        json: bool,
    },
    /// In a session: the rig to its safe state, the set stopped in order.
    Down,
    /// Prints the set's iceoryx2 config (its prefix and root) for
    /// iceoryx2's own tools, which read it from `./config/iceoryx2.toml`:
    /// `mkdir -p config && rig ctl iox2-config > config/iceoryx2.toml &&
    /// iox2 service list`. A run's directory has it already.
    Iox2Config,
}

impl CtlCommand {
    /// The request this command sends. A relative binary path is made
    /// absolute here, since the supervisor's working directory is not ours.
    pub fn to_request(&self) -> anyhow::Result<Request> {
        Ok(match self {
            CtlCommand::Status { .. } => Request::Status,
            CtlCommand::SwapAbs {
                controller,
                binary,
                at_tick,
                args,
            } => Request::SwapAbs {
                controller: controller.clone(),
                binary: binary
                    .as_deref()
                    .map(std::path::absolute)
                    .transpose()
                    .map_err(|e| anyhow::anyhow!("resolving the binary's path: {e}"))?,
                args: args.clone(),
                at_tick: *at_tick,
            },
            CtlCommand::Reset => Request::Reset,
            CtlCommand::Stop => Request::Stop,
            CtlCommand::Run {
                scenario, out, set, ..
            } => Request::Run {
                scenario: std::path::absolute(scenario)
                    .map_err(|e| anyhow::anyhow!("resolving the scenario's path: {e}"))?,
                out: out
                    .as_deref()
                    .map(std::path::absolute)
                    .transpose()
                    .map_err(|e| anyhow::anyhow!("resolving --out: {e}"))?,
                set: set.clone(),
            },
            CtlCommand::Runs { .. } => Request::Runs,
            CtlCommand::Down => Request::Down,
            CtlCommand::Iox2Config => Request::Iox2Config,
        })
    }
}

/// How long `rig ctl run` waits for a session coming up: each of its
/// persistent processes may take the supervisor's ready timeout.
const UP_WAIT: Duration = Duration::from_secs(60);

/// Runs one `rig ctl` command against the supervisor on `socket` and prints
/// its answer. Ok(0) when the supervisor did it, Ok(1) when it refused;
/// Err when it could not be asked (none listening, timeout, bad answer).
// Printed without a panic when stdout or stderr is a closed pipe
// (`rig ctl status | head -0`).
pub fn run_ctl(socket: &Path, cmd: CtlCommand) -> anyhow::Result<i32> {
    let req = cmd.to_request()?;
    let mut response = request(socket, &req, CLIENT_TIMEOUT)?;
    // A run asked for while the session comes up waits for it, as long as
    // a set may take to come up.
    let deadline = Instant::now() + UP_WAIT;
    while response.not_yet && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
        response = request(socket, &req, CLIENT_TIMEOUT)?;
    }
    if let CtlCommand::Run { json, .. } = cmd {
        return follow_run(socket, &response, json);
    }
    match cmd {
        CtlCommand::Runs { json: true } => {
            let mut text = String::new();
            for run in &response.runs {
                let _ = writeln!(text, "{}", serde_json::to_string(run)?);
            }
            stdout_text(&text);
        }
        CtlCommand::Runs { json: false } if response.ok => {
            stdout_text(&super::protocol::format_runs(&response.runs));
        }
        CtlCommand::Status { json: true } => {
            stdout_text(&format!("{}\n", serde_json::to_string_pretty(&response)?));
        }
        // The file's text as it is, newline included: it is redirected
        // into a file.
        CtlCommand::Iox2Config if response.ok => {
            stdout_text(&response.message);
        }
        CtlCommand::Status { json: false } if response.ok => match &response.status {
            Some(status) => {
                stdout_text(&format_status(status));
            }
            None => {
                stdout_text(&format!("{}\n", response.message));
            }
        },
        _ if response.ok => {
            stdout_text(&format!("{}\n", response.message));
        }
        _ => {}
    }
    if response.ok {
        Ok(0)
    } else {
        stderr_line(format_args!("refused: {}", response.message));
        Ok(1)
    }
}

/// A tick as the tables show it: a session's idle ticks (their own space,
/// `rig_msgs::IDLE_TICK_BASE` on) as `idle+N`.
fn tick_text(tick: u64) -> String {
    if rig_msgs::is_idle_tick(tick) {
        format!("idle+{}", tick - rig_msgs::IDLE_TICK_BASE)
    } else {
        tick.to_string()
    }
}

/// How often `rig ctl run` asks how its run stands.
const RUN_POLL: std::time::Duration = std::time::Duration::from_millis(100);

/// `rig ctl run`: follows the run the supervisor took until it is over,
/// then prints its short summary (or its `summary.json`) and returns its
/// exit code, `rig test`'s.
fn follow_run(socket: &Path, first: &super::Response, json: bool) -> anyhow::Result<i32> {
    let Some(state) = first.run.as_ref().filter(|_| first.ok) else {
        stderr_line(format_args!("refused: {}", first.message));
        let code = first.run.as_ref().and_then(|r| r.exit_code).unwrap_or(1);
        return Ok(i32::from(code));
    };
    stderr_line(format_args!(
        "run {} into {}",
        state.id,
        state.dir.display()
    ));
    let output = crate::live::LiveOutput::for_stderr();
    let live = (state.realtime && output != crate::live::LiveOutput::Off).then(|| {
        crate::live::spawn(
            rig_node::ipc::IpcSettings {
                prefix: state.ipc_prefix.clone(),
                root: state.ipc_root.clone(),
            },
            crate::live::LiveSettings {
                wheel_radius_m: state.wheel_radius_m,
                output,
            },
        )
    });
    let done = follow(socket, state.id);
    if let Some(live) = live {
        let _ = live.stop();
    }
    let done = done?;
    if json {
        let path = done.dir.join("summary.json");
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                stdout_text(&text);
            }
            Err(e) => {
                stderr_error(format_args!("reading {}: {e}", path.display()));
            }
        }
    } else if let Some(text) = &done.text {
        stdout_text(text);
    }
    Ok(i32::from(done.exit_code.unwrap_or(1)))
}

/// Asks how run `id` stands until it is over.
fn follow(socket: &Path, id: u16) -> anyhow::Result<super::RunState> {
    loop {
        std::thread::sleep(RUN_POLL);
        // The supervisor answers nothing while it merges, summarises and
        // plots a finished run: a timeout is asked again.
        let answer = match request(socket, &Request::RunResult { run: id }, CLIENT_TIMEOUT) {
            Ok(answer) => answer,
            Err(super::CtlError::Timeout { .. }) => continue,
            Err(e) => return Err(e.into()),
        };
        match answer.run {
            Some(run) if run.done => return Ok(run),
            Some(_) => {}
            None => anyhow::bail!("the supervisor lost run {id}: {}", answer.message),
        }
    }
}

/// The status as `rig ctl status` prints it: a header line, then a table
/// with one line per process.
pub fn format_status(status: &StatusReport) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "mode {}  clock {}  tick {}  trip {}  active brake slot {}  standby {}  swap {}",
        status.mode,
        status.clock,
        tick_text(status.tick),
        status.tripped.as_deref().unwrap_or("none"),
        slot(status.active_brake_slot),
        slot(status.standby_brake_slot),
        status.swap.as_deref().unwrap_or("none"),
    );
    if let Some(session) = &status.session {
        let _ = writeln!(out, "session: {session}");
    }
    if let Some(warning) = &status.disk_warning {
        let _ = writeln!(out, "warning: {warning}");
    }
    let header = [
        "PROCESS", "ROLE", "PID", "STATE", "RESTARTS", "TICK", "RATE_HZ", "LOST", "MISSES",
        "REALTIME",
    ];
    let rows: Vec<[String; 10]> = status
        .processes
        .iter()
        .map(|p| {
            [
                p.name.clone(),
                p.role.clone(),
                p.pid.map_or_else(|| "-".to_owned(), |pid| pid.to_string()),
                p.state.clone(),
                p.restarts.to_string(),
                tick_text(p.tick),
                format!("{:.1}", p.tick_rate_hz),
                p.lost_samples.to_string(),
                p.deadline_misses.to_string(),
                p.realtime
                    .as_ref()
                    .map_or_else(|| "-".to_owned(), realtime_summary),
            ]
        })
        .collect();
    let mut widths = header.map(str::len);
    for row in &rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let mut line = |cells: &[&str]| {
        let mut text = String::new();
        for (i, (cell, w)) in cells.iter().zip(widths).enumerate() {
            if i + 1 == cells.len() {
                text.push_str(cell);
            } else {
                let _ = write!(text, "{cell:<w$}  ");
            }
        }
        let _ = writeln!(out, "{}", text.trim_end());
    };
    line(&header);
    for row in &rows {
        let cells: Vec<&str> = row.iter().map(String::as_str).collect();
        line(&cells);
    }
    out
}

fn slot(slot: Option<u8>) -> String {
    slot.map_or_else(|| "-".to_owned(), |s| s.to_string())
}

/// One short line for a granted real-time setting. Knows the shape of
/// `rig_rt::ProcessGrant` (`threads: [{tid, name, policy,
/// priority, cpus}]`, `mlocked`, `vm_locked_kb`); anything else is shown as
/// compact JSON.
pub fn realtime_summary(grant: &serde_json::Value) -> String {
    use serde_json::Value;
    let Some(threads) = grant.get("threads").and_then(Value::as_array) else {
        return match grant {
            Value::Null => "-".to_owned(),
            Value::String(s) => s.clone(),
            other => {
                let text = other.to_string();
                if text.chars().count() > 60 {
                    format!("{}...", text.chars().take(57).collect::<String>())
                } else {
                    text
                }
            }
        };
    };
    let mut parts = Vec::new();
    // Threads by (policy, priority), in first-seen order.
    let mut groups: Vec<(String, usize)> = Vec::new();
    let mut cpu_sets: Vec<Vec<u64>> = Vec::new();
    for thread in threads {
        let policy = thread
            .get("policy")
            .and_then(Value::as_str)
            .unwrap_or("?")
            .trim_start_matches("SCHED_");
        let label = match thread.get("priority").and_then(Value::as_u64) {
            Some(p) if p > 0 => format!("{policy} {p}"),
            _ => policy.to_owned(),
        };
        match groups.iter_mut().find(|(l, _)| *l == label) {
            Some((_, n)) => *n += 1,
            None => groups.push((label, 1)),
        }
        let mut cpus: Vec<u64> = thread
            .get("cpus")
            .and_then(Value::as_array)
            .map(|a| a.iter().filter_map(Value::as_u64).collect())
            .unwrap_or_default();
        cpus.sort_unstable();
        if !cpu_sets.contains(&cpus) {
            cpu_sets.push(cpus);
        }
    }
    let total = threads.len();
    match groups.as_slice() {
        [] => parts.push("no threads".to_owned()),
        [(label, _)] => parts.push(format!("{label} ({total} threads)")),
        many => parts.push(
            many.iter()
                .map(|(label, n)| format!("{label} {n}/{total}"))
                .collect::<Vec<_>>()
                .join(", "),
        ),
    }
    match cpu_sets.as_slice() {
        [] => {}
        [one] => parts.push(format!("cpus {}", cpu_list(one))),
        _ => parts.push("cpus differ by thread".to_owned()),
    }
    match grant.get("mlocked").and_then(Value::as_bool) {
        Some(true) => parts.push("mlocked".to_owned()),
        Some(false) => parts.push("not locked".to_owned()),
        None => {}
    }
    parts.join(", ")
}

/// `[0, 1, 2, 5]` as "0-2,5".
fn cpu_list(sorted: &[u64]) -> String {
    let mut out = Vec::new();
    let mut i = 0;
    while i < sorted.len() {
        let start = sorted[i];
        let mut end = start;
        while i + 1 < sorted.len() && sorted[i + 1] == end + 1 {
            i += 1;
            end = sorted[i];
        }
        out.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    if out.is_empty() {
        "-".to_owned()
    } else {
        out.join(",")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use clap::Parser;

    use crate::ctl::protocol::fixture::sample_status;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(subcommand)]
        command: CtlCommand,
    }

    fn parse(args: &[&str]) -> Result<CtlCommand, clap::Error> {
        Cli::try_parse_from(std::iter::once("ctl").chain(args.iter().copied())).map(|c| c.command)
    }

    #[test]
    fn swap_abs_takes_exactly_one_of_controller_or_binary() {
        assert!(parse(&["swap-abs"]).is_err());
        assert!(parse(&["swap-abs", "--controller", "a", "--binary", "/b"]).is_err());
        assert!(parse(&["swap-abs", "--controller", "a", "--", "--gain", "2"]).is_err());
        let by_name = parse(&[
            "swap-abs",
            "--controller",
            "slip-regulator",
            "--at-tick",
            "5000",
        ])
        .expect("parses");
        assert_eq!(
            by_name.to_request().expect("request"),
            Request::SwapAbs {
                controller: Some("slip-regulator".to_owned()),
                binary: None,
                args: vec![],
                at_tick: Some(5000)
            }
        );
        let by_binary =
            parse(&["swap-abs", "--binary", "bin/abs-v2", "--", "--gain", "2"]).expect("parses");
        let Request::SwapAbs { binary, args, .. } = by_binary.to_request().expect("request") else {
            panic!("not a swap");
        };
        let binary = binary.expect("binary");
        assert!(binary.is_absolute(), "{}", binary.display());
        assert!(binary.ends_with("bin/abs-v2"));
        assert_eq!(args, vec!["--gain".to_owned(), "2".to_owned()]);
        assert_eq!(
            parse(&["status", "--json"]).expect("parses"),
            CtlCommand::Status { json: true }
        );
    }

    #[test]
    fn the_status_table_has_one_line_per_process_with_its_grant() {
        let text = format_status(&sample_status());
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2 + 2, "{text}");
        assert!(lines[0].contains("tick 4321"), "{text}");
        assert!(lines[0].contains("trip none"), "{text}");
        assert!(lines[1].starts_with("PROCESS"), "{text}");
        let plant: Vec<&str> = lines[2].split_whitespace().collect();
        assert_eq!(
            &plant[..9],
            &[
                "rig-plant",
                "plant",
                "1234",
                "running",
                "0",
                "4321",
                "999.5",
                "0",
                "2"
            ]
        );
        assert!(
            lines[2].ends_with("FIFO 80 (2 threads), cpus 1, mlocked"),
            "{text}"
        );
        let logger: Vec<&str> = lines[3].split_whitespace().collect();
        assert_eq!(
            &logger,
            &[
                "rig-logger",
                "logger",
                "-",
                "restarting",
                "1",
                "4000",
                "0.0",
                "17",
                "0",
                "-"
            ]
        );
    }

    #[test]
    fn the_realtime_summary_shows_threads_that_missed_their_setting() {
        let grant = serde_json::json!({
            "threads": [
                {"tid": 1, "name": "main", "policy": "SCHED_FIFO", "priority": 80, "cpus": [0, 1, 2, 5]},
                {"tid": 2, "name": "helper", "policy": "SCHED_OTHER", "priority": 0, "cpus": [0, 1, 2, 5]}
            ],
            "mlocked": false,
            "vm_locked_kb": 0
        });
        assert_eq!(
            realtime_summary(&grant),
            "FIFO 80 1/2, OTHER 1/2, cpus 0-2,5, not locked"
        );
        assert_eq!(
            realtime_summary(&serde_json::json!("not inspected")),
            "not inspected"
        );
    }
}
