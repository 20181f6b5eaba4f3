//! Real-time settings of a rigstack process: CPU affinity, a SCHED_FIFO
//! priority and mlockall, requested per process, applied by the process to
//! itself at start, and verified for every thread from /proc.
//!
//! A process calls [`apply_and_check`] (or [`RealtimeArgs::apply_and_check`])
//! first thing in `main`, before it spawns threads, so that threads it starts
//! later inherit the settings. The supervisor calls [`inspect`] on each child
//! and [`verify`] against what it asked for, and puts the [`ProcessGrant`]
//! into the run summary.
//!
//! Everything here is Linux-only: it reads /proc and /sys.

mod apply;
mod args;
mod inspect;

pub use apply::{apply, apply_and_check};
pub use args::RealtimeArgs;
pub use inspect::{
    Policy, ProcessGrant, ThreadGrant, Verdict, format_cpu_list, inspect, online_cpus,
    parse_cpu_list, verify,
};

use std::collections::BTreeSet;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Highest SCHED_FIFO priority Linux accepts (`sched_get_priority_max`).
pub const FIFO_PRIORITY_MAX: u8 = 99;

/// What one process asks for. In a process-set file it is three keys of the
/// process's table: `cpu_affinity = [1]`, `sched_fifo_priority = 80`,
/// `mlockall = true`; every key is optional.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeRequest {
    /// CPUs every thread may run on; `None` leaves the affinity alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_affinity: Option<Vec<usize>>,
    /// SCHED_FIFO priority, 1..=99; `None` leaves the policy alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sched_fifo_priority: Option<u8>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    #[serde(default)]
    pub mlockall: bool,
}

impl RealtimeRequest {
    /// True when nothing is asked for.
    pub fn is_empty(&self) -> bool {
        self.cpu_affinity.is_none() && self.sched_fifo_priority.is_none() && !self.mlockall
    }

    /// Checks the request against the CPUs this machine has online.
    pub fn validate(&self) -> Result<(), RealtimeError> {
        if self.cpu_affinity.is_none() {
            return self.validate_against(&[]);
        }
        self.validate_against(&online_cpus()?)
    }

    /// Checks the request against a given set of online CPUs (only consulted
    /// when `cpu_affinity` is set).
    pub fn validate_against(&self, online_cpus: &[usize]) -> Result<(), RealtimeError> {
        if let Some(priority) = self.sched_fifo_priority
            && !(1..=FIFO_PRIORITY_MAX).contains(&priority)
        {
            return Err(RealtimeError::InvalidRequest {
                field: "sched_fifo_priority",
                message: format!("{priority} is outside 1..={FIFO_PRIORITY_MAX}"),
            });
        }
        if let Some(cpus) = &self.cpu_affinity {
            if cpus.is_empty() {
                return Err(RealtimeError::InvalidRequest {
                    field: "cpu_affinity",
                    message: "the CPU list is empty (leave the key out to keep the affinity)"
                        .to_owned(),
                });
            }
            if let Some(cpu) = cpus.iter().find(|cpu| !online_cpus.contains(cpu)) {
                return Err(RealtimeError::InvalidRequest {
                    field: "cpu_affinity",
                    message: format!(
                        "CPU {cpu} is not online on this machine (online: {})",
                        format_cpu_list(online_cpus)
                    ),
                });
            }
        }
        Ok(())
    }

    /// The requested CPUs as a sorted set, duplicates dropped.
    fn cpu_set(&self) -> Option<Vec<usize>> {
        self.cpu_affinity.as_ref().map(|cpus| {
            cpus.iter()
                .copied()
                .collect::<BTreeSet<_>>()
                .into_iter()
                .collect()
        })
    }
}

/// What happens when a process did not get what it asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Enforcement {
    /// Rig mode: the process refuses to run.
    Require,
    /// Offline mode: the process warns and runs.
    Warn,
}

/// The outcome of applying one setting.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    NotRequested,
    Granted,
    /// The call that failed and its errno.
    Failed(String),
}

impl Outcome {
    fn failure(&self) -> Option<&str> {
        match self {
            Outcome::Failed(message) => Some(message),
            _ => None,
        }
    }
}

/// What [`apply`] did, per setting. A failure here is not fatal by itself:
/// [`verify`] decides from what the process actually has.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Applied {
    pub cpu_affinity: Outcome,
    pub sched_fifo_priority: Outcome,
    pub mlockall: Outcome,
}

impl Applied {
    /// One line per failed setting, naming the setting.
    pub fn failures(&self) -> Vec<String> {
        [
            ("cpu_affinity", &self.cpu_affinity),
            ("sched_fifo_priority", &self.sched_fifo_priority),
            ("mlockall", &self.mlockall),
        ]
        .into_iter()
        .filter_map(|(field, outcome)| outcome.failure().map(|m| format!("{field}: {m}")))
        .collect()
    }
}

#[derive(Debug, Error)]
pub enum RealtimeError {
    #[error("real-time request: `{field}`: {message}")]
    InvalidRequest {
        field: &'static str,
        message: String,
    },
    /// No /proc/PID, or the process has exited and is a zombie.
    #[error("process {pid} does not exist or has exited (no /proc/{pid}, or a zombie)")]
    NoSuchProcess { pid: u32 },
    #[error("reading {}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: field `{field}`: {message}", path.display())]
    Parse {
        path: PathBuf,
        field: &'static str,
        message: String,
    },
    #[error("process {pid} did not get its real-time settings: {}", problems.join("; "))]
    NotGranted { pid: u32, problems: Vec<String> },
}

#[cfg(test)]
mod tests;
