//! The campaign file and the plan made of it: every combination of the
//! axes' values, each written out as a scenario file of its own, so that a
//! run is `rig test DIR/runs/<id>/scenario.toml` and can be repeated alone.
//!
//! The campaign file (see config/campaigns/abs-regression.toml):
//!
//! ```toml
//! name = "abs-regression"
//! scenarios = ["../scenarios/abs-stop.toml"]   # relative to this file
//! [set]                                         # applied to every run
//! max_duration_s = 20.0
//! [[axis]]
//! key = "surface"
//! values = ["dry", { label = "dry-to-wet", surface = "dry",
//!                    surface_change = [{ at_s = 1.0, surface = "wet" }] }]
//! [[axis]]
//! key = "emulation.load_transfer"
//! values = [false, true]
//! [criteria]
//! no_lock_above_cutoff = true
//! ```
//!
//! A key is a scenario key (`surface`, `initial_speed_kmh`, `controller`,
//! `max_duration_s`, `hold_after_trip_s`, `surface_change`, `brake.*`,
//! `start.*`) or else a rig
//! configuration key, which goes into the scenario's `[rig]` table. A plain
//! `surface` value is one surface for the whole stop: it drops the base
//! scenario's surface changes. A value that is a table sets several keys at
//! once under its `label`.

use rig_node::process::error_chain;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rig_config::scenario::Scenario;
use rig_config::{ConfigSource, Override};
use serde::{Deserialize, Serialize};

use crate::results::{AxisInfo, CampaignInfo, Criteria, Runner};

/// The plan's file in a campaign directory.
pub const PLAN_FILE: &str = "plan.json";
/// Where the runs' directories are, in a campaign directory.
pub const RUNS_DIR: &str = "runs";

#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("cannot read {path}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {path}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("invalid campaign {path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("campaign {path}: run {id}: {message}")]
    Run {
        path: PathBuf,
        id: String,
        message: String,
    },
    #[error("{path} is no campaign plan: {message}")]
    BadPlan { path: PathBuf, message: String },
}

/// The campaign file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CampaignFile {
    name: String,
    #[serde(default)]
    description: String,
    scenarios: Vec<PathBuf>,
    /// The rig configuration, relative to this file.
    config: Option<PathBuf>,
    /// The process set, relative to this file.
    processes: Option<PathBuf>,
    runner: Option<Runner>,
    /// Keys set in every run.
    #[serde(default)]
    set: toml::Table,
    #[serde(default, rename = "axis")]
    axes: Vec<AxisSpec>,
    #[serde(default)]
    criteria: Criteria,
    #[serde(default)]
    baseline: BaselineSpec,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AxisSpec {
    key: String,
    values: Vec<toml::Value>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BaselineSpec {
    #[serde(default = "default_tolerance_pct")]
    tolerance_pct: f64,
}

impl Default for BaselineSpec {
    fn default() -> Self {
        BaselineSpec {
            tolerance_pct: default_tolerance_pct(),
        }
    }
}

fn default_tolerance_pct() -> f64 {
    2.0
}

/// What the command line adds to a campaign file.
#[derive(Debug, Clone, Default)]
pub struct PlanOptions {
    /// Overrides the file's `runner` (default: the set).
    pub runner: Option<Runner>,
    /// Overrides the file's `config` (default config/rig.toml).
    pub config: Option<PathBuf>,
    /// Overrides the file's `processes` (default config/sets/offline.toml).
    pub processes: Option<PathBuf>,
    /// `--set KEY=VALUE` for every run, after the campaign's own.
    pub overrides: Vec<Override>,
}

/// `plan.json`: what `rig campaign run` needs, with absolute paths so that
/// a shard may run from any directory (of a machine that shares them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub campaign: CampaignInfo,
    pub config: PathBuf,
    pub processes: PathBuf,
    /// The command line's `--set`s, as given.
    pub overrides: Vec<String>,
    pub runs: Vec<PlannedRun>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedRun {
    pub index: usize,
    pub id: String,
    pub scenario: String,
    pub params: BTreeMap<String, String>,
    pub controller: String,
    pub surface: String,
    pub initial_speed_kmh: f64,
    pub load_transfer: bool,
}

impl PlannedRun {
    /// Its directory, relative to the campaign directory.
    pub fn dir(&self) -> String {
        format!("{RUNS_DIR}/{}", self.id)
    }
}

/// One value of an axis: its label and the keys it sets.
#[derive(Debug, Clone)]
struct AxisValue {
    label: String,
    keys: Vec<(String, toml::Value)>,
}

/// Reads `campaign`, expands its matrix, checks every run's scenario and
/// configuration, and writes `dir/plan.json`, a copy of the file and each
/// run's `scenario.toml`. A run's earlier `result.json` is removed (the
/// campaign wrote it); nothing else in `dir` is touched.
pub fn plan(campaign: &Path, options: &PlanOptions, dir: &Path) -> Result<Plan, PlanError> {
    let text = std::fs::read_to_string(campaign).map_err(|source| PlanError::Read {
        path: campaign.to_path_buf(),
        source,
    })?;
    let invalid = |message: String| PlanError::Invalid {
        path: campaign.to_path_buf(),
        message,
    };
    let file: CampaignFile = toml::from_str(&text).map_err(|e| invalid(e.to_string()))?;
    check_criteria(&file.criteria).map_err(invalid)?;
    if file.scenarios.is_empty() {
        return Err(invalid("`scenarios` is empty: name at least one".into()));
    }
    if !file.baseline.tolerance_pct.is_finite() || file.baseline.tolerance_pct < 0.0 {
        return Err(invalid(format!(
            "`baseline.tolerance_pct` = {} must be a finite number >= 0",
            file.baseline.tolerance_pct
        )));
    }
    let base_dir = campaign.parent().unwrap_or(Path::new("."));
    let beside = |p: &Path| base_dir.join(p);
    let config = options
        .config
        .clone()
        .or(file.config.as_deref().map(beside))
        .unwrap_or_else(|| PathBuf::from("config/rig.toml"));
    let processes = options
        .processes
        .clone()
        .or(file.processes.as_deref().map(beside))
        .unwrap_or_else(|| PathBuf::from("config/sets/offline.toml"));
    let config = absolute(&config).map_err(|e| invalid(format!("`config`: {e}")))?;
    let processes = absolute(&processes).map_err(|e| invalid(format!("`processes`: {e}")))?;
    let source = ConfigSource::read(&config).map_err(|e| invalid(error_chain(&e)))?;

    let mut axes = Vec::new();
    for axis in &file.axes {
        let values = axis_values(axis).map_err(&invalid)?;
        axes.push((axis.key.clone(), values));
    }
    let scenarios: Vec<(PathBuf, toml::Table)> = file
        .scenarios
        .iter()
        .map(|p| {
            let path = beside(p);
            let text = std::fs::read_to_string(&path).map_err(|source| PlanError::Read {
                path: path.clone(),
                source,
            })?;
            let table: toml::Table = toml::from_str(&text).map_err(|e| PlanError::Invalid {
                path: path.clone(),
                message: e.to_string(),
            })?;
            Ok((path, table))
        })
        .collect::<Result<_, PlanError>>()?;

    let combinations = combinations(&axes);
    let total = scenarios.len() * combinations.len();
    let width = total.saturating_sub(1).to_string().len().max(3);
    let runs_dir = dir.join(RUNS_DIR);
    let mut runs = Vec::with_capacity(total);
    for (scenario_path, base) in &scenarios {
        for combination in &combinations {
            let index = runs.len();
            let mut table = base.clone();
            for (key, value) in &file.set {
                set_key(&mut table, key, value.clone());
            }
            let mut params = BTreeMap::new();
            let mut labels = Vec::new();
            for ((key, _), value) in axes.iter().zip(combination) {
                for (k, v) in &value.keys {
                    set_key(&mut table, k, v.clone());
                }
                params.insert(key.clone(), value.label.clone());
                labels.push(id_part(key, &value.label));
            }
            // The base scenario's text would describe another stop.
            table.insert(
                "description".into(),
                toml::Value::String(format!("campaign {}: {}", file.name, describe(&params))),
            );
            let name = table
                .get("name")
                .and_then(toml::Value::as_str)
                .unwrap_or("scenario")
                .to_owned();
            let id = sanitize(&format!("{index:0width$}-{name}-{}", labels.join("-")));
            let run_dir = runs_dir.join(&id);
            let run_error = |message: String| PlanError::Run {
                path: campaign.to_path_buf(),
                id: id.clone(),
                message,
            };
            let scenario_text = toml::to_string(&table).map_err(|e| run_error(e.to_string()))?;
            std::fs::create_dir_all(&run_dir).map_err(|source| PlanError::Write {
                path: run_dir.clone(),
                source,
            })?;
            let scenario_file = run_dir.join("scenario.toml");
            let header = format!(
                "# Run {id} of campaign {}: {} with {}\n",
                file.name,
                scenario_path.display(),
                describe(&params)
            );
            write(
                &scenario_file,
                &format!("{header}{}\n", scenario_text.trim_end()),
            )?;
            remove_stale_result(&run_dir)?;
            let scenario =
                Scenario::load(&scenario_file).map_err(|e| run_error(error_chain(&e)))?;
            let rig = scenario
                .rig_config(&source, &options.overrides)
                .map_err(|e| run_error(e.to_string()))?;
            let surface = match params.get("surface") {
                Some(label) => label.clone(),
                None => surface_label(&scenario),
            };
            runs.push(PlannedRun {
                index,
                id,
                scenario: name,
                params,
                controller: scenario.controller.as_str().to_owned(),
                surface,
                initial_speed_kmh: scenario.initial_speed_kmh,
                load_transfer: rig.emulation.load_transfer,
            });
        }
    }

    let plan = Plan {
        campaign: CampaignInfo {
            name: file.name.clone(),
            description: file.description.clone(),
            file: campaign.display().to_string(),
            file_text: text.clone(),
            git_revision: git_revision(base_dir),
            runner: options.runner.or(file.runner).unwrap_or(Runner::Set),
            axes: axes
                .iter()
                .map(|(key, values)| AxisInfo {
                    key: key.clone(),
                    labels: values.iter().map(|v| v.label.clone()).collect(),
                })
                .collect(),
            criteria: file.criteria.clone(),
            baseline_tolerance_pct: file.baseline.tolerance_pct,
        },
        config,
        processes,
        overrides: options
            .overrides
            .iter()
            .map(|o| o.raw().to_owned())
            .collect(),
        runs,
    };
    let json = serde_json::to_string_pretty(&plan).map_err(|e| PlanError::BadPlan {
        path: dir.join(PLAN_FILE),
        message: e.to_string(),
    })?;
    write(&dir.join(PLAN_FILE), &format!("{json}\n"))?;
    write(&dir.join("campaign.toml"), &text)?;
    Ok(plan)
}

/// Reads `dir/plan.json`.
pub fn read_plan(dir: &Path) -> Result<Plan, PlanError> {
    let path = dir.join(PLAN_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| PlanError::Read {
        path: path.clone(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| PlanError::BadPlan {
        path,
        message: e.to_string(),
    })
}

fn check_criteria(c: &Criteria) -> Result<(), String> {
    if let Some([low, high]) = c.slip_band
        && !(low.is_finite() && high.is_finite() && (0.0..=1.0).contains(&low) && low <= high)
    {
        return Err(format!(
            "`criteria.slip_band` = [{low}, {high}] must be two slips 0 <= low <= high <= 1"
        ));
    }
    if let Some(pct) = c.max_distance_pct_of_ideal
        && !(pct.is_finite() && pct >= 100.0)
    {
        return Err(format!(
            "`criteria.max_distance_pct_of_ideal` = {pct} must be a finite % >= 100 (no stop is shorter than the ideal)"
        ));
    }
    Ok(())
}

fn axis_values(axis: &AxisSpec) -> Result<Vec<AxisValue>, String> {
    if axis.values.is_empty() {
        return Err(format!("axis `{}` has no values", axis.key));
    }
    let mut values = Vec::new();
    for (i, value) in axis.values.iter().enumerate() {
        let value = match value {
            toml::Value::Table(table) => {
                let label = table
                    .get("label")
                    .and_then(toml::Value::as_str)
                    .ok_or_else(|| {
                        format!(
                            "axis `{}`, value {}: a table value needs a `label` string",
                            axis.key,
                            i + 1
                        )
                    })?
                    .to_owned();
                let keys = table
                    .iter()
                    .filter(|(k, _)| *k != "label")
                    .map(|(k, v)| (k.clone(), v.clone()))
                    .collect();
                AxisValue { label, keys }
            }
            plain => AxisValue {
                label: plain_label(plain),
                keys: vec![(axis.key.clone(), plain.clone())],
            },
        };
        if values.iter().any(|v: &AxisValue| v.label == value.label) {
            return Err(format!(
                "axis `{}`: the label `{}` is there twice",
                axis.key, value.label
            ));
        }
        values.push(value);
    }
    Ok(values)
}

fn plain_label(value: &toml::Value) -> String {
    match value {
        toml::Value::String(s) => s.clone(),
        toml::Value::Boolean(true) => "on".into(),
        toml::Value::Boolean(false) => "off".into(),
        other => other.to_string(),
    }
}

/// Every combination of one value per axis, the last axis varying fastest.
fn combinations(axes: &[(String, Vec<AxisValue>)]) -> Vec<Vec<AxisValue>> {
    let mut all: Vec<Vec<AxisValue>> = vec![Vec::new()];
    for (_, values) in axes {
        all = all
            .into_iter()
            .flat_map(|prefix| {
                values.iter().map(move |v| {
                    let mut next = prefix.clone();
                    next.push(v.clone());
                    next
                })
            })
            .collect();
    }
    all
}

/// Scenario keys at the top of the file; the rest of a dotted key's first
/// part names a scenario table (`brake`, `start`) or, failing that, the key
/// is the rig's.
const SCENARIO_KEYS: [&str; 7] = [
    "surface",
    "initial_speed_kmh",
    "controller",
    "max_duration_s",
    "hold_after_trip_s",
    "surface_change",
    "description",
];
const SCENARIO_TABLES: [&str; 2] = ["brake", "start"];

fn set_key(table: &mut toml::Table, key: &str, value: toml::Value) {
    if SCENARIO_KEYS.contains(&key) {
        if key == "surface" {
            table.remove("surface_change");
        }
        table.insert(key.to_owned(), value);
        return;
    }
    if let Some((first, rest)) = key.split_once('.')
        && SCENARIO_TABLES.contains(&first)
    {
        let sub = table
            .entry(first.to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let toml::Value::Table(sub) = sub {
            sub.insert(rest.to_owned(), value);
        }
        return;
    }
    let rig = table
        .entry("rig".to_owned())
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let toml::Value::Table(rig) = rig {
        rig.insert(key.to_owned(), value);
    }
}

fn id_part(key: &str, label: &str) -> String {
    let short = key.rsplit('.').next().unwrap_or(key);
    match (key, label) {
        (_, "on" | "off") => format!("{short}_{label}"),
        ("initial_speed_kmh", _) => format!("{label}kmh"),
        _ => label.to_owned(),
    }
}

fn sanitize(id: &str) -> String {
    id.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn describe(params: &BTreeMap<String, String>) -> String {
    if params.is_empty() {
        return "no axes".into();
    }
    params
        .iter()
        .map(|(k, v)| format!("{k} = {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// `dry`, or `dry-to-wet` for a stop with surface changes.
fn surface_label(scenario: &Scenario) -> String {
    let mut label = scenario.surface.as_str().to_owned();
    for change in &scenario.surface_changes {
        label.push_str("-to-");
        label.push_str(change.surface.as_str());
    }
    label
}

fn absolute(path: &Path) -> std::io::Result<PathBuf> {
    std::path::absolute(path)
}

fn write(path: &Path, text: &str) -> Result<(), PlanError> {
    std::fs::write(path, text).map_err(|source| PlanError::Write {
        path: path.to_path_buf(),
        source,
    })
}

fn remove_stale_result(run_dir: &Path) -> Result<(), PlanError> {
    let path = run_dir.join(crate::execute::RESULT_FILE);
    match std::fs::remove_file(&path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            Err(PlanError::Write { path, source: e })
        }
        _ => Ok(()),
    }
}

/// `git describe --always --dirty` in `dir`, or `unknown`.
fn git_revision(dir: &Path) -> String {
    std::process::Command::new("git")
        .arg("-C")
        .arg(if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        })
        .args(["describe", "--always", "--dirty", "--abbrev=12"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_owned())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "unknown".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value(text: &str) -> toml::Value {
        toml::from_str::<toml::Table>(&format!("v = {text}")).expect("toml")["v"].clone()
    }

    #[test]
    fn the_matrix_has_one_run_per_combination_with_the_last_axis_fastest() {
        let axes = vec![
            (
                "controller".to_owned(),
                axis_values(&AxisSpec {
                    key: "controller".into(),
                    values: vec![value("\"rule_based\""), value("\"slip_regulator\"")],
                })
                .expect("axis"),
            ),
            (
                "initial_speed_kmh".to_owned(),
                axis_values(&AxisSpec {
                    key: "initial_speed_kmh".into(),
                    values: vec![value("50.0"), value("100.0"), value("130.0")],
                })
                .expect("axis"),
            ),
        ];
        let all = combinations(&axes);
        let labels: Vec<String> = all
            .iter()
            .map(|c| format!("{}/{}", c[0].label, c[1].label))
            .collect();
        assert_eq!(
            labels,
            [
                "rule_based/50.0",
                "rule_based/100.0",
                "rule_based/130.0",
                "slip_regulator/50.0",
                "slip_regulator/100.0",
                "slip_regulator/130.0"
            ]
        );
    }

    #[test]
    fn a_rig_key_goes_into_the_scenarios_rig_table_and_a_brake_key_into_its_brake_table() {
        let mut table: toml::Table =
            toml::from_str("surface = \"dry\"\n[brake]\npressure_bar = 120.0\n").expect("toml");
        set_key(&mut table, "emulation.load_transfer", value("true"));
        set_key(&mut table, "brake.pressure_bar", value("90.0"));
        assert_eq!(table["rig"]["emulation.load_transfer"], value("true"));
        assert_eq!(table["brake"]["pressure_bar"], value("90.0"));
    }

    #[test]
    fn a_plain_surface_drops_the_base_scenarios_surface_changes() {
        let mut table: toml::Table = toml::from_str(
            "surface = \"dry\"\n[[surface_change]]\nat_s = 1.5\nsurface = \"wet\"\n",
        )
        .expect("toml");
        set_key(&mut table, "surface", value("\"snow\""));
        assert_eq!(table["surface"], value("\"snow\""));
        assert!(!table.contains_key("surface_change"));
    }

    #[test]
    fn a_table_value_without_a_label_is_refused_naming_the_axis() {
        let error = axis_values(&AxisSpec {
            key: "surface".into(),
            values: vec![value("{ surface = \"dry\" }")],
        })
        .expect_err("no label");
        assert!(error.contains("axis `surface`, value 1"), "{error}");
    }

    #[test]
    fn two_values_with_one_label_are_refused() {
        let error = axis_values(&AxisSpec {
            key: "emulation.load_transfer".into(),
            values: vec![value("false"), value("{ label = \"off\", x = 1 }")],
        })
        .expect_err("twice");
        assert!(error.contains("`off` is there twice"), "{error}");
    }

    #[test]
    fn run_ids_say_the_speed_and_the_switch_they_ran_with() {
        assert_eq!(id_part("initial_speed_kmh", "100"), "100kmh");
        assert_eq!(id_part("emulation.load_transfer", "on"), "load_transfer_on");
        assert_eq!(sanitize("001-abs stop-dry→wet"), "001-abs_stop-dry_wet");
    }

    #[test]
    fn criteria_that_no_run_could_meet_or_that_mean_nothing_are_refused() {
        let band = Criteria {
            slip_band: Some([0.3, 0.1]),
            ..Criteria::default()
        };
        assert!(check_criteria(&band).is_err());
        let pct = Criteria {
            max_distance_pct_of_ideal: Some(90.0),
            ..Criteria::default()
        };
        assert!(check_criteria(&pct).is_err());
    }
}
