//! Reading the guest's runs: the CAN map, the plant run to compare with, frames by tick.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use rig_analysis::sim::Simulation;
use rig_analysis::summary::Summary;
use rig_can::RigCanMap;
use rig_config::ConfigSource;
use rig_config::scenario::Scenario;
use rig_msgs::{SensorFrame, status};
use rig_recording::Recording;

use crate::guest::*;

pub(crate) fn rig_map() -> RigCanMap {
    RigCanMap::from_dbc_file(&Path::new(ROOT).join("config/rig.dbc")).expect("config/rig.dbc")
}

/// The plant run of a scenario in process (lockstep, no CAN): the reference.
pub(crate) fn plant_run(scenario: &str) -> serde_json::Value {
    let scenario =
        Scenario::load(format!("{ROOT}/config/scenarios/{scenario}.toml")).expect("scenario");
    let source = ConfigSource::read(format!("{ROOT}/config/rig.toml")).expect("config");
    let config = scenario.rig_config(&source, &[]).expect("valid");
    let records = Simulation::new(config.clone(), &scenario).run(|_, _| {});
    serde_json::to_value(Summary::from_records(&records, &config, &scenario)).expect("summary")
}

pub(crate) fn rate_hz(scenario: &str) -> f64 {
    let scenario =
        Scenario::load(format!("{ROOT}/config/scenarios/{scenario}.toml")).expect("scenario");
    let source = ConfigSource::read(format!("{ROOT}/config/rig.toml")).expect("config");
    scenario
        .rig_config(&source, &[])
        .expect("valid")
        .emulation
        .rate_hz
}

pub(crate) fn f64_of(v: &serde_json::Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"))
}

pub(crate) fn u64_of(v: &serde_json::Value, what: &str) -> u64 {
    v.as_u64()
        .unwrap_or_else(|| panic!("{what} is not a count: {v}"))
}

/// Sensor frames by tick; panics on a duplicate tick.
pub(crate) fn frames_by_tick(recording: &Recording) -> BTreeMap<u64, SensorFrame> {
    let mut frames = BTreeMap::new();
    for f in &recording.sensor {
        assert!(
            frames.insert(f.tick, *f).is_none(),
            "two sensor frames for tick {}",
            f.tick
        );
    }
    frames
}

/// The DAQ's fields of a frame, as bits (a held value is the same f64, bit for bit).
pub(crate) fn daq_fields(f: &SensorFrame) -> [u64; 5] {
    [
        f.load_cell_force_n.to_bits(),
        f.wheel_speed_rad_per_s.to_bits(),
        f.drum_speed_m_per_s.to_bits(),
        f.brake_pressure_bar.to_bits(),
        f.drum_distance_m.to_bits(),
    ]
}

pub(crate) fn degraded_ticks(frames: &BTreeMap<u64, SensorFrame>) -> BTreeSet<u64> {
    frames
        .values()
        .filter(|f| f.status & status::DEGRADED != 0)
        .map(|f| f.tick)
        .collect()
}

pub(crate) fn fault_run_drop_ticks(frames: &BTreeMap<u64, SensorFrame>) -> BTreeSet<u64> {
    frames
        .keys()
        .copied()
        .filter(|k| *k > 0 && k.is_multiple_of(DROP_DAQ_EVERY))
        .collect()
}
