//! Where each result of the summary comes from: the recording, or the tick
//! owner's own view of the run ([`RunResult`]) when the recording is short
//! (a full disk, a dead logger, no logger at all). The owner knows the
//! ticks it ran, the stop (measured as the recording's summary measures
//! it) and its safe state; what only the recording shows (slip, wheel
//! lock, ABS cycles, the fully developed deceleration) stays the
//! recording's, or is not known when the recording does not hold the stop.

use rig_analysis::summary::Summary;
use rig_msgs::{RunResult, safe_state_cause};
use serde::Serialize;

use super::SafeStateEntry;

/// Where a result comes from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    #[default]
    Recording,
    /// The tick owner's view: the recording is short.
    TickOwner,
    /// Neither knows: the recording is short and does not hold it, and the
    /// tick owner does not see it (or sent no view).
    NotKnown,
}

/// The summary's `sources`: per result, named by its key, where it comes
/// from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Sources {
    pub ticks: Source,
    pub stopping_distance_m: Source,
    pub stop_time_s: Source,
    pub mean_decel_whole_stop_g: Source,
    pub mean_decel_g: Source,
    pub max_slip_above_cutoff: Source,
    pub min_slip_above_cutoff: Source,
    pub wheel_locked_above_cutoff: Source,
    pub wheel_lock_time_s: Source,
    pub abs_cycles_per_s: Source,
    pub safe_state: Source,
}

/// The tick owner's view of the run as the summary's `tick_owner` has it.
#[derive(Debug, Clone, Serialize)]
pub struct TickOwnerView {
    /// The ticks the run ran.
    pub ticks: u64,
    pub stop_made: bool,
    pub stopping_distance_m: Option<f64>,
    pub stop_time_s: Option<f64>,
    /// The tick the stop was made at.
    pub stop_tick: Option<u64>,
    /// The first tick in the safe state, and why.
    pub safe_state: Option<SafeStateEntry>,
}

impl From<&RunResult> for TickOwnerView {
    fn from(r: &RunResult) -> Self {
        let stop = r.stop();
        TickOwnerView {
            ticks: r.tick,
            stop_made: stop.is_some(),
            stopping_distance_m: stop.map(|(d, _)| d),
            stop_time_s: stop.map(|(_, t)| t),
            stop_tick: stop.map(|_| r.stop_tick),
            safe_state: r.safe_state_entry().map(|(tick, cause)| SafeStateEntry {
                tick,
                cause: safe_state_cause::name(cause),
            }),
        }
    }
}

/// How much of the run the recording holds.
pub(super) struct Coverage {
    /// The complete ticks read from it; None without a recording.
    pub recorded_ticks: Option<u64>,
    /// The tick owner's beats say the run went on after the recording's
    /// last tick (what is known of a shortfall without the owner's view).
    pub cut_short: bool,
}

/// Puts the tick owner's view (`owner`) into `summary` and `safe_state`
/// where the recording is short, and says where each result comes from.
/// A complete recording keeps every value as it is.
pub(super) fn take_from_owner(
    summary: &mut Summary,
    safe_state: &mut Option<SafeStateEntry>,
    owner: Option<&RunResult>,
    coverage: &Coverage,
    config: &rig_config::RigConfig,
) -> Sources {
    let recorded = coverage.recorded_ticks.unwrap_or(0);
    let short = match owner {
        Some(o) => coverage.recorded_ticks.is_none() || recorded < o.tick,
        None => coverage.recorded_ticks.is_none() || coverage.cut_short,
    };
    let mut sources = Sources::default();
    if !short {
        return sources;
    }
    // The recording holds the braking from the brake command to the stop.
    let holds_stop = summary.stopping_distance_m.is_some();
    match owner {
        Some(o) => {
            summary.ticks = o.tick;
            summary.simulated_s = o.tick as f64 * config.sample_period_s();
            let stop = o.stop();
            summary.stopping_distance_m = stop.map(|(d, _)| d);
            summary.stop_time_s = stop.map(|(_, t)| t);
            // As `Summary::from_records` has it: v0^2 / (2 d), in g.
            let v0 = summary.initial_speed_mps;
            summary.mean_decel_whole_stop_g = summary
                .stopping_distance_m
                .filter(|d| *d > 0.0)
                .map(|d| v0 * v0 / (2.0 * d) / config.physics.gravity_m_per_s2);
            sources.ticks = Source::TickOwner;
            sources.stopping_distance_m = Source::TickOwner;
            sources.stop_time_s = Source::TickOwner;
            sources.mean_decel_whole_stop_g = Source::TickOwner;
            if safe_state.is_none() {
                *safe_state = o.safe_state_entry().map(|(tick, cause)| SafeStateEntry {
                    tick,
                    cause: safe_state_cause::name(cause),
                });
                sources.safe_state = Source::TickOwner;
            }
        }
        None => {
            if coverage.recorded_ticks.is_none() {
                sources.ticks = Source::NotKnown;
            }
            if !holds_stop {
                sources.stopping_distance_m = Source::NotKnown;
                sources.stop_time_s = Source::NotKnown;
                sources.mean_decel_whole_stop_g = Source::NotKnown;
            }
            if safe_state.is_none() {
                sources.safe_state = Source::NotKnown;
            }
        }
    }
    if !holds_stop {
        // A short recording without the stop: what it has of the braking
        // is part of it, no result.
        summary.mean_decel_g = None;
        summary.max_slip_above_cutoff = None;
        summary.min_slip_above_cutoff = None;
        summary.wheel_locked_above_cutoff = None;
        summary.wheel_lock_time_s = None;
        summary.abs_cycles_per_s = None;
        sources.mean_decel_g = Source::NotKnown;
        sources.max_slip_above_cutoff = Source::NotKnown;
        sources.min_slip_above_cutoff = Source::NotKnown;
        sources.wheel_locked_above_cutoff = Source::NotKnown;
        sources.wheel_lock_time_s = Source::NotKnown;
        sources.abs_cycles_per_s = Source::NotKnown;
    }
    sources
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> rig_config::RigConfig {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let source =
            rig_config::ConfigSource::read(root.join("config/rig.toml")).expect("rig.toml");
        let scenario =
            rig_config::scenario::Scenario::load(root.join("config/scenarios/abs-stop.toml"))
                .expect("abs-stop");
        scenario.rig_config(&source, &[]).expect("config")
    }

    /// What a recording that ends before the brake command gives.
    fn short_summary() -> Summary {
        Summary {
            scenario: "abs-stop".to_owned(),
            controller: "rule_based",
            surface: "dry",
            reference_mode: "velocity",
            load_transfer: false,
            initial_speed_mps: 27.78,
            stopping_distance_m: None,
            stop_time_s: None,
            mean_decel_g: None,
            mean_decel_whole_stop_g: None,
            ideal_stopping_distance_m: Some(33.6),
            max_slip_above_cutoff: Some(0.01),
            min_slip_above_cutoff: None,
            wheel_locked_above_cutoff: Some(false),
            wheel_lock_time_s: None,
            abs_cycles_per_s: None,
            peak_load_transfer_n: None,
            diverged: false,
            ticks: 622,
            simulated_s: 0.622,
        }
    }

    fn owner_made_the_stop() -> RunResult {
        RunResult {
            tick: 3433,
            time_s: 3.433,
            stopping_distance_m: 36.5,
            stop_time_s: 2.5,
            stop_tick: 3300,
            stop_made: 1,
            ..RunResult::default()
        }
    }

    #[test]
    fn a_short_recording_takes_the_ticks_and_the_stop_from_the_tick_owner_and_knows_no_slip() {
        let config = config();
        let mut summary = short_summary();
        let mut safe_state = None;
        let coverage = Coverage {
            recorded_ticks: Some(622),
            cut_short: true,
        };
        let owner = owner_made_the_stop();
        let sources = take_from_owner(
            &mut summary,
            &mut safe_state,
            Some(&owner),
            &coverage,
            &config,
        );
        // As `Summary::from_records` counts a recording's.
        let simulated_s = 3433.0 * config.sample_period_s();
        assert_eq!((summary.ticks, summary.simulated_s), (3433, simulated_s));
        assert_eq!(summary.stopping_distance_m, Some(36.5));
        assert_eq!(summary.stop_time_s, Some(2.5));
        let g = config.physics.gravity_m_per_s2;
        assert_eq!(
            summary.mean_decel_whole_stop_g,
            Some(27.78 * 27.78 / (2.0 * 36.5) / g)
        );
        assert_eq!(summary.max_slip_above_cutoff, None, "a part of the braking");
        assert_eq!(summary.wheel_locked_above_cutoff, None);
        assert_eq!(sources.ticks, Source::TickOwner);
        assert_eq!(sources.stopping_distance_m, Source::TickOwner);
        assert_eq!(sources.max_slip_above_cutoff, Source::NotKnown);
        assert_eq!(sources.wheel_locked_above_cutoff, Source::NotKnown);
        assert_eq!(sources.safe_state, Source::TickOwner);
        assert!(safe_state.is_none(), "the owner was never in it");
    }

    #[test]
    fn a_complete_recording_keeps_every_value_and_says_so() {
        let config = config();
        let mut summary = short_summary();
        summary.ticks = 3433;
        let before = summary.clone();
        let mut safe_state = None;
        let coverage = Coverage {
            recorded_ticks: Some(3433),
            cut_short: false,
        };
        let owner = owner_made_the_stop();
        let sources = take_from_owner(
            &mut summary,
            &mut safe_state,
            Some(&owner),
            &coverage,
            &config,
        );
        assert_eq!(summary, before);
        assert_eq!(sources, Sources::default());
    }

    #[test]
    fn without_the_owners_view_a_short_recording_without_the_stop_knows_neither() {
        let config = config();
        let mut summary = short_summary();
        let mut safe_state = None;
        let coverage = Coverage {
            recorded_ticks: Some(622),
            cut_short: true,
        };
        let sources = take_from_owner(&mut summary, &mut safe_state, None, &coverage, &config);
        assert_eq!(
            summary.ticks, 622,
            "the recorded ones: nothing else is known"
        );
        assert_eq!(sources.ticks, Source::Recording);
        assert_eq!(sources.stopping_distance_m, Source::NotKnown);
        assert_eq!(sources.max_slip_above_cutoff, Source::NotKnown);
        assert_eq!(sources.safe_state, Source::NotKnown);
    }

    #[test]
    fn the_owners_safe_state_stands_in_only_for_one_the_recording_lacks() {
        let config = config();
        let mut summary = short_summary();
        let owner = RunResult {
            safe_state: 1,
            safe_state_tick: 2140,
            safe_state_cause: safe_state_cause::SAFE_STOP,
            ..owner_made_the_stop()
        };
        let coverage = Coverage {
            recorded_ticks: Some(622),
            cut_short: true,
        };
        let mut safe_state = None;
        take_from_owner(
            &mut summary,
            &mut safe_state,
            Some(&owner),
            &coverage,
            &config,
        );
        let entry = safe_state.expect("the owner's");
        assert_eq!((entry.tick, entry.cause), (2140, "safe_stop"));
    }
}
