//! Questions about a recorded run.
//!
//! # Controller slots
//!
//! Two braking controllers may publish on the brake topic, one per slot; the
//! watchdog's `SafetyState::brake_slot` (the decision of `rig_arbiter`) says
//! which one applies at each tick, and nothing here works it out again.
//! [`Recording::tick_records`] joins each tick with that slot's command,
//! [`Recording::controller_swaps`] lists the changes of the applied slot and
//! [`Recording::shadow_comparison`] compares the two slots where both ran.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use rig_config::RigConfig;
use rig_model::record::{PlantInternals, TickRecord, tick_record};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, ControllerKind, EmulatorState, SensorFrame,
    controller_from_code, slot,
};

use crate::Recording;
use crate::stream::{TickStream, TickStreamEnd};

/// Controller name of [`ControllerSwap`] and [`ShadowComparison`] for
/// [`slot::NONE`]: no controller, brake released.
pub const RELEASED_CONTROLLER: &str = "released";
/// Controller name for a slot with no command to tell its kind.
pub const UNKNOWN_CONTROLLER: &str = "unknown";

impl Recording {
    /// One record per tick that has its sensor frame, emulator state,
    /// actuator command and applied brake command, in sensor-frame order.
    /// The applied brake command is the one of the slot the tick's
    /// `SafetyState::brake_slot` names (a tick without a safety state is
    /// incomplete); [`slot::NONE`] applies a released brake
    /// ([`BrakeCommand::released`]), and a shadow's command never stands in for the
    /// applied one. The closing `RUN_COMPLETE` frame is not a tick of the
    /// run and is left out; ticks lacking one of the four are left out and
    /// counted by [`Self::incomplete_ticks`]; ticks the recording does not
    /// have at all (a gap) simply have no record. The plant's internals are
    /// not recorded, so they are NaN ([`PlantInternals::UNKNOWN`]).
    pub fn tick_records(&self, config: &RigConfig) -> Vec<TickRecord> {
        let mut records = Vec::with_capacity(self.sensor.len());
        self.ticks(|frame, emulator, actuator, brake| {
            records.push(tick_record(
                config,
                frame,
                emulator,
                actuator,
                brake,
                PlantInternals::UNKNOWN,
            ));
        });
        records
    }

    /// Sensor frames (other than the closing `RUN_COMPLETE` one) whose
    /// emulator state, actuator command or applied brake command is missing.
    pub fn incomplete_ticks(&self) -> usize {
        self.ticks(|_, _, _, _| {}).incomplete_ticks
    }

    /// The slot whose brake command applies at each tick that has a safety
    /// state.
    pub fn applied_slots(&self) -> BTreeMap<u64, u8> {
        self.safety.iter().map(|s| (s.tick, s.brake_slot)).collect()
    }

    /// The whole recording through a [`TickStream`] as one batch (the
    /// stream then settles every tick at its end): the same answers as
    /// streaming a file whose ticks are in order.
    fn ticks(
        &self,
        mut f: impl FnMut(&SensorFrame, &EmulatorState, &ActuatorCommand, &BrakeCommand),
    ) -> TickStreamEnd {
        let mut stream = TickStream::new();
        stream.push(self, &mut f);
        stream.finish(&mut f)
    }

    /// Every change of the applied brake slot (`SafetyState::brake_slot`), in
    /// tick order: swaps the supervisor selected and fallbacks. The first
    /// safety state sets the slot, it is no swap. A change across a gap is
    /// reported at the first tick after it. A slot's controller is the one
    /// of its command at the tick, else its latest before, else its first
    /// after.
    pub fn controller_swaps(&self) -> Vec<ControllerSwap> {
        self.ticks(|_, _, _, _| {}).controller_swaps
    }

    /// The two slots' commands compared, for each stretch of consecutive
    /// ticks where both slots published (a shadow beside the active
    /// controller, or a standby after a swap). A tick without both, or
    /// missing from the recording, ends a stretch.
    pub fn shadow_comparison(&self) -> Vec<ShadowComparison> {
        self.ticks(|_, _, _, _| {}).shadow_comparison
    }
}

/// A change of the applied brake slot, from the recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerSwap {
    /// The first tick with the new slot applied.
    pub tick: u64,
    pub time_s: f64,
    /// [`slot::NONE`] (255) is no controller, brake released.
    pub from_slot: u8,
    pub to_slot: u8,
    /// `ControllerKind::as_str` of the slot's command at `tick` (or its
    /// nearest one: a dead controller's last), [`RELEASED_CONTROLLER`] for
    /// no slot, [`UNKNOWN_CONTROLLER`] for a slot that never published.
    pub from_controller: String,
    pub to_controller: String,
    /// The watchdog's decision at this tick was a supervisor's selection
    /// taking effect (`slot_event` SWITCHED); otherwise the active slot
    /// missed its deadline (a fallback, or no slot at all).
    pub selected: bool,
}

/// Two controllers that ran side by side on the same ticks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShadowComparison {
    pub first_tick: u64,
    pub last_tick: u64,
    pub ticks: u64,
    /// Fraction of the ticks where both slots commanded the same valves.
    pub valve_agreement: f64,
    pub max_abs_supply_difference_bar: f64,
    /// The controller of slot 0 and of slot 1 at `first_tick`.
    pub slot_controllers: [String; slot::COUNT],
}

pub(crate) fn controller_name(code: u8) -> &'static str {
    controller_from_code(code).map_or(UNKNOWN_CONTROLLER, ControllerKind::as_str)
}

#[cfg(test)]
mod tests {
    use rig_msgs::{BrakeSelect, SafetyState, slot_event};

    use super::*;
    use crate::testing::{actuator, brake, emulator, rig_config, sensor, write_run};

    #[test]
    fn tick_records_join_the_four_topics_by_tick_and_count_incomplete_ticks() {
        let rec = Recording::from_bytes(&write_run(200, 64, Some(17))).expect("reads");
        let config = rig_config();
        let records = rec.tick_records(&config);
        assert_eq!(rec.incomplete_ticks(), 1);
        assert_eq!(
            records.len(),
            199,
            "200 ticks, one without a brake command, closing frame left out"
        );
        assert!(records.iter().all(|r| r.tick != 17 && r.tick < 200));
        let r = &records[20];
        assert_eq!(r.tick, 21);
        assert_eq!(r.load_cell_force_n, 3021.0);
        assert_eq!(r.emulated_position_m, 0.01);
        assert_eq!(r.supply_pressure_bar, 120.0);
        assert!(r.tire_force_n.is_nan());
    }

    #[test]
    fn a_shadow_brake_command_does_not_stand_in_for_the_active_one() {
        let mut rec = Recording::from_bytes(&write_run(5, 100, None)).expect("reads");
        rec.brake[2].slot = 1;
        assert_eq!(rec.incomplete_ticks(), 1);
        assert_eq!(rec.tick_records(&rig_config()).len(), 4);
    }

    /// Ticks 0..200: slot 0 (rule-based) throughout, slot 1 (slip
    /// regulator) in shadow from tick 50 and active from 100 (selected),
    /// no controller applied for 150..160 (brake released), then slot 0
    /// again (fallback); slot 1 skips tick 70; tick 190 has no safety state.
    fn two_slot_recording() -> Recording {
        let mut rec = Recording::default();
        for tick in 0..200 {
            rec.sensor.push(sensor(tick));
            rec.emulator.push(emulator(tick));
            rec.actuator.push(actuator(tick));
            rec.brake.push(BrakeCommand {
                valves: (tick % 3) as u8,
                ..brake(tick)
            });
            if (50..150).contains(&tick) && tick != 70 {
                rec.brake.push(BrakeCommand {
                    controller: ControllerKind::SlipRegulator as u8,
                    // The same valves as slot 0 on every other tick.
                    valves: if tick % 2 == 0 { (tick % 3) as u8 } else { 3 },
                    supply_pressure_bar: 120.0 + (tick - 50) as f64 * 0.01,
                    pressure_demand_bar: 60.0,
                    slot: 1,
                    ..brake(tick)
                });
            }
            let (brake_slot, slot_event) = match tick {
                100 => (1, slot_event::SWITCHED),
                101..150 => (1, slot_event::NONE),
                150..160 => (slot::NONE, slot_event::STALE),
                160 => (0, slot_event::FELL_BACK),
                _ => (0, slot_event::NONE),
            };
            if tick != 190 {
                rec.safety.push(SafetyState {
                    tick,
                    time_s: tick as f64 / 1000.0,
                    brake_slot,
                    slot_event,
                    ..SafetyState::default()
                });
            }
        }
        rec.brake_select.push(BrakeSelect {
            sequence: 1,
            from_tick: 100,
            active_slot: 1,
            standby_slot: 0,
            ..BrakeSelect::default()
        });
        rec
    }

    #[test]
    fn tick_records_take_the_brake_command_of_the_slot_the_watchdog_applied() {
        let rec = two_slot_recording();
        let records = rec.tick_records(&rig_config());
        assert_eq!(records.len(), 199, "tick 190 has no decision");
        assert_eq!(rec.incomplete_ticks(), 1);
        let at = |tick: u64| &records[tick as usize];
        assert_eq!(at(99).controller, ControllerKind::RuleBased);
        assert_eq!(
            at(60).controller,
            ControllerKind::RuleBased,
            "a shadow is not applied"
        );
        assert_eq!(at(100).controller, ControllerKind::SlipRegulator);
        assert_eq!(at(149).pressure_demand_bar, 60.0);
        assert_eq!(at(149).supply_pressure_bar, 120.99);
        for tick in 150..160 {
            let r = at(tick);
            assert_eq!(r.controller, ControllerKind::None, "tick {tick}");
            assert_eq!(r.supply_pressure_bar, 0.0, "released: no supply");
            assert!(r.pressure_demand_bar.is_nan());
        }
        assert_eq!(at(160).controller, ControllerKind::RuleBased);
        assert!(
            records.iter().all(|r| r.tick != 190),
            "no safety state, no applied command: not joined"
        );

        // The applied slot missing its command makes the tick incomplete,
        // even with the other slot's there.
        let mut rec = two_slot_recording();
        rec.brake.retain(|b| !(b.tick == 120 && b.slot == 0));
        rec.safety[120].brake_slot = 0;
        assert_eq!(rec.incomplete_ticks(), 2);
        assert!(
            rec.tick_records(&rig_config())
                .iter()
                .all(|r| r.tick != 120)
        );
    }

    #[test]
    fn controller_swaps_are_the_changes_of_the_applied_slot() {
        let swaps = two_slot_recording().controller_swaps();
        let summary: Vec<_> = swaps
            .iter()
            .map(|s| {
                (
                    s.tick,
                    s.from_slot,
                    s.to_slot,
                    s.from_controller.as_str(),
                    s.to_controller.as_str(),
                    s.selected,
                )
            })
            .collect();
        assert_eq!(
            summary,
            vec![
                (100, 0, 1, "rule_based", "slip_regulator", true),
                (
                    150,
                    1,
                    slot::NONE,
                    "slip_regulator",
                    RELEASED_CONTROLLER,
                    false
                ),
                (160, slot::NONE, 0, RELEASED_CONTROLLER, "rule_based", false),
            ]
        );
        assert_eq!(swaps[0].time_s, 0.1);
        let json = serde_json::to_value(&swaps[0]).expect("serializes");
        assert_eq!(json["to_controller"], "slip_regulator");
        assert!(Recording::default().controller_swaps().is_empty());
    }

    #[test]
    fn shadow_comparison_covers_each_stretch_where_both_slots_published() {
        let comparisons = two_slot_recording().shadow_comparison();
        assert_eq!(comparisons.len(), 2, "{comparisons:#?}");
        let (a, b) = (&comparisons[0], &comparisons[1]);
        assert_eq!((a.first_tick, a.last_tick, a.ticks), (50, 69, 20));
        assert_eq!((b.first_tick, b.last_tick, b.ticks), (71, 149, 79));
        assert_eq!(a.valve_agreement, 0.5, "every even tick of 50..=69");
        assert_eq!(b.valve_agreement, 39.0 / 79.0, "the even ticks of 71..=149");
        // Supply differs by 0.01 bar per tick from 50; the difference of
        // two doubles near 120 is exact to ~1e-13.
        assert!(
            (a.max_abs_supply_difference_bar - 0.19).abs() < 1e-9,
            "{a:?}"
        );
        assert!(
            (b.max_abs_supply_difference_bar - 0.99).abs() < 1e-9,
            "{b:?}"
        );
        assert_eq!(
            a.slot_controllers,
            ["rule_based".to_owned(), "slip_regulator".to_owned()]
        );
        let json = serde_json::to_value(&comparisons).expect("serializes");
        assert_eq!(json[1]["ticks"], 79);
        assert!(Recording::default().shadow_comparison().is_empty());
    }
}
