//! A session's runs (`--session-runs DIR`): the persistent processes (tick
//! owner, emulator, watchdog) stay up across runs and load each run's spec,
//! `DIR/run-<N>.toml`, when the supervisor sends `PREPARE(N)`. The protocol:
//! the book's `docs/src/architecture.md`, "Sessions".
//!
//! ```toml
//! scenario = "/abs/path/to/scenario.toml"   # the run's scenario
//! set = ["emulation.load_transfer=true"]     # after the process's own --set
//! ```

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rig_config::scenario::{Scenario, ScenarioError};
use rig_config::{ConfigSource, Override, RigConfig};

/// One run of a session, as the supervisor writes it and every persistent
/// process reads it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    /// The run's scenario file.
    pub scenario: PathBuf,
    /// The run's `--set KEY=VALUE`s, applied after the process's own.
    #[serde(default)]
    pub set: Vec<String>,
}

impl RunSpec {
    /// Where run `run`'s spec lives in the session's directory `dir`.
    pub fn path(dir: &Path, run: u16) -> PathBuf {
        dir.join(format!("run-{run}.toml"))
    }

    /// Reads a spec file; an unreadable or malformed one is an error naming
    /// the file.
    pub fn read(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.to_owned(),
            source,
        })?;
        toml::from_str(&text).map_err(|e| ScenarioError::Invalid {
            path: path.to_owned(),
            message: format!("run spec: {e}"),
        })
    }

    /// Writes the spec as run `run`'s in `dir` (the supervisor's side) and
    /// returns the file's path.
    pub fn write(&self, dir: &Path, run: u16) -> std::io::Result<PathBuf> {
        let path = Self::path(dir, run);
        let text = toml::to_string(self).map_err(std::io::Error::other)?;
        std::fs::write(&path, text)?;
        Ok(path)
    }

    /// The run's scenario and the validated configuration it runs with:
    /// `config_file` with `base` (the process's own `--set`) and then the
    /// run's `set` applied. `spec_path` names the spec in the errors of its
    /// own keys; the scenario's and the configuration's errors name theirs,
    /// as [`ProcessArgs::load`](crate::process::ProcessArgs::load) does.
    pub fn load(
        &self,
        spec_path: &Path,
        config_file: &Path,
        base: &[Override],
    ) -> Result<(RigConfig, Scenario), ScenarioError> {
        let mut overrides = base.to_vec();
        for raw in &self.set {
            let o = Override::parse(raw).map_err(|e| ScenarioError::Invalid {
                path: spec_path.to_owned(),
                message: format!("set: {e}"),
            })?;
            overrides.push(o);
        }
        let scenario = Scenario::load(&self.scenario)?;
        let source = ConfigSource::read(config_file)?;
        let config = scenario.rig_config(&source, &overrides)?;
        Ok((config, scenario))
    }
}

/// PREPARE(`run`) in a persistent process, given what loading the run's
/// spec gave: what it prepared (none if the spec did not load, logged
/// naming the file) and the state its beats say from now on, READY or
/// FAILED.
pub fn prepared<T>(run: u16, loaded: Result<T, ScenarioError>) -> (Option<T>, u8) {
    match loaded {
        Ok(run_input) => {
            tracing::info!(run, "session run prepared");
            (Some(run_input), rig_msgs::process_state::READY)
        }
        Err(e) => {
            tracing::error!(run, "session run refused: {e}");
            (None, rig_msgs::process_state::FAILED)
        }
    }
}

/// How often a process that waits beats, wall time: the one liveness beat
/// period. Before a run (READY), between a session's runs (IDLE, or READY /
/// FAILED after a PREPARE), and a lockstep tick owner waiting for the set
/// or held for a swap; well inside every hang limit (250 ms realtime).
pub const IDLE_BEAT_PERIOD: Duration = Duration::from_millis(10);

/// Rate-limits beats to one per [`IDLE_BEAT_PERIOD`].
#[derive(Debug, Default, Clone, Copy)]
pub struct BeatTimer {
    last: Option<Instant>,
}

impl BeatTimer {
    /// Whether a beat is due now (and if so, counts it as sent).
    pub fn due(&mut self) -> bool {
        let now = Instant::now();
        let due = self
            .last
            .is_none_or(|t| now.saturating_duration_since(t) >= IDLE_BEAT_PERIOD);
        if due {
            self.last = Some(now);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn root() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
    }

    #[test]
    fn a_run_spec_loads_its_scenario_with_the_process_and_run_overrides_in_order() {
        let dir = tempfile::tempdir().expect("tempdir");
        let spec = RunSpec {
            scenario: root().join("config/scenarios/abs-stop.toml"),
            set: vec!["emulation.load_transfer=true".to_owned()],
        };
        let path = spec.write(dir.path(), 3).expect("written");
        assert_eq!(path, dir.path().join("run-3.toml"));
        let read = RunSpec::read(&path).expect("read back");
        assert_eq!(read, spec);
        let base = [Override::parse("emulation.load_transfer=false").expect("override")];
        let (config, scenario) = read
            .load(&path, &root().join("config/rig.toml"), &base)
            .expect("loads");
        assert!(config.emulation.load_transfer, "the run's --set comes last");
        assert_eq!(
            scenario.initial_speed_m_per_s(),
            Scenario::load(&spec.scenario)
                .expect("scenario")
                .initial_speed_m_per_s()
        );
    }

    #[test]
    fn a_missing_or_malformed_run_spec_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let missing = RunSpec::path(dir.path(), 7);
        let e = RunSpec::read(&missing).expect_err("missing");
        assert!(matches!(e, ScenarioError::Read { .. }), "{e}");
        assert!(e.to_string().contains("run-7.toml"), "{e}");

        let bad = dir.path().join("run-8.toml");
        std::fs::write(&bad, "scenario = 5\n").expect("write");
        let e = RunSpec::read(&bad).expect_err("malformed");
        assert!(e.to_string().contains("run-8.toml"), "{e}");

        std::fs::write(&bad, "scenario = \"x.toml\"\nextra = 1\n").expect("write");
        let e = RunSpec::read(&bad).expect_err("unknown key");
        assert!(e.to_string().contains("extra"), "{e}");
    }

    #[test]
    fn a_run_specs_bad_override_or_scenario_is_an_error_naming_where_it_came_from() {
        let dir = tempfile::tempdir().expect("tempdir");
        let config = root().join("config/rig.toml");
        let spec = RunSpec {
            scenario: root().join("config/scenarios/abs-stop.toml"),
            set: vec!["no-equals-sign".to_owned()],
        };
        let path = spec.write(dir.path(), 1).expect("written");
        let e = spec.load(&path, &config, &[]).expect_err("bad set");
        assert!(e.to_string().contains("run-1.toml"), "{e}");
        assert!(e.to_string().contains("no-equals-sign"), "{e}");

        let spec = RunSpec {
            scenario: dir.path().join("nowhere.toml"),
            set: Vec::new(),
        };
        let e = spec.load(&path, &config, &[]).expect_err("no scenario");
        assert!(e.to_string().contains("nowhere.toml"), "{e}");

        let spec = RunSpec {
            scenario: root().join("config/scenarios/abs-stop.toml"),
            set: vec!["drive.kpv=-1".to_owned()],
        };
        let e = spec.load(&path, &config, &[]).expect_err("invalid value");
        assert!(e.to_string().contains("drive.kpv"), "{e}");
    }
}
