//! A session's runs (`--session-runs DIR`): the persistent processes (tick
//! owner, emulator, watchdog) stay up across runs and load each run's spec,
//! `DIR/run-<N>.toml`, when the supervisor sends `PREPARE(N)`. The protocol:
//! the book's `docs/src/architecture.md`, "Sessions".
//!
//! ```toml
//! scenario = "/abs/path/to/scenario.toml"   # the run's scenario
//! set = ["emulation.load_transfer=true"]     # after the process's own --set
//! corner = "reset"                           # or "carried", the default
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
    /// The corner the run starts from.
    #[serde(default)]
    pub corner: Corner,
}

/// The state a session's run starts the corner from (`corner` in its spec).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Corner {
    /// As the run before left it: on the rig the corner is physical, and a
    /// session's runs follow each other on it.
    #[default]
    Carried,
    /// The scenario's initial state, as a fresh process set starts it, so
    /// that the run equals a separate `rig test` bit for bit (lockstep). A
    /// simulated plant only: a tick owner on hardware refuses it at PREPARE.
    Reset,
}

impl Corner {
    /// As the spec file spells it.
    pub fn as_str(self) -> &'static str {
        match self {
            Corner::Carried => "carried",
            Corner::Reset => "reset",
        }
    }
}

/// A session's run as a persistent process prepares it from its spec.
#[derive(Debug, Clone)]
pub struct RunInput {
    pub config: RigConfig,
    pub scenario: Scenario,
    pub corner: Corner,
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

    /// The run's scenario, the validated configuration it runs with
    /// (`config_file` with `base`, the process's own `--set`, and then the
    /// run's `set` applied) and its corner. `spec_path` names the spec in
    /// the errors of its own keys; the scenario's and the configuration's
    /// errors name theirs, as
    /// [`ProcessArgs::load`](crate::process::ProcessArgs::load) does.
    pub fn load(
        &self,
        spec_path: &Path,
        config_file: &Path,
        base: &[Override],
    ) -> Result<RunInput, ScenarioError> {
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
        Ok(RunInput {
            config,
            scenario,
            corner: self.corner,
        })
    }
}

/// The refusal of a reset run by a tick owner whose corner is physical
/// (`owner`: its binary), naming the spec file and the key.
pub fn corner_reset_refused(spec_path: &Path, owner: &str) -> ScenarioError {
    ScenarioError::Invalid {
        path: spec_path.to_owned(),
        message: format!(
            "corner = \"reset\": {owner} drives a physical corner, which it cannot put back \
             to the scenario's initial state (only the simulated plant, rig-plant, can); \
             run it with corner = \"carried\" (the default)"
        ),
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
            corner: Corner::Reset,
        };
        let path = spec.write(dir.path(), 3).expect("written");
        assert_eq!(path, dir.path().join("run-3.toml"));
        let read = RunSpec::read(&path).expect("read back");
        assert_eq!(read, spec);
        let base = [Override::parse("emulation.load_transfer=false").expect("override")];
        let RunInput {
            config,
            scenario,
            corner,
        } = read
            .load(&path, &root().join("config/rig.toml"), &base)
            .expect("loads");
        assert!(config.emulation.load_transfer, "the run's --set comes last");
        assert_eq!(corner, Corner::Reset);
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
            corner: Corner::Carried,
        };
        let path = spec.write(dir.path(), 1).expect("written");
        let e = spec.load(&path, &config, &[]).expect_err("bad set");
        assert!(e.to_string().contains("run-1.toml"), "{e}");
        assert!(e.to_string().contains("no-equals-sign"), "{e}");

        let spec = RunSpec {
            scenario: dir.path().join("nowhere.toml"),
            set: Vec::new(),
            corner: Corner::Carried,
        };
        let e = spec.load(&path, &config, &[]).expect_err("no scenario");
        assert!(e.to_string().contains("nowhere.toml"), "{e}");

        let spec = RunSpec {
            scenario: root().join("config/scenarios/abs-stop.toml"),
            set: vec!["drive.kpv=-1".to_owned()],
            corner: Corner::Carried,
        };
        let e = spec.load(&path, &config, &[]).expect_err("invalid value");
        assert!(e.to_string().contains("drive.kpv"), "{e}");
    }

    #[test]
    fn a_run_spec_without_a_corner_carries_it_and_an_unknown_corner_is_an_error_naming_the_key() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("run-2.toml");
        std::fs::write(&path, "scenario = \"x.toml\"\n").expect("write");
        let spec = RunSpec::read(&path).expect("no corner given");
        assert_eq!(spec.corner, Corner::Carried, "today's behaviour");

        std::fs::write(&path, "scenario = \"x.toml\"\ncorner = \"reset\"\n").expect("write");
        assert_eq!(RunSpec::read(&path).expect("reset").corner, Corner::Reset);

        std::fs::write(&path, "scenario = \"x.toml\"\ncorner = \"fresh\"\n").expect("write");
        let e = RunSpec::read(&path).expect_err("unknown corner");
        let text = e.to_string();
        assert!(
            text.contains("run-2.toml") && text.contains("corner"),
            "{text}"
        );
        assert!(text.contains("reset") && text.contains("carried"), "{text}");
    }

    #[test]
    fn a_refused_reset_names_the_spec_file_the_key_and_what_to_do() {
        let text = corner_reset_refused(Path::new("/s/specs/run-4.toml"), "rig-io").to_string();
        assert!(text.contains("/s/specs/run-4.toml"), "{text}");
        assert!(text.contains("corner = \"reset\""), "{text}");
        assert!(text.contains("rig-io"), "{text}");
        assert!(text.contains("corner = \"carried\""), "{text}");
    }
}
