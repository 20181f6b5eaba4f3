//! The controller process a replay drives: which binary with which
//! arguments, its start, its log, and its end.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use rig_msgs::ControllerKind;
use rig_node::child::{self, LogMode, SpawnError};
use serde::Serialize;

use crate::ReplayError;

/// How often [`ControllerProcess::finish`] looks for the exit.
const EXIT_POLL: Duration = Duration::from_millis(2);
/// How long a controller asked to stop (SIGTERM) has before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(1);

/// The braking-controller binary that `--controller NAME` runs.
pub const BRAKE_BINARY: &str = "rig-brake";

/// The controllers `rig-brake --controller` takes (`external` is another
/// binary's, not one of its own).
pub const NAMED_CONTROLLERS: [ControllerKind; 4] = [
    ControllerKind::RuleBased,
    ControllerKind::SlipRegulator,
    ControllerKind::LockedWheel,
    ControllerKind::None,
];

/// How the replayed controller is started.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ControllerSpec {
    /// What the report calls it: the controller's name, or the binary's
    /// file name.
    pub label: String,
    /// The executable, resolved.
    pub binary: PathBuf,
    /// Arguments after the common ones and `--slot`.
    pub args: Vec<String>,
}

impl ControllerSpec {
    /// `rig-brake --controller NAME`, the `rig-brake` beside `launcher`.
    pub fn named(launcher: &Path, name: &str) -> Result<Self, ReplayError> {
        let kind = ControllerKind::from_name(name)
            .filter(|k| NAMED_CONTROLLERS.contains(k))
            .ok_or_else(|| ReplayError::UnknownController {
                name: name.to_owned(),
            })?;
        // `cargo run -- replay` builds only `rig`; a no-op outside cargo.
        rig_supervisor::binaries::build_if_under_cargo(launcher, &[BRAKE_BINARY]).map_err(|e| {
            ReplayError::Binary {
                binary: BRAKE_BINARY.to_owned(),
                problem: format!("{e:#}"),
            }
        })?;
        let binary =
            rig_supervisor::binaries::check(launcher, BRAKE_BINARY).map_err(|problem| {
                ReplayError::Binary {
                    binary: BRAKE_BINARY.to_owned(),
                    problem,
                }
            })?;
        Ok(ControllerSpec {
            label: kind.as_str().to_owned(),
            binary,
            args: vec!["--controller".to_owned(), kind.as_str().to_owned()],
        })
    }

    /// Any binary with `rig-brake`'s command line: a path, or a name found
    /// beside `launcher` or on `PATH`.
    pub fn binary(launcher: &Path, binary: &Path) -> Result<Self, ReplayError> {
        let name = binary.to_string_lossy().into_owned();
        let resolved = rig_supervisor::binaries::check(launcher, &name).map_err(|problem| {
            ReplayError::Binary {
                binary: name.clone(),
                problem,
            }
        })?;
        let label = resolved
            .file_name()
            .map_or(name, |n| n.to_string_lossy().into_owned());
        Ok(ControllerSpec {
            label,
            binary: resolved,
            args: Vec::new(),
        })
    }
}

/// A started controller process. Dropping it stops it (SIGTERM, then
/// SIGKILL) if it still runs.
pub struct ControllerProcess {
    child: Child,
    pub pid: u32,
    pub label: String,
    pub log: PathBuf,
    exit: Option<ExitStatus>,
}

impl ControllerProcess {
    /// Starts `spec` with `common` (the process arguments) and `--slot`,
    /// its stdout and stderr to `log` ([`rig_node::child`]: it gets SIGTERM
    /// when the replay goes, however it goes, so that no controller is left
    /// waiting for frames).
    pub fn spawn(
        spec: &ControllerSpec,
        common: &[String],
        slot: u8,
        log: &Path,
    ) -> Result<Self, ReplayError> {
        let mut command = Command::new(&spec.binary);
        command
            .args(common)
            .args(["--slot", &slot.to_string()])
            .args(&spec.args);
        let child = child::spawn(&mut command, log, LogMode::Truncate).map_err(|e| match e {
            SpawnError::Log { path, source } => ReplayError::Output { path, source },
            SpawnError::Start { source, .. } => ReplayError::Spawn {
                binary: spec.binary.clone(),
                source,
            },
        })?;
        Ok(ControllerProcess {
            pid: child.id(),
            child,
            label: spec.label.clone(),
            log: log.to_owned(),
            exit: None,
        })
    }

    /// Its exit status, if it has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        if self.exit.is_none() {
            self.exit = self.child.try_wait().ok().flatten();
        }
        self.exit
    }

    /// The last lines of its log, to show with an error.
    pub fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        if lines.is_empty() {
            return format!("its log {} is empty", self.log.display());
        }
        let tail = &lines[lines.len().saturating_sub(8)..];
        format!(
            "last lines of its log {}:\n  {}",
            self.log.display(),
            tail.join("\n  ")
        )
    }

    /// Waits up to `timeout` for it to exit on its own (after the
    /// run-complete frame), then stops it; its exit status.
    pub fn finish(mut self, timeout: Duration) -> Option<ExitStatus> {
        if self.exit.is_none() {
            let by = Instant::now() + timeout;
            self.exit = child::wait_until(&mut self.child, by, EXIT_POLL)
                .ok()
                .flatten();
        }
        if self.exit.is_none() {
            tracing::warn!(
                pid = self.pid,
                controller = %self.label,
                "the controller did not exit after the run-complete frame: stopping it"
            );
            self.stop();
        }
        self.exit
    }

    /// SIGTERM, [`STOP_GRACE`] to go, then SIGKILL.
    fn stop(&mut self) {
        if self.exited().is_none() {
            self.exit = child::stop(&mut self.child, STOP_GRACE);
        }
    }
}

impl Drop for ControllerProcess {
    fn drop(&mut self) {
        self.stop();
    }
}

/// How an exit status reads in the report.
pub fn describe_exit(status: Option<ExitStatus>) -> String {
    use std::os::unix::process::ExitStatusExt;
    match status {
        None => "unknown".to_owned(),
        Some(s) => match (s.code(), s.signal()) {
            (Some(code), _) => format!("exit {code}"),
            (None, Some(signal)) => format!("killed by signal {signal}"),
            (None, None) => s.to_string(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unknown_or_foreign_controller_name_is_refused_with_the_names_it_takes() {
        let launcher = Path::new("/nonexistent/rig");
        for name in ["pid_magic", "external"] {
            let err = ControllerSpec::named(launcher, name).expect_err("unknown");
            let text = err.to_string();
            assert!(text.contains(&format!("`{name}`")), "{text}");
            assert!(
                text.contains("rule_based, slip_regulator, locked_wheel, none"),
                "{text}"
            );
        }
    }

    #[test]
    fn a_missing_brake_binary_is_named_with_where_it_was_looked_for() {
        let dir = tempfile::tempdir().expect("tempdir");
        let err = ControllerSpec::named(&dir.path().join("rig"), "slip-regulator")
            .expect_err("no rig-brake there");
        let text = err.to_string();
        assert!(text.contains("rig-brake"), "{text}");
        assert!(text.contains(&dir.path().display().to_string()), "{text}");
    }

    #[test]
    fn a_binary_is_taken_by_path_and_labelled_by_its_file_name() {
        let spec = ControllerSpec::binary(Path::new("/nonexistent/rig"), Path::new("/bin/sh"))
            .expect("sh exists");
        assert_eq!(spec.label, "sh");
        assert!(spec.args.is_empty());
        let err = ControllerSpec::binary(Path::new("/x/rig"), Path::new("/no/such/rig-abs"))
            .expect_err("missing");
        assert!(err.to_string().contains("/no/such/rig-abs"), "{err}");
    }
}
