//! Hot swaps of the ABS controller through rig ctl: a good one, a second
//! binary, one that crashes, one that hangs; and a lockstep swap made twice,
//! once with the machine loaded, bit for bit the same.
//!
//! Lockstep swaps hold the ticks for the candidate's start and shadow, so a
//! swap asked for at tick N switches at N however slow the machine. What
//! these tests still need of the machine's pace is that a request reaches
//! the set before its join tick (N less `JOIN_LEAD_TICKS`): each is asked at
//! least 1000 ticks ahead of it, and a switch that is late says where the
//! request reached the set.

use std::time::{Duration, Instant};

use rig_supervisor::ctl::Request;
use rig_supervisor::supervisor::JOIN_LEAD_TICKS;

use crate::harness::*;

/// The first swap of the crash test, well before the mid-stop one it
/// leaves room for.
const EARLY_SWAP_TICK: u64 = 700;

/// The swap record's join and switch ticks, and where the request reached
/// the set, for messages.
fn switch_of(summary: &serde_json::Value, i: usize) -> (Option<u64>, Option<u64>, String) {
    let swap = &summary["swaps"][i];
    (
        swap["join_tick"].as_u64(),
        swap["switch_tick"].as_u64(),
        format!(
            "swap {i}: asked at tick {} for tick {}, joined at {}, switched at {}",
            swap["requested_at_tick"],
            swap["requested_switch_tick"],
            swap["join_tick"],
            swap["switch_tick"]
        ),
    )
}

#[test]
fn swapping_to_the_slip_regulator_mid_stop_misses_no_tick_and_the_wheel_never_locks() {
    let (summary, recording) = lockstep_swap_run();
    let swaps = summary["controller_swaps"].as_array().expect("swaps");
    assert_eq!(swaps.len(), 1, "one switch in the recording: {swaps:?}");
    let swap = &swaps[0];
    assert_eq!(swap["from_controller"], "rule_based");
    assert_eq!(swap["to_controller"], "slip_regulator");
    let tick = swap["tick"].as_u64().expect("tick");
    let (join, switch, what) = switch_of(&summary, 0);
    assert_eq!(
        tick, MID_STOP_TICK,
        "switched at the requested tick boundary: {what}"
    );
    assert_eq!(switch, Some(MID_STOP_TICK), "{what}");
    assert_eq!(
        join,
        Some(MID_STOP_TICK - JOIN_LEAD_TICKS),
        "the candidate started with the ticks held before its join tick: {what}"
    );
    assert_eq!(summary["swaps"][0]["outcome"], "active");
    let record = &summary["swaps"][0];
    let agreement = record["whole_shadow_valve_agreement"].as_f64();
    assert!(agreement.is_some(), "the shadow was compared: {record}");
    // Held before the switch tick, the gate judged the newest shadow ticks
    // up to the one before it, and passed them.
    let window = &record["gate_window"];
    assert_eq!(window["ticks"], 100, "{record}");
    assert_eq!(
        window["last_tick"].as_u64(),
        Some(MID_STOP_TICK - 1),
        "{record}"
    );
    assert!(
        window["sequence_agreement"].as_f64() >= record["min_sequence_agreement"].as_f64(),
        "{record}"
    );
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
    let (summary, recording) = lockstep_swap_run_to("abs_next");
    let swaps = summary["controller_swaps"].as_array().expect("swaps");
    assert_eq!(swaps.len(), 1, "{swaps:?}");
    assert_eq!(swaps[0]["to_controller"], "external");
    let (_, _, what) = switch_of(&summary, 0);
    assert_eq!(swaps[0]["tick"].as_u64(), Some(MID_STOP_TICK), "{what}");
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
        EARLY_SWAP_TICK,
    );
    // The crashed process left its iceoryx2 node behind (abort after opening
    // its ports); the next swap reuses the slot without manual cleanup. It
    // crashes while the ticks are held before tick 550: the next swap is
    // asked for 1100 ticks later.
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
    set.swap(Some("slip_regulator"), None, &[], MID_STOP_TICK);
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
    let (_, _, what) = switch_of(&summary, 1);
    assert_eq!(swaps[0]["tick"].as_u64(), Some(MID_STOP_TICK), "{what}");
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

/// A lockstep swap to the slip regulator at [`MID_STOP_TICK`], asked for
/// once the run is going: the summary and the recording. The offline set
/// with its lockstep hang limits out of the way: on a machine loaded far
/// past this test's own load a lockstep process can be silent for the
/// default 2 s, and a hang is not what the test is about.
fn lockstep_swap_run() -> (serde_json::Value, rig_recording::Recording) {
    lockstep_swap_run_to("slip_regulator")
}

/// [`lockstep_swap_run`] to `controller`.
fn lockstep_swap_run_to(controller: &str) -> (serde_json::Value, rig_recording::Recording) {
    let dir = tempfile::tempdir().expect("tempdir");
    let text =
        std::fs::read_to_string(crate::common::workspace_root().join("config/sets/offline.toml"))
            .expect("the offline set");
    let mode = "mode = \"offline\"\n";
    assert!(text.contains(mode), "the offline set names its mode");
    let text = text.replacen(
        mode,
        &format!("{mode}hang = {{ realtime_ms = 250, lockstep_ms = 600000 }}\n"),
        1,
    );
    let set_file = dir.path().join("offline-no-lockstep-hang.toml");
    std::fs::write(&set_file, text).expect("write the set");
    let set_arg = set_file.display().to_string();
    let set = start("abs-stop", &["--processes", &set_arg]);
    set.wait_for_tick(1);
    set.swap(Some(controller), None, &[], MID_STOP_TICK);
    let (output, summary, recording, _dir) = set.finish();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    (summary, recording)
}

#[test]
fn a_lockstep_swap_lands_at_the_tick_asked_for_and_the_run_is_the_same_bit_for_bit_on_a_loaded_machine()
 {
    let quiet = lockstep_swap_run();
    let loaded = {
        let _load = MachineLoad::start();
        lockstep_swap_run()
    };
    for (summary, _) in [&quiet, &loaded] {
        let (join, switch, what) = switch_of(summary, 0);
        assert_eq!(switch, Some(MID_STOP_TICK), "{what}");
        assert_eq!(join, Some(MID_STOP_TICK - JOIN_LEAD_TICKS), "{what}");
        assert_eq!(summary["swaps"][0]["outcome"], "active");
        assert_eq!(
            summary["controller_swaps"][0]["tick"].as_u64(),
            Some(MID_STOP_TICK),
            "the recording shows the switch there too"
        );
    }
    let ((a, ra), (b, rb)) = (&quiet, &loaded);
    // The results and the swap's record; not its wall times, nor the tick
    // the request happened to reach the set at.
    for key in [
        "test_outcome",
        "stopping_distance_m",
        "stop_time_s",
        "mean_decel_g",
        "mean_decel_whole_stop_g",
        "max_slip_above_cutoff",
        "min_slip_above_cutoff",
        "wheel_locked_above_cutoff",
        "wheel_lock_time_s",
        "abs_cycles_per_s",
        "ticks",
        "deadline_misses",
        "safety_trip",
        "controller_swaps",
        "shadow_comparison",
    ] {
        assert_eq!(a[key], b[key], "{key}");
    }
    for key in [
        "join_tick",
        "switch_tick",
        "shadow_ticks_compared",
        "whole_shadow_valve_agreement",
        "whole_shadow_sequence_agreement",
        "gate_window",
        "outcome",
    ] {
        assert_eq!(a["swaps"][0][key], b["swaps"][0][key], "swaps[0].{key}");
    }
    // Every frame and every command, both slots', bit for bit.
    assert_same_messages("sensor frames", &ra.sensor, &rb.sensor);
    assert_same_messages("actuator commands", &ra.actuator, &rb.actuator);
    assert_same_messages("emulator states", &ra.emulator, &rb.emulator);
    assert_same_messages("safety states", &ra.safety, &rb.safety);
    assert_same_messages("selections", &ra.brake_select, &rb.brake_select);
    let (brake_a, brake_b) = (brake_by_tick(ra), brake_by_tick(rb));
    assert!(
        brake_a
            .iter()
            .any(|c| c.slot == 1 && c.tick < MID_STOP_TICK),
        "the shadow's commands are recorded"
    );
    assert_same_messages("brake commands", &brake_a, &brake_b);
    let (sequence_a, sequence_b) = (sequence_by_tick(ra), sequence_by_tick(rb));
    assert_same_messages("sequence states", &sequence_a, &sequence_b);
}
