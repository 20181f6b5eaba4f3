//! Hot swaps of the ABS controller through rig ctl: a good one, a second binary, one that crashes, one that hangs.

use std::time::{Duration, Instant};

use rig_supervisor::ctl::Request;

use crate::harness::*;

#[test]
fn swapping_to_the_slip_regulator_mid_stop_misses_no_tick_and_the_wheel_never_locks() {
    let set = start("abs-stop", &[]);
    set.wait_for_tick(1);
    set.swap(Some("slip_regulator"), None, &[], MID_STOP_TICK);
    let (output, summary, recording, _dir) = set.finish();
    assert!(
        output.status.success(),
        "stop completes: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let swaps = summary["controller_swaps"].as_array().expect("swaps");
    assert_eq!(swaps.len(), 1, "one switch in the recording: {swaps:?}");
    let swap = &swaps[0];
    assert_eq!(swap["from_controller"], "rule_based");
    assert_eq!(swap["to_controller"], "slip_regulator");
    let tick = swap["tick"].as_u64().expect("tick");
    assert_eq!(
        tick, MID_STOP_TICK,
        "switched at the requested tick boundary"
    );
    assert_eq!(summary["swaps"][0]["outcome"], "active");
    let agreement = summary["swaps"][0]["shadow_valve_agreement"].as_f64();
    assert!(agreement.is_some(), "the shadow was compared: {summary}");
    assert_eq!(summary["deadline_misses"], 0);
    assert!(
        summary["safety_trip"].is_null(),
        "{}",
        summary["safety_trip"]
    );
    assert_eq!(summary["wheel_locked_above_cutoff"], false);
    let max_slip = summary["max_slip_above_cutoff"].as_f64().expect("slip");
    assert!(max_slip < 0.35, "slip bounded (lock is 1.0): {max_slip}");
    assert_eq!(summary["recording_complete"], true);
    assert_every_tick_controlled(&recording);
    // Bumpless: around the switch no pressure step exceeds what the valves
    // can do in one tick (dump 2000 bar/s = 2 bar per 1 ms tick, config).
    let step = max_pressure_step_bar(&recording, tick - 50, tick + 50);
    assert!(
        step <= 2.0 + 1e-9,
        "pressure step at the switch: {step} bar"
    );
}

#[test]
fn a_second_controller_binary_takes_over_mid_stop() {
    let set = start("abs-stop", &[]);
    set.wait_for_tick(1);
    set.swap(Some("abs_next"), None, &[], MID_STOP_TICK);
    let (output, summary, recording, _dir) = set.finish();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let swaps = summary["controller_swaps"].as_array().expect("swaps");
    assert_eq!(swaps.len(), 1, "{swaps:?}");
    assert_eq!(swaps[0]["to_controller"], "external");
    assert_eq!(swaps[0]["tick"].as_u64(), Some(MID_STOP_TICK));
    assert_eq!(summary["wheel_locked_above_cutoff"], false);
    assert_every_tick_controlled(&recording);
}

#[test]
fn a_controller_that_crashes_at_start_leaves_the_active_one_in_control_and_its_slot_reusable() {
    let set = start("abs-stop", &[]);
    set.wait_for_tick(1);
    set.swap(
        None,
        Some(
            rig_testkit::binary("rig-abs-next")
                .to_str()
                .expect("utf-8 path"),
        ),
        &["--fault", "crash-at-start"],
        MID_STOP_TICK,
    );
    // The crashed process left its iceoryx2 node behind (abort after opening
    // its ports); the next swap reuses the slot without manual cleanup.
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let r = set.ask(&Request::Status);
        let swap = r.status.and_then(|s| s.swap).unwrap_or_default();
        if swap.contains("Failed") {
            break;
        }
        assert!(Instant::now() < deadline, "the crash is noticed: {swap}");
        std::thread::sleep(Duration::from_millis(10));
    }
    set.swap(Some("slip_regulator"), None, &[], MID_STOP_TICK + 400);
    let (output, summary, recording, _dir) = set.finish();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(summary["swaps"][0]["outcome"], "failed");
    assert_eq!(
        summary["swaps"][1]["outcome"], "active",
        "{}",
        summary["swaps"]
    );
    let swaps = summary["controller_swaps"].as_array().expect("swaps");
    assert_eq!(swaps.len(), 1, "only the good swap switched: {swaps:?}");
    assert_eq!(swaps[0]["to_controller"], "slip_regulator");
    assert!(summary["safety_trip"].is_null());
    assert_eq!(summary["recording_complete"], true);
    assert_every_tick_controlled(&recording);
}

#[test]
fn a_controller_that_stops_answering_after_the_switch_falls_back_within_the_same_tick() {
    let set = start("abs-stop", &[]);
    set.wait_for_tick(1);
    set.swap(
        None,
        Some(
            rig_testkit::binary("rig-abs-next")
                .to_str()
                .expect("utf-8 path"),
        ),
        &["--fault", "hang-when-active"],
        MID_STOP_TICK,
    );
    let (output, summary, recording, _dir) = set.finish();
    assert!(
        output.status.success(),
        "the stop completes: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(
        summary["swaps"][0]["outcome"], "fell_back",
        "{}",
        summary["swaps"]
    );
    // The hung controller never produced the switch tick's command, so the
    // previous one was applied at that very tick: no tick went uncontrolled.
    let at = |tick: u64| {
        recording
            .safety
            .iter()
            .find(|s| s.tick == tick)
            .map(|s| s.brake_slot)
    };
    assert_eq!(at(MID_STOP_TICK), Some(0), "fallback at the switch tick");
    assert_eq!(summary["deadline_misses"], 0);
    assert!(
        summary["safety_trip"].is_null(),
        "{}",
        summary["safety_trip"]
    );
    assert_eq!(summary["wheel_locked_above_cutoff"], false);
    assert_eq!(summary["recording_complete"], true);
    assert_every_tick_controlled(&recording);
}
