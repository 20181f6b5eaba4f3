//! A run's figures for its criteria, typed: from the lifecycle's
//! [`TestSummary`] for a set run, from `rig-sim`'s summary for an
//! in-process one.

use rig_supervisor::TestSummary;
use serde::Deserialize;

use crate::results::RunMetrics;

/// The stop's figures, as both runners' summaries name them
/// (`rig_analysis::summary::Summary`).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
pub struct StopFigures {
    pub stopping_distance_m: Option<f64>,
    pub ideal_stopping_distance_m: Option<f64>,
    pub stop_time_s: Option<f64>,
    pub mean_decel_g: Option<f64>,
    pub max_slip_above_cutoff: Option<f64>,
    pub min_slip_above_cutoff: Option<f64>,
    pub wheel_locked_above_cutoff: Option<bool>,
    pub abs_cycles_per_s: Option<f64>,
}

impl StopFigures {
    /// The metrics of a run with these figures; `outcome` and `exit_code`
    /// as `rig test` gives them.
    fn into_metrics(
        self,
        safety_trip: Option<String>,
        safe_stop: Option<String>,
        test_outcome: &str,
        exit_code: i32,
    ) -> RunMetrics {
        let (stopping, ideal) = (self.stopping_distance_m, self.ideal_stopping_distance_m);
        RunMetrics {
            stopping_distance_m: stopping,
            ideal_stopping_distance_m: ideal,
            distance_pct_of_ideal: stopping
                .zip(ideal)
                .filter(|(_, i)| *i > 0.0)
                .map(|(s, i)| s / i * 100.0),
            stop_time_s: self.stop_time_s,
            mean_decel_g: self.mean_decel_g,
            max_slip_above_cutoff: self.max_slip_above_cutoff,
            min_slip_above_cutoff: self.min_slip_above_cutoff,
            wheel_locked_above_cutoff: self.wheel_locked_above_cutoff.unwrap_or(false),
            abs_cycles_per_s: self.abs_cycles_per_s,
            safety_trip,
            safe_stop,
            test_outcome: test_outcome.to_owned(),
            exit_code,
        }
    }
}

/// A set run's metrics, from its summary as the lifecycle collected it.
pub fn of_test(summary: &TestSummary) -> RunMetrics {
    let s = &summary.summary;
    StopFigures {
        stopping_distance_m: s.stopping_distance_m,
        ideal_stopping_distance_m: s.ideal_stopping_distance_m,
        stop_time_s: s.stop_time_s,
        mean_decel_g: s.mean_decel_g,
        max_slip_above_cutoff: s.max_slip_above_cutoff,
        min_slip_above_cutoff: s.min_slip_above_cutoff,
        wheel_locked_above_cutoff: s.wheel_locked_above_cutoff,
        abs_cycles_per_s: s.abs_cycles_per_s,
    }
    .into_metrics(
        summary.safety_trip.as_ref().map(|t| t.reason.to_owned()),
        summary.safe_stop.clone(),
        summary.test_outcome.as_str(),
        i32::from(summary.test_outcome.exit_code()),
    )
}

/// An in-process run's metrics, from the figures of `rig-sim`'s
/// `summary.json`: no processes, so no trip or safe stop; the test is
/// complete when the wheel stopped.
pub fn of_sim(figures: StopFigures) -> RunMetrics {
    let outcome = if figures.stopping_distance_m.is_some() {
        "completed"
    } else {
        "incomplete"
    };
    figures.into_metrics(None, None, outcome, 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_supervisor::rig_test::TestOutcome;

    #[test]
    fn a_stop_36_m_long_against_an_ideal_30_m_is_120_percent_of_ideal() {
        let figures: StopFigures = serde_json::from_value(serde_json::json!({
            "stopping_distance_m": 36.0,
            "ideal_stopping_distance_m": 30.0,
            "wheel_locked_above_cutoff": true,
            "ticks": 4000,
        }))
        .expect("rig-sim's summary keys");
        let m = of_sim(figures);
        assert_eq!(m.distance_pct_of_ideal, Some(120.0));
        assert!(m.wheel_locked_above_cutoff);
        assert_eq!((m.test_outcome.as_str(), m.exit_code), ("completed", 0));
        assert_eq!(m.max_slip_above_cutoff, None);
    }

    #[test]
    fn an_in_process_run_whose_wheel_never_stopped_is_incomplete_with_no_percentage() {
        let m = of_sim(StopFigures {
            ideal_stopping_distance_m: Some(30.0),
            ..StopFigures::default()
        });
        assert_eq!(m.test_outcome, "incomplete");
        assert_eq!(m.distance_pct_of_ideal, None);
        let zero_ideal = of_sim(StopFigures {
            stopping_distance_m: Some(1.0),
            ideal_stopping_distance_m: Some(0.0),
            ..StopFigures::default()
        });
        assert_eq!(zero_ideal.distance_pct_of_ideal, None, "no ideal stop");
    }

    #[test]
    fn a_test_outcome_reads_as_the_summary_spells_it() {
        for outcome in [
            TestOutcome::Completed,
            TestOutcome::Safety,
            TestOutcome::Incomplete,
        ] {
            assert_eq!(
                serde_json::to_value(outcome).expect("json"),
                serde_json::Value::from(outcome.as_str())
            );
        }
    }
}
