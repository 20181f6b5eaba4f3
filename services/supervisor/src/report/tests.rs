//! The short summary on hand-built summaries: each expected text is written
//! out by hand from the values put in.

use std::collections::BTreeMap;
use std::path::Path;

use rig_analysis::preflight::{Preflight, Verdict};
use rig_analysis::summary::Summary;
use rig_config::ReferenceMode;
use rig_recording::ControllerSwap;

use super::*;
use crate::preflight::PreflightReport;
use crate::rig_test::{FailedSummary, SafetyTrip, Source, Sources, TestOutcome, TestSummary};

fn preflight(verdict: Verdict, decision: &'static str) -> PreflightReport {
    PreflightReport {
        analysis: Preflight {
            reference_mode: ReferenceMode::Velocity,
            rate_hz: 1000.0,
            io_latency_samples: 0,
            suspension_damping_n_s_per_m: 0.0,
            tire_damping_n_s_per_m: 0.0,
            force_lag_s: 0.0002,
            max_duration_s: 3.0,
            spectral_radius: if verdict == Verdict::Stable {
                0.9999
            } else {
                1.000027
            },
            growth_rate_per_s: 0.027,
            e_folding_time_s: Some(37.04),
            growth_over_test: 0.081,
            latency_budget_samples: Some(52),
            verdict,
            message: "the analysis".to_owned(),
        },
        decision,
        allow_unstable: false,
        rig_mode: false,
        warning: None,
    }
}

/// An ABS stop that completed: 36.559 m against an ideal 33.613 m.
fn completed() -> TestSummary {
    let lost_samples = ["rigstack/brake", "rigstack/sensor"]
        .into_iter()
        .map(|t| (t.to_owned(), 0))
        .collect();
    TestSummary {
        summary: Summary {
            scenario: "abs-stop".to_owned(),
            controller: "rule_based",
            surface: "dry",
            reference_mode: "velocity",
            load_transfer: false,
            initial_speed_mps: 27.78,
            stopping_distance_m: Some(36.5589),
            stop_time_s: Some(2.534),
            mean_decel_g: Some(1.16702),
            mean_decel_whole_stop_g: Some(1.0757),
            ideal_stopping_distance_m: Some(33.6126),
            max_slip_above_cutoff: Some(0.16433),
            min_slip_above_cutoff: Some(0.05027),
            wheel_locked_above_cutoff: Some(false),
            wheel_lock_time_s: Some(2.383),
            abs_cycles_per_s: Some(11.0),
            peak_load_transfer_n: None,
            diverged: false,
            ticks: 3433,
            simulated_s: 3.433,
        },
        clock: "lockstep",
        mode: "offline",
        lost_samples,
        deadline_misses: 0,
        safety_trip: None,
        safe_stop: None,
        safe_stop_cause: None,
        safe_state: None,
        sources: Sources::default(),
        recorded_ticks: Some(3433),
        tick_owner: None,
        processes: BTreeMap::new(),
        deaths: Vec::new(),
        swaps: Vec::new(),
        controller_swaps: Vec::new(),
        shadow_comparison: Vec::new(),
        recording_gaps: Vec::new(),
        recording_parts: 1,
        recording_complete: true,
        recording_cost: None,
        no_recording: None,
        command_latency: None,
        run_wall_s: 1.66,
        start_wall_s: Some(0.2),
        real_time_factor: 2.07,
        recording_problem: None,
        log_drops: BTreeMap::new(),
        test_outcome: TestOutcome::Completed,
        incomplete: Vec::new(),
        stopped_by: None,
        cleaned_at_start: None,
        preflight: preflight(Verdict::Stable, "run"),
        recovered: false,
        recovered_from: None,
        error: None,
    }
}

const OUT: &str = "out/abs-stop";

/// The short summary with all of the run's files there.
fn short(s: &TestSummary) -> String {
    short_summary_of(s, Path::new(OUT), Style::Plain, &|_| true)
}

/// The failed run's summary with all of its files there.
fn failed_text(f: &FailedSummary) -> String {
    failed_summary_of(f, Path::new(OUT), Style::Plain, &|_| true)
}

#[test]
fn a_completed_stop_reads_as_about_ten_aligned_lines_with_the_distance_against_the_ideal() {
    let text = short(&completed());
    let expected = "\
test:               abs-stop on dry, controller rule_based (lockstep, offline)
result:             completed (exit 0)
stopping distance:  36.56 m, 108.8 % of the ideal 33.61 m
stop time:          2.534 s
mean deceleration:  1.167 g (fully developed, 80 % to 10 % of the initial speed)
slip above cut-off: 5.0 % to 16.4 %
wheel lock:         no, not above the cut-off speed
lost samples:       0; deadline misses: 0
recording:          out/abs-stop/recording.mcap
summary:            out/abs-stop/summary.json
plot:               out/abs-stop/plot.png
";
    assert_eq!(text, expected);
}

#[test]
fn a_trip_names_its_reason_tick_and_value_and_the_lost_samples_their_topic() {
    let mut s = completed();
    s.clock = "realtime";
    s.test_outcome = TestOutcome::Safety;
    s.safety_trip = Some(SafetyTrip {
        reason: "stale_brake_command",
        tick: 1234,
        value: 0.0523,
    });
    s.summary.wheel_locked_above_cutoff = Some(true);
    s.lost_samples.insert("rigstack/sensor".to_owned(), 7);
    s.lost_samples.insert("rigstack/brake".to_owned(), 2);
    s.deadline_misses = 3;
    let text = short(&s);
    assert!(
        text.contains(
            "\nresult:             safety trip stale_brake_command at tick 1234 (value 0.05230) (exit 3)\n"
        ),
        "{text}"
    );
    assert!(
        text.contains("\nwheel lock:         yes, above the cut-off speed\n"),
        "{text}"
    );
    assert!(
        text.contains(
            "\nlost samples:       9 (rigstack/brake 2, rigstack/sensor 7); deadline misses: 3\n"
        ),
        "{text}"
    );
    assert!(text.starts_with(
        "test:               abs-stop on dry, controller rule_based (realtime, offline)\n"
    ));
}

#[test]
fn a_safe_stop_says_who_and_why_and_an_owners_fail_safe_says_it_was_its_own() {
    let mut s = completed();
    s.test_outcome = TestOutcome::Safety;
    s.safe_stop = Some("emulator".to_owned());
    s.safe_stop_cause = Some("died".to_owned());
    let text = short(&s);
    assert!(
        text.contains("\nresult:             safe stop: emulator died (exit 3)\n"),
        "{text}"
    );
    s.safe_stop = Some("plant".to_owned());
    s.safe_stop_cause = Some("fail_safe:watchdog_lost".to_owned());
    let text = short(&s);
    assert!(
        text.contains(
            "\nresult:             safe stop: plant's own fail-safe (watchdog_lost) (exit 3)\n"
        ),
        "{text}"
    );
}

#[test]
fn an_incomplete_test_says_why_and_that_the_stop_was_not_made() {
    let mut s = completed();
    s.test_outcome = TestOutcome::Incomplete;
    s.incomplete =
        vec!["the stop it was meant to make was not made: the run ended at 8.000 s".to_owned()];
    s.summary.stopping_distance_m = None;
    s.summary.stop_time_s = None;
    s.summary.mean_decel_g = None;
    let text = short(&s);
    let expected = "\
test:               abs-stop on dry, controller rule_based (lockstep, offline)
result:             incomplete (exit 5): the stop it was meant to make was not made: the run ended at 8.000 s
stopping distance:  not made (the ideal stop: 33.61 m)
slip above cut-off: 5.0 % to 16.4 %
wheel lock:         no, not above the cut-off speed
lost samples:       0; deadline misses: 0
recording:          out/abs-stop/recording.mcap
summary:            out/abs-stop/summary.json
plot:               out/abs-stop/plot.png
";
    assert_eq!(text, expected);
}

#[test]
fn a_marginal_preflight_is_shown_and_a_stable_one_is_not() {
    let mut s = completed();
    s.preflight = preflight(Verdict::Marginal, "run_marginal");
    let text = short(&s);
    assert!(
        text.contains(
            "\npreflight:          marginal (spectral radius 1.000027, grows by e in 37.0 s), ran with a warning\n"
        ),
        "{text}"
    );
    assert!(!short(&completed()).contains("preflight"));
}

#[test]
fn a_swap_names_the_controller_that_took_over_and_a_brake_released_and_back_is_no_swap() {
    let mut s = completed();
    let change = |tick, from_slot, to_slot, to: &str| ControllerSwap {
        tick,
        time_s: tick as f64 / 1000.0,
        from_slot,
        to_slot,
        from_controller: "rule_based".to_owned(),
        to_controller: to.to_owned(),
        selected: true,
    };
    // A late command in realtime: released for a tick, then slot 0 again.
    s.controller_swaps = vec![
        change(96, 0, slot::NONE, "released"),
        change(97, slot::NONE, 0, "rule_based"),
    ];
    assert!(short(&s).starts_with(
        "test:               abs-stop on dry, controller rule_based (lockstep, offline)\n"
    ));
    s.controller_swaps.extend([
        change(1800, 0, 1, "slip_regulator"),
        change(2500, 1, slot::NONE, "released"),
        change(2501, slot::NONE, 1, "slip_regulator"),
    ]);
    let text = short(&s);
    assert!(
        text.starts_with(
            "test:               abs-stop on dry, controller rule_based, then slip_regulator from tick 1800 (lockstep, offline)\n"
        ),
        "{text}"
    );
}

#[test]
fn a_set_without_a_logger_lists_only_the_summary_file() {
    let mut s = completed();
    s.no_recording = Some("no logger".to_owned());
    s.recorded_ticks = None;
    let text = short_summary_of(&s, Path::new(OUT), Style::Plain, &|p| {
        p.ends_with("summary.json")
    });
    let expected = "\
test:         abs-stop on dry, controller rule_based (lockstep, offline)
result:       completed (exit 0)
stop:         not known: the set has no logger (recording = false)
lost samples: 0; deadline misses: 0
summary:      out/abs-stop/summary.json
";
    assert_eq!(text, expected);
}

#[test]
fn colour_marks_only_the_result_and_plain_text_has_no_escape() {
    let s = completed();
    let coloured = short_summary_of(&s, Path::new(OUT), Style::Colour, &|_| true);
    assert!(
        coloured.contains("\nresult:             \x1b[1;32mcompleted (exit 0)\x1b[0m\n"),
        "{coloured:?}"
    );
    assert_eq!(coloured.matches('\x1b').count(), 2, "{coloured:?}");
    assert!(!short(&s).contains('\x1b'));
}

#[test]
fn a_failed_run_prints_its_error_and_exit_code_in_the_same_style() {
    let failed = FailedSummary {
        error: "the emulator did not beat READY within 10 s".to_owned(),
        exit_code: 1,
        stopped_by: None,
        scenario: "config/scenarios/abs-stop.toml".to_owned(),
        clock: "lockstep",
        mode: Some("offline"),
        safe_stop: Some("emulator".to_owned()),
        safe_stop_cause: Some("hung".to_owned()),
        processes: BTreeMap::new(),
        deaths: Vec::new(),
        swaps: Vec::new(),
        recording_parts: 1,
        recording_problem: None,
        cleaned_at_start: None,
        run_wall_s: None,
        preflight: None,
    };
    let expected = "\
test:      config/scenarios/abs-stop.toml (lockstep, offline)
result:    failed (exit 1): the emulator did not beat READY within 10 s
safe stop: emulator hung
recording: out/abs-stop/recording.mcap
summary:   out/abs-stop/summary.json
";
    assert_eq!(failed_text(&failed), expected);
    let refused = FailedSummary {
        exit_code: 2,
        error: "scenario x.toml: no such file".to_owned(),
        mode: None,
        safe_stop: None,
        recording_parts: 0,
        ..failed
    };
    assert_eq!(
        failed_text(&refused),
        "\
test:    config/scenarios/abs-stop.toml (lockstep)
result:  refused, bad input (exit 2): scenario x.toml: no such file
summary: out/abs-stop/summary.json
"
    );
}

#[test]
fn a_value_of_unknown_scale_keeps_about_four_significant_digits() {
    assert_eq!(number(0.0523), "0.05230");
    assert_eq!(number(12345.678), "12346");
    assert_eq!(number(1.5), "1.500");
    assert_eq!(number(0.0), "0");
}

/// The abs-stop of [`completed`] whose recording ends at tick 621 (a full
/// disk): the tick owner made the stop.
fn short_recording() -> TestSummary {
    let mut s = completed();
    s.recorded_ticks = Some(622);
    s.sources = Sources {
        ticks: Source::TickOwner,
        stopping_distance_m: Source::TickOwner,
        stop_time_s: Source::TickOwner,
        mean_decel_whole_stop_g: Source::TickOwner,
        mean_decel_g: Source::NotKnown,
        max_slip_above_cutoff: Source::NotKnown,
        min_slip_above_cutoff: Source::NotKnown,
        wheel_locked_above_cutoff: Source::NotKnown,
        wheel_lock_time_s: Source::NotKnown,
        abs_cycles_per_s: Source::NotKnown,
        safe_state: Source::TickOwner,
    };
    s.summary.mean_decel_g = None;
    s.summary.max_slip_above_cutoff = None;
    s.summary.min_slip_above_cutoff = None;
    s.summary.wheel_locked_above_cutoff = None;
    s.test_outcome = TestOutcome::Incomplete;
    s.incomplete = vec!["the recording is incomplete: disk full".to_owned()];
    s
}

#[test]
fn a_short_recording_gives_the_tick_owners_stop_as_its_and_the_slip_and_lock_as_not_known() {
    let s = short_recording();
    let text = short_summary_of(&s, Path::new(OUT), Style::Plain, &|p| {
        !p.ends_with("plot.png")
    });
    let expected = "\
test:               abs-stop on dry, controller rule_based (lockstep, offline)
result:             incomplete (exit 5): the recording is incomplete: disk full
ticks:              3433 run, 622 recorded
stopping distance:  36.56 m, 108.8 % of the ideal 33.61 m (the tick owner's: the recording is short)
stop time:          2.534 s
slip above cut-off: not known (the recording does not hold the stop)
wheel lock:         not known (the recording does not hold the stop)
lost samples:       0; deadline misses: 0
recording:          out/abs-stop/recording.mcap
summary:            out/abs-stop/summary.json
";
    assert_eq!(text, expected);
}

#[test]
fn a_stop_neither_source_knows_is_not_known_and_one_the_tick_owner_did_not_make_is_not_made() {
    let mut s = short_recording();
    s.summary.stopping_distance_m = None;
    s.summary.stop_time_s = None;
    s.sources.stopping_distance_m = Source::NotKnown;
    let text = short(&s);
    assert!(
        text.contains(
            "stopping distance:  not known (the recording is short and does not hold it) \
             (the ideal stop: 33.61 m)\n"
        ),
        "{text}"
    );
    assert!(!text.contains("not made"), "{text}");
    s.sources.stopping_distance_m = Source::TickOwner;
    let text = short(&s);
    assert!(
        text.contains("stopping distance:  not made (the ideal stop: 33.61 m)\n"),
        "{text}"
    );
}

#[test]
fn a_file_that_is_not_there_is_not_named() {
    let text = short_summary_of(&completed(), Path::new(OUT), Style::Plain, &|_| false);
    for key in ["recording:", "summary:", "plot:"] {
        assert!(!text.contains(key), "{key} in {text}");
    }
    let dir = std::env::temp_dir().join(format!("rig-report-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    std::fs::write(dir.join("summary.json"), "{}").expect("summary.json");
    let text = short_summary(&completed(), &dir);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        text.contains(&format!(
            "summary:            {}",
            dir.join("summary.json").display()
        )),
        "{text}"
    );
    assert!(
        !text.contains("plot:") && !text.contains("recording:"),
        "{text}"
    );
}
