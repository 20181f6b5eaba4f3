//! rig ctl status and reset, real-time settings, and the sets with rig-io over CAN.

use std::time::{Duration, Instant};

use rig_msgs::status;
use rig_supervisor::ctl::{self, Request};

use crate::common::workspace_root;

use crate::harness::*;

/// Ticks in the safe state before the reset (1 s).
const SETTLE_TICKS: u64 = 1000;

#[test]
fn rig_ctl_lists_the_set_refuses_a_swap_while_tripped_and_reset_rechecks_before_clearing() {
    // Position mode diverges (Table 1): the watchdog trips on it. The run
    // lasts 30 simulated s, not the scenario's 3, and holds a trip that
    // long, not 1 s, so that it is still on when the three `rig ctl`s below
    // come, however fast lockstep runs.
    let scenarios = tempfile::tempdir().expect("tempdir");
    let text = std::fs::read_to_string(
        workspace_root().join("config/scenarios/position-mode-divergence.toml"),
    )
    .expect("scenario");
    assert!(
        text.contains("max_duration_s = 3.0"),
        "the scenario's length"
    );
    let scenario = scenarios.path().join("position-mode-divergence.toml");
    std::fs::write(
        &scenario,
        text.replacen(
            "max_duration_s = 3.0",
            "max_duration_s = 30.0\nhold_after_trip_s = 30.0",
            1,
        ),
    )
    .expect("scenario written");
    let set = start_file(&scenario, &["--allow-unstable"]);
    let deadline = Instant::now() + Duration::from_secs(120);
    let tripped_by = loop {
        let status = ctl::request(&set.socket, &Request::Status, Duration::from_secs(5))
            .ok()
            .and_then(|r| r.status);
        if let Some(s) = status.filter(|s| s.tripped.is_some()) {
            break s.tick;
        }
        assert!(Instant::now() < deadline, "the watchdog trips");
        std::thread::sleep(Duration::from_millis(5));
    };
    // The reset is judged on the tick it reaches: one right after the trip
    // finds the emulation still diverged and latches it again. A second of
    // simulated time in the safe state (the emulator following the held
    // plate) is what it needs, however fast or slow the machine ticks.
    set.wait_for_tick(tripped_by + SETTLE_TICKS);
    let status = rig_ctl(&set.socket, &["status"]);
    assert!(status.status.success());
    let table = String::from_utf8_lossy(&status.stdout);
    for name in ["logger", "watchdog", "emulator", "brake", "plant"] {
        assert!(table.contains(name), "status lists {name}:\n{table}");
    }
    let swap = rig_ctl(&set.socket, &["swap-abs", "--controller", "slip-regulator"]);
    assert_eq!(
        swap.status.code(),
        Some(1),
        "a swap while tripped is refused"
    );
    let why = String::from_utf8_lossy(&swap.stderr);
    assert!(why.contains("tripped"), "and says why: {why}");
    let reset = rig_ctl(&set.socket, &["reset"]);
    assert!(
        reset.status.success(),
        "reset accepted: {}",
        String::from_utf8_lossy(&reset.stderr)
    );
    let (output, summary, recording, _dir) = set.finish();
    assert_eq!(output.status.code(), Some(3), "a trip exits 3");
    assert!(!summary["safety_trip"].is_null());
    // Held in the safe state, every check passes again, so the reset clears
    // the trip; released, position mode diverges again and trips again.
    let tripped: Vec<u8> = recording.safety.iter().map(|s| s.tripped).collect();
    let first = tripped.iter().position(|&t| t != 0).expect("a trip");
    let cleared = tripped[first..]
        .iter()
        .position(|&t| t == 0)
        .map(|i| i + first);
    let cleared = cleared.expect("the reset cleared the trip once its checks passed");
    assert!(
        tripped[cleared..].contains(&1),
        "and the diverging emulation tripped it again"
    );
}

#[test]
fn real_time_settings_asked_for_in_the_set_are_granted_per_thread_and_reported() {
    let dir = tempfile::tempdir().expect("tempdir");
    let set_file = dir.path().join("set.toml");
    let text = std::fs::read_to_string(workspace_root().join("config/sets/offline.toml"))
        .expect("offline set");
    let text = text.replacen(
        "name = \"emulator\"\nbinary = \"rig-emulator\"\n",
        "name = \"emulator\"\nbinary = \"rig-emulator\"\nrealtime = { sched_fifo_priority = 10, mlockall = true, cpu_affinity = [0] }\n",
        1,
    );
    assert!(text.contains("sched_fifo_priority = 10"));
    std::fs::write(&set_file, text).expect("set written");
    let set = start(
        "velocity-mode-settle",
        &["--processes", set_file.to_str().expect("utf-8 path")],
    );
    let (output, summary, _recording, _dir) = set.finish();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let granted = &summary["processes"]["emulator"]["realtime_granted"];
    let threads = granted["threads"].as_array().expect("threads");
    assert!(!threads.is_empty());
    for t in threads {
        assert_eq!(t["policy"], "SCHED_FIFO", "{t}");
        assert_eq!(t["priority"], 10, "{t}");
        assert_eq!(t["cpus"], serde_json::json!([0]), "{t}");
    }
    assert_eq!(granted["mlocked"], true);
    assert_eq!(
        summary["processes"]["emulator"]["realtime_problems"],
        serde_json::json!([])
    );
    // Nothing asked, nothing changed.
    let plant = &summary["processes"]["plant"]["realtime_granted"]["threads"][0];
    assert_eq!(plant["policy"], "SCHED_OTHER", "{plant}");
}
#[test]
fn the_io_process_over_an_in_memory_can_bus_stands_in_for_the_plant_within_its_tolerances() {
    // The same ABS stop with rig-io (CAN map, cycle, simulated nodes on an
    // in-memory bus) in place of rig-plant. CAN quantises every signal
    // (position 0.1 um, force 1 mN, wheel speed 1e-4 rad/s, pressure
    // 0.01 bar), so the runs differ slightly: the stopping distance may
    // differ by 0.1 % and the stop time by 5 ms; the verdicts not at all.
    let plant = start("abs-stop", &[]);
    let (out, reference, _, _d1) = plant.finish();
    assert!(out.status.success());
    let io = start(
        "abs-stop",
        &["--processes", "config/sets/offline-can-mem.toml"],
    );
    let (out, summary, recording, _d2) = io.finish();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let num = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let (d, d_ref) = (
        num(&summary, "stopping_distance_m"),
        num(&reference, "stopping_distance_m"),
    );
    assert!((d - d_ref).abs() <= 1e-3 * d_ref, "distance {d} vs {d_ref}");
    let (t, t_ref) = (num(&summary, "stop_time_s"), num(&reference, "stop_time_s"));
    assert!((t - t_ref).abs() <= 0.005, "stop time {t} vs {t_ref}");
    assert_eq!(summary["wheel_locked_above_cutoff"], false);
    assert!(summary["safety_trip"].is_null());
    assert_eq!(summary["deadline_misses"], 0);
    assert!(
        summary["processes"]["io"].is_object(),
        "rig-io ran the tick"
    );
    let degraded = recording
        .sensor
        .iter()
        .filter(|f| f.status & status::DEGRADED != 0)
        .count();
    assert_eq!(degraded, 0, "a fault-free bus degrades no tick");
}

#[test]
fn the_rig_set_runs_every_process_with_its_required_settings_and_children_do_not_inherit_the_supervisors()
 {
    let set = start(
        "velocity-mode-settle",
        &["--processes", "config/sets/rig.toml"],
    );
    let (output, summary, _recording, _dir) = set.finish();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(summary["mode"], "rig");
    for (name, policy, priority) in [
        ("emulator", "SCHED_FIFO", 80),
        ("plant", "SCHED_FIFO", 85),
        ("watchdog", "SCHED_FIFO", 70),
        ("brake", "SCHED_FIFO", 60),
        // Asks for no priority: SCHED_OTHER although the supervisor is FIFO.
        ("logger", "SCHED_OTHER", 0),
    ] {
        let p = &summary["processes"][name];
        assert_eq!(p["realtime_problems"], serde_json::json!([]), "{name}: {p}");
        assert_eq!(p["realtime_granted"]["mlocked"], true, "{name}");
        for t in p["realtime_granted"]["threads"]
            .as_array()
            .expect("threads")
        {
            assert_eq!(t["policy"], policy, "{name}: {t}");
            assert_eq!(t["priority"], priority, "{name}: {t}");
        }
    }
}
