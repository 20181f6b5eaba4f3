//! The run's record in its own output directory, `OUT/run.lock`: written
//! (atomically) as the run starts, removed once its summary is written. A
//! record left behind with the logger's parts beside it is a dead run (its
//! supervisor was killed, or the machine lost power: the namespace lock in
//! /dev/shm is gone then, this file is not), and it holds what `rig
//! recover` needs to summarise the run: its input, its set and who ran it.

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use rig_config::Override;
use rig_node::process::{Clock, ProcessArgs};
use serde::{Deserialize, Serialize};

/// The record's file name in the run's directory.
pub const RUN_RECORD: &str = "run.lock";

/// The record's layout; a record of another is refused by name.
const FORMAT: u32 = 1;

/// What a run was started with, and by which supervisor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRecord {
    pub format: u32,
    /// Absolute paths: `rig recover` may run from another directory.
    pub scenario: PathBuf,
    pub config: PathBuf,
    /// `--set KEY=VALUE`, the session's then the run's.
    pub overrides: Vec<String>,
    /// `lockstep` or `realtime`.
    pub clock: String,
    pub processes: PathBuf,
    pub ipc_prefix: String,
    pub ipc_root: String,
    /// The controller the run started with (a swap between a session's runs
    /// may have chosen another than the scenario's).
    pub controller: String,
    pub allow_unstable: bool,
    /// Wall time of the run's start, RFC 3339.
    pub started: String,
    /// The supervisor: its pid, its start in clock ticks since boot
    /// (`/proc/PID/stat` field 22) and the boot it ran in, so that a pid
    /// reused by another process, or a reboot, is not taken for it.
    pub supervisor_pid: u32,
    pub supervisor_start_ticks: u64,
    pub boot_id: String,
}

/// A record that cannot be read or used: the file and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum RunRecordError {
    #[error("reading {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is no run record: {source}")]
    Parse {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{path}: field `{field}`: {message}")]
    Field {
        path: PathBuf,
        field: &'static str,
        message: String,
    },
}

/// A run directory that must not be written over: a dead run's parts not
/// yet recovered, or a run still going (bad input, exit 2).
#[derive(Debug, thiserror::Error)]
pub enum Unrecovered {
    #[error(
        "{dir} holds a dead run's recording ({parts} part(s) and {record}, from a supervisor that \
         was killed or a machine that lost power): run `rig recover {dir}` first, or choose \
         another --out"
    )]
    Dead {
        dir: PathBuf,
        record: PathBuf,
        parts: usize,
    },
    #[error("{dir} is the directory of a run still going (supervisor pid {pid}, {record})")]
    Running {
        dir: PathBuf,
        record: PathBuf,
        pid: u32,
    },
    #[error(
        "{dir} holds {parts} recording part(s) of an earlier run that were kept unmerged (no \
         room to merge them, or a merge cut short): a new run would write over them; move them \
         away, or choose another --out"
    )]
    Kept { dir: PathBuf, parts: usize },
    #[error("{0}")]
    BadRecord(RunRecordError),
}

impl RunRecord {
    /// The record of a run of `process` started now by this process.
    pub fn of(
        process: &ProcessArgs,
        processes: &Path,
        controller: &str,
        allow_unstable: bool,
    ) -> std::io::Result<Self> {
        let pid = std::process::id();
        let absolute = |p: &Path| std::path::absolute(p);
        Ok(RunRecord {
            format: FORMAT,
            scenario: absolute(&process.scenario)?,
            config: absolute(&process.config)?,
            overrides: process
                .overrides
                .iter()
                .map(|o| o.raw().to_owned())
                .collect(),
            clock: process.clock.as_str().to_owned(),
            processes: absolute(processes)?,
            ipc_prefix: process.ipc_prefix.clone(),
            ipc_root: process.ipc_root.clone(),
            controller: controller.to_owned(),
            allow_unstable,
            started: humantime::format_rfc3339_millis(SystemTime::now()).to_string(),
            supervisor_pid: pid,
            supervisor_start_ticks: start_ticks(pid).unwrap_or(0),
            boot_id: boot_id().unwrap_or_default(),
        })
    }

    pub fn path_in(dir: &Path) -> PathBuf {
        dir.join(RUN_RECORD)
    }

    /// Written atomically into `dir`.
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        crate::atomic::write_atomically(&Self::path_in(dir), text.as_bytes())
    }

    /// The record in `dir`, if there is one.
    pub fn read(dir: &Path) -> Result<Option<Self>, RunRecordError> {
        let path = Self::path_in(dir);
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(RunRecordError::Read { path, source }),
        };
        Self::parse(&text, &path).map(Some)
    }

    fn parse(text: &str, path: &Path) -> Result<Self, RunRecordError> {
        let record: RunRecord =
            serde_json::from_str(text).map_err(|source| RunRecordError::Parse {
                path: path.to_owned(),
                source,
            })?;
        let field = |field, message: String| RunRecordError::Field {
            path: path.to_owned(),
            field,
            message,
        };
        if record.format != FORMAT {
            return Err(field(
                "format",
                format!(
                    "{} is not the format this rig reads ({FORMAT})",
                    record.format
                ),
            ));
        }
        record.clock().map_err(|m| field("clock", m))?;
        record
            .parsed_overrides()
            .map_err(|m| field("overrides", m))?;
        Ok(record)
    }

    pub fn clock(&self) -> Result<Clock, String> {
        match self.clock.as_str() {
            "lockstep" => Ok(Clock::Lockstep),
            "realtime" => Ok(Clock::Realtime),
            other => Err(format!("`{other}` is no clock (lockstep or realtime)")),
        }
    }

    fn parsed_overrides(&self) -> Result<Vec<Override>, String> {
        self.overrides
            .iter()
            .map(|raw| Override::parse(raw).map_err(|e| format!("{raw}: {e}")))
            .collect()
    }

    /// The run's process arguments, as it was started with them.
    pub fn process(&self) -> ProcessArgs {
        ProcessArgs {
            config: self.config.clone(),
            scenario: self.scenario.clone(),
            // Checked when read.
            overrides: self.parsed_overrides().unwrap_or_default(),
            clock: self.clock().unwrap_or(Clock::Lockstep),
            ipc_prefix: self.ipc_prefix.clone(),
            ipc_root: self.ipc_root.clone(),
            session_runs: None,
            realtime: Default::default(),
        }
    }

    /// Whether the supervisor that wrote the record still runs: the same
    /// boot, and its pid held by a process that started when it did.
    pub fn supervisor_alive(&self) -> bool {
        boot_id().is_some_and(|b| b == self.boot_id)
            && start_ticks(self.supervisor_pid) == Some(self.supervisor_start_ticks)
    }

    /// Removed once the run's summary is written: the run is no longer dead
    /// if its supervisor dies now.
    pub fn remove(dir: &Path) {
        let path = Self::path_in(dir);
        match std::fs::remove_file(&path) {
            Ok(()) => {
                if let Err(e) = crate::atomic::sync_dir_of(&path) {
                    tracing::warn!(path = %path.display(), error = %e, "run record removed, not synced");
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => tracing::warn!(path = %path.display(), error = %e, "run record not removed"),
        }
    }
}

/// Refuses to start a run into `dir` that holds a dead run's parts, or a
/// run still going. A record without parts (the run died before its logger
/// wrote) holds nothing to lose.
pub fn refuse_unrecovered(dir: &Path) -> Result<(), Unrecovered> {
    let record_path = RunRecord::path_in(dir);
    let parts = rig_recording::find_parts(dir).map_or(0, |p| p.len());
    let record = match RunRecord::read(dir) {
        Ok(Some(record)) => record,
        // A finished run's parts: never written over.
        Ok(None) if parts > 0 => {
            return Err(Unrecovered::Kept {
                dir: dir.to_owned(),
                parts,
            });
        }
        Ok(None) => return Ok(()),
        Err(e) if parts > 0 => return Err(Unrecovered::BadRecord(e)),
        Err(_) => return Ok(()),
    };
    if record.supervisor_alive() {
        return Err(Unrecovered::Running {
            dir: dir.to_owned(),
            record: record_path,
            pid: record.supervisor_pid,
        });
    }
    if parts > 0 {
        return Err(Unrecovered::Dead {
            dir: dir.to_owned(),
            record: record_path,
            parts,
        });
    }
    Ok(())
}

/// A process's start, clock ticks since boot: `/proc/PID/stat` field 22,
/// counted after the command name (which may hold spaces and parentheses).
fn start_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after_name = &stat[stat.rfind(')')? + 1..];
    // Fields 3.. follow the name; field 22 is the 20th of them.
    after_name.split_whitespace().nth(19)?.parse().ok()
}

fn boot_id() -> Option<String> {
    std::fs::read_to_string("/proc/sys/kernel/random/boot_id")
        .ok()
        .map(|s| s.trim().to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> RunRecord {
        let process = ProcessArgs {
            config: "config/rig.toml".into(),
            scenario: "config/scenarios/abs-stop.toml".into(),
            overrides: vec![Override::parse("drive.kpv=1.2e6").expect("override")],
            clock: Clock::Realtime,
            ipc_prefix: "rigstack_".into(),
            ipc_root: "/tmp/rigstack/".into(),
            session_runs: None,
            realtime: Default::default(),
        };
        RunRecord::of(
            &process,
            Path::new("config/sets/offline.toml"),
            "abs",
            false,
        )
        .expect("record")
    }

    #[test]
    fn a_run_record_reads_back_as_written_with_its_process_arguments() {
        let dir = tempfile::tempdir().expect("tempdir");
        let written = record();
        written.write(dir.path()).expect("write");
        let read = RunRecord::read(dir.path()).expect("read").expect("there");
        assert_eq!(read, written);
        let process = read.process();
        assert_eq!(process.clock, Clock::Realtime);
        assert!(process.scenario.is_absolute());
        assert_eq!(process.overrides[0].raw(), "drive.kpv=1.2e6");
        assert!(
            RunRecord::read(tempfile::tempdir().expect("t").path())
                .expect("no record")
                .is_none()
        );
    }

    #[test]
    fn a_bad_run_record_is_refused_naming_its_file_and_field() {
        let path = Path::new("/runs/a/run.lock");
        let mut value = serde_json::to_value(record()).expect("json");
        value["clock"] = "sundial".into();
        let error = RunRecord::parse(&value.to_string(), path).expect_err("bad clock");
        assert_eq!(
            error.to_string(),
            "/runs/a/run.lock: field `clock`: `sundial` is no clock (lockstep or realtime)"
        );
        let mut value = serde_json::to_value(record()).expect("json");
        value["overrides"] = serde_json::json!(["no-equals-sign"]);
        let error = RunRecord::parse(&value.to_string(), path).expect_err("bad override");
        assert!(
            error
                .to_string()
                .starts_with("/runs/a/run.lock: field `overrides`: no-equals-sign"),
            "{error}"
        );
        let mut value = serde_json::to_value(record()).expect("json");
        value
            .as_object_mut()
            .expect("object")
            .remove("supervisor_pid");
        let error = RunRecord::parse(&value.to_string(), path).expect_err("missing pid");
        let text = error.to_string();
        assert!(
            text.starts_with("/runs/a/run.lock is no run record")
                && text.contains("`supervisor_pid`"),
            "{text}"
        );
        let error = RunRecord::parse("{\"format\": 1, ", path).expect_err("torn");
        assert!(
            error
                .to_string()
                .starts_with("/runs/a/run.lock is no run record")
        );
    }

    #[test]
    fn this_process_is_alive_by_its_record_and_another_start_time_is_not() {
        let mut record = record();
        assert!(record.supervisor_alive(), "this very process");
        record.supervisor_start_ticks += 1;
        assert!(
            !record.supervisor_alive(),
            "a reused pid is another process"
        );
        let mut rebooted = self::tests::record();
        rebooted.boot_id = "another-boot".into();
        assert!(!rebooted.supervisor_alive(), "a reboot ended every process");
    }

    #[test]
    fn a_dead_runs_parts_refuse_the_next_run_and_a_record_without_parts_does_not() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut dead = record();
        dead.supervisor_start_ticks += 1;
        dead.write(dir.path()).expect("write");
        refuse_unrecovered(dir.path()).expect("no parts: nothing to lose");
        std::fs::write(dir.path().join("recording.part00.mcap"), b"torn").expect("part");
        let error = refuse_unrecovered(dir.path()).expect_err("parts");
        assert!(matches!(error, Unrecovered::Dead { parts: 1, .. }));
        assert!(error.to_string().contains("rig recover"), "{error}");
        record().write(dir.path()).expect("alive");
        assert!(matches!(
            refuse_unrecovered(dir.path()),
            Err(Unrecovered::Running { .. })
        ));
    }

    #[test]
    fn parts_a_finished_run_kept_unmerged_refuse_the_next_run_rather_than_be_written_over() {
        let dir = tempfile::tempdir().expect("tempdir");
        refuse_unrecovered(dir.path()).expect("an empty directory");
        std::fs::write(dir.path().join("recording.part00.mcap"), b"kept").expect("part");
        std::fs::write(dir.path().join("recording.part01.mcap"), b"kept").expect("part");
        let error = refuse_unrecovered(dir.path()).expect_err("kept parts");
        assert!(
            matches!(error, Unrecovered::Kept { parts: 2, .. }),
            "{error}"
        );
        assert!(error.to_string().contains("write over them"), "{error}");
    }
}
