//! The full set over SocketCAN: the ABS stop, injected bus faults, a missing DAQ frame, a stale actuator command.

use std::collections::{BTreeMap, BTreeSet};

use rig_can::RigMessage;
use rig_can::rig::{ValveCommand, controlword, drive_mode, sync_counter};
use rig_msgs::ValveState;
use rig_msgs::{IDLE_TICK_BASE, status};
use rig_tick::FailSafe;

use crate::guest::*;
use crate::runs::*;

/// The full set over vcan0 in lockstep against the plant run of the same scenario in process.
///
/// Tolerances, and why: the only difference between the two runs is the CAN map's
/// quantisation of every sensor value and command (wheel speed 1e-4 rad/s, load cell 1 mN,
/// drum speed 1 um/s, drum distance 1 um, pressure 0.01 bar, velocity reference 0.1 um/s).
/// The ABS controller's valve decisions are thresholds on those values, so a decision can move
/// by a tick, which moves the stop a little:
/// - stopping distance within 0.1 % (36 mm of 36.5 m; one tick at 100 km/h is 28 mm),
/// - stop time within 5 ms (5 ticks), ticks within 5,
/// - the same wheel-lock verdict (no lock above the cutoff speed),
/// - no safety trip, no safe state, recording complete, no deadline miss (lockstep), and
///   no frame missing, late or faulty on the bus (rig-io's window is 1 s here).
#[test]
fn the_full_set_runs_an_abs_stop_over_socketcan_within_the_plant_run_tolerances() {
    let run = guest();
    run.require_check("can.abs_stop");
    let got = run.json("abs-stop/summary.json");
    let want = plant_run("abs-stop");

    let distance = f64_of(&got["stopping_distance_m"], "stopping_distance_m");
    let distance_ref = f64_of(
        &want["stopping_distance_m"],
        "reference stopping_distance_m",
    );
    assert!(
        (distance - distance_ref).abs() <= 1e-3 * distance_ref,
        "stopping distance {distance} m over CAN vs {distance_ref} m in the plant run"
    );
    let stop = f64_of(&got["stop_time_s"], "stop_time_s");
    let stop_ref = f64_of(&want["stop_time_s"], "reference stop_time_s");
    assert!(
        (stop - stop_ref).abs() <= 0.005 + 1e-9,
        "stop time {stop} s over CAN vs {stop_ref} s"
    );
    assert_eq!(
        got["wheel_locked_above_cutoff"], want["wheel_locked_above_cutoff"],
        "wheel-lock verdict"
    );
    assert_eq!(
        got["wheel_locked_above_cutoff"], false,
        "ABS keeps the wheel turning"
    );
    let ticks = u64_of(&got["ticks"], "ticks");
    let ticks_ref = u64_of(&want["ticks"], "reference ticks");
    assert!(
        ticks.abs_diff(ticks_ref) <= 5,
        "{ticks} ticks over CAN vs {ticks_ref}"
    );
    assert_eq!(got["clock"], "lockstep");
    assert!(got["safety_trip"].is_null(), "trip: {}", got["safety_trip"]);
    assert!(
        got["safe_stop"].is_null(),
        "safe stop: {}",
        got["safe_stop"]
    );
    assert_eq!(got["recording_complete"], true);
    assert_eq!(got["deadline_misses"], 0);

    let io = run.json("abs-stop/io-stats.json");
    let can = &io["can"];
    // The run's own counts: a lockstep session idles without ticking, and the bus saw the
    // owner's ticks and the run-complete frame.
    assert_eq!(can["idle"]["ticks"], 0, "{can}");
    assert_eq!(
        u64_of(&can["ticks"], "can.ticks"),
        u64_of(&io["ticks"], "ticks") + 1,
        "{io}"
    );
    assert_eq!(
        u64_of(&can["ticks"], "can.ticks"),
        ticks + 1,
        "rig-io's ticks are the recording's 0..={ticks}"
    );
    assert_eq!(can["degraded_ticks"], 0, "{can}");
    assert_eq!(can["late_frames"], 0, "{can}");
    for (name, count) in can["missing"].as_object().expect("missing per message") {
        assert_eq!(count, 0, "{name} missing in {can}");
    }
    for (kind, count) in can["bus_faults"].as_object().expect("faults by kind") {
        assert_eq!(count, 0, "{kind} faults in {can}");
    }
    assert!(io["safe_state_at"].is_null(), "{io}");
    let peer = run.json("abs-stop/peer-stats.json");
    assert_eq!(peer["stale_drive_commands"], 0, "{peer}");
    assert_eq!(peer["stale_valve_commands"], 0, "{peer}");

    // Every tick's frame is in the recording, each from rig-io (no SIMULATED bit: that is
    // the plant process's), none degraded or safe, the last one ending the run.
    let recording = run.recording("abs-stop");
    let frames = frames_by_tick(&recording);
    let want_ticks: Vec<u64> = (0..=ticks).collect();
    assert_eq!(
        frames.keys().copied().collect::<Vec<_>>(),
        want_ticks,
        "one sensor frame per tick 0..={ticks}"
    );
    for f in frames.values() {
        assert_eq!(
            f.status & status::SIMULATED,
            0,
            "tick {}: SIMULATED",
            f.tick
        );
        assert_eq!(
            f.status & (status::DEGRADED | status::SAFE_STATE),
            0,
            "tick {}: status {:#x}",
            f.tick,
            f.status
        );
        assert!(
            f.load_cell_force_n.is_finite() && f.wheel_speed_rad_per_s.is_finite(),
            "tick {}: {f:?}",
            f.tick
        );
    }
    assert_ne!(frames[&ticks].status & status::RUN_COMPLETE, 0);
    let commanded: BTreeSet<u64> = recording.actuator.iter().map(|a| a.tick).collect();
    assert!(
        (0..ticks).all(|k| commanded.contains(&k)),
        "an actuator command for every tick"
    );
    eprintln!(
        "can_vm: abs-stop over vcan: {distance} m, {stop} s, {ticks} ticks; plant run \
         {distance_ref} m, {stop_ref} s, {ticks_ref} ticks"
    );
}

/// The `faults` run (lockstep, rig-io's window 250 ms: long enough that no frame that is on
/// time misses it under TCG, short enough that the ten or so missing ones cost little).
#[test]
fn every_injected_bus_fault_is_counted_by_kind_and_marks_the_tick_that_reads_it_degraded() {
    let run = guest();
    run.require_check("can.faults");
    let summary = run.json("faults/summary.json");
    assert!(
        summary["safety_trip"].is_null(),
        "the faults do not trip the watchdog: {}",
        summary["safety_trip"]
    );
    assert_eq!(summary["recording_complete"], true);
    let io = run.json("faults/io-stats.json");
    let can = &io["can"];
    // The peer's tick K is the run's tick K only because a lockstep session idles without
    // ticking: no SYNC before the run's.
    assert_eq!(can["idle"]["ticks"], 0, "{can}");
    let faults = &can["bus_faults"];
    assert_eq!(
        faults["error_frame"],
        ERROR_FRAME_AT.len(),
        "error frames: {faults}"
    );
    assert_eq!(faults["unknown_id"], 1, "{faults}");
    assert_eq!(faults["wrong_dlc"], 1, "{faults}");
    assert_eq!(faults["out_of_range"], 1, "{faults}");
    assert_eq!(faults["bus_off"], 0, "{faults}");
    assert!(
        can["link_cause"].is_null() && io["safe_state_at"].is_null(),
        "no fault here puts the I/O in its safe state: {io}"
    );

    let frames = frames_by_tick(&run.recording("faults"));
    let degraded = degraded_ticks(&frames);
    // An error frame or unknown id after tick K's frames is read in tick K+1.
    for k in ERROR_FRAME_AT.iter().chain([&UNKNOWN_ID_AT]) {
        assert!(
            degraded.contains(&(k + 1)),
            "the fault sent after tick {k} marks tick {} degraded; degraded: {degraded:?}",
            k + 1
        );
    }
    // A spoiled DAQ TPDO2 is not used: its two fields are held from the tick before.
    for k in [WRONG_DLC_AT, OUT_OF_RANGE_AT] {
        assert!(degraded.contains(&k), "tick {k}; degraded: {degraded:?}");
        let (f, prev) = (frames[&k], frames[&(k - 1)]);
        assert_eq!(
            (
                f.drum_speed_m_per_s.to_bits(),
                f.brake_pressure_bar.to_bits()
            ),
            (
                prev.drum_speed_m_per_s.to_bits(),
                prev.brake_pressure_bar.to_bits()
            ),
            "tick {k}: drum speed and pressure held from tick {}",
            k - 1
        );
        assert!(
            f.brake_pressure_bar.is_finite() && f.brake_pressure_bar < 400.0,
            "tick {k}: the out-of-range raw value was not used: {} bar",
            f.brake_pressure_bar
        );
    }
    let mut expected = fault_run_drop_ticks(&frames);
    expected.extend(ERROR_FRAME_AT.iter().map(|k| k + 1));
    expected.extend([UNKNOWN_ID_AT + 1, WRONG_DLC_AT, OUT_OF_RANGE_AT]);
    assert_eq!(
        degraded, expected,
        "exactly the faulty ticks are degraded (late frames: {})",
        can["late_frames"]
    );
    assert_eq!(
        u64_of(&can["degraded_ticks"], "degraded_ticks"),
        degraded.len() as u64,
        "rig-io's count is the recording's"
    );
}

/// The `faults` run's DAQ drops: held, not invented (no NaN, no extrapolation), and marked.
#[test]
fn a_missing_daq_frame_is_held_from_the_previous_tick_marked_degraded_and_counted() {
    let run = guest();
    run.require_check("can.faults");
    let frames = frames_by_tick(&run.recording("faults"));
    let drops = fault_run_drop_ticks(&frames);
    assert!(drops.len() >= 5, "the run spans several drops: {drops:?}");
    let io = run.json("faults/io-stats.json");
    let missing = &io["can"]["missing"];
    assert_eq!(
        io["can"]["late_frames"], 0,
        "a frame came after the 250 ms window: the guest stalled (rerun on a quieter host)"
    );
    let n = drops.len() as u64;
    assert_eq!(missing["daq_tpdo1"], n, "{missing}");
    assert_eq!(missing["daq_tpdo3"], n, "{missing}");
    // TPDO2 also went missing where the wrong-DLC and out-of-range frames were rejected.
    assert_eq!(missing["daq_tpdo2"], n + 2, "{missing}");
    assert_eq!(missing["drive_tpdo1"], 0, "{missing}");
    assert_eq!(missing["drive_tpdo2"], 0, "{missing}");
    let peer = run.json("faults/peer-stats.json");
    assert_eq!(
        u64_of(&peer["faults_injected"], "faults_injected"),
        3 * n + 5,
        "the peer held back three TPDOs per drop, plus five single faults: {peer}"
    );

    let mut frozen_while_moving = 0;
    for k in &drops {
        let (f, prev) = (frames[k], frames[&(k - 1)]);
        assert_ne!(f.status & status::DEGRADED, 0, "tick {k} not degraded");
        assert_eq!(
            daq_fields(&f),
            daq_fields(&prev),
            "tick {k}: the DAQ's values are the previous tick's, not invented: {f:?} vs {prev:?}"
        );
        assert!(
            f.actuator_position_m.is_finite() && f.actuator_velocity_m_per_s.is_finite(),
            "tick {k}: the drive's frames still came"
        );
        if prev.drum_speed_m_per_s > 0.1 {
            frozen_while_moving += 1;
            // The tick after a drop has fresh values again: the drum moved on.
            let next = frames[&(k + 1)];
            assert!(
                next.drum_distance_m > f.drum_distance_m,
                "tick {}: drum distance {} after the held {}",
                k + 1,
                next.drum_distance_m,
                f.drum_distance_m
            );
        }
    }
    assert!(
        frozen_while_moving >= 2,
        "some drops fall while the drum turns, where a held distance shows"
    );
    let summary = run.json("faults/summary.json");
    assert_eq!(summary["recording_complete"], true, "the run completes");
    assert!(
        summary["stopping_distance_m"]
            .as_f64()
            .is_some_and(f64::is_finite)
    );
}

/// A tick of the stale-command run's bus log: what rig-io sent for it.
#[derive(Debug, Default)]
struct TickOnBus {
    valves: Vec<ValveCommand>,
    drive: Vec<(u8, f64)>,
}

/// What tick `k` (a run's, or an idle one, `IDLE_TICK_BASE + n`) sent, in its map.
fn on_bus<'a>(
    run: &'a mut BTreeMap<u64, TickOnBus>,
    idle: &'a mut BTreeMap<u64, TickOnBus>,
    k: u64,
) -> &'a mut TickOnBus {
    let ticks = if k >= IDLE_TICK_BASE { idle } else { run };
    ticks.entry(k).or_default()
}

/// The `stale-command` run (realtime): emulator and watchdog SIGSTOPped once the braking phase
/// is on the bus, until the e-stop is, so neither a command nor a safety state comes and no
/// other process can decide for rig-io.
#[test]
fn a_stale_actuator_command_puts_rig_io_in_its_safe_state_on_its_own_and_raises_the_e_stop_on_the_bus()
 {
    let run = guest();
    run.require_check("can.stale_command");
    let io = run.json("stale-command/io-stats.json");
    let summary = run.json("stale-command/summary.json");
    assert_eq!(
        io["safe_state_cause"], "stale_actuator_command",
        "with emulator and watchdog stopped, the I/O's tick owner decides alone: {io}; \
         trip: {}",
        summary["safety_trip"]
    );
    assert!(io["can"]["link_cause"].is_null(), "{io}");
    let safe_at = u64_of(&io["safe_state_at"], "safe_state_at");

    // The cause: no actuator command for more than the fail-safe's limit.
    let recording = run.recording("stale-command");
    let limit = FailSafe::realtime(rate_hz("abs-stop")).max_command_age_ticks;
    let last_command = recording
        .actuator
        .iter()
        .map(|a| a.tick)
        .filter(|t| *t < safe_at)
        .max()
        .expect("commands before the safe state");
    assert_eq!(
        safe_at,
        last_command + limit + 1,
        "safe state the first tick the newest command ({last_command}) is older than {limit} ticks"
    );
    let frames = frames_by_tick(&recording);
    let last = *frames.keys().last().expect("frames");
    assert!(
        safe_at + 100 < last,
        "the safe state came mid-run ({safe_at} of {last})"
    );
    for f in frames.values() {
        // Frame `safe_at` went out before the check that found the command stale.
        let safe = f.status & status::SAFE_STATE != 0;
        assert_eq!(
            safe,
            f.tick > safe_at,
            "tick {}: SAFE_STATE {safe}, safe state entered at {safe_at}",
            f.tick
        );
    }
    assert_ne!(
        frames[&last].status & status::RUN_COMPLETE,
        0,
        "the run completed"
    );

    // On the bus: rig-candump's log of SYNC, NMT and both RPDOs, ticks counted by SYNC. A
    // `rig test` is a session of one run: from the handover to velocity mode (the bring-up's
    // and approach's RPDOs are in position mode; the handover comes last) to the shutdown (its
    // first RPDO is the quick stop), rig-io cycles the bus every tick, the session's idle ticks
    // (`IDLE_TICK_BASE + n`) before and after the run as well as the run's. io-stats.json says
    // how many of each; every SYNC's counter says which tick sent it.
    let can = &io["can"];
    let idle_before = u64_of(&can["idle"]["ticks_before_run"], "idle.ticks_before_run");
    let idle_ticks = u64_of(&can["idle"]["ticks"], "idle.ticks");
    let run_ticks = u64_of(&can["ticks"], "can.ticks");
    assert!(
        idle_before > 0 && idle_ticks > idle_before,
        "rig-io ticked idle before and after the run: {can}"
    );
    let map = rig_map();
    let path = run.out_path("stale-command/candump.log");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut ticks: BTreeMap<u64, TickOnBus> = BTreeMap::new();
    let mut idle: BTreeMap<u64, TickOnBus> = BTreeMap::new();
    let mut syncs = 0u64;
    let mut lines = 0u64;
    // The tick of the newest SYNC: the run's tick k, or idle tick n (IDLE_TICK_BASE + n).
    let mut tick: Option<u64> = None;
    let (mut in_session, mut after_session) = (false, false);
    for line in text.lines() {
        lines += 1;
        let frame = parse_candump_line(line).unwrap_or_else(|| panic!("bad log line {line:?}"));
        match map.decode(&frame) {
            Ok(RigMessage::DriveCommand(d)) if !in_session => {
                in_session = d.mode == drive_mode::CYCLIC_SYNC_VELOCITY;
            }
            Ok(RigMessage::DriveCommand(d)) if d.controlword == controlword::QUICK_STOP => {
                after_session = true;
            }
            Ok(_) if !in_session || after_session => {}
            Ok(RigMessage::Sync { counter }) => {
                let k = if syncs < idle_before {
                    IDLE_TICK_BASE + syncs
                } else if syncs < idle_before + run_ticks {
                    syncs - idle_before
                } else {
                    IDLE_TICK_BASE + syncs - run_ticks
                };
                assert_eq!(
                    counter,
                    sync_counter(k),
                    "SYNC {syncs} after the handover is tick {k:#x} by io-stats.json's counts \
                     ({idle_before} idle ticks, then {run_ticks} of the run), which sends \
                     counter {}",
                    sync_counter(k)
                );
                syncs += 1;
                tick = Some(k);
            }
            Ok(RigMessage::Valves(v)) => {
                if let Some(k) = tick {
                    on_bus(&mut ticks, &mut idle, k).valves.push(v);
                }
            }
            Ok(RigMessage::DriveCommand(d)) => {
                if let Some(k) = tick {
                    on_bus(&mut ticks, &mut idle, k)
                        .drive
                        .push((d.mode, d.target));
                }
            }
            Ok(_) => {}
            Err(fault) => panic!("rig-io sent a bad frame {line:?}: {fault:?}"),
        }
    }
    assert_eq!(
        lines,
        u64_of(&can["frames_sent"], "frames_sent")
            + u64_of(&can["idle"]["frames_sent"], "idle.frames_sent")
            + u64_of(&can["frames_sent_outside_run"], "frames_sent_outside_run"),
        "the log has every frame rig-io sent"
    );
    assert_eq!(run_ticks, last + 1, "one SYNC per run tick, 0..={last}");
    assert_eq!(
        syncs,
        run_ticks + idle_ticks,
        "one SYNC per tick, the run's and the idle ticks'"
    );
    assert_eq!(
        idle.len() as u64,
        idle_ticks,
        "the valves' and the drive's RPDOs every idle tick: {:?}",
        idle.keys().map(|k| k - IDLE_TICK_BASE).collect::<Vec<_>>()
    );
    // Before the run nothing has tripped; after it the safe state holds while idle (it carries
    // over from the run, and only a cleared watchdog trip leaves one: this one is the owner's
    // fail-safe's).
    for (k, bus) in &idle {
        let n = k - IDLE_TICK_BASE;
        let estop = bus.valves.iter().all(|v| v.estop);
        let none = bus.valves.iter().all(|v| !v.estop);
        if n < idle_before {
            assert!(
                none,
                "idle tick {n}: e-stop before the run: {:?}",
                bus.valves
            );
        } else {
            assert!(
                estop,
                "idle tick {n}: e-stop lowered after the run: {:?}",
                bus.valves
            );
        }
    }
    for (tick, bus) in &ticks {
        let estop: Vec<bool> = bus.valves.iter().map(|v| v.estop).collect();
        if *tick < safe_at {
            assert!(
                estop.iter().all(|e| !e),
                "tick {tick}: e-stop before the safe state"
            );
        } else {
            assert!(
                !estop.is_empty() && estop.iter().all(|e| *e),
                "tick {tick}: every valve frame raises the e-stop from tick {safe_at} on: {:?}",
                bus.valves
            );
            assert!(
                bus.valves
                    .iter()
                    .all(|v| v.valves == ValveState::Dump && v.supply_pressure_bar == 0.0),
                "tick {tick}: the brake released: {:?}",
                bus.valves
            );
        }
    }
    let first_estop = ticks
        .iter()
        .find(|(_, b)| b.valves.iter().any(|v| v.estop))
        .map(|(t, _)| *t);
    assert_eq!(
        first_estop,
        Some(safe_at),
        "the e-stop goes out in the tick the safe state is entered"
    );
    // The drive ramps from its last reference to zero in velocity mode, never away from it.
    let ramp: Vec<f64> = ticks
        .range(safe_at..)
        .flat_map(|(_, b)| b.drive.iter())
        .map(|(mode, target)| {
            assert_eq!(*mode, drive_mode::CYCLIC_SYNC_VELOCITY);
            *target
        })
        .collect();
    assert!(
        ramp.windows(2).all(|w| w[1].abs() <= w[0].abs()),
        "the fail-safe ramp only decelerates: {ramp:?}"
    );
    assert_eq!(ramp.last().copied(), Some(0.0), "the drive is held at last");
    // However the session ends (a healthy down, or SIGTERM to what runs after the supervisor's
    // safe stop for a watchdog it saw hung), rig-io goes before the peer: the drive is still
    // there to be taken down.
    let states = drive_states(run, "stale-command");
    assert_eq!(
        states[states.len().saturating_sub(2)..],
        ["Quick Stop Active", "Switch On Disabled"],
        "rig-io took the drive down at the session's end: {states:?}"
    );
    let stopped =
        std::fs::read_to_string(run.out_path("stale-command/stopped.txt")).unwrap_or_default();
    eprintln!(
        "can_vm: stale command: {}; safe state at tick {safe_at} (last command {last_command}), \
         e-stop on the bus from tick {safe_at}",
        stopped.trim().replace('\n', "; ")
    );
}

/// The drive's states in the order the simulated drive entered them (rig-can-peer's
/// `--stats-json`).
fn drive_states(run: &GuestRun, name: &str) -> Vec<String> {
    let peer = run.json(&format!("{name}/peer-stats.json"));
    peer["drive_states"]
        .as_array()
        .unwrap_or_else(|| panic!("{name}: no drive_states in {peer}"))
        .iter()
        .map(|s| s.as_str().unwrap_or("?").to_owned())
        .collect()
}

#[test]
fn over_vcan_rig_io_walks_the_drive_to_operation_enabled_before_the_run_and_disables_it_after() {
    let run = guest();
    assert_eq!(
        drive_states(run, "abs-stop"),
        [
            "Switch On Disabled",
            "Ready To Switch On",
            "Switched On",
            "Operation Enabled",
            "Quick Stop Active",
            "Switch On Disabled"
        ],
        "{}",
        run.failure_context()
    );
    let peer = run.json("abs-stop/peer-stats.json");
    assert_eq!(peer["drive_fault_resets"], 0);
    assert!(
        u64_of(&peer["pre_run_syncs"], "pre_run_syncs") > 200,
        "the tare and the approach ran: {peer}"
    );
}

#[test]
fn over_vcan_a_drive_stuck_in_switch_on_disabled_is_refused_at_start_up_naming_the_state() {
    let run = guest();
    assert_eq!(
        drive_states(run, "stuck-drive"),
        ["Switch On Disabled"],
        "{}",
        run.failure_context()
    );
    let path = run.out_path("stuck-drive/logs/io.log");
    let log = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        log.contains("drive stayed in Switch On Disabled (0x0040) for 1s after shutdown (0x0006)"),
        "{log}"
    );
}
