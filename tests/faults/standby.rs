//! A standby controller (issue 13, row 5): a set may name a braking
//! controller (`standby = true`) that runs from the start in slot 1, in
//! shadow; the watchdog applies it at the tick the active controller misses
//! its deadline, the same fallback as after a swap. With it, a SIGKILLed
//! controller mid-stop costs no tick and no trip, and the stop completes
//! with the wheel unlocked. Without one, today's behaviour holds
//! (`tests/process_set.rs`
//! `a_killed_braking_controller_trips_the_watchdog_and_the_emulator_keeps_running`).

use nix::sys::signal::Signal;
use rig_msgs::{slot, slot_event};
use rig_recording::Recording;

use crate::hangs::{Finished, realtime_turn, signal, start_file};

/// The kill of the active controller, mid-run.
struct Killed {
    /// The run's tick when it was killed.
    tick: u64,
    /// Its process: the set's `brake` (slot 0), or `brake-standby` if the
    /// watchdog had already fallen back to it (realtime, a late command
    /// on a loaded machine).
    process: &'static str,
    /// The slot that stood by, which must take over.
    standby_slot: u8,
}

/// Kills the active controller at `tick`, in a run of `scenario`.
fn kill_active_controller_at(
    scenario: &std::path::Path,
    set_args: &[&str],
    tick: u64,
) -> (Finished, Killed) {
    let run = start_file(scenario, set_args);
    run.set.wait_for_tick(tick);
    let status = run
        .set
        .ask(&rig_supervisor::ctl::Request::Status)
        .status
        .expect("status");
    let (process, standby_slot) = match (status.active_brake_slot, status.standby_brake_slot) {
        (Some(0), Some(1)) => ("brake", 1),
        (Some(1), Some(0)) => ("brake-standby", 0),
        slots => panic!("both slots run, one standing by: {slots:?}"),
    };
    let killed = Killed {
        tick: status.tick,
        process,
        standby_slot,
    };
    signal(run.set.pid_of(process), Signal::SIGKILL);
    (run.finish(), killed)
}

/// The first recorded state from `killed.tick` on with the standby slot
/// active: its tick, what the arbiter said happened (the watchdog's
/// fallback, or the supervisor's hand-over on seeing the death, whichever
/// came first) if the tick before is recorded too (a restarted logger
/// leaves gaps), and the states around it.
fn take_over(recording: &Recording, killed: &Killed) -> Option<(u64, Option<u8>, String)> {
    let i = recording
        .safety
        .iter()
        .position(|s| s.tick >= killed.tick && s.active_slot == killed.standby_slot)?;
    let s = recording.safety[i];
    let event = (i > 0 && recording.safety[i - 1].tick + 1 == s.tick).then_some(s.slot_event);
    let around: Vec<String> = recording.safety
        [i.saturating_sub(8)..(i + 3).min(recording.safety.len())]
        .iter()
        .map(|s| {
            format!(
                "{}: applied {} active {} standby {} {}",
                s.tick,
                s.brake_slot,
                s.active_slot,
                s.standby_slot,
                slot_event::name(s.slot_event)
            )
        })
        .collect();
    Some((s.tick, event, around.join("\n")))
}

/// Ticks from `from` on whose safety state applied no controller.
fn uncontrolled(recording: &Recording, from: u64) -> Vec<u64> {
    recording
        .safety
        .iter()
        .filter(|s| s.tick >= from && s.brake_slot == slot::NONE)
        .map(|s| s.tick)
        .collect()
}

fn assert_completed_unlocked(done: &Finished, context: &str) {
    assert_eq!(done.code(), Some(0), "{context}");
    assert_eq!(done.trip(), "none", "no trip: {context}");
    assert!(done.summary["safe_stop"].is_null(), "{context}");
    assert!(
        done.summary["stopping_distance_m"].is_number(),
        "the stop was made: {context}"
    );
    assert_eq!(
        done.summary["wheel_locked_above_cutoff"], false,
        "the wheel stayed unlocked: {context}"
    );
}

#[test]
fn with_a_standby_a_braking_controller_killed_mid_stop_in_realtime_costs_no_trip_and_the_stop_completes()
 {
    let _realtime = realtime_turn();
    // The rig PC's set, which names a standby (SCHED_FIFO keeps it on time
    // while the machine builds).
    let abs_stop = rig_testkit::workspace_root().join("config/scenarios/abs-stop.toml");
    let (done, killed) = kill_active_controller_at(
        &abs_stop,
        &["--clock", "realtime", "--processes", "config/sets/rig.toml"],
        1500,
    );
    let killed_at = killed.tick;
    let context = done.context();
    assert_completed_unlocked(&done, &context);
    let (tick, event, around) = take_over(&done.recording, &killed).expect("the standby took over");
    assert!(
        tick >= killed_at,
        "took over at {tick}, killed at {killed_at}"
    );
    if let Some(event) = event {
        assert!(
            [slot_event::FELL_BACK, slot_event::SWITCHED].contains(&event),
            "took over by {}:\n{around}\n{context}",
            slot_event::name(event)
        );
    }
    // What a standby guarantees is the arbiter's rule: at the tick the
    // active slot is past its deadline, a standby with a fresh command
    // applies. A standby that is itself late on a loaded machine can leave
    // a tick without a controller (brake released for that tick), never
    // the 20 ticks the stale-command check trips on: the run has no trip.
    let lost = uncontrolled(&done.recording, killed_at);
    eprintln!(
        "killed at tick {killed_at}; took over at tick {tick} by {}; recorded ticks without a controller: {}",
        event.map_or("(not recorded)", slot_event::name),
        lost.len()
    );
    assert_eq!(
        done.summary["processes"][killed.process]["restarts"], 1,
        "{context}"
    );
    done.measured("with_a_standby_a_braking_controller_killed_mid_stop_in_realtime_costs_no_trip_and_the_stop_completes");
}

#[test]
fn in_lockstep_a_standby_takes_over_a_killed_controller_with_the_physics_unchanged_and_the_restarted_one_stands_by()
 {
    // The restarted controller must be up before the run ends, and the
    // lockstep ticks do not wait for a restart: abs-stop with 4 s more
    // after the stop (some 4000 ticks; the stop itself is the same).
    let dir = tempfile::tempdir().expect("tempdir");
    let scenario = dir.path().join("abs-stop-long-hold.toml");
    let text = std::fs::read_to_string(
        rig_testkit::workspace_root().join("config/scenarios/abs-stop.toml"),
    )
    .expect("abs-stop");
    for key in ["hold_after_stop_s = 0.3", "max_duration_s = 8.0"] {
        assert!(text.contains(key), "abs-stop has `{key}`");
    }
    let text = text
        .replacen("hold_after_stop_s = 0.3", "hold_after_stop_s = 4.3", 1)
        .replacen("max_duration_s = 8.0", "max_duration_s = 12.0", 1);
    std::fs::write(&scenario, text).expect("scenario written");
    let (done, killed) = kill_active_controller_at(
        &scenario,
        &["--processes", "config/sets/offline-standby.toml"],
        700,
    );
    let killed_at = killed.tick;
    let context = done.context();
    // Lockstep waits for every command: nothing falls back before the kill.
    assert_eq!(killed.process, "brake", "slot 0 was active: {context}");
    assert_completed_unlocked(&done, &context);
    // Lockstep waits: every tick has a controller.
    assert_eq!(
        uncontrolled(&done.recording, 0),
        Vec::<u64>::new(),
        "{context}"
    );
    let (tick, _, _) = take_over(&done.recording, &killed).expect("slot 1 took over");
    assert!(
        tick >= killed_at,
        "took over at {tick}, killed at {killed_at}"
    );
    // The standby ran the same controller from tick 0 on the same frames:
    // its commands are the active one's, so the stop is the undisturbed
    // lockstep stop, bit for bit: the in-process runner's.
    assert_eq!(
        done.summary["stopping_distance_m"].as_f64(),
        undisturbed_stopping_distance_m("abs-stop"),
        "{context}"
    );
    // The killed controller was restarted and stands by in its turn.
    assert_eq!(
        done.summary["processes"]["brake"]["restarts"], 1,
        "{context}"
    );
    assert!(
        done.recording
            .safety
            .iter()
            .any(|s| s.tick > tick && s.active_slot == 1 && s.standby_slot == 0),
        "the restarted controller (slot 0) stands by: {context}"
    );
    done.measured("in_lockstep_a_standby_takes_over_a_killed_controller_with_the_physics_unchanged_and_the_restarted_one_stands_by");
}

/// The scenario's stopping distance from the in-process runner, which the
/// undisturbed lockstep set reproduces bit for bit (tests/process_set.rs).
fn undisturbed_stopping_distance_m(scenario: &str) -> Option<f64> {
    use rig_analysis::sim::Simulation;
    use rig_analysis::summary::Summary;
    use rig_config::ConfigSource;
    use rig_config::scenario::Scenario;
    let root = rig_testkit::workspace_root();
    let scenario =
        Scenario::load(root.join(format!("config/scenarios/{scenario}.toml"))).expect("scenario");
    let source = ConfigSource::read(root.join("config/rig.toml")).expect("config");
    let config = scenario.rig_config(&source, &[]).expect("valid");
    let records = Simulation::new(config.clone(), &scenario).run(|_, _| {});
    Summary::from_records(&records, &config, &scenario).stopping_distance_m
}
