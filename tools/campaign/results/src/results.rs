//! What a campaign's runs gave: `results.json` (this module's types, as
//! JSON), `results.csv` (one row per run) and the report's input.
//!
//! Everything here but [`RunResult::wall_s`] and [`Timing`] follows from the
//! campaign file and the code's revision alone: lockstep runs are
//! bit-reproducible, so a campaign run locally and one run in Slurm shards
//! give the same results and the same `report.html` (which leaves the wall
//! times out).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CampaignResults {
    pub campaign: CampaignInfo,
    /// Every planned run, by index (a run that did not run is `not_run`).
    pub runs: Vec<RunResult>,
    /// Wall times; not in the report.
    pub timing: Timing,
}

/// The campaign as planned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CampaignInfo {
    pub name: String,
    pub description: String,
    /// The campaign file as given on the command line.
    pub file: String,
    /// Its text, verbatim.
    pub file_text: String,
    /// `git describe --always --dirty` of the tree the plan was made in, or
    /// `unknown` outside a git checkout.
    pub git_revision: String,
    pub runner: Runner,
    /// The swept axes in the file's order, each with its values' labels in
    /// the file's order.
    pub axes: Vec<AxisInfo>,
    pub criteria: Criteria,
    /// A `--baseline` run is a regression when its stopping distance grew by
    /// more than this, % of the baseline's.
    pub baseline_tolerance_pct: f64,
}

/// How each run is made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Runner {
    /// `rig test` through the real process set, in lockstep.
    Set,
    /// The in-process runner (`rig_analysis::sim`): the same models, no
    /// processes; for quick sweeps.
    InProcess,
}

impl Runner {
    pub fn as_str(self) -> &'static str {
        match self {
            Runner::Set => "set",
            Runner::InProcess => "in_process",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisInfo {
    /// `surface`, `initial_speed_kmh`, `controller`, or a dotted rig key
    /// such as `emulation.load_transfer`.
    pub key: String,
    pub labels: Vec<String>,
}

/// The acceptance criteria every run is judged by. A criterion that is off
/// (`false` or absent) is not checked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Criteria {
    /// The wheel never locks above the ABS cut-off speed.
    #[serde(default)]
    pub no_lock_above_cutoff: bool,
    /// Above the cut-off, the wheel slip stays within [low, high] (the
    /// summary's min and max slip above cut-off, once the brake is applied).
    #[serde(default)]
    pub slip_band: Option<[f64; 2]>,
    /// The stopping distance is at most this % of the ideal (the distance
    /// at the surface's peak friction over the same brake schedule).
    #[serde(default)]
    pub max_distance_pct_of_ideal: Option<f64>,
    /// No safety trip, no safe stop, and the test completed.
    #[serde(default)]
    pub no_trip: bool,
}

/// One run of the matrix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// Its place in the plan, from 0.
    pub index: usize,
    /// Unique and readable, a directory name: `0007-abs-stop-dry-100kmh-rule_based-lt_off`.
    pub id: String,
    /// The scenario file's `name`.
    pub scenario: String,
    /// Axis key → the label of its value in this run, for every axis.
    pub params: BTreeMap<String, String>,
    /// The controller, surface (label: `dry`, or a μ jump such as
    /// `dry-to-wet`), initial speed and load transfer the run had, whether
    /// swept or from the scenario.
    pub controller: String,
    pub surface: String,
    pub initial_speed_kmh: f64,
    pub load_transfer: bool,
    pub status: RunStatus,
    /// Each criterion it failed, named, with the value: e.g.
    /// `max_distance_pct_of_ideal: 131.2 % > 120 %`.
    pub failed: Vec<String>,
    /// None when the run produced no summary.
    pub metrics: Option<RunMetrics>,
    /// Why a run errored (no summary, bad input, a crash).
    pub error: Option<String>,
    /// The run's directory, relative to the campaign directory: `runs/<id>`.
    pub dir: String,
    /// Its plot, relative to the campaign directory, if it wrote one.
    pub plot: Option<String>,
    /// Wall time of the run, s; not in the report.
    pub wall_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// Ran and met every criterion.
    Pass,
    /// Ran and failed at least one criterion.
    Fail,
    /// Did not give a summary to judge (counts as failed).
    Error,
    /// Planned, but no shard ran it (counts as failed).
    NotRun,
}

impl RunStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            RunStatus::Pass => "pass",
            RunStatus::Fail => "fail",
            RunStatus::Error => "error",
            RunStatus::NotRun => "not_run",
        }
    }

    pub fn passed(self) -> bool {
        self == RunStatus::Pass
    }
}

/// The figures of a run its criteria are judged on (from its summary).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunMetrics {
    /// None when the wheel never stopped in the run's time.
    pub stopping_distance_m: Option<f64>,
    pub ideal_stopping_distance_m: Option<f64>,
    /// stopping / ideal, %.
    pub distance_pct_of_ideal: Option<f64>,
    pub stop_time_s: Option<f64>,
    pub mean_decel_g: Option<f64>,
    pub max_slip_above_cutoff: Option<f64>,
    pub min_slip_above_cutoff: Option<f64>,
    pub wheel_locked_above_cutoff: bool,
    pub abs_cycles_per_s: Option<f64>,
    /// The safety trip's reason, if one latched.
    pub safety_trip: Option<String>,
    /// The process whose death or hang stopped the run safely, if any.
    pub safe_stop: Option<String>,
    /// `completed`, or why not (`rig test`'s `test_outcome`); `completed`
    /// for the in-process runner.
    pub test_outcome: String,
    /// `rig test`'s exit code (0 for the in-process runner).
    pub exit_code: i32,
}

/// How long the campaign took.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Timing {
    /// Sum of the runs' wall times, s.
    pub runs_wall_s: f64,
    /// The wall time of `rig campaign` (plan + run + report) or of the
    /// shards' runs, s, where known.
    pub campaign_wall_s: Option<f64>,
    pub jobs: Option<usize>,
}
