//! The supervised process set under `rig test`, driven through `rig ctl`:
//! hot swaps of the ABS controller (good, crashing, hanging), a killed
//! logger, a killed emulator. All in lockstep, each with its own iceoryx2
//! prefix, root and control socket.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use rig_msgs::{slot, status};
use rig_node::ipc::IpcSettings;
use rig_recording::Recording;
use rig_supervisor::ctl::{self, Request, Response};

mod common;

use common::{check_mcap, rig_command, shm_leftovers, workspace_root};

/// The ABS stop brakes from tick 500 (0.5 s) to about tick 3000; the middle
/// of the stop, where the tests switch controllers.
const MID_STOP_TICK: u64 = 1800;

struct Set {
    child: Child,
    ipc: IpcSettings,
    socket: PathBuf,
    out: tempfile::TempDir,
}

fn start(scenario: &str, extra: &[&str]) -> Set {
    let ipc = common::isolation("sv");
    let socket = PathBuf::from(format!("{}.sock", ipc.root.trim_end_matches('/')));
    let out = tempfile::tempdir().expect("tempdir");
    let child = rig_command()
        .args([
            "test",
            &format!("config/scenarios/{scenario}.toml"),
            "--out",
        ])
        .arg(out.path())
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .arg("--ctl-socket")
        .arg(&socket)
        .args(extra)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig starts");
    Set {
        child,
        ipc,
        socket,
        out,
    }
}

impl Set {
    fn ask(&self, request: &Request) -> Response {
        ctl::request(&self.socket, request, Duration::from_secs(5)).expect("supervisor answers")
    }

    /// Waits (polling `status`) until the set has reached `tick`.
    fn wait_for_tick(&self, tick: u64) {
        let deadline = Instant::now() + Duration::from_secs(120);
        loop {
            if let Ok(r) = ctl::request(&self.socket, &Request::Status, Duration::from_secs(5))
                && r.status.as_ref().is_some_and(|s| s.tick >= tick)
            {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "the set never reached tick {tick}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn pid_of(&self, process: &str) -> i32 {
        let status = self.ask(&Request::Status).status.expect("status");
        let p = status
            .processes
            .iter()
            .find(|p| p.name == process)
            .unwrap_or_else(|| panic!("no process {process}"));
        p.pid.expect("pid") as i32
    }

    fn swap(&self, controller: Option<&str>, binary: Option<&str>, args: &[&str], at: u64) {
        let r = self.ask(&Request::SwapAbs {
            controller: controller.map(str::to_owned),
            binary: binary.map(PathBuf::from),
            args: args.iter().map(|a| (*a).to_owned()).collect(),
            at_tick: Some(at),
        });
        assert!(r.ok, "swap accepted: {}", r.message);
    }

    fn finish(self) -> (Output, serde_json::Value, Recording, tempfile::TempDir) {
        let output = self.child.wait_with_output().expect("rig runs");
        let text =
            std::fs::read_to_string(self.out.path().join("summary.json")).unwrap_or_else(|e| {
                panic!(
                    "summary.json: {e}; stderr: {}",
                    String::from_utf8_lossy(&output.stderr)
                )
            });
        let summary: serde_json::Value = serde_json::from_str(&text).expect("summary is JSON");
        let recording =
            Recording::read(self.out.path().join("recording.mcap")).expect("recording reads");
        let leftovers = shm_leftovers(&self.ipc);
        assert!(
            leftovers.is_empty(),
            "shared memory left behind: {leftovers:?}"
        );
        (output, summary, recording, self.out)
    }
}

fn kill(pid: i32, signal: &str) {
    let status = Command::new("kill")
        .args([signal, &pid.to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success(), "kill {signal} {pid}");
}

/// Every tick of the run has a safety state naming an applied controller,
/// and the recorded sensor frames have no gap.
fn assert_every_tick_controlled(recording: &Recording) {
    let frames: Vec<u64> = recording
        .sensor
        .iter()
        .filter(|f| f.status & status::RUN_COMPLETE == 0)
        .map(|f| f.tick)
        .collect();
    assert!(
        frames.windows(2).all(|w| w[1] == w[0] + 1),
        "sensor ticks are contiguous"
    );
    let uncontrolled: Vec<u64> = recording
        .safety
        .iter()
        .filter(|s| s.brake_slot == slot::NONE)
        .map(|s| s.tick)
        .take(5)
        .collect();
    assert!(
        uncontrolled.is_empty(),
        "ticks with no controller applied: {uncontrolled:?}"
    );
    assert_eq!(
        recording.safety.len(),
        frames.len(),
        "one safety state per tick"
    );
}

/// The largest brake-pressure change from one tick to the next, bar.
fn max_pressure_step_bar(recording: &Recording, from: u64, to: u64) -> f64 {
    recording
        .sensor
        .windows(2)
        .filter(|w| w[0].tick >= from && w[1].tick <= to)
        .map(|w| (w[1].brake_pressure_bar - w[0].brake_pressure_bar).abs())
        .fold(0.0, f64::max)
}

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

#[test]
fn a_killed_logger_is_restarted_and_the_recording_shows_the_gap() {
    let set = start("abs-stop", &[]);
    set.wait_for_tick(1000);
    kill(set.pid_of("logger"), "-KILL");
    let (output, summary, recording, dir) = set.finish();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(summary["processes"]["logger"]["restarts"], 1);
    let death = summary["deaths"]
        .as_array()
        .and_then(|d| d.iter().find(|d| d["process"] == "logger").cloned())
        .expect("the death is on record");
    assert!(
        death["action"]
            .as_str()
            .is_some_and(|a| a.starts_with("restart")),
        "{death}"
    );
    assert_eq!(summary["recording_parts"], 2);
    let gaps = summary["recording_gaps"].as_array().expect("gaps");
    assert!(!gaps.is_empty(), "the gap is recorded, not silent");
    let sensor_gap = recording
        .gaps
        .iter()
        .find(|g| g.topic == "rigstack/sensor")
        .expect("a sensor gap record");
    // Every sensor tick is either recorded or inside a gap record.
    let recorded: std::collections::BTreeSet<u64> =
        recording.sensor.iter().map(|f| f.tick).collect();
    let last = *recorded.last().expect("frames");
    for tick in 0..=last {
        assert!(
            recorded.contains(&tick)
                || recording.gaps.iter().any(|g| g.topic == "rigstack/sensor"
                    && (g.first_missing_tick..=g.last_missing_tick).contains(&tick)),
            "tick {tick} is neither recorded nor in a gap ({sensor_gap:?})"
        );
    }
    // The merged file opens in the official Python reader.
    let (code, report, stderr) = check_mcap(&dir.path().join("recording.mcap"), false);
    assert_eq!(code, 0, "check_mcap: {report}{stderr}");
}

#[test]
fn a_killed_emulator_puts_the_rig_in_its_safe_state_within_two_ticks() {
    let set = start("abs-stop", &[]);
    set.wait_for_tick(1000);
    kill(set.pid_of("emulator"), "-KILL");
    let (output, summary, recording, _dir) = set.finish();
    assert_eq!(output.status.code(), Some(3), "a safe stop exits 3");
    assert_eq!(summary["safe_stop"], "emulator");
    let last_command = recording
        .actuator
        .iter()
        .map(|a| a.tick)
        .max()
        .expect("commands before the kill");
    let safe = recording
        .sensor
        .iter()
        .find(|f| f.status & status::SAFE_STATE != 0)
        .map(|f| f.tick)
        .expect("a frame in the safe state");
    assert!(
        safe <= last_command + 2,
        "safe state at tick {safe}, last actuator command at {last_command}"
    );
}

fn rig_ctl(socket: &Path, args: &[&str]) -> Output {
    rig_command()
        .arg("ctl")
        .arg("--socket")
        .arg(socket)
        .args(args)
        .output()
        .expect("rig ctl runs")
}

#[test]
fn rig_ctl_lists_the_set_refuses_a_swap_while_tripped_and_reset_rechecks_before_clearing() {
    // Position mode diverges (Table 1): the watchdog trips on it.
    let set = start("position-mode-divergence", &[]);
    let deadline = Instant::now() + Duration::from_secs(120);
    while ctl::request(&set.socket, &Request::Status, Duration::from_secs(5))
        .ok()
        .and_then(|r| r.status)
        .is_none_or(|s| s.tripped.is_none())
    {
        assert!(Instant::now() < deadline, "the watchdog trips");
        std::thread::sleep(Duration::from_millis(5));
    }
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
fn a_set_killed_outright_leaves_stale_resources_that_the_next_start_cleans_up_by_itself() {
    let set = start("velocity-mode-settle", &[]);
    set.wait_for_tick(200);
    let status = set.ask(&Request::Status).status.expect("status");
    let mut set = set;
    // Everything dies at once, the supervisor first: nobody cleans up. The
    // emulator's single actuator publisher slot stays taken until someone
    // removes the dead node.
    let _ = set.child.kill();
    for p in &status.processes {
        if let Some(pid) = p.pid {
            let _ = Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
        }
    }
    let _ = set.child.wait();
    std::thread::sleep(Duration::from_millis(100));
    let stale = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&set.ipc.prefix))
                .count()
        })
        .unwrap_or(0);
    assert!(stale > 0, "the killed set left shared memory behind");
    // Same prefix, root and socket: the new supervisor cleans the dead nodes
    // and replaces the dead socket, and the run completes.
    let again = rig_command()
        .args([
            "test",
            "config/scenarios/velocity-mode-settle.toml",
            "--out",
        ])
        .arg(set.out.path())
        .args(["--ipc-prefix", &set.ipc.prefix, "--ipc-root", &set.ipc.root])
        .arg("--ctl-socket")
        .arg(&set.socket)
        .env("RUST_LOG", "warn")
        .output()
        .expect("rig runs");
    assert!(
        again.status.success(),
        "the second start runs without manual cleanup: {}",
        String::from_utf8_lossy(&again.stderr)
    );
    let left = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&set.ipc.prefix))
                .count()
        })
        .unwrap_or(0);
    assert_eq!(left, 0, "and it leaves nothing behind");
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
