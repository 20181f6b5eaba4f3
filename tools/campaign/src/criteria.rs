//! Judging a run: its figures against the campaign's acceptance criteria,
//! each failure named with the value that failed it.

use crate::results::{Criteria, RunMetrics};

/// The criteria `metrics` fails, named as in the campaign file, with the
/// value; empty when it passes. A run must also have completed its test
/// (`completed`), whatever the campaign asks.
pub fn judge(criteria: &Criteria, metrics: &RunMetrics) -> Vec<String> {
    let mut failed = Vec::new();
    if metrics.test_outcome != "completed" {
        failed.push(format!(
            "completed: the test ended `{}` (rig test exit {})",
            metrics.test_outcome, metrics.exit_code
        ));
    }
    if criteria.no_trip {
        if let Some(reason) = &metrics.safety_trip {
            failed.push(format!("no_trip: safety trip `{reason}`"));
        }
        if let Some(who) = &metrics.safe_stop {
            failed.push(format!("no_trip: safe stop by `{who}`"));
        }
    }
    if criteria.no_lock_above_cutoff && metrics.wheel_locked_above_cutoff {
        failed.push("no_lock_above_cutoff: the wheel locked above the ABS cut-off speed".into());
    }
    if let Some([low, high]) = criteria.slip_band {
        match (metrics.min_slip_above_cutoff, metrics.max_slip_above_cutoff) {
            (Some(min), Some(max)) => {
                if max > high {
                    failed.push(format!("slip_band: max slip {max:.3} > {high:.3}"));
                }
                if min < low {
                    failed.push(format!("slip_band: min slip {min:.3} < {low:.3}"));
                }
            }
            _ => failed.push("slip_band: no slip above the cut-off to judge".into()),
        }
    }
    if let Some(limit) = criteria.max_distance_pct_of_ideal {
        match metrics.distance_pct_of_ideal {
            Some(pct) if pct > limit => failed.push(format!(
                "max_distance_pct_of_ideal: {pct:.1} % > {limit:.1} % of ideal"
            )),
            Some(_) => {}
            None => failed.push("max_distance_pct_of_ideal: no stopping distance".into()),
        }
    }
    failed
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metrics() -> RunMetrics {
        RunMetrics {
            stopping_distance_m: Some(36.0),
            ideal_stopping_distance_m: Some(33.0),
            distance_pct_of_ideal: Some(36.0 / 33.0 * 100.0),
            stop_time_s: Some(2.5),
            mean_decel_g: Some(1.1),
            max_slip_above_cutoff: Some(0.16),
            min_slip_above_cutoff: Some(0.05),
            wheel_locked_above_cutoff: false,
            abs_cycles_per_s: Some(11.0),
            safety_trip: None,
            safe_stop: None,
            test_outcome: "completed".into(),
            exit_code: 0,
        }
    }

    fn all() -> Criteria {
        Criteria {
            no_lock_above_cutoff: true,
            slip_band: Some([0.02, 0.30]),
            max_distance_pct_of_ideal: Some(115.0),
            no_trip: true,
        }
    }

    #[test]
    fn a_run_inside_every_criterion_passes() {
        assert_eq!(judge(&all(), &metrics()), Vec::<String>::new());
    }

    #[test]
    fn a_stop_longer_than_allowed_fails_naming_its_percentage_of_ideal() {
        let m = RunMetrics {
            distance_pct_of_ideal: Some(131.25),
            ..metrics()
        };
        assert_eq!(
            judge(&all(), &m),
            ["max_distance_pct_of_ideal: 131.2 % > 115.0 % of ideal"]
        );
    }

    #[test]
    fn a_lock_and_a_slip_out_of_band_fail_each_by_name() {
        let m = RunMetrics {
            wheel_locked_above_cutoff: true,
            max_slip_above_cutoff: Some(1.0),
            ..metrics()
        };
        assert_eq!(
            judge(&all(), &m),
            [
                "no_lock_above_cutoff: the wheel locked above the ABS cut-off speed",
                "slip_band: max slip 1.000 > 0.300"
            ]
        );
    }

    #[test]
    fn a_trip_fails_no_trip_and_the_incomplete_test_fails_completed() {
        let m = RunMetrics {
            safety_trip: Some("stroke_limit".into()),
            test_outcome: "safety".into(),
            exit_code: 3,
            ..metrics()
        };
        assert_eq!(
            judge(&all(), &m),
            [
                "completed: the test ended `safety` (rig test exit 3)",
                "no_trip: safety trip `stroke_limit`"
            ]
        );
    }

    #[test]
    fn criteria_left_out_of_the_campaign_are_not_judged() {
        let m = RunMetrics {
            wheel_locked_above_cutoff: true,
            max_slip_above_cutoff: Some(1.0),
            distance_pct_of_ideal: Some(400.0),
            ..metrics()
        };
        assert!(judge(&Criteria::default(), &m).is_empty());
    }
}
