//! Row 10: swaps that cannot start (not executable, a missing controller
//! binary, never READY, still starting when the run ends) fail cleanly, and
//! the next swap works. Row 14: the shadow gate: a shadow that runs another
//! test sequence is refused and retired, and switches with the gate off.
//!
//! In lockstep a swap holds the ticks while its candidate starts and
//! shadows (`services/README.md`, "Brake slots and hot swap"): a ready
//! timeout runs out with the simulated time standing still, and none of
//! these outcomes depends on the machine's pace. What they need of it is
//! that the test's next request reaches the set before the run ends: the
//! long stop leaves some 6000 ticks for that.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use rig_supervisor::ctl::{Request, Response};

use crate::common::{check_mcap, isolation, rig_command, workspace_root};
use crate::harness::{Set, assert_every_tick_controlled};

/// The tick the tests ask for a swap at: the stop (from tick 500) is under
/// way.
const SWAP_AT_TICK: u64 = 600;
/// A tick after the stop was made (about tick 3000), in the long stop's
/// 4 s hold (to about tick 7300).
const STOPPED_TICK: u64 = 3500;

/// Files a test makes: scenarios, sets, scripts.
struct Files {
    dir: tempfile::TempDir,
}

impl Files {
    fn new() -> Files {
        Files {
            dir: tempfile::tempdir().expect("tempdir"),
        }
    }

    fn write(&self, name: &str, text: &str, mode: u32) -> PathBuf {
        use std::os::unix::fs::PermissionsExt;
        let path = self.dir.path().join(name);
        std::fs::write(&path, text).expect("write");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).expect("chmod");
        path
    }

    /// abs-stop with a 4 s hold after the stop, so that a failed swap and
    /// the next one both fit in the run on a slow machine; at `pressure_bar`.
    fn scenario(&self, name: &str, pressure_bar: f64) -> PathBuf {
        let text = read("config/scenarios/abs-stop.toml");
        let text = replaced(&text, "hold_after_stop_s = 0.3", "hold_after_stop_s = 4.0");
        let text = replaced(&text, "max_duration_s = 8.0", "max_duration_s = 12.0");
        let text = replaced(
            &text,
            "pressure_bar = 120.0",
            &format!("pressure_bar = {pressure_bar:.1}"),
        );
        self.write(name, &text, 0o644)
    }

    /// config/sets/offline.toml with `extra` appended.
    fn set(&self, extra: &str) -> PathBuf {
        let text = format!("{}\n{extra}\n", read("config/sets/offline.toml"));
        self.write("set.toml", &text, 0o644)
    }

    /// A braking-controller binary configured for another test: rig-brake
    /// on `scenario` instead of the run's (the same stop at another supply
    /// pressure).
    fn other_test_controller(&self, scenario: &Path) -> PathBuf {
        let brake = rig_testkit::binary("rig-brake");
        let script = format!(
            "#!/bin/sh\n# rig-brake on another test's scenario\nswap=0\nfor a in \"$@\"; do\n  shift\n  if [ \"$swap\" = 1 ]; then set -- \"$@\" '{}'; swap=0; continue; fi\n  [ \"$a\" = \"--scenario\" ] && swap=1\n  set -- \"$@\" \"$a\"\ndone\nexec '{}' \"$@\"\n",
            scenario.display(),
            brake.display()
        );
        self.write("other-test-brake", &script, 0o755)
    }
}

fn read(relative: &str) -> String {
    std::fs::read_to_string(workspace_root().join(relative)).expect("read")
}

fn replaced(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "`{from}` in the file");
    text.replacen(from, to, 1)
}

/// `rig test SCENARIO` (a path) under the harness's `Set`, with the process
/// set `set` (default: offline).
fn start(scenario: &Path, set: Option<&Path>) -> Set {
    let ipc = isolation("sf");
    let socket = PathBuf::from(format!("{}.sock", ipc.root.trim_end_matches('/')));
    let out = tempfile::tempdir().expect("tempdir");
    let mut command = rig_command();
    command
        .arg("test")
        .arg(scenario)
        .arg("--out")
        .arg(out.path())
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .arg("--ctl-socket")
        .arg(&socket)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if let Some(set) = set {
        command.arg("--processes").arg(set);
    }
    let child = command.spawn().expect("rig starts");
    Set {
        child,
        ipc,
        socket,
        out,
    }
}

/// Asks for a swap as soon as possible and returns the answer, accepted or
/// not.
fn ask_swap(set: &Set, controller: Option<&str>, binary: Option<&Path>) -> Response {
    set.ask(&Request::SwapAbs {
        controller: controller.map(str::to_owned),
        binary: binary.map(Path::to_owned),
        args: Vec::new(),
        at_tick: None,
    })
}

/// Waits until `rig ctl status` shows the newest swap with `outcome` (its
/// Debug name, e.g. "Failed"); returns that line.
fn wait_for_swap(set: &Set, outcome: &str) -> String {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let swap = set
            .ask(&Request::Status)
            .status
            .and_then(|s| s.swap)
            .unwrap_or_default();
        if swap.contains(&format!(": {outcome} (")) {
            return swap;
        }
        assert!(
            Instant::now() < deadline,
            "the swap never became {outcome}: {swap}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The next swap after a failed one: slip_regulator, accepted.
fn swap_to_slip_regulator(set: &Set) {
    let r = ask_swap(set, Some("slip_regulator"), None);
    assert!(r.ok, "the next swap is accepted: {}", r.message);
}

/// The swap's candidate (`brake-swap1`) was retired: killed by the supervisor.
fn assert_candidate_retired(summary: &serde_json::Value) {
    let exit = summary["processes"]["brake-swap1"]["exit"]
        .as_str()
        .unwrap_or_default();
    assert!(
        exit.contains("SIGKILL"),
        "the candidate was retired: {exit}"
    );
}

/// The run ended normally (exit 0, summary and recording complete, every
/// tick controlled) with `swaps[0]` as `first` and the next swap, to
/// slip_regulator, the one switch; returns `swaps[0]` and the summary.
fn assert_failed_then_switched(set: Set, first: &str) -> (serde_json::Value, serde_json::Value) {
    let (output, summary, recording, dir) = set.finish();
    assert_eq!(
        output.status.code(),
        Some(0),
        "the run ends normally: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    // The official reader sees the one switch too.
    let (code, report, stderr) = check_mcap(&dir.path().join("recording.mcap"), false);
    assert_eq!(code, 0, "{stderr}");
    let read_swaps = report["swaps"].as_array().map_or(0, Vec::len);
    assert_eq!(read_swaps, 1, "{}", report["swaps"]);
    let swaps = summary["swaps"].as_array().expect("swaps");
    assert_eq!(swaps.len(), 2, "{swaps:?}");
    assert_eq!(swaps[0]["outcome"], first, "{}", swaps[0]);
    assert_eq!(swaps[1]["outcome"], "active", "{}", swaps[1]);
    let switched = summary["controller_swaps"].as_array().expect("switches");
    assert_eq!(
        switched.len(),
        1,
        "only the good swap switched: {switched:?}"
    );
    assert_eq!(switched[0]["to_controller"], "slip_regulator");
    assert!(
        summary["safety_trip"].is_null(),
        "{}",
        summary["safety_trip"]
    );
    assert_eq!(summary["recording_complete"], true);
    assert_every_tick_controlled(&recording);
    (swaps[0].clone(), summary)
}

#[test]
fn a_swap_to_a_file_that_is_not_executable_fails_at_once_and_the_next_swap_switches() {
    let files = Files::new();
    let scenario = files.scenario("long-stop.toml", 120.0);
    let not_a_program = files.write("not-a-program", "just text\n", 0o644);
    let set = start(&scenario, None);
    set.wait_for_tick(SWAP_AT_TICK);
    let r = ask_swap(&set, None, Some(&not_a_program));
    assert!(
        !r.ok && r.message.contains("swap-abs failed") && r.message.contains("not executable"),
        "the answer says the swap failed and why: {}",
        r.message
    );
    swap_to_slip_regulator(&set);
    let (failed, _) = assert_failed_then_switched(set, "failed");
    let message = failed["message"].as_str().unwrap_or_default();
    assert!(message.contains("not executable"), "{message}");
}

#[test]
fn a_swap_to_a_controller_whose_binary_is_missing_fails_at_once_and_the_next_swap_switches() {
    let files = Files::new();
    let scenario = files.scenario("long-stop.toml", 120.0);
    // There at the start (a set may be checked for its binaries then), gone
    // by the swap: uninstalled, or a path on a disk that went away.
    let binary = files.dir.path().join("rig-brake-uninstalled");
    std::os::unix::fs::symlink(rig_testkit::binary("rig-brake"), &binary).expect("symlink");
    let set_file = files.set(&format!(
        "[controllers.missing]\nbinary = \"{}\"",
        binary.display()
    ));
    let set = start(&scenario, Some(&set_file));
    set.wait_for_tick(SWAP_AT_TICK);
    std::fs::remove_file(&binary).expect("uninstall");
    let r = ask_swap(&set, Some("missing"), None);
    assert!(
        !r.ok && r.message.contains("swap-abs failed") && r.message.contains("not found"),
        "the answer says the swap failed and why: {}",
        r.message
    );
    swap_to_slip_regulator(&set);
    let (failed, _) = assert_failed_then_switched(set, "failed");
    assert_eq!(failed["controller"], "missing");
    let message = failed["message"].as_str().unwrap_or_default();
    assert!(
        message.contains("rig-brake-uninstalled not found"),
        "{message}"
    );
}

#[test]
fn a_swapped_in_controller_that_never_beats_ready_is_retired_after_the_ready_timeout_and_the_next_swap_switches()
 {
    let files = Files::new();
    let scenario = files.scenario("long-stop.toml", 120.0);
    // The timeout holds for the next swap's candidate too, a debug
    // rig-brake that must beat READY within it: 1 s was too short for one
    // starting on a loaded machine (it failed as well, and nothing
    // switched); 4 s leaves it twenty times what it needs idle.
    let set_file = files.set("[swap]\nready_timeout_s = 4.0");
    let sleeper = files.write("sleeper", "#!/bin/sh\nexec sleep 600\n", 0o755);
    let set = start(&scenario, Some(&set_file));
    set.wait_for_tick(SWAP_AT_TICK);
    let r = ask_swap(&set, None, Some(&sleeper));
    assert!(r.ok, "it starts: {}", r.message);
    let status = wait_for_swap(&set, "Failed");
    assert!(status.contains("not READY"), "status says why: {status}");
    swap_to_slip_regulator(&set);
    let (failed, summary) = assert_failed_then_switched(set, "failed");
    let message = failed["message"].as_str().unwrap_or_default();
    assert!(
        message.contains("not READY within the ready timeout of 4 s"),
        "{message}"
    );
    assert_candidate_retired(&summary);
}

#[test]
fn a_swapped_in_controller_still_starting_when_the_run_ends_fails_and_the_run_ends_normally() {
    // In lockstep the ticks wait for a starting candidate, so the run ends
    // while it starts only when the operator stops it (and the ready
    // timeout, 10 minutes here, cannot end the swap first): after the stop
    // was made, in the 4 s hold of the long stop.
    let files = Files::new();
    let scenario = files.scenario("long-stop.toml", 120.0);
    let set_file = files.set("[swap]\nready_timeout_s = 600.0");
    let sleeper = files.write("sleeper", "#!/bin/sh\nexec sleep 600\n", 0o755);
    let set = start(&scenario, Some(&set_file));
    set.wait_for_tick(STOPPED_TICK);
    let r = ask_swap(&set, None, Some(&sleeper));
    assert!(r.ok, "it starts: {}", r.message);
    wait_for_swap(&set, "InProgress");
    let stop = set.ask(&Request::Stop);
    assert!(stop.ok, "stop: {}", stop.message);
    let (output, summary, recording, _dir) = set.finish();
    assert_eq!(
        output.status.code(),
        Some(0),
        "the run ends normally: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let swap = &summary["swaps"][0];
    assert_eq!(swap["outcome"], "failed", "{swap}");
    let message = swap["message"].as_str().unwrap_or_default();
    assert!(
        message.contains("the run ended before the switch"),
        "{message}"
    );
    assert!(
        summary["controller_swaps"]
            .as_array()
            .is_some_and(Vec::is_empty)
    );
    assert_candidate_retired(&summary);
    assert_eq!(summary["recording_complete"], true);
    assert_every_tick_controlled(&recording);
}

#[test]
fn a_shadow_running_another_test_sequence_is_refused_with_its_agreement_and_retired_and_the_next_swap_switches()
 {
    let files = Files::new();
    let scenario = files.scenario("long-stop.toml", 120.0);
    let other = files.scenario("long-stop-60bar.toml", 60.0);
    let controller = files.other_test_controller(&other);
    let set = start(&scenario, None);
    set.wait_for_tick(SWAP_AT_TICK);
    let r = ask_swap(&set, None, Some(&controller));
    assert!(r.ok, "it starts: {}", r.message);
    let status = wait_for_swap(&set, "Refused");
    assert!(status.contains("sequence agreement 0.000"), "{status}");
    swap_to_slip_regulator(&set);
    let (refused, summary) = assert_failed_then_switched(set, "refused");
    assert_eq!(refused["whole_shadow_sequence_agreement"], 0.0, "{refused}");
    assert_eq!(
        refused["gate_window"]["sequence_agreement"], 0.0,
        "the refusal's window: {refused}"
    );
    assert_eq!(refused["gate_window"]["ticks"], 100, "{refused}");
    assert!(
        refused["shadow_ticks_compared"].as_u64() >= Some(100),
        "{refused}"
    );
    assert_candidate_retired(&summary);
}

#[test]
fn with_the_sequence_gate_off_a_shadow_running_another_test_sequence_switches() {
    let files = Files::new();
    let scenario = files.scenario("long-stop.toml", 120.0);
    let other = files.scenario("long-stop-60bar.toml", 60.0);
    let controller = files.other_test_controller(&other);
    let set_file = files.set("[swap]\nmin_sequence_agreement = 0.0");
    let set = start(&scenario, Some(&set_file));
    set.wait_for_tick(SWAP_AT_TICK);
    let r = ask_swap(&set, None, Some(&controller));
    assert!(r.ok, "it starts: {}", r.message);
    let (output, summary, recording, _dir) = set.finish();
    assert_eq!(
        output.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let swap = &summary["swaps"][0];
    assert_eq!(swap["outcome"], "active", "{swap}");
    assert_eq!(swap["whole_shadow_sequence_agreement"], 0.0, "{swap}");
    assert_eq!(swap["gate_window"]["sequence_agreement"], 0.0, "{swap}");
    assert_eq!(swap["min_sequence_agreement"], 0.0);
    let switched = summary["controller_swaps"].as_array().expect("switches");
    assert_eq!(switched.len(), 1, "{switched:?}");
    assert_eq!(switched[0]["to_slot"], 1);
    assert_every_tick_controlled(&recording);
}
