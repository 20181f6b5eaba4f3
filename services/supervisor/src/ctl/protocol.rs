//! What `rig ctl` and the supervisor say to each other.
//!
//! One connection carries one request and one response, each a single JSON
//! object followed by a newline:
//!
//! ```text
//! -> {"command":"status"}
//! <- {"ok":true,"message":"...","status":{"mode":"rig","clock":"realtime","tick":1234,...}}
//! -> {"command":"swap-abs","controller":"slip-regulator","at_tick":5000}
//! -> {"command":"swap-abs","binary":"/opt/rig/abs-v2","args":["--gain","2"]}
//! -> {"command":"reset"}
//! -> {"command":"stop"}
//! <- {"ok":false,"message":"refused: tripped (wheel lock at tick 812); reset first","status":null}
//! ```
//!
//! Command names are kebab-case, field names snake_case; unknown fields are
//! refused (a mistyped `at-tick` must not turn into a swap right now), and
//! missing optional fields default to null / empty. `ok: false` means the
//! supervisor refused or could not parse the request; `message` says why.
//! The server closes the connection once its response is out; a client
//! that shuts its side down without the newline has still sent its request.
//! `socat - UNIX-CONNECT:PATH` speaks the protocol too.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// Largest request or response accepted, bytes; a status report of a dozen
/// processes is a few kB.
pub const MAX_MESSAGE_BYTES: usize = 256 * 1024;

/// One command from the operator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "command", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Request {
    /// Every process with its state and the set's mode, tick and trip.
    Status,
    /// Swap the ABS controller, to a named controller or to another binary
    /// (exactly one of the two), at tick `at_tick` or as soon as safe.
    SwapAbs {
        #[serde(default)]
        controller: Option<String>,
        #[serde(default)]
        binary: Option<PathBuf>,
        /// Arguments for `binary`.
        #[serde(default)]
        args: Vec<String>,
        #[serde(default)]
        at_tick: Option<u64>,
    },
    /// Clear a latched trip after its checks pass.
    Reset,
    /// Stop the run (in a session: the run only; `down` ends the session).
    Stop,
    /// In a session: run one test. Paths are absolute (the client resolves
    /// them). Answered at once with the run's id and directory; the client
    /// then asks for [`Request::RunResult`] until the run is over.
    Run {
        scenario: PathBuf,
        #[serde(default)]
        out: Option<PathBuf>,
        #[serde(default)]
        set: Vec<String>,
    },
    /// In a session: how run `run` stands (running, or its result).
    RunResult { run: u16 },
    /// In a session: every run so far (the session index).
    Runs,
    /// In a session: the rig to its safe state and the set stopped, in
    /// order (a run going is stopped first).
    Down,
    /// The set's iceoryx2 config file (its prefix and root) for iceoryx2's
    /// tools, as the message ([`super::iox2`]).
    Iox2Config,
}

impl Request {
    /// The command's name on the wire.
    pub fn name(&self) -> &'static str {
        match self {
            Request::Status => "status",
            Request::SwapAbs { .. } => "swap-abs",
            Request::Reset => "reset",
            Request::Stop => "stop",
            Request::Run { .. } => "run",
            Request::RunResult { .. } => "run-result",
            Request::Runs => "runs",
            Request::Down => "down",
            Request::Iox2Config => "iox2-config",
        }
    }

    /// Checks the shape the types cannot express, so the supervisor's
    /// handler only sees well-formed requests: a swap names exactly one
    /// target, and arguments go only with a binary.
    pub fn check(&self) -> Result<(), String> {
        if let Request::SwapAbs {
            controller,
            binary,
            args,
            ..
        } = self
        {
            match (controller, binary) {
                (None, None) => return Err("swap-abs needs a controller or a binary".to_owned()),
                (Some(_), Some(_)) => {
                    return Err("swap-abs takes a controller or a binary, not both".to_owned());
                }
                (Some(name), None) if !args.is_empty() => {
                    return Err(format!(
                        "swap-abs: arguments go only with a binary, not with controller {name}"
                    ));
                }
                (Some(name), None) if name.trim().is_empty() => {
                    return Err("swap-abs: empty controller name".to_owned());
                }
                _ => {}
            }
        }
        Ok(())
    }
}

/// The supervisor's answer to one request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Response {
    /// False when the command was refused or could not be read.
    pub ok: bool,
    /// What happened, or why not.
    pub message: String,
    /// Filled in for `status` (and for any answer the supervisor chooses to
    /// attach its state to).
    #[serde(default)]
    pub status: Option<StatusReport>,
    /// A session's run: for `run` and `run-result`.
    #[serde(default)]
    pub run: Option<RunState>,
    /// The session index: for `runs`.
    #[serde(default)]
    pub runs: Vec<RunEntry>,
    /// A refusal that goes away by itself (the session is coming up): the
    /// client may ask again.
    #[serde(default)]
    pub not_yet: bool,
}

impl Response {
    pub fn ok(message: impl Into<String>) -> Self {
        Response {
            ok: true,
            message: message.into(),
            status: None,
            run: None,
            runs: Vec::new(),
            not_yet: false,
        }
    }

    pub fn refused(message: impl Into<String>) -> Self {
        Response {
            ok: false,
            ..Response::ok(message)
        }
    }

    pub fn with_status(message: impl Into<String>, status: StatusReport) -> Self {
        Response {
            status: Some(status),
            ..Response::ok(message)
        }
    }
}

/// A run of a session, as `rig ctl run` follows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    pub id: u16,
    pub dir: PathBuf,
    /// False while the run goes on.
    pub done: bool,
    /// Once done: the exit code `rig test` would give the run (0 completed,
    /// 1 failed, 2 bad input, 3 safety, 5 incomplete).
    pub exit_code: Option<u8>,
    /// Once done: the short summary, as `rig test` prints it.
    pub text: Option<String>,
    /// The set's iceoryx2 prefix and root, for a live view of the run.
    pub ipc_prefix: String,
    pub ipc_root: String,
    /// A realtime run (the client shows the live status line).
    #[serde(default)]
    pub realtime: bool,
    /// The tire's rolling radius, for the live status's slip.
    #[serde(default)]
    pub wheel_radius_m: Option<f64>,
}

/// One line of a session's index (`runs.jsonl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunEntry {
    pub id: u16,
    pub scenario: String,
    pub controller: String,
    /// UTC, RFC 3339.
    pub started: String,
    /// `completed`, the trip's name, `safe_stop:WHO`, `incomplete`,
    /// `failed` or `bad_input`.
    pub result: String,
    pub exit_code: u8,
    pub stopping_distance_m: Option<f64>,
    pub dir: PathBuf,
}

/// The set as the supervisor sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusReport {
    /// "rig" or "offline".
    pub mode: String,
    /// "lockstep" or "realtime".
    pub clock: String,
    /// The plant's latest tick.
    pub tick: u64,
    /// The latched trip, described (reason, tick, value), if any.
    pub tripped: Option<String>,
    /// The active braking-controller slot, as the watchdog's newest state
    /// names it.
    pub active_brake_slot: Option<u8>,
    /// The standby slot (the fallback after a swap), if any.
    #[serde(default)]
    pub standby_brake_slot: Option<u8>,
    /// A swap under way, described, if any.
    pub swap: Option<String>,
    /// In a session: the run going, or idle, and the runs so far.
    #[serde(default)]
    pub session: Option<String>,
    /// In a session: its disk below the reserve (`crate::room`), said.
    #[serde(default)]
    pub disk_warning: Option<String>,
    pub processes: Vec<ProcessStatus>,
}

/// One process of the set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessStatus {
    pub name: String,
    pub role: String,
    /// None while not running.
    pub pid: Option<u32>,
    /// e.g. "starting", "ready", "running", "restarting", "exited 0".
    pub state: String,
    pub restarts: u32,
    /// Its latest heartbeat's tick.
    pub tick: u64,
    /// Ticks per second over the supervisor's last measurement window, Hz.
    pub tick_rate_hz: f64,
    pub lost_samples: u64,
    pub deadline_misses: u64,
    /// The real-time settings granted (`rig_rt::ProcessGrant`
    /// serialized), None when not inspected.
    pub realtime: Option<serde_json::Value>,
}

/// `bytes` without leading and trailing ASCII whitespace (the newline that
/// ends a message, and whatever a hand-typed one has around it).
pub(crate) fn trim_ascii(bytes: &[u8]) -> &[u8] {
    let start = bytes
        .iter()
        .position(|b| !b.is_ascii_whitespace())
        .unwrap_or(bytes.len());
    let end = bytes
        .iter()
        .rposition(|b| !b.is_ascii_whitespace())
        .map_or(start, |i| i + 1);
    &bytes[start..end]
}

/// A status report for the tests of the server and of the status table.
/// `rig ctl runs`: the index as a table.
pub fn format_runs(runs: &[RunEntry]) -> String {
    let header = [
        "RUN",
        "STARTED",
        "SCENARIO",
        "CONTROLLER",
        "RESULT",
        "EXIT",
        "DISTANCE_M",
        "DIR",
    ];
    let rows: Vec<[String; 8]> = runs
        .iter()
        .map(|r| {
            [
                r.id.to_string(),
                r.started.clone(),
                std::path::Path::new(&r.scenario)
                    .file_name()
                    .map_or_else(|| r.scenario.clone(), |n| n.to_string_lossy().into_owned()),
                r.controller.clone(),
                r.result.clone(),
                r.exit_code.to_string(),
                r.stopping_distance_m
                    .map_or_else(|| "-".to_owned(), |d| format!("{d:.3}")),
                r.dir.display().to_string(),
            ]
        })
        .collect();
    let mut widths = header.map(str::len);
    for row in &rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.len());
        }
    }
    let mut out = String::new();
    let mut line = |cells: &[&str]| {
        let text: Vec<String> = cells
            .iter()
            .zip(widths)
            .map(|(c, w)| format!("{c:<w$}"))
            .collect();
        out.push_str(text.join("  ").trim_end());
        out.push('\n');
    };
    line(&header);
    for row in &rows {
        let cells: Vec<&str> = row.iter().map(String::as_str).collect();
        line(&cells);
    }
    out
}

#[cfg(test)]
pub(crate) mod fixture {
    use super::*;

    pub(crate) fn sample_status() -> StatusReport {
        StatusReport {
            mode: "offline".to_owned(),
            clock: "lockstep".to_owned(),
            tick: 4321,
            tripped: None,
            active_brake_slot: Some(0),
            standby_brake_slot: None,
            swap: None,
            session: None,
            disk_warning: None,
            processes: vec![
                ProcessStatus {
                    name: "rig-plant".to_owned(),
                    role: "plant".to_owned(),
                    pid: Some(1234),
                    state: "running".to_owned(),
                    restarts: 0,
                    tick: 4321,
                    tick_rate_hz: 999.5,
                    lost_samples: 0,
                    deadline_misses: 2,
                    realtime: Some(serde_json::json!({
                        "threads": [
                            {"tid": 1234, "name": "rig-plant", "policy": "SCHED_FIFO", "priority": 80, "cpus": [1]},
                            {"tid": 1235, "name": "iox", "policy": "SCHED_FIFO", "priority": 80, "cpus": [1]}
                        ],
                        "mlocked": true,
                        "vm_locked_kb": 5120
                    })),
                },
                ProcessStatus {
                    name: "rig-logger".to_owned(),
                    role: "logger".to_owned(),
                    pid: None,
                    state: "restarting".to_owned(),
                    restarts: 1,
                    tick: 4000,
                    tick_rate_hz: 0.0,
                    lost_samples: 17,
                    deadline_misses: 0,
                    realtime: None,
                },
            ],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wire_format_is_kebab_case_commands_with_snake_case_fields() {
        let swap = Request::SwapAbs {
            controller: None,
            binary: Some(PathBuf::from("/opt/abs-v2")),
            args: vec!["--gain".to_owned()],
            at_tick: Some(7),
        };
        let text = serde_json::to_string(&swap).expect("encode");
        assert_eq!(
            text,
            r#"{"command":"swap-abs","controller":null,"binary":"/opt/abs-v2","args":["--gain"],"at_tick":7}"#
        );
        let short: Request =
            serde_json::from_str(r#"{"command":"swap-abs","controller":"rule-based"}"#)
                .expect("optional fields may be left out");
        assert_eq!(
            short,
            Request::SwapAbs {
                controller: Some("rule-based".to_owned()),
                binary: None,
                args: vec![],
                at_tick: None
            }
        );
        assert_eq!(
            serde_json::to_string(&Request::Stop).expect("encode"),
            r#"{"command":"stop"}"#
        );
        let iox2 = serde_json::to_string(&Request::Iox2Config).expect("encode");
        assert_eq!(iox2, r#"{"command":"iox2-config"}"#);
        assert_eq!(
            serde_json::from_str::<Request>(&iox2)
                .expect("decode")
                .name(),
            "iox2-config"
        );
    }
}

#[cfg(test)]
mod runs_table_tests {
    use super::*;

    #[test]
    fn the_runs_table_has_a_header_and_one_aligned_line_per_run() {
        let entry = |id: u16, result: &str, d: Option<f64>| RunEntry {
            id,
            scenario: "/opt/rig/config/scenarios/abs-stop.toml".to_owned(),
            controller: "rule_based".to_owned(),
            started: "2026-12-18T21:00:00Z".to_owned(),
            result: result.to_owned(),
            exit_code: if d.is_some() { 0 } else { 3 },
            stopping_distance_m: d,
            dir: PathBuf::from("/s/runs/001-abs-stop"),
        };
        let table = format_runs(&[
            entry(1, "completed", Some(36.5589)),
            entry(12, "wheel_lock", None),
        ]);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 3, "{table}");
        assert!(lines[0].starts_with("RUN  STARTED"), "{table}");
        assert!(
            lines[1].contains("abs-stop.toml") && lines[1].contains("36.559"),
            "{table}"
        );
        assert!(
            lines[2].contains("wheel_lock") && lines[2].contains("  -  "),
            "{table}"
        );
        let column = |l: &str| l.find("rule_based");
        assert_eq!(column(lines[1]), column(lines[2]), "aligned:\n{table}");
    }
}
