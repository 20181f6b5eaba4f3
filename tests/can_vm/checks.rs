//! The guest's own checks and benchmarks, and the parsers of its output.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use rig_can::RigMessage;
use rig_can::rig::ValveCommand;
use rig_msgs::ValveState;

use crate::guest::*;
use crate::runs::*;

#[test]
fn every_expected_check_passes_inside_the_socketcan_guest() {
    let run = guest();
    let mut problems = Vec::new();
    for name in expected_checks() {
        match run.checks.get(name) {
            None => problems.push(format!("{name}: not reported")),
            Some(Some(reason)) => problems.push(format!("{name}: {reason}")),
            Some(None) => {}
        }
    }
    assert!(
        problems.is_empty(),
        "guest checks failed:\n  {}\n{}",
        problems.join("\n  "),
        run.failure_context()
    );
}

#[test]
fn the_guest_reports_no_failed_check_and_exits_zero() {
    let run = guest();
    let failed: Vec<String> = run
        .checks
        .iter()
        .filter_map(|(name, r)| r.as_ref().map(|why| format!("{name}: {why}")))
        .collect();
    assert!(
        failed.is_empty(),
        "failed: {failed:?}\n{}",
        run.failure_context()
    );
    assert!(
        run.console.contains("VM_TESTS_RC=0"),
        "no VM_TESTS_RC=0\n{}",
        run.failure_context()
    );
    assert_eq!(run.run_vm_status, Some(0), "{}", run.failure_context());
}

/// rig-vcan-check's own line: the raw vcan figures, the baseline for the I/O process's.
fn vcan_bench(run: &GuestRun) -> (String, serde_json::Value) {
    run.bench_json
        .iter()
        .find_map(|line| {
            let v: serde_json::Value = serde_json::from_str(line).ok()?;
            (v["interface"] == "vcan0").then(|| (line.clone(), v))
        })
        .unwrap_or_else(|| {
            panic!(
                "no rig-vcan-check BENCH_JSON in {:?}\n{}",
                run.bench_json,
                run.failure_context()
            )
        })
}

#[test]
fn the_vcan_bench_in_the_guest_reports_positive_frame_rates() {
    let (_, v) = vcan_bench(guest());
    assert!(v["frames"].as_u64().is_some_and(|n| n > 0), "{v}");
    for key in [
        "write_read_frames_per_s",
        "round_trips_per_s",
        "one_way_frames_per_s",
    ] {
        let rate = v[key].as_f64().unwrap_or(0.0);
        assert!(rate > 0.0 && rate.is_finite(), "{key} = {rate} in {v}");
    }
    eprintln!("can_vm: vcan bench in the guest: {v}");
}

#[test]
fn files_the_guest_writes_to_its_out_directory_arrive_on_the_host() {
    let run = guest();
    let path = run.out_path("vcan-bench.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}\n{}", path.display(), run.failure_context()));
    let (line, _) = vcan_bench(run);
    assert_eq!(
        text.trim_end(),
        line,
        "the extracted file differs from what the guest printed"
    );
}

/// The I/O process's figures from one run: frames on the bus per wall second, CPU per tick,
/// SYNC to sensor frame (rig-io's `--stats-json`): the run's ticks alone (a session's idle
/// ticks are under `can.idle`), over the run's wall time.
fn io_figures(bench: &serde_json::Value) -> BTreeMap<&'static str, f64> {
    let io = &bench["io"];
    let can = &io["can"];
    let frames = u64_of(&can["frames_sent"], "frames_sent")
        + u64_of(&can["frames_received"], "frames_received");
    let wall_s = f64_of(&io["wall_s"], "wall_s");
    let ticks = f64_of(&can["ticks"], "can.ticks");
    let latency = &can["sync_to_frame_us"];
    BTreeMap::from([
        ("frames_per_s", frames as f64 / wall_s),
        ("ticks_per_s", ticks / wall_s),
        (
            "cpu_us_per_tick",
            f64_of(&io["cpu_us_per_tick"], "cpu_us_per_tick"),
        ),
        ("sync_to_frame_p50_us", f64_of(&latency["p50"], "p50")),
        ("sync_to_frame_p99_us", f64_of(&latency["p99"], "p99")),
        ("sync_to_frame_max_us", f64_of(&latency["max"], "max")),
    ])
}

#[test]
fn the_io_benchmark_figures_from_the_guest_are_positive_and_consistent() {
    let run = guest();
    let (_, vcan) = vcan_bench(run);
    for name in ["io_lockstep", "io_realtime"] {
        let bench = run.bench(name);
        let figures = io_figures(&bench);
        for (key, value) in &figures {
            assert!(
                value.is_finite() && *value > 0.0,
                "{name} {key} = {value} in {bench}"
            );
        }
        assert!(
            figures["sync_to_frame_p50_us"] <= figures["sync_to_frame_p99_us"]
                && figures["sync_to_frame_p99_us"] <= figures["sync_to_frame_max_us"] + 1.0,
            "{name}: percentiles in order: {figures:?}"
        );
        let can = &bench["io"]["can"];
        assert_eq!(
            can["sync_to_frame_us"]["count"], can["ticks"],
            "{name}: one SYNC-to-frame time per tick"
        );
        let idle = &can["idle"];
        assert_eq!(
            idle["sync_to_frame_us"]["count"], idle["ticks"],
            "{name}: one SYNC-to-frame time per idle tick"
        );
        // Eight frames a tick: SYNC and two RPDOs out, five TPDOs in.
        let per_tick = figures["frames_per_s"] / figures["ticks_per_s"];
        assert!(
            (7.5..=8.5).contains(&per_tick),
            "{name}: {per_tick} frames per tick"
        );
        let idle_ticks = u64_of(&idle["ticks"], "idle.ticks");
        if name == "io_lockstep" {
            // A lockstep session idles without ticking; the run ended on its own, so the bus
            // saw one tick more than the owner: the run-complete frame, which has no commands.
            assert_eq!(idle_ticks, 0, "{name}: idle ticks in lockstep: {can}");
            assert_eq!(
                u64_of(&can["ticks"], "can.ticks"),
                u64_of(&bench["io"]["ticks"], "ticks") + 1,
                "{name}: the bus's ticks are the owner's and the run-complete frame"
            );
        } else {
            // In realtime rig-io cycles the bus while idle too, eight frames a tick.
            assert!(
                idle_ticks > 0,
                "{name}: no idle ticks in a realtime session: {can}"
            );
            let idle_frames = u64_of(&idle["frames_sent"], "idle.frames_sent")
                + u64_of(&idle["frames_received"], "idle.frames_received");
            let idle_per_tick = idle_frames as f64 / idle_ticks as f64;
            assert!(
                (7.5..=8.5).contains(&idle_per_tick),
                "{name}: {idle_per_tick} frames per idle tick"
            );
        }
        eprintln!(
            "can_vm: BENCH {name}: {:.0} frames/s ({:.0} ticks/s), {:.0} us CPU per tick, \
             SYNC->frame p50 {:.0} us p99 {:.0} us max {:.0} us",
            figures["frames_per_s"],
            figures["ticks_per_s"],
            figures["cpu_us_per_tick"],
            figures["sync_to_frame_p50_us"],
            figures["sync_to_frame_p99_us"],
            figures["sync_to_frame_max_us"],
        );
    }
    eprintln!(
        "can_vm: BENCH raw vcan baseline (rig-vcan-check): {:.0} write+read frames/s, {:.0} \
         round trips/s, {:.0} one-way frames/s",
        f64_of(&vcan["write_read_frames_per_s"], "write_read"),
        f64_of(&vcan["round_trips_per_s"], "round_trips"),
        f64_of(&vcan["one_way_frames_per_s"], "one_way"),
    );
}

#[test]
fn rig_vcan_check_on_a_kernel_without_can_fails_naming_eafnosupport() {
    // The host has no AF_CAN; if it ever gets one, /proc/net/can exists and this test has to
    // be rewritten rather than silently pass.
    assert!(
        !Path::new("/proc/net/can").exists(),
        "this host kernel has CAN now: test rig-vcan-check on the host directly"
    );
    for args in [
        &["selftest", "--interface", "vcan0"][..],
        &["bench", "--frames", "10"][..],
    ] {
        let out = Command::new(rig_testkit::binary("rig-vcan-check"))
            .args(args)
            .output()
            .expect("rig-vcan-check starts");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(3), "{args:?}: {stderr}");
        assert!(stderr.contains("EAFNOSUPPORT"), "{args:?}: {stderr}");
        assert!(
            out.stdout.is_empty(),
            "{args:?} printed results without CAN: {:?}",
            out.stdout
        );
    }
}

#[test]
fn check_lines_parse_into_ok_and_failed_checks() {
    let checks = parse_checks(
        "noise\nCHECK a ok\nCHECK b FAIL exit 1: boom\nCHECK a FAIL later\nCHECK c ok\r\nCHECKX d ok\n",
    );
    assert_eq!(checks.get("a"), Some(&Some("FAIL later".to_owned())));
    assert_eq!(checks.get("b"), Some(&Some("FAIL exit 1: boom".to_owned())));
    assert_eq!(
        checks.get("c"),
        Some(&None),
        "a CRLF line end is not part of the verdict"
    );
    assert!(!checks.contains_key("d"));
}

#[test]
fn candump_log_lines_parse_into_standard_extended_and_error_frames() {
    let f = parse_candump_line("(1797092561.252936) vcan0 203#0000000000000001").expect("frame");
    assert_eq!((f.id, f.extended, f.dlc), (0x203, false, 8));
    assert_eq!(f.data[7], 1);
    let f = parse_candump_line("(1.000001) vcan0 080#01").expect("frame");
    assert_eq!((f.id, f.dlc, f.data[0]), (0x80, 1, 1));
    let f = parse_candump_line("(1.000001) vcan0 12345678#AB").expect("frame");
    assert_eq!((f.id, f.extended), (0x1234_5678, true));
    let f = parse_candump_line("(1.000001) vcan0 20000088#0000000000000000").expect("frame");
    assert_eq!(f.kind, rig_can::FrameKind::Error);
    assert_eq!(f.id, 0x88);
    for bad in [
        "",
        "vcan0 203#00",
        "(1.0) vcan0 203#0",
        "(1.0) vcan0 2033#00",
        "(1.0) vcan0 203#R",
        "(1.0) vcan0 203#000000000000000000",
    ] {
        assert_eq!(parse_candump_line(bad), None, "{bad:?}");
    }
    // What rig-io sends, through the log format and back, decodes as the same message.
    let map = rig_map();
    let valves = ValveCommand {
        valves: ValveState::Dump,
        estop: true,
        dyno_inertia: true,
        supply_pressure_bar: 0.0,
        pressure_demand_bar: None,
        sync_counter: 7,
    };
    let frame = map.encode_valves(&valves).expect("encodes").frame;
    let hex: String = frame.payload().iter().map(|b| format!("{b:02X}")).collect();
    let line = format!("(1.000000) vcan0 {:03X}#{hex}", frame.id);
    let back = parse_candump_line(&line).expect("parses");
    assert_eq!(back, frame);
    assert_eq!(map.decode(&back), Ok(RigMessage::Valves(valves)));
}
