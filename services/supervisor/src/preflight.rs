//! The stability preflight before the set starts: the sampled analysis of
//! the loop as configured ([`rig_analysis::preflight`]) decides whether the
//! actuator may move at all.
//!
//! - stable: the set starts;
//! - marginal (ρ ≥ 1 but the test lasts at most a tenth of the e-folding
//!   time, growth ≤ 10.5%): the set starts, with a warning in the log and in
//!   `summary.json`'s `preflight`;
//! - unstable: refused, bad input (exit 2), before any process of the set is
//!   started; the message gives the spectral radius, growth rate, e-folding
//!   time, latency budget and the setting to change. `--allow-unstable`
//!   starts it anyway on the simulated plant (Fig. 8: position mode
//!   diverging); in rig mode (a set with `mode = "rig"` or the real I/O
//!   process `rig-io`) it is refused even then: that would drive the real actuator
//!   into its end stops.
//!
//! A scenario with a surface schedule (`[[surface_change]]`) is refused in
//! rig mode too: only the simulated plant can change the road.
//!
//! `Supervisor::new` takes only a
//! [`Cleared`] run, which only [`clear`] makes: no set starts without it.

use std::path::Path;

use rig_analysis::preflight::{Preflight, Verdict, preflight};
use rig_config::RigConfig;
use rig_config::scenario::Scenario;
use rig_node::process::ProcessArgs;
use serde::Serialize;

use crate::set::{Mode, ProcessSet, Role};

/// What the preflight found and what became of the run
/// (`summary.json` `preflight`).
#[derive(Debug, Clone, Serialize)]
pub struct PreflightReport {
    #[serde(flatten)]
    pub analysis: Preflight,
    /// `run` (stable), `run_marginal` (marginal, with a warning),
    /// `run_overridden` (unstable, started with `--allow-unstable` on the
    /// simulated plant) or `refused`.
    pub decision: &'static str,
    /// Whether `--allow-unstable` was given.
    pub allow_unstable: bool,
    /// Whether the set drives the real rig (`mode = "rig"`, or an I/O
    /// process): no override there.
    pub rig_mode: bool,
    /// What the log and the operator are warned of (marginal, overridden).
    pub warning: Option<String>,
}

/// The preflight refused the run: bad input (exit 2).
#[derive(Debug, thiserror::Error)]
#[error("preflight refused to start the set: {reason}")]
pub struct PreflightRefused {
    pub report: Box<PreflightReport>,
    reason: String,
}

/// A run the preflight cleared, for exactly these process arguments.
#[derive(Debug, Clone)]
pub struct Cleared {
    report: PreflightReport,
    args: Vec<String>,
}

impl Cleared {
    pub fn report(&self) -> &PreflightReport {
        &self.report
    }

    /// Whether this clearance was given for `process` (the same config,
    /// scenario and overrides).
    pub fn covers(&self, process: &ProcessArgs) -> bool {
        self.args == process.to_args()
    }
}

/// The real I/O process's binary: with it in a set, the commands reach a
/// drive over CAN (`rig-io-mem` simulates the bus's nodes in memory).
pub const REAL_IO_BINARY: &str = "rig-io";

/// Whether a set drives the real rig: rig mode, or the real I/O process
/// standing in for the plant.
pub fn drives_the_rig(set: &ProcessSet) -> bool {
    set.mode == Mode::Rig
        || set.processes.iter().any(|p| {
            p.role == Role::Io
                && Path::new(&p.binary).file_name() == Some(std::ffi::OsStr::new(REAL_IO_BINARY))
        })
}

/// Runs the preflight for this run's configuration (its scenario's `[rig]`
/// table and `--set` applied) and decides whether the set may start.
pub fn clear(
    config: &RigConfig,
    scenario: &Scenario,
    process: &ProcessArgs,
    set: &ProcessSet,
    set_path: &Path,
    allow_unstable: bool,
) -> Result<Cleared, PreflightRefused> {
    let analysis = preflight(config, scenario.max_duration_s);
    let rig_mode = drives_the_rig(set);
    let mut report = PreflightReport {
        decision: "run",
        allow_unstable,
        rig_mode,
        warning: None,
        analysis,
    };
    if rig_mode && !scenario.surface_changes.is_empty() {
        // The schedule switches the simulated plant's friction curve; the
        // rig's road is the drum's surface, and its ideal stop would be wrong.
        report.decision = "refused";
        let reason = format!(
            "scenario {:?} changes the road during the run ([[surface_change]], {} change(s)), \
             which only the simulated plant can do; process set {} drives the real rig",
            scenario.name,
            scenario.surface_changes.len(),
            set_path.display()
        );
        return Err(PreflightRefused {
            report: Box::new(report),
            reason,
        });
    }
    let message = report.analysis.message.clone();
    match report.analysis.verdict {
        Verdict::Stable => tracing::info!("preflight: {message}"),
        Verdict::Marginal => {
            report.decision = "run_marginal";
            tracing::warn!("preflight: {message}");
            report.warning = Some(message);
        }
        Verdict::Unstable if allow_unstable && !rig_mode => {
            report.decision = "run_overridden";
            let warning = format!(
                "--allow-unstable: starting an unstable loop on the simulated plant; {message}"
            );
            tracing::warn!("preflight: {warning}");
            report.warning = Some(warning);
        }
        Verdict::Unstable => {
            report.decision = "refused";
            let reason = if allow_unstable {
                format!(
                    "{message}; --allow-unstable is refused in rig mode (process set {} {}): \
                     it would drive the real actuator into its end stops",
                    set_path.display(),
                    if set.mode == Mode::Rig {
                        "has mode = \"rig\""
                    } else {
                        "has the real I/O process `rig-io`"
                    }
                )
            } else {
                message
            };
            return Err(PreflightRefused {
                report: Box::new(report),
                reason,
            });
        }
    }
    Ok(Cleared {
        report,
        args: process.to_args(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    use rig_node::process::Clock;

    const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

    fn args(scenario: &Path) -> ProcessArgs {
        ProcessArgs {
            config: Path::new(ROOT).join("config/rig.toml"),
            scenario: scenario.to_owned(),
            overrides: Vec::new(),
            clock: Clock::Lockstep,
            ipc_prefix: "rigstack_".to_owned(),
            ipc_root: "/tmp/rigstack/".to_owned(),
            session_runs: None,
            realtime: Default::default(),
        }
    }

    fn clear_with(
        scenario: &Path,
        set: &str,
        allow_unstable: bool,
    ) -> Result<Cleared, PreflightRefused> {
        let process = args(scenario);
        let (config, scenario) = process.load().expect("valid scenario");
        let set_path = Path::new(ROOT).join("config/sets").join(set);
        let set = ProcessSet::load(&set_path).expect("valid set");
        clear(
            &config,
            &scenario,
            &process,
            &set,
            &set_path,
            allow_unstable,
        )
    }

    #[test]
    fn every_shipped_scenario_but_fig_8_passes_the_preflight_and_a_mu_jump_is_refused_only_on_the_rig()
     {
        let mut scenarios: Vec<_> = std::fs::read_dir(Path::new(ROOT).join("config/scenarios"))
            .expect("scenarios")
            .map(|e| e.expect("entry").path())
            .filter(|p| p.extension().is_some_and(|e| e == "toml"))
            .collect();
        scenarios.sort();
        assert!(scenarios.len() >= 6, "{scenarios:?}");
        let sets: Vec<String> = std::fs::read_dir(Path::new(ROOT).join("config/sets"))
            .expect("sets")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        for scenario in &scenarios {
            let fig_8 = scenario.ends_with("position-mode-divergence.toml");
            // The analysis does not depend on the set: one set is enough
            // for the verdict; the set decides only the override.
            match clear_with(scenario, "offline.toml", false) {
                Ok(cleared) => {
                    assert!(!fig_8, "position mode must be refused");
                    let report = cleared.report();
                    assert_eq!(report.decision, "run", "{}", scenario.display());
                    assert!(report.analysis.spectral_radius < 1.0);
                    assert!(cleared.covers(&args(scenario)));
                }
                Err(refused) => {
                    assert!(fig_8, "{}: {refused}", scenario.display());
                    assert_eq!(refused.report.decision, "refused");
                }
            }
        }
        for set in &sets {
            let rig_mode =
                ["rig.toml", "rig-gateway.toml", "offline-vcan.toml"].contains(&set.as_str());
            let jump = Path::new(ROOT).join("config/scenarios/abs-dry-to-wet.toml");
            match clear_with(&jump, set, false) {
                Ok(_) => assert!(!rig_mode, "{set}: a mu jump on the real rig"),
                Err(refused) => {
                    assert!(rig_mode, "{set}: {refused}");
                    assert!(
                        refused.to_string().contains("[[surface_change]]"),
                        "{refused}"
                    );
                }
            }
            let fig_8 = Path::new(ROOT).join("config/scenarios/position-mode-divergence.toml");
            let overridden = clear_with(&fig_8, set, true);
            assert_eq!(
                overridden.is_err(),
                rig_mode,
                "{set}: the override is refused only in rig mode"
            );
            if let Err(refused) = overridden {
                assert!(
                    refused.to_string().contains("refused in rig mode"),
                    "{refused}"
                );
                assert!(refused.report.rig_mode);
            }
        }
    }
}
