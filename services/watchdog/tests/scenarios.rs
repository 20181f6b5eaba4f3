//! The monitor against the shipped scenarios, run in process with the same
//! cores the plant, emulator and brake processes run: the healthy ones never
//! trip it, and position mode's divergence (Fig. 8) is stopped before the end
//! stops.

use std::path::{Path, PathBuf};

use rig_config::ConfigSource;
use rig_config::scenario::Scenario;
use rig_model::cores::{BrakeCore, EmulatorCore, PlantCore, max_ticks, run_complete};
use rig_msgs::{SafetyState, role, status, trip};
use rig_node::process::Clock;
use rig_watchdog::{HeartbeatAges, SafetyMonitor};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

struct Outcome {
    /// The first tripped state.
    trip: Option<SafetyState>,
    ticks: u64,
    /// A frame with END_STOP was seen.
    end_stop: bool,
}

/// Runs `name` to its end in lockstep order, the monitor checking every
/// tick; a trip puts the plant in its safe state, as in the process set.
fn run(name: &str) -> Outcome {
    let scenario = match Scenario::load(root().join(format!("config/scenarios/{name}.toml"))) {
        Ok(s) => s,
        Err(e) => panic!("scenario {name}: {e}"),
    };
    let config = match ConfigSource::read(root().join("config/rig.toml"))
        .map_err(|e| e.to_string())
        .and_then(|source| scenario.rig_config(&source, &[]).map_err(|e| e.to_string()))
    {
        Ok(c) => c,
        Err(e) => panic!("config for {name}: {e}"),
    };
    let mut plant = PlantCore::new(&config, &scenario);
    let mut emulator = EmulatorCore::new(&config, &plant.sensors());
    let mut brake = BrakeCore::new(&config, &scenario);
    let mut monitor = SafetyMonitor::new(&config, Clock::Lockstep);
    let mut ages: HeartbeatAges = [None; role::COUNT];
    for r in [role::PLANT, role::EMULATOR, role::BRAKE, role::LOGGER] {
        ages[usize::from(r)] = Some(core::time::Duration::from_millis(1));
    }
    let limit = max_ticks(&config, &scenario);
    let mut outcome = Outcome {
        trip: None,
        ticks: 0,
        end_stop: false,
    };
    loop {
        let frame = plant.sensors();
        outcome.end_stop |= frame.status & status::END_STOP != 0;
        let (command, emulated) = emulator.step(&frame);
        let (brake_command, _) = brake.step(&frame);
        let state = monitor.check(
            &frame,
            Some(&command),
            Some(&emulated),
            Some(&brake_command),
            &ages,
        );
        outcome.ticks += 1;
        if state.tripped != 0 && outcome.trip.is_none() {
            outcome.trip = Some(state);
            plant.enter_safe_state();
        }
        plant.advance(&command, &brake_command);
        if run_complete(&frame, &brake_command, limit) {
            return outcome;
        }
    }
}

#[test]
fn the_shipped_healthy_scenarios_run_to_their_end_without_a_trip() {
    for name in [
        "abs-stop",
        "locked-wheel",
        "locked-wheel-load-transfer",
        "velocity-mode-settle",
    ] {
        let outcome = run(name);
        assert!(
            outcome.trip.is_none(),
            "{name} tripped after {} ticks: {:?}",
            outcome.ticks,
            outcome.trip
        );
        assert!(outcome.ticks > 100, "{name} ran {} ticks", outcome.ticks);
    }
}

#[test]
fn position_mode_divergence_trips_and_the_safe_state_keeps_the_actuator_off_its_end_stops() {
    let outcome = run("position-mode-divergence");
    let Some(state) = outcome.trip else {
        panic!("position mode ran {} ticks without a trip", outcome.ticks);
    };
    assert!(
        [
            trip::STROKE_LIMIT,
            trip::EMULATION_DIVERGED,
            trip::ACTUATOR_VELOCITY
        ]
        .contains(&state.trip_reason),
        "tripped for {}: {state:?}",
        trip::name(state.trip_reason)
    );
    assert!(
        !outcome.end_stop,
        "the actuator reached its end stops after the trip at {}",
        state.trip_tick
    );
}
