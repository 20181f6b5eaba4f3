//! What the summary of a run takes from its recording ([`Digest`]), read in
//! one streaming pass: its memory is a window of ticks, not the run. Only
//! what grows with swaps, gaps and comparisons is kept whole; of the
//! per-tick topics, only the few frames the summary looks for.

use std::path::Path;

use rig_analysis::summary::{Summary, SummaryBuilder};
use rig_config::RigConfig;
use rig_config::scenario::Scenario;
use rig_msgs::{SafetyState, SensorFrame, safe_state_cause, status};
use rig_recording::{
    ControllerSwap, LoggerMetadata, Recording, RecordingError, RecordingGap, ShadowComparison,
    TickStream, TickStreamEnd,
};

/// The recording as the summary reads it.
#[derive(Debug, Clone)]
pub(super) struct Digest {
    /// Over the tick records ([`Recording::tick_records`]).
    pub(super) summary: Summary,
    /// The tick and drum speed of the last tick record, m/s.
    pub(super) last_record: Option<(u64, f64)>,
    /// Tick records.
    pub(super) ticks: u64,
    /// The last sensor frame's tick: where the recording ends.
    pub(super) last_sensor_tick: Option<u64>,
    /// The first frame in the safe state and the first one there by a
    /// fail-safe (one frame if it is both), in file order: every frame
    /// `safe_state_entry` and `safe_stop_of` look for.
    pub(super) sensor: Vec<SensorFrame>,
    /// The first tripped safety state, if any.
    pub(super) safety: Vec<SafetyState>,
    pub(super) gaps: Vec<RecordingGap>,
    pub(super) logger: Option<LoggerMetadata>,
    pub(super) torn_tail: bool,
    controller_swaps: Vec<ControllerSwap>,
    shadow_comparison: Vec<ShadowComparison>,
}

impl Digest {
    /// The digest of no recording.
    pub(super) fn empty(config: &RigConfig, scenario: &Scenario) -> Self {
        Fold::new(config, scenario).end(Recording::default(), empty_end())
    }

    /// The recording at `path`, streamed.
    pub(super) fn read(
        path: &Path,
        config: &RigConfig,
        scenario: &Scenario,
    ) -> Result<Self, RecordingError> {
        let mut fold = Fold::new(config, scenario);
        let Fold {
            frames,
            summary,
            last_record,
        } = &mut fold;
        let (rest, end) = Recording::stream_ticks(
            path,
            config,
            |batch| frames.batch(batch),
            |record| {
                summary.push(&record);
                *last_record = Some((record.tick, record.drum_speed_m_per_s));
            },
        )?;
        Ok(fold.end(rest, end))
    }

    /// A recording already in memory (the parts of a run that could not be
    /// merged), by the same fold.
    pub(super) fn of_recording(
        recording: Recording,
        config: &RigConfig,
        scenario: &Scenario,
    ) -> Self {
        let mut fold = Fold::new(config, scenario);
        fold.frames.batch(&recording);
        for record in recording.tick_records(config) {
            fold.summary.push(&record);
            fold.last_record = Some((record.tick, record.drum_speed_m_per_s));
        }
        let end = TickStreamEnd {
            incomplete_ticks: recording.incomplete_ticks(),
            controller_swaps: recording.controller_swaps(),
            shadow_comparison: recording.shadow_comparison(),
            late_messages: 0,
            held_ticks_max: 0,
        };
        fold.end(recording, end)
    }

    pub(super) fn controller_swaps(&self) -> Vec<ControllerSwap> {
        self.controller_swaps.clone()
    }

    pub(super) fn shadow_comparison(&self) -> Vec<ShadowComparison> {
        self.shadow_comparison.clone()
    }
}

fn empty_end() -> TickStreamEnd {
    TickStream::new().finish(|_, _, _, _| {})
}

/// A [`Digest`] being built.
struct Fold<'a> {
    frames: Frames,
    summary: SummaryBuilder<'a>,
    last_record: Option<(u64, f64)>,
}

/// The frames and safety states the summary looks for.
#[derive(Default)]
struct Frames {
    last_tick: Option<u64>,
    safe_state: Option<SensorFrame>,
    fail_safe: Option<SensorFrame>,
    trip: Option<SafetyState>,
}

impl Frames {
    fn batch(&mut self, batch: &Recording) {
        let newest = batch.sensor.iter().map(|f| f.tick).max();
        self.last_tick = self.last_tick.max(newest);
        for frame in batch
            .sensor
            .iter()
            .filter(|f| f.status & status::SAFE_STATE != 0)
        {
            self.safe_state.get_or_insert(*frame);
            if self.fail_safe.is_none() && safe_state_cause::is_fail_safe(frame.safe_state_cause) {
                self.fail_safe = Some(*frame);
            }
        }
        if self.trip.is_none() {
            self.trip = batch.safety.iter().find(|s| s.tripped != 0).copied();
        }
    }
}

impl<'a> Fold<'a> {
    fn new(config: &'a RigConfig, scenario: &'a Scenario) -> Self {
        Fold {
            frames: Frames::default(),
            summary: SummaryBuilder::new(config, scenario),
            last_record: None,
        }
    }

    fn end(self, rest: Recording, end: TickStreamEnd) -> Digest {
        let Frames {
            last_tick,
            safe_state,
            fail_safe,
            trip,
        } = self.frames;
        let mut sensor: Vec<SensorFrame> = safe_state.into_iter().collect();
        if let Some(frame) = fail_safe.filter(|f| Some(f) != sensor.first()) {
            sensor.push(frame);
        }
        let summary = self.summary.finish();
        Digest {
            ticks: summary.ticks,
            last_sensor_tick: last_tick,
            summary,
            last_record: self.last_record,
            sensor,
            safety: trip.into_iter().collect(),
            gaps: rest.gaps,
            logger: rest.logger,
            torn_tail: rest.torn_tail,
            controller_swaps: end.controller_swaps,
            shadow_comparison: end.shadow_comparison,
        }
    }
}

#[cfg(test)]
mod tests {
    use rig_config::ConfigSource;
    use rig_msgs::{ActuatorCommand, BrakeCommand, EmulatorState, Phase, slot};
    use rig_recording::RecordingWriter;

    use super::*;
    use crate::rig_test::{safe_state_entry, safe_stop_of};

    const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

    /// 30 s of a stop: held at 20 m/s for 1 s, braked at 7 m/s^2 to a
    /// standstill; the safe state from tick 20,000 (the watchdog's trip,
    /// the owner's own timeout from 21,000), a trip at 19,990, and ticks
    /// 5,000..5,100 without an emulator state.
    fn write_stop(path: &Path) {
        let mut writer = RecordingWriter::create(path, 1).expect("create");
        let (mut speed, mut distance) = (20.0f64, 0.0f64);
        for tick in 0..30_000u64 {
            let time_s = tick as f64 / 1000.0;
            let braking = tick >= 1000;
            if braking {
                speed = (speed - 0.007).max(0.0);
            }
            distance += speed * 0.001;
            let phase = match (braking, speed > 0.0) {
                (false, _) => Phase::HoldSpeed,
                (true, true) => Phase::Braking,
                (true, false) => Phase::Stopped,
            };
            let (status, safe_state_cause) = match tick {
                21_000.. => (status::SAFE_STATE, safe_state_cause::SAFETY_TIMEOUT),
                20_000.. => (status::SAFE_STATE, safe_state_cause::WATCHDOG_TRIP),
                _ => (0, safe_state_cause::NONE),
            };
            let frame = SensorFrame {
                tick,
                time_s,
                drum_speed_m_per_s: speed,
                drum_distance_m: distance,
                wheel_speed_rad_per_s: speed / 0.3 * (1.0 - (tick % 50) as f64 / 200.0),
                status,
                safe_state_cause,
                ..SensorFrame::default()
            };
            writer.write(&frame).expect("write");
            if !(5_000..5_100).contains(&tick) {
                writer
                    .write(&EmulatorState {
                        tick,
                        time_s,
                        ..EmulatorState::default()
                    })
                    .expect("write");
            }
            writer
                .write(&ActuatorCommand {
                    tick,
                    time_s,
                    ..ActuatorCommand::default()
                })
                .expect("write");
            writer
                .write(&BrakeCommand {
                    tick,
                    time_s,
                    phase: phase as u8,
                    valves: (tick / 40 % 3) as u8,
                    controller: rig_msgs::ControllerKind::RuleBased as u8,
                    ..BrakeCommand::default()
                })
                .expect("write");
            writer
                .write(&SafetyState {
                    tick,
                    time_s,
                    brake_slot: if (12_000..12_050).contains(&tick) {
                        slot::NONE
                    } else {
                        0
                    },
                    tripped: u8::from(tick >= 19_990),
                    trip_tick: 19_990,
                    ..SafetyState::default()
                })
                .expect("write");
        }
        writer.finish().expect("finish");
    }

    #[test]
    fn the_streamed_digest_has_what_the_whole_recording_gives_the_summary() {
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("recording.mcap");
        write_stop(&path);
        let scenario =
            Scenario::load(format!("{ROOT}/config/scenarios/abs-stop.toml")).expect("scenario");
        let source = ConfigSource::read(format!("{ROOT}/config/rig.toml")).expect("config");
        let config = scenario.rig_config(&source, &[]).expect("config");
        let streamed = Digest::read(&path, &config, &scenario).expect("streams");
        let whole = Recording::read(&path).expect("reads");
        let records = whole.tick_records(&config);

        assert_eq!(
            format!("{:?}", streamed.summary),
            format!("{:?}", Summary::from_records(&records, &config, &scenario))
        );
        assert!(streamed.summary.stopping_distance_m.is_some());
        assert_eq!(streamed.ticks, 29_900);
        let last = records.last().expect("records");
        assert_eq!(
            streamed.last_record,
            Some((last.tick, last.drum_speed_m_per_s))
        );
        assert_eq!(
            streamed.sensor.len(),
            2,
            "the first safe state and the first fail-safe"
        );
        assert_eq!(
            format!("{:?}", safe_state_entry(&streamed.sensor)),
            format!("{:?}", safe_state_entry(&whole.sensor))
        );
        let owner = Some("plant");
        assert_eq!(
            safe_stop_of((None, None), &streamed.sensor, owner),
            safe_stop_of((None, None), &whole.sensor, owner)
        );
        assert_eq!(
            safe_stop_of((None, None), &streamed.sensor, owner)
                .1
                .as_deref(),
            Some("fail_safe:safety_timeout")
        );
        assert_eq!(streamed.safety.len(), 1);
        assert_eq!(
            Some(&streamed.safety[0]),
            whole.safety.iter().find(|s| s.tripped != 0)
        );
        assert_eq!(streamed.controller_swaps(), whole.controller_swaps());
        assert_eq!(streamed.controller_swaps().len(), 2);
        assert_eq!(streamed.gaps, whole.gaps);
        assert_eq!(streamed.torn_tail, whole.torn_tail);
        assert_eq!(streamed.logger.is_some(), whole.logger.is_some());

        let in_memory = Digest::of_recording(whole, &config, &scenario);
        assert_eq!(format!("{in_memory:?}"), format!("{streamed:?}"));
    }
}
