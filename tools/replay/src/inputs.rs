//! The configuration and scenario a replay runs the controller with: those
//! the recording carries (their text, which the logger embeds in the run's
//! metadata record, written out for the controller), else the files its
//! metadata names, unless the command line gives others; and the recorded
//! `--set` overrides, then the command line's.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rig_config::scenario::Scenario;
use rig_config::{ConfigSource, Override, RigConfig};
use rig_recording::RUN_METADATA;
use serde::Serialize;

use crate::ReplayError;

/// The run metadata keys of the files' text (`services/logger`).
pub const SCENARIO_TEXT_KEY: &str = "scenario_toml";
pub const CONFIG_TEXT_KEY: &str = "config_toml";

/// The files and overrides the controller gets, validated.
#[derive(Debug, Clone)]
pub struct Inputs {
    pub config_path: PathBuf,
    pub scenario_path: PathBuf,
    /// The recorded `--set` overrides in their order, then the command
    /// line's.
    pub overrides: Vec<Override>,
    pub config: RigConfig,
    pub scenario: Scenario,
    pub origin: InputsOrigin,
}

/// Where each input came from, for the report.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct InputsOrigin {
    pub config: String,
    pub scenario: String,
    pub overrides: Vec<String>,
    /// The recorded run's clock (`lockstep`, `realtime`), if recorded.
    pub recorded_clock: Option<String>,
}

/// What the command line says about the inputs.
#[derive(Debug, Clone, Default)]
pub struct InputFlags {
    pub config: Option<PathBuf>,
    pub scenario: Option<PathBuf>,
    pub overrides: Vec<Override>,
}

/// Resolves and validates the inputs; writes the recorded texts used into
/// `inputs_dir`.
pub fn resolve(
    metadata: &BTreeMap<String, BTreeMap<String, String>>,
    flags: &InputFlags,
    inputs_dir: &Path,
) -> Result<Inputs, ReplayError> {
    let run = metadata.get(RUN_METADATA);
    let (scenario_path, scenario_origin) = pick(
        "scenario",
        SCENARIO_TEXT_KEY,
        flags.scenario.as_deref(),
        run,
        inputs_dir,
    )?;
    let (config_path, config_origin) = pick(
        "config",
        CONFIG_TEXT_KEY,
        flags.config.as_deref(),
        run,
        inputs_dir,
    )?;
    let mut overrides = recorded_overrides(run)?;
    overrides.extend(flags.overrides.iter().cloned());
    let scenario = Scenario::load(&scenario_path).map_err(|e| ReplayError::Input {
        what: format!("scenario ({scenario_origin})"),
        detail: rig_node::process::error_chain(&e),
    })?;
    let source = ConfigSource::read(&config_path).map_err(|e| ReplayError::Input {
        what: format!("config ({config_origin})"),
        detail: rig_node::process::error_chain(&e),
    })?;
    let config = scenario
        .rig_config(&source, &overrides)
        .map_err(|e| ReplayError::Input {
            what: format!("config ({config_origin}) with the scenario's and the --set overrides"),
            detail: e.to_string(),
        })?;
    Ok(Inputs {
        origin: InputsOrigin {
            config: config_origin,
            scenario: scenario_origin,
            overrides: overrides.iter().map(|o| o.raw().to_owned()).collect(),
            recorded_clock: run.and_then(|m| m.get("clock")).cloned(),
        },
        config_path,
        scenario_path,
        overrides,
        config,
        scenario,
    })
}

/// One input file: the flag's, else the recorded text (written to
/// `inputs_dir/<what>.toml`), else the recorded path; with where it came
/// from.
fn pick(
    what: &str,
    text_key: &str,
    flag: Option<&Path>,
    run: Option<&BTreeMap<String, String>>,
    inputs_dir: &Path,
) -> Result<(PathBuf, String), ReplayError> {
    if let Some(path) = flag {
        return Ok((path.to_owned(), format!("--{what} {}", path.display())));
    }
    let recorded_path = run.and_then(|m| m.get(what)).filter(|p| !p.is_empty());
    let from = recorded_path.map_or_else(String::new, |p| format!(" (recorded from {p})"));
    if let Some(text) = run.and_then(|m| m.get(text_key)).filter(|t| !t.is_empty()) {
        let path = inputs_dir.join(format!("{what}.toml"));
        std::fs::create_dir_all(inputs_dir)
            .and_then(|()| std::fs::write(&path, text))
            .map_err(|source| ReplayError::Output {
                path: path.clone(),
                source,
            })?;
        return Ok((path, format!("the recording's text{from}")));
    }
    match recorded_path {
        Some(p) if Path::new(p).is_file() => Ok((
            PathBuf::from(p),
            format!("the recorded path {p} (the recording has no text of it)"),
        )),
        _ => Err(ReplayError::NoInput {
            what: what.to_owned(),
            detail: match (run, recorded_path) {
                (None, _) => format!("the recording has no {RUN_METADATA} metadata record"),
                (Some(_), None) => {
                    format!("its {RUN_METADATA} record has neither `{text_key}` nor `{what}`")
                }
                (Some(_), Some(p)) => format!(
                    "its {RUN_METADATA} record has no `{text_key}`, and the recorded path {p} \
                     is no file here"
                ),
            },
        }),
    }
}

/// The recorded `set.N` overrides, in N's order.
fn recorded_overrides(
    run: Option<&BTreeMap<String, String>>,
) -> Result<Vec<Override>, ReplayError> {
    let Some(run) = run else {
        return Ok(Vec::new());
    };
    let mut numbered: Vec<(u64, &str, &String)> = run
        .iter()
        .filter_map(|(key, value)| {
            let n = key.strip_prefix("set.")?.parse().ok()?;
            Some((n, key.as_str(), value))
        })
        .collect();
    numbered.sort_by_key(|(n, _, _)| *n);
    numbered
        .into_iter()
        .map(|(_, key, value)| {
            Override::parse(value)
                .map(|o| o.from_source("the recording's --set"))
                .map_err(|e| ReplayError::Input {
                    what: format!("`{key}` of the recording's {RUN_METADATA} record"),
                    detail: e.to_string(),
                })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn workspace_file(path: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .join(path)
    }

    fn read(path: &str) -> String {
        std::fs::read_to_string(workspace_file(path)).expect("workspace file")
    }

    fn run_record(entries: &[(&str, String)]) -> BTreeMap<String, BTreeMap<String, String>> {
        let run = entries
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect();
        BTreeMap::from([(RUN_METADATA.to_owned(), run)])
    }

    #[test]
    fn the_recorded_texts_are_written_out_and_the_recorded_overrides_replayed_in_order() {
        let dir = tempfile::tempdir().expect("tempdir");
        let metadata = run_record(&[
            ("config", "gone/rig.toml".to_owned()),
            ("scenario", "gone/abs-stop.toml".to_owned()),
            (CONFIG_TEXT_KEY, read("config/rig.toml")),
            (SCENARIO_TEXT_KEY, read("config/scenarios/abs-stop.toml")),
            ("clock", "lockstep".to_owned()),
            // set.10 after set.2: numbers, not strings, order them.
            ("set.10", "abs.slip_regulator.target_slip=0.12".to_owned()),
            ("set.2", "abs.slip_regulator.target_slip=0.08".to_owned()),
        ]);
        let flags = InputFlags {
            overrides: vec![Override::parse("abs.slip_regulator.kp_bar=500").expect("override")],
            ..InputFlags::default()
        };
        let inputs = resolve(&metadata, &flags, dir.path()).expect("inputs");
        assert_eq!(inputs.scenario.name, "abs-stop");
        assert_eq!(inputs.config.abs.slip_regulator.target_slip, 0.12);
        assert_eq!(inputs.config.abs.slip_regulator.kp_bar, 500.0);
        assert_eq!(
            inputs.origin.overrides,
            [
                "abs.slip_regulator.target_slip=0.08",
                "abs.slip_regulator.target_slip=0.12",
                "abs.slip_regulator.kp_bar=500"
            ]
        );
        assert_eq!(inputs.config_path, dir.path().join("config.toml"));
        assert_eq!(
            std::fs::read_to_string(&inputs.scenario_path).expect("written"),
            read("config/scenarios/abs-stop.toml")
        );
        assert_eq!(
            inputs.origin.scenario,
            "the recording's text (recorded from gone/abs-stop.toml)"
        );
        assert_eq!(inputs.origin.recorded_clock.as_deref(), Some("lockstep"));
    }

    #[test]
    fn without_the_text_the_recorded_path_is_used_and_a_flag_overrides_both() {
        let dir = tempfile::tempdir().expect("tempdir");
        let scenario = workspace_file("config/scenarios/abs-wet.toml");
        let config = workspace_file("config/rig.toml");
        let metadata = run_record(&[
            ("config", config.display().to_string()),
            ("scenario", "nowhere/abs-stop.toml".to_owned()),
            (SCENARIO_TEXT_KEY, String::new()),
        ]);
        let err = resolve(&metadata, &InputFlags::default(), dir.path()).expect_err("no scenario");
        let text = err.to_string();
        assert!(text.contains("nowhere/abs-stop.toml"), "{text}");
        assert!(text.contains("--scenario"), "{text}");
        let flags = InputFlags {
            scenario: Some(scenario.clone()),
            ..InputFlags::default()
        };
        let inputs = resolve(&metadata, &flags, dir.path()).expect("inputs");
        assert_eq!(inputs.scenario.name, "abs-wet");
        assert_eq!(inputs.config_path, config);
        assert!(
            inputs.origin.config.starts_with("the recorded path"),
            "{}",
            inputs.origin.config
        );
    }

    #[test]
    fn a_bad_recorded_override_is_named_by_its_key() {
        let dir = tempfile::tempdir().expect("tempdir");
        let metadata = run_record(&[
            (CONFIG_TEXT_KEY, read("config/rig.toml")),
            (SCENARIO_TEXT_KEY, read("config/scenarios/abs-stop.toml")),
            ("set.0", "no-equals-sign".to_owned()),
        ]);
        let err = resolve(&metadata, &InputFlags::default(), dir.path()).expect_err("bad set");
        assert!(err.to_string().contains("`set.0`"), "{err}");
    }
}
