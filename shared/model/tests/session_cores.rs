//! The cores across a session's runs: `PlantCore::start_run` keeps the
//! corner and sets the run's speeds; `PlantCore::start_fresh_run` puts it
//! all back; `EmulatorCore::reconfigure` keeps the emulated state.

use rig_config::scenario::Scenario;
use rig_config::{ConfigSource, Override, RigConfig};
use rig_model::cores::{BrakeCore, EmulatorCore, PlantCore};

fn root() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn load(overrides: &[&str]) -> (RigConfig, Scenario) {
    let scenario = Scenario::load(root().join("config/scenarios/abs-stop.toml")).expect("scenario");
    let source = ConfigSource::read(root().join("config/rig.toml")).expect("config");
    let overrides: Vec<Override> = overrides
        .iter()
        .map(|o| Override::parse(o).expect("override"))
        .collect();
    let config = scenario.rig_config(&source, &overrides).expect("valid");
    (config, scenario)
}

/// Runs the abs-stop through the cores for `ticks` ticks.
fn braked(ticks: u64) -> (PlantCore, EmulatorCore) {
    let (config, scenario) = load(&[]);
    let mut plant = PlantCore::new(&config, &scenario);
    let mut brake = BrakeCore::new(&config, &scenario);
    let mut emulator = EmulatorCore::new(&config, &plant.sensors());
    for _ in 0..ticks {
        let frame = plant.sensors();
        let (actuator, _) = emulator.step(&frame);
        let (command, _) = brake.step(&frame);
        plant.advance(&actuator, &command);
    }
    (plant, emulator)
}

#[test]
fn a_runs_start_keeps_the_corner_and_the_brake_and_sets_the_speeds_and_counters() {
    let (mut plant, _) = braked(1500);
    let before = (
        plant.vertical().mechanics(),
        plant.hydraulics().pressure_bar(),
    );
    let moved = plant.sensors();
    assert!(moved.drum_distance_m > 1.0 && moved.tick == 1500);
    let (config, scenario) = load(&[]);
    plant.start_run(&config, &scenario);
    let after = plant.sensors();
    assert_eq!(
        (
            plant.vertical().mechanics(),
            plant.hydraulics().pressure_bar()
        ),
        before,
        "suspension, tire, plate and brake carry over"
    );
    assert_eq!(after.load_cell_force_n, moved.load_cell_force_n);
    assert_eq!(after.actuator_position_m, moved.actuator_position_m);
    let fresh = PlantCore::new(&config, &scenario).sensors();
    assert_eq!(after.tick, 0);
    assert_eq!(after.time_s, 0.0);
    assert_eq!(after.drum_distance_m, 0.0);
    assert_eq!(after.drum_speed_m_per_s, fresh.drum_speed_m_per_s);
    assert_eq!(after.wheel_speed_rad_per_s, fresh.wheel_speed_rad_per_s);
    assert_ne!(after.drum_speed_m_per_s, moved.drum_speed_m_per_s);
}

#[test]
fn a_fresh_plant_started_on_its_own_scenario_is_the_fresh_plant() {
    let (config, scenario) = load(&[]);
    let mut started = PlantCore::new(&config, &scenario);
    started.start_run(&config, &scenario);
    assert_eq!(
        started.sensors(),
        PlantCore::new(&config, &scenario).sensors()
    );
}

#[test]
fn reconfiguring_the_emulator_keeps_its_state_and_takes_the_new_law() {
    let (_, mut emulator) = braked(1200);
    let before = emulator.state();
    let (config, _) = load(&["emulation.load_transfer=true"]);
    emulator.reconfigure(&config);
    assert_eq!(emulator.state(), before, "position and velocity kept");
    // The new law: load transfer on a decelerating drum.
    let (plain_config, _) = load(&[]);
    let mut plain = braked(1200).1;
    plain.reconfigure(&plain_config);
    let (plant, _) = braked(1200);
    let mut frame = plant.sensors();
    let (_, s1) = emulator.step(&frame);
    let (_, p1) = plain.step(&frame);
    frame.tick += 1;
    frame.drum_speed_m_per_s -= 0.01;
    let (_, s2) = emulator.step(&frame);
    let (_, p2) = plain.step(&frame);
    assert_eq!(s1.position_m, p1.position_m, "the same state to start");
    assert!(s2.load_transfer_n > 0.0 && p2.load_transfer_n == 0.0);
}

/// The abs-stop through the cores from `plant` on, to its end: every frame.
fn run_to_end(plant: &mut PlantCore) -> Vec<rig_msgs::SensorFrame> {
    let (config, scenario) = load(&[]);
    let max_ticks = rig_model::cores::max_ticks(&config, &scenario);
    let mut brake = BrakeCore::new(&config, &scenario);
    let mut emulator = EmulatorCore::new(&config, &plant.sensors());
    let mut frames = Vec::new();
    loop {
        let frame = plant.sensors();
        let (actuator, _) = emulator.step(&frame);
        let (command, _) = brake.step(&frame);
        frames.push(frame);
        if rig_model::cores::run_complete(&frame, &command, max_ticks) {
            return frames;
        }
        plant.advance(&actuator, &command);
    }
}

#[test]
fn a_fresh_runs_start_after_a_stop_runs_the_stop_of_a_new_plant_frame_for_frame() {
    let (config, scenario) = load(&[]);
    let mut new = PlantCore::new(&config, &scenario);
    let fresh = run_to_end(&mut new);
    // A stop and a half: the corner, the brake and the delay line in motion.
    let (mut plant, _) = braked(fresh.len() as u64 + 700);
    let carried = {
        let mut p = braked(fresh.len() as u64 + 700).0;
        p.start_run(&config, &scenario);
        run_to_end(&mut p)
    };
    assert_ne!(carried, fresh, "a carried corner stops otherwise");
    plant.start_fresh_run(&config, &scenario);
    assert_eq!(run_to_end(&mut plant), fresh, "bit for bit");
}

#[test]
fn a_fresh_runs_start_keeps_the_safe_state() {
    let (config, scenario) = load(&[]);
    let (mut plant, _) = braked(300);
    plant.enter_safe_state();
    plant.start_fresh_run(&config, &scenario);
    assert!(plant.in_safe_state(), "only a reset leaves it");
    let (mut plant, _) = braked(300);
    plant.start_fresh_run(&config, &scenario);
    assert!(!plant.in_safe_state());
}
