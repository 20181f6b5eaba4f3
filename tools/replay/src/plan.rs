//! What a replay feeds and what it compares with, from the recording alone:
//! the sensor frames in tick order, the gaps between them, the segments of
//! consecutive ticks a fresh controller process replays, and per tick the
//! recorded command of the slot that applied.

use std::collections::BTreeMap;
use std::ops::Range;

use rig_msgs::topics::SENSOR;
use rig_msgs::{BrakeCommand, Phase, SensorFrame, SequenceState, phase_from_code, slot, status};
use rig_recording::{Recording, RecordingGap};
use serde::Serialize;

/// Why a recording cannot be replayed at all.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PlanError {
    #[error("it has no sensor frames (rigstack/sensor): nothing to replay")]
    NoSensorFrames,
}

/// The replay of one recording, before anything runs.
#[derive(Debug, Clone)]
pub struct Plan {
    /// One frame per tick the recording has, in tick order; the closing
    /// run-complete frame is not a tick of the run and is left out.
    pub frames: Vec<SensorFrame>,
    /// Runs of ticks without a sensor frame, in tick order.
    pub gaps: Vec<Gap>,
    /// Runs of consecutive ticks, each replayed by its own controller
    /// process.
    pub segments: Vec<Segment>,
    /// What was recorded at each tick of [`Self::frames`].
    pub recorded: BTreeMap<u64, RecordedTick>,
    /// The controllers whose commands applied, in the order they first did.
    pub recorded_controllers: Vec<String>,
}

/// Ticks with no recorded sensor frame: they cannot be replayed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Gap {
    pub first_tick: u64,
    pub last_tick: u64,
    pub ticks: u64,
    /// The recording's gap record for them, or that there is none.
    pub reason: String,
}

/// A run of consecutive ticks that one controller process replays.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    pub first_tick: u64,
    pub last_tick: u64,
    /// Its frames in [`Plan::frames`].
    pub frames: Range<usize>,
    /// The slot the controller publishes on: the one applied at the first
    /// tick (0 when none was).
    pub slot: u8,
    /// For a segment after tick 0: the newest recorded sequence state before
    /// it, which the controller resumes the running sequence from.
    pub resume: Option<SequenceState>,
}

/// The recorded command a replayed tick is compared with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Expected {
    /// The command of the slot the watchdog applied.
    Command(BrakeCommand),
    /// No slot applied (the brake released): no controller's command to
    /// compare with.
    Released,
    /// No safety state, so no record of which slot applied.
    NoDecision,
    /// The applied slot's command is not in the recording.
    MissingCommand { slot: u8 },
}

/// What the recording shows at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedTick {
    pub expected: Expected,
    /// The test phase: the applied command's, else a recorded sequence
    /// state's of the tick; None when neither is there.
    pub phase: Option<Phase>,
}

impl Plan {
    pub fn new(rec: &Recording) -> Result<Plan, PlanError> {
        let mut frames: Vec<SensorFrame> = rec
            .sensor
            .iter()
            .filter(|f| f.status & (status::RUN_COMPLETE | status::IDLE) == 0)
            .filter(|f| !rig_msgs::is_idle_tick(f.tick))
            .copied()
            .collect();
        // Stable: of a tick repeated by overlapping parts, the first stays.
        frames.sort_by_key(|f| f.tick);
        frames.dedup_by_key(|f| f.tick);
        if frames.is_empty() {
            return Err(PlanError::NoSensorFrames);
        }
        let applied = rec.applied_slots();
        let gaps = find_gaps(&frames, &rec.gaps);
        let segments = split_segments(&frames, &applied, &rec.sequence);
        let recorded = recorded_ticks(rec, &frames, &applied);
        let mut recorded_controllers: Vec<String> = Vec::new();
        for r in recorded.values() {
            if let Expected::Command(c) = r.expected {
                let name = controller_name(c.controller);
                if !recorded_controllers.iter().any(|n| n == name) {
                    recorded_controllers.push(name.to_owned());
                }
            }
        }
        Ok(Plan {
            frames,
            gaps,
            segments,
            recorded,
            recorded_controllers,
        })
    }

    pub fn segment_frames(&self, segment: &Segment) -> &[SensorFrame] {
        &self.frames[segment.frames.clone()]
    }
}

pub(crate) fn controller_name(code: u8) -> &'static str {
    rig_msgs::controller_from_code(code).map_or("unknown", |k| k.as_str())
}

/// The holes in the frames' ticks from tick 0 on, each with the reason of
/// the recording's sensor gap record that covers its first tick.
fn find_gaps(frames: &[SensorFrame], records: &[RecordingGap]) -> Vec<Gap> {
    let mut gaps = Vec::new();
    let mut next = 0u64;
    for frame in frames {
        if frame.tick > next {
            let reason = records
                .iter()
                .find(|g| g.topic == SENSOR.name && g.covers(next))
                .map_or_else(
                    || "no sensor frame recorded (no gap record)".to_owned(),
                    |g| g.reason.clone(),
                );
            gaps.push(Gap {
                first_tick: next,
                last_tick: frame.tick - 1,
                ticks: frame.tick - next,
                reason,
            });
        }
        next = frame.tick + 1;
    }
    gaps
}

fn split_segments(
    frames: &[SensorFrame],
    applied: &BTreeMap<u64, u8>,
    sequence: &[SequenceState],
) -> Vec<Segment> {
    let mut segments = Vec::new();
    let mut start = 0;
    for i in 1..=frames.len() {
        let ends = i == frames.len() || frames[i].tick != frames[i - 1].tick + 1;
        if !ends {
            continue;
        }
        let first_tick = frames[start].tick;
        let slot = applied
            .get(&first_tick)
            .copied()
            .filter(|s| usize::from(*s) < slot::COUNT)
            .unwrap_or(0);
        let resume = (first_tick > 0)
            .then(|| newest_before(sequence, applied, first_tick))
            .flatten();
        segments.push(Segment {
            first_tick,
            last_tick: frames[i - 1].tick,
            frames: start..i,
            slot,
            resume,
        });
        start = i;
    }
    segments
}

/// The newest recorded sequence state before `tick`; of two slots' at that
/// tick, the applied slot's.
fn newest_before(
    sequence: &[SequenceState],
    applied: &BTreeMap<u64, u8>,
    tick: u64,
) -> Option<SequenceState> {
    let newest = sequence
        .iter()
        .filter(|s| s.tick < tick)
        .map(|s| s.tick)
        .max()?;
    let at_newest = || sequence.iter().filter(|s| s.tick == newest);
    at_newest()
        .find(|s| applied.get(&newest) == Some(&s.slot))
        .or_else(|| at_newest().next())
        .copied()
}

fn recorded_ticks(
    rec: &Recording,
    frames: &[SensorFrame],
    applied: &BTreeMap<u64, u8>,
) -> BTreeMap<u64, RecordedTick> {
    let mut commands: BTreeMap<(u64, u8), BrakeCommand> = BTreeMap::new();
    for c in &rec.brake {
        commands.entry((c.tick, c.slot)).or_insert(*c);
    }
    let mut phases: BTreeMap<u64, u8> = BTreeMap::new();
    for s in &rec.sequence {
        phases.entry(s.tick).or_insert(s.phase);
    }
    frames
        .iter()
        .map(|frame| {
            let tick = frame.tick;
            let expected = match applied.get(&tick) {
                None => Expected::NoDecision,
                Some(&slot::NONE) => Expected::Released,
                Some(&slot) => commands
                    .get(&(tick, slot))
                    .map_or(Expected::MissingCommand { slot }, |c| Expected::Command(*c)),
            };
            let phase_code = match expected {
                Expected::Command(c) => Some(c.phase),
                _ => phases.get(&tick).copied(),
            };
            let phase = phase_code.and_then(phase_from_code);
            (tick, RecordedTick { expected, phase })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use rig_msgs::{ControllerKind, SafetyState};
    use rig_recording::gap_reason;

    use super::*;

    fn frame(tick: u64) -> SensorFrame {
        SensorFrame {
            tick,
            time_s: tick as f64 * 1e-3,
            ..SensorFrame::default()
        }
    }

    fn command(tick: u64, slot: u8, valves: u8) -> BrakeCommand {
        BrakeCommand {
            tick,
            time_s: tick as f64 * 1e-3,
            controller: ControllerKind::RuleBased as u8,
            valves,
            phase: Phase::Braking as u8,
            slot,
            ..BrakeCommand::default()
        }
    }

    fn safety(tick: u64, brake_slot: u8) -> SafetyState {
        SafetyState {
            tick,
            brake_slot,
            ..SafetyState::default()
        }
    }

    fn sequence(tick: u64, slot: u8, phase: Phase) -> SequenceState {
        SequenceState {
            tick,
            phase: phase as u8,
            slot,
            supply_pressure_bar: tick as f64,
            ..SequenceState::default()
        }
    }

    /// Ticks 0..30 on slot 0, without ticks 10..15 (a gap record says why)
    /// and 20 (none does), and a closing frame at 30.
    fn gappy() -> Recording {
        let mut rec = Recording::default();
        for tick in (0..30).filter(|t| !(10..15).contains(t) && *t != 20) {
            rec.sensor.push(frame(tick));
            rec.brake.push(command(tick, 0, (tick % 3) as u8));
            rec.sequence.push(sequence(tick, 0, Phase::Braking));
            rec.safety.push(safety(tick, 0));
        }
        rec.sensor.push(SensorFrame {
            status: status::RUN_COMPLETE,
            ..frame(30)
        });
        rec.gaps.push(RecordingGap::new(
            SENSOR.name,
            10,
            14,
            gap_reason::RESTARTED,
        ));
        rec
    }

    #[test]
    fn the_holes_in_the_sensor_ticks_are_the_gaps_and_split_the_segments() {
        let plan = Plan::new(&gappy()).expect("plan");
        assert_eq!(plan.frames.len(), 24, "30 ticks less 6, no closing frame");
        assert_eq!(
            plan.gaps,
            vec![
                Gap {
                    first_tick: 10,
                    last_tick: 14,
                    ticks: 5,
                    reason: gap_reason::RESTARTED.to_owned(),
                },
                Gap {
                    first_tick: 20,
                    last_tick: 20,
                    ticks: 1,
                    reason: "no sensor frame recorded (no gap record)".to_owned(),
                },
            ]
        );
        let spans: Vec<_> = plan
            .segments
            .iter()
            .map(|s| (s.first_tick, s.last_tick, s.frames.clone()))
            .collect();
        assert_eq!(
            spans,
            vec![(0, 9, 0..10), (15, 19, 10..15), (21, 29, 15..24)]
        );
        assert_eq!(plan.segments[0].resume, None, "tick 0 starts afresh");
        assert_eq!(
            plan.segments[1].resume.map(|s| s.tick),
            Some(9),
            "the newest state before the gap"
        );
        assert_eq!(plan.segments[2].resume.map(|s| s.tick), Some(19));
        assert_eq!(plan.recorded_controllers, ["rule_based"]);
    }

    #[test]
    fn a_tick_repeated_by_overlapping_parts_is_replayed_once() {
        let mut rec = gappy();
        rec.sensor.insert(3, frame(1));
        let plan = Plan::new(&rec).expect("plan");
        assert_eq!(plan.frames.len(), 24);
        assert_eq!(plan.frames[1].tick, 1);
        assert_eq!(plan.frames[2].tick, 2);
    }

    #[test]
    fn a_recording_that_starts_late_has_a_gap_from_tick_zero() {
        let mut rec = gappy();
        rec.sensor.retain(|f| f.tick >= 5);
        let plan = Plan::new(&rec).expect("plan");
        assert_eq!((plan.gaps[0].first_tick, plan.gaps[0].last_tick), (0, 4));
        assert_eq!(plan.segments[0].first_tick, 5);
        assert_eq!(plan.segments[0].resume.map(|s| s.tick), Some(4));
    }

    #[test]
    fn each_tick_expects_the_applied_slots_command_and_says_why_when_there_is_none() {
        let mut rec = gappy();
        // Slot 1 in shadow on tick 2 and applied on tick 3; tick 4 released,
        // tick 5 without a decision, tick 6 without slot 0's command.
        rec.brake.push(command(2, 1, 2));
        rec.brake.push(command(3, 1, 2));
        rec.safety.retain(|s| s.tick != 5);
        rec.brake.retain(|c| c.tick != 6);
        for s in &mut rec.safety {
            match s.tick {
                3 => s.brake_slot = 1,
                4 => s.brake_slot = slot::NONE,
                6 => s.brake_slot = 0,
                _ => {}
            }
        }
        let plan = Plan::new(&rec).expect("plan");
        let at = |tick: u64| plan.recorded[&tick].expected;
        assert_eq!(at(2), Expected::Command(command(2, 0, 2)), "not the shadow");
        assert_eq!(at(3), Expected::Command(command(3, 1, 2)));
        assert_eq!(at(4), Expected::Released);
        assert_eq!(at(5), Expected::NoDecision);
        assert_eq!(at(6), Expected::MissingCommand { slot: 0 });
        assert_eq!(
            plan.recorded[&4].phase,
            Some(Phase::Braking),
            "the sequence's phase"
        );
    }

    #[test]
    fn a_segment_resumes_the_applied_slots_sequence_and_runs_on_the_applied_slot() {
        let mut rec = gappy();
        // Slot 1 applies from tick 8 on, both slots publish their sequence.
        for s in &mut rec.safety {
            if s.tick >= 8 {
                s.brake_slot = 1;
            }
        }
        rec.sequence.push(SequenceState {
            supply_pressure_bar: 99.0,
            ..sequence(9, 1, Phase::Apply)
        });
        let plan = Plan::new(&rec).expect("plan");
        let resume = plan.segments[1].resume.expect("resume");
        assert_eq!((resume.tick, resume.slot), (9, 1));
        assert_eq!(resume.supply_pressure_bar, 99.0);
        assert_eq!((plan.segments[0].slot, plan.segments[1].slot), (0, 1));
    }

    #[test]
    fn a_recording_without_sensor_frames_cannot_be_replayed() {
        let mut rec = Recording::default();
        rec.sensor.push(SensorFrame {
            status: status::RUN_COMPLETE,
            ..frame(0)
        });
        assert_eq!(Plan::new(&rec).err(), Some(PlanError::NoSensorFrames));
    }
}
