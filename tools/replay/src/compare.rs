//! The replayed commands against the recorded ones, tick by tick.
//!
//! Two commands agree when they command the same valve state (build, hold,
//! dump): that is what reaches the brake. The phase, supply and demand of
//! both are kept for the report. Ticks with no controller command recorded
//! (brake released, no slot decision, the applied slot's command missing)
//! are replayed but not compared, and counted apart.

use std::collections::BTreeMap;

use rig_msgs::{BrakeCommand, Phase, valves_from_code};
use serde::Serialize;

use crate::plan::{Expected, Plan, controller_name};

/// One replayed tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickRow {
    pub tick: u64,
    pub time_s: f64,
    pub segment: usize,
    pub phase: Option<Phase>,
    pub expected: Expected,
    pub replayed: BrakeCommand,
}

impl TickRow {
    /// Whether the valves agree; None when there is nothing to compare with.
    pub fn agrees(&self) -> Option<bool> {
        match self.expected {
            Expected::Command(recorded) => Some(recorded.valves == self.replayed.valves),
            _ => None,
        }
    }

    pub fn recorded(&self) -> Option<&BrakeCommand> {
        match &self.expected {
            Expected::Command(c) => Some(c),
            _ => None,
        }
    }
}

/// Agreeing ticks out of compared ones.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Tally {
    pub ticks: u64,
    pub agreeing: u64,
    /// `agreeing / ticks`; None when no tick was compared.
    pub agreement: Option<f64>,
}

impl Tally {
    fn add(&mut self, agrees: bool) {
        self.ticks += 1;
        self.agreeing += u64::from(agrees);
        self.agreement = Some(self.agreeing as f64 / self.ticks as f64);
    }
}

/// A tick's phase in the report: the recorded one's name, or `unknown`.
pub fn phase_name(phase: Option<Phase>) -> &'static str {
    phase.map_or("unknown", Phase::as_str)
}

/// Replayed ticks that had nothing recorded to compare with.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct NotCompared {
    /// No slot applied: the brake was released.
    pub released: u64,
    /// No safety state recorded, so no applied slot.
    pub no_decision: u64,
    /// The applied slot's command is not recorded.
    pub missing_command: u64,
}

/// A brake command as the report shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CommandView {
    pub tick: u64,
    pub time_s: f64,
    pub valves: &'static str,
    pub phase: &'static str,
    pub controller: &'static str,
    pub slot: u8,
    pub supply_pressure_bar: f64,
    /// null where the controller has no pressure demand (NaN).
    pub pressure_demand_bar: Option<f64>,
}

impl From<&BrakeCommand> for CommandView {
    fn from(c: &BrakeCommand) -> Self {
        CommandView {
            tick: c.tick,
            time_s: c.time_s,
            valves: valves_from_code(c.valves).map_or("invalid", |v| v.as_str()),
            phase: rig_msgs::phase_from_code(c.phase).map_or("invalid", Phase::as_str),
            controller: controller_name(c.controller),
            slot: c.slot,
            supply_pressure_bar: c.supply_pressure_bar,
            pressure_demand_bar: Some(c.pressure_demand_bar).filter(|d| d.is_finite()),
        }
    }
}

/// The first tick whose valve commands differ.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Divergence {
    pub tick: u64,
    pub time_s: f64,
    pub phase: &'static str,
    pub recorded: CommandView,
    pub replayed: CommandView,
}

/// Everything compared.
#[derive(Debug, Clone, Default)]
pub struct Comparison {
    pub rows: Vec<TickRow>,
    pub overall: Tally,
    /// By recorded phase, in phase order.
    pub per_phase: BTreeMap<u8, (Option<Phase>, Tally)>,
    /// By segment index.
    pub per_segment: Vec<Tally>,
    pub not_compared: NotCompared,
    pub first_divergence: Option<Divergence>,
    /// Compared ticks where the replay's phase differs from the recorded.
    pub phase_mismatches: u64,
}

impl Comparison {
    /// Compares each segment's replayed commands (by segment, in tick
    /// order) with the plan's recorded ones.
    pub fn new(plan: &Plan, replayed: &[Vec<BrakeCommand>]) -> Comparison {
        let mut out = Comparison {
            per_segment: vec![Tally::default(); plan.segments.len()],
            ..Comparison::default()
        };
        for (segment, commands) in replayed.iter().enumerate() {
            for command in commands {
                let Some(recorded) = plan.recorded.get(&command.tick) else {
                    continue;
                };
                out.push(TickRow {
                    tick: command.tick,
                    time_s: command.time_s,
                    segment,
                    phase: recorded.phase,
                    expected: recorded.expected,
                    replayed: *command,
                });
            }
        }
        out
    }

    fn push(&mut self, row: TickRow) {
        match row.expected {
            Expected::Command(recorded) => {
                let agrees = recorded.valves == row.replayed.valves;
                self.overall.add(agrees);
                // Phase codes order the table; an unknown phase sorts last.
                let key = row.phase.map_or(u8::MAX, |p| p as u8);
                self.per_phase
                    .entry(key)
                    .or_insert((row.phase, Tally::default()))
                    .1
                    .add(agrees);
                if let Some(tally) = self.per_segment.get_mut(row.segment) {
                    tally.add(agrees);
                }
                self.phase_mismatches += u64::from(recorded.phase != row.replayed.phase);
                if !agrees && self.first_divergence.is_none() {
                    self.first_divergence = Some(Divergence {
                        tick: row.tick,
                        time_s: row.time_s,
                        phase: phase_name(row.phase),
                        recorded: CommandView::from(&recorded),
                        replayed: CommandView::from(&row.replayed),
                    });
                }
            }
            Expected::Released => self.not_compared.released += 1,
            Expected::NoDecision => self.not_compared.no_decision += 1,
            Expected::MissingCommand { .. } => self.not_compared.missing_command += 1,
        }
        self.rows.push(row);
    }

    /// The first divergent tick of segment `segment`.
    pub fn first_divergence_in(&self, segment: usize) -> Option<u64> {
        self.rows
            .iter()
            .find(|r| r.segment == segment && r.agrees() == Some(false))
            .map(|r| r.tick)
    }
}

#[cfg(test)]
mod tests {
    use rig_msgs::{ControllerKind, SafetyState, SensorFrame, SequenceState, slot};
    use rig_recording::Recording;

    use super::*;

    fn command(tick: u64, valves: u8, phase: Phase) -> BrakeCommand {
        BrakeCommand {
            tick,
            time_s: tick as f64 * 1e-3,
            controller: ControllerKind::RuleBased as u8,
            supply_pressure_bar: 120.0,
            pressure_demand_bar: f64::NAN,
            valves,
            phase: phase as u8,
            ..BrakeCommand::default()
        }
    }

    /// Ticks 0..10: hold speed to 3, braking from 4; valves build (0) except
    /// dump (2) at 6 and 7; tick 9 released.
    fn recording() -> Recording {
        let mut rec = Recording::default();
        for tick in 0..10 {
            let phase = if tick < 4 {
                Phase::HoldSpeed
            } else {
                Phase::Braking
            };
            rec.sensor.push(SensorFrame {
                tick,
                time_s: tick as f64 * 1e-3,
                ..SensorFrame::default()
            });
            let valves = if (6..8).contains(&tick) { 2 } else { 0 };
            rec.brake.push(command(tick, valves, phase));
            rec.sequence.push(SequenceState {
                tick,
                phase: phase as u8,
                ..SequenceState::default()
            });
            rec.safety.push(SafetyState {
                tick,
                brake_slot: if tick == 9 { slot::NONE } else { 0 },
                ..SafetyState::default()
            });
        }
        rec
    }

    #[test]
    fn the_same_commands_agree_on_every_compared_tick() {
        let rec = recording();
        let plan = Plan::new(&rec).expect("plan");
        let cmp = Comparison::new(&plan, std::slice::from_ref(&rec.brake));
        assert_eq!(
            cmp.overall,
            Tally {
                ticks: 9,
                agreeing: 9,
                agreement: Some(1.0)
            }
        );
        assert_eq!(cmp.not_compared.released, 1, "tick 9");
        assert_eq!(cmp.first_divergence, None);
        assert_eq!(cmp.rows.len(), 10);
        assert_eq!(cmp.phase_mismatches, 0);
    }

    #[test]
    fn other_valves_count_against_their_phase_and_the_first_names_both_commands() {
        let rec = recording();
        let plan = Plan::new(&rec).expect("plan");
        let mut replayed = rec.brake.clone();
        // Holds at 5 and 6 where build and dump were recorded.
        replayed[5].valves = 1;
        replayed[6].valves = 1;
        let cmp = Comparison::new(&plan, &[replayed]);
        assert_eq!((cmp.overall.ticks, cmp.overall.agreeing), (9, 7));
        let hold = cmp.per_phase[&(Phase::HoldSpeed as u8)].1;
        let braking = cmp.per_phase[&(Phase::Braking as u8)].1;
        assert_eq!(
            (hold.ticks, hold.agreeing, hold.agreement),
            (4, 4, Some(1.0))
        );
        assert_eq!((braking.ticks, braking.agreeing), (5, 3));
        assert_eq!(braking.agreement, Some(0.6));
        let first = cmp.first_divergence.as_ref().expect("diverges");
        assert_eq!((first.tick, first.phase), (5, "braking"));
        assert_eq!(
            (first.recorded.valves, first.replayed.valves),
            ("build", "hold")
        );
        assert_eq!(first.recorded.pressure_demand_bar, None, "NaN is no demand");
        assert_eq!(first.recorded.controller, "rule_based");
        assert_eq!(cmp.first_divergence_in(0), Some(5));
    }

    #[test]
    fn each_segment_is_tallied_apart() {
        let mut rec = recording();
        rec.sensor.retain(|f| f.tick != 5);
        let plan = Plan::new(&rec).expect("plan");
        let mut second: Vec<_> = rec.brake[6..].to_vec();
        second[0].valves = 0;
        let cmp = Comparison::new(&plan, &[rec.brake[..5].to_vec(), second]);
        assert_eq!(
            (cmp.per_segment[0].ticks, cmp.per_segment[0].agreeing),
            (5, 5)
        );
        // Ticks 6, 7, 8 compared (9 released), 6 differs.
        assert_eq!(
            (cmp.per_segment[1].ticks, cmp.per_segment[1].agreeing),
            (3, 2)
        );
        assert_eq!(cmp.first_divergence_in(0), None);
        assert_eq!(cmp.first_divergence_in(1), Some(6));
    }
}
