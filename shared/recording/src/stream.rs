//! The per-tick questions of `queries` (the join, swaps, shadow
//! comparisons) over a recording read as a stream ([`Recording::stream`]),
//! holding a window of ticks rather than the run ([`TickStream`]).
//!
//! The logger writes nearly in tick order (each topic in order, the topics
//! a few ticks apart), and the merge copies parts in order. So a tick is
//! settled once the stream has seen a message [`WINDOW_TICKS`] ticks past
//! it: its sensor frame joined, its brake commands and safety state folded
//! into the swaps and comparisons. A recording whose messages are that far
//! out of order would lose the stragglers ([`TickStreamEnd::late_messages`]
//! counts them); a logger's or a merge's never are.

use std::collections::{BTreeMap, VecDeque};
use std::path::Path;

use rig_config::RigConfig;
use rig_model::record::{PlantInternals, TickRecord, tick_record};
use rig_msgs::{
    ActuatorCommand, BrakeCommand, EmulatorState, SafetyState, SensorFrame, slot, slot_event,
    status,
};

use crate::queries::{ControllerSwap, RELEASED_CONTROLLER, ShadowComparison, controller_name};
use crate::tick_ranges::TickRanges;
use crate::{Recording, RecordingError};

/// How far past a tick the stream reads before it settles that tick: 2 s
/// at 1 kHz, far more than the logger's topics ever lag one another.
pub const WINDOW_TICKS: u64 = 2000;

/// Messages per batch of [`Recording::stream`] for [`Recording::stream_ticks`].
pub const BATCH_MESSAGES: usize = 4096;

/// What one tick has, as far as the stream has read: last one wins, as in
/// the whole-recording queries.
#[derive(Debug, Default)]
struct TickParts {
    emulator: Option<EmulatorState>,
    actuator: Option<ActuatorCommand>,
    /// At most one per slot.
    brake: Vec<BrakeCommand>,
    safety: Option<SafetyState>,
}

impl TickParts {
    fn brake_of(&self, slot: u8) -> Option<&BrakeCommand> {
        self.brake.iter().find(|b| b.slot == slot)
    }
}

/// The join, the swaps and the shadow comparisons of a recording, fed
/// batch by batch ([`Self::push`]) and ended by [`Self::finish`].
#[derive(Debug, Default)]
pub struct TickStream {
    /// Sensor frames not yet joined, in file order (first of each tick).
    pending: VecDeque<SensorFrame>,
    seen: TickRanges,
    ticks: BTreeMap<u64, TickParts>,
    max_tick: Option<u64>,
    /// Every tick up to this one has been settled.
    settled_to: Option<u64>,
    incomplete: usize,
    late_messages: u64,
    held_ticks_max: usize,
    swaps: SwapFold,
    shadow: ShadowFold,
}

/// What a [`TickStream`] found besides its tick records.
#[derive(Debug, Clone, PartialEq)]
pub struct TickStreamEnd {
    /// As [`Recording::incomplete_ticks`].
    pub incomplete_ticks: usize,
    /// As [`Recording::controller_swaps`].
    pub controller_swaps: Vec<ControllerSwap>,
    /// As [`Recording::shadow_comparison`].
    pub shadow_comparison: Vec<ShadowComparison>,
    /// Messages of a tick already settled when they came (none in a
    /// logger's or a merge's file): left out.
    pub late_messages: u64,
    /// The most ticks (sensor frames waiting plus ticks' messages) the
    /// stream held at once: its memory.
    pub held_ticks_max: usize,
}

impl TickStream {
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes in a batch of messages (in file order per topic) and calls
    /// `on_tick` for each tick it settles that is complete: its sensor
    /// frame, emulator state, actuator command and applied brake command
    /// (see [`Recording::tick_records`]).
    pub fn push(
        &mut self,
        batch: &Recording,
        mut on_tick: impl FnMut(&SensorFrame, &EmulatorState, &ActuatorCommand, &BrakeCommand),
    ) {
        for m in &batch.emulator {
            if let Some(parts) = self.parts(m.tick) {
                parts.emulator = Some(*m);
            }
        }
        for m in &batch.actuator {
            if let Some(parts) = self.parts(m.tick) {
                parts.actuator = Some(*m);
            }
        }
        for m in &batch.brake {
            if let Some(parts) = self.parts(m.tick) {
                match parts.brake.iter_mut().find(|b| b.slot == m.slot) {
                    Some(b) => *b = *m,
                    None => parts.brake.push(*m),
                }
            }
        }
        for m in &batch.safety {
            if let Some(parts) = self.parts(m.tick) {
                parts.safety = Some(*m);
            }
        }
        for frame in &batch.sensor {
            self.see(frame.tick);
            // Parts that overlap (a logger restarted early) repeat frames;
            // a tick is one record.
            if frame.status & status::RUN_COMPLETE == 0 && !self.seen.contains(frame.tick) {
                self.seen.insert(frame.tick);
                self.pending.push_back(*frame);
            }
        }
        self.held_ticks_max = self
            .held_ticks_max
            .max(self.pending.len() + self.ticks.len());
        let Some(horizon) = self.max_tick.and_then(|t| t.checked_sub(WINDOW_TICKS)) else {
            return;
        };
        self.settle(Some(horizon), &mut on_tick);
    }

    /// Settles every tick left; see [`Self::push`] for `on_tick`.
    pub fn finish(
        mut self,
        mut on_tick: impl FnMut(&SensorFrame, &EmulatorState, &ActuatorCommand, &BrakeCommand),
    ) -> TickStreamEnd {
        self.settle(None, &mut on_tick);
        TickStreamEnd {
            incomplete_ticks: self.incomplete,
            controller_swaps: self.swaps.finish(),
            shadow_comparison: self.shadow.finish(),
            late_messages: self.late_messages,
            held_ticks_max: self.held_ticks_max,
        }
    }

    fn see(&mut self, tick: u64) {
        self.max_tick = Some(self.max_tick.map_or(tick, |m| m.max(tick)));
    }

    /// The tick's entry, or None for a tick already settled.
    fn parts(&mut self, tick: u64) -> Option<&mut TickParts> {
        self.see(tick);
        if self.settled_to.is_some_and(|s| tick <= s) {
            self.late_messages += 1;
            return None;
        }
        Some(self.ticks.entry(tick).or_default())
    }

    /// Joins the waiting frames and folds the ticks up to `horizon` (all
    /// with None).
    fn settle(
        &mut self,
        horizon: Option<u64>,
        on_tick: &mut impl FnMut(&SensorFrame, &EmulatorState, &ActuatorCommand, &BrakeCommand),
    ) {
        let due = |tick: u64| horizon.is_none_or(|h| tick < h);
        while let Some(frame) = self.pending.front().copied().filter(|f| due(f.tick)) {
            self.pending.pop_front();
            self.join(&frame, on_tick);
        }
        while let Some(entry) = self.ticks.first_entry().filter(|e| due(*e.key())) {
            let (tick, parts) = entry.remove_entry();
            self.settled_to = Some(tick);
            self.swaps.fold(tick, &parts);
            self.shadow.fold(tick, &parts);
        }
        if let Some(h) = horizon.and_then(|h| h.checked_sub(1)) {
            self.settled_to = Some(self.settled_to.map_or(h, |s| s.max(h)));
        }
    }

    fn join(
        &mut self,
        frame: &SensorFrame,
        on_tick: &mut impl FnMut(&SensorFrame, &EmulatorState, &ActuatorCommand, &BrakeCommand),
    ) {
        let parts = self.ticks.get(&frame.tick);
        // The watchdog's decision names the applied slot; a tick without
        // one has no applied command the recording could show.
        let Some(slot) = parts.and_then(|p| p.safety).map(|s| s.brake_slot) else {
            self.incomplete += 1;
            return;
        };
        let released;
        let brake = if slot == slot::NONE {
            released = BrakeCommand::released(frame.tick, frame.time_s);
            Some(&released)
        } else {
            parts.and_then(|p| p.brake_of(slot))
        };
        let parts = parts.map(|p| (p.emulator.as_ref(), p.actuator.as_ref()));
        match (parts, brake) {
            (Some((Some(e), Some(a))), Some(b)) => on_tick(frame, e, a, b),
            _ => self.incomplete += 1,
        }
    }
}

/// [`Recording::controller_swaps`], tick by tick in tick order.
#[derive(Debug, Default)]
struct SwapFold {
    swaps: Vec<ControllerSwap>,
    previous: Option<u8>,
    /// The controller code of each slot's latest command so far.
    latest: BTreeMap<u8, u8>,
    /// Swaps whose slot had not published yet: (swap, its `from` side, slot)
    /// take the slot's first command after.
    awaiting: Vec<(usize, bool, u8)>,
}

impl SwapFold {
    fn fold(&mut self, tick: u64, parts: &TickParts) {
        // A slot's command at the swap's tick names its controller.
        for command in &parts.brake {
            self.latest.insert(command.slot, command.controller);
            let name = controller_name(command.controller);
            for (swap, from, _) in self.awaiting.iter().filter(|a| a.2 == command.slot) {
                let swap = &mut self.swaps[*swap];
                *(if *from {
                    &mut swap.from_controller
                } else {
                    &mut swap.to_controller
                }) = name.to_owned();
            }
            self.awaiting.retain(|a| a.2 != command.slot);
        }
        let Some(state) = parts.safety else {
            return;
        };
        let to_slot = state.brake_slot;
        let Some(from_slot) = self.previous.replace(to_slot) else {
            return;
        };
        if from_slot == to_slot {
            return;
        }
        let index = self.swaps.len();
        let from_controller = self.controller(from_slot, index, true);
        let to_controller = self.controller(to_slot, index, false);
        self.swaps.push(ControllerSwap {
            tick,
            time_s: state.time_s,
            from_slot,
            to_slot,
            from_controller,
            to_controller,
            selected: state.slot_event == slot_event::SWITCHED,
        });
    }

    /// The slot's controller so far; unknown (and awaited) if it has not
    /// published yet.
    fn controller(&mut self, slot: u8, swap: usize, from: bool) -> String {
        if slot == slot::NONE {
            return RELEASED_CONTROLLER.to_owned();
        }
        match self.latest.get(&slot) {
            Some(&code) => controller_name(code).to_owned(),
            None => {
                self.awaiting.push((swap, from, slot));
                crate::UNKNOWN_CONTROLLER.to_owned()
            }
        }
    }

    fn finish(self) -> Vec<ControllerSwap> {
        self.swaps
    }
}

/// [`Recording::shadow_comparison`], tick by tick in tick order.
#[derive(Debug, Default)]
struct ShadowFold {
    out: Vec<ShadowComparison>,
    /// The stretch so far and its ticks of agreeing valves.
    current: Option<(ShadowComparison, u64)>,
}

impl ShadowFold {
    fn fold(&mut self, tick: u64, parts: &TickParts) {
        if parts.brake.is_empty() {
            // No command at all: no tick of the comparison.
            return;
        }
        let (Some(a), Some(b)) = (parts.brake_of(0), parts.brake_of(1)) else {
            self.end_stretch();
            return;
        };
        if self
            .current
            .as_ref()
            .is_some_and(|(s, _)| s.last_tick + 1 != tick)
        {
            self.end_stretch();
        }
        let (stretch, agreeing) = self.current.get_or_insert_with(|| {
            (
                ShadowComparison {
                    first_tick: tick,
                    last_tick: tick,
                    ticks: 0,
                    valve_agreement: 0.0,
                    max_abs_supply_difference_bar: 0.0,
                    slot_controllers: [
                        controller_name(a.controller).to_owned(),
                        controller_name(b.controller).to_owned(),
                    ],
                },
                0,
            )
        });
        stretch.last_tick = tick;
        stretch.ticks += 1;
        *agreeing += u64::from(a.valves == b.valves);
        // f64::max ignores a NaN operand: a slot without a supply
        // pressure does not poison the stretch.
        stretch.max_abs_supply_difference_bar = stretch
            .max_abs_supply_difference_bar
            .max((a.supply_pressure_bar - b.supply_pressure_bar).abs());
    }

    fn end_stretch(&mut self) {
        if let Some((mut stretch, agreeing)) = self.current.take() {
            stretch.valve_agreement = agreeing as f64 / stretch.ticks as f64;
            self.out.push(stretch);
        }
    }

    fn finish(mut self) -> Vec<ShadowComparison> {
        self.end_stretch();
        self.out
    }
}

impl Recording {
    /// Streams the recording at `path` ([`Self::stream`]) through a
    /// [`TickStream`]: `on_batch` sees each batch of messages, `on_record`
    /// each tick record (as [`Self::tick_records`] makes them, in the same
    /// order). Returns the recording without its messages (see
    /// [`Self::stream`]) and what the tick stream found.
    pub fn stream_ticks(
        path: impl AsRef<Path>,
        config: &RigConfig,
        mut on_batch: impl FnMut(&Recording),
        mut on_record: impl FnMut(TickRecord),
    ) -> Result<(Recording, TickStreamEnd), RecordingError> {
        let mut ticks = TickStream::new();
        let mut record =
            |frame: &SensorFrame, e: &EmulatorState, a: &ActuatorCommand, b: &BrakeCommand| {
                on_record(tick_record(config, frame, e, a, b, PlantInternals::UNKNOWN));
            };
        let rest = Recording::stream(path, BATCH_MESSAGES, |batch| {
            on_batch(batch);
            ticks.push(batch, &mut record);
            Ok(())
        })?;
        let end = ticks.finish(&mut record);
        Ok((rest, end))
    }
}

#[cfg(test)]
mod tests {
    use std::io::Cursor;

    use rig_msgs::ControllerKind;

    use super::*;
    use crate::RecordingWriter;
    use crate::testing::{WALL_START_NS, actuator, brake, emulator, rig_config, sensor, write_run};

    /// `ticks` ticks as a logger writes them (each tick's topics together,
    /// the actuator a tick late): slot 1 a shadow on ticks 1000..3000 and
    /// active on 2000..2500, the brake released on 6000..6010; every 997th
    /// tick has no emulator state.
    fn long_two_slot_run(ticks: u64) -> Vec<u8> {
        let mut writer =
            RecordingWriter::new(Cursor::new(Vec::new()), WALL_START_NS).expect("writer");
        for tick in 0..ticks {
            writer.write(&sensor(tick)).expect("write");
            if tick % 997 != 0 {
                writer.write(&emulator(tick)).expect("write");
            }
            if let Some(before) = tick.checked_sub(1) {
                writer.write(&actuator(before)).expect("write");
            }
            writer.write(&brake(tick)).expect("write");
            if (1000..3000).contains(&tick) {
                writer
                    .write(&BrakeCommand {
                        slot: 1,
                        controller: ControllerKind::SlipRegulator as u8,
                        valves: (tick % 2) as u8,
                        supply_pressure_bar: tick as f64 * 0.001,
                        ..brake(tick)
                    })
                    .expect("write");
            }
            let (brake_slot, slot_event) = match tick {
                2000 => (1, slot_event::SWITCHED),
                2001..2500 => (1, slot_event::NONE),
                6000..6010 => (slot::NONE, slot_event::STALE),
                6010 => (0, slot_event::FELL_BACK),
                _ => (0, slot_event::NONE),
            };
            writer
                .write(&SafetyState {
                    tick,
                    time_s: tick as f64 / 1000.0,
                    brake_slot,
                    slot_event,
                    ..SafetyState::default()
                })
                .expect("write");
        }
        writer.write(&actuator(ticks - 1)).expect("write");
        writer.finish().expect("finish").into_inner()
    }

    fn temp_file(name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let path =
            std::env::temp_dir().join(format!("rig-recording-{name}-{}.mcap", std::process::id()));
        std::fs::write(&path, bytes).expect("write");
        path
    }

    #[test]
    fn a_recording_streamed_in_small_batches_joins_swaps_and_compares_as_the_whole_one() {
        let bytes = long_two_slot_run(12_000);
        let whole = Recording::from_bytes(&bytes).expect("reads");
        let config = rig_config();
        let path = temp_file("stream-small", &bytes);
        for batch_messages in [7, 1000, BATCH_MESSAGES] {
            let mut stream = TickStream::new();
            let mut records = Vec::new();
            let mut on_tick =
                |f: &SensorFrame, e: &EmulatorState, a: &ActuatorCommand, b: &BrakeCommand| {
                    records.push(tick_record(&config, f, e, a, b, PlantInternals::UNKNOWN));
                };
            let rest = Recording::stream(&path, batch_messages, |batch| {
                stream.push(batch, &mut on_tick);
                Ok(())
            })
            .expect("streams");
            let end = stream.finish(&mut on_tick);
            assert!(!rest.torn_tail && rest.sensor.is_empty());
            let expected = whole.tick_records(&config);
            assert_eq!(records.len(), expected.len());
            // NaN internals: compare by bits.
            assert_eq!(format!("{records:?}"), format!("{expected:?}"));
            assert_eq!(end.incomplete_ticks, whole.incomplete_ticks());
            assert_eq!(end.incomplete_ticks, 13, "ticks 0, 997, ... 11964");
            assert_eq!(end.controller_swaps, whole.controller_swaps());
            assert_eq!(end.controller_swaps.len(), 4);
            assert_eq!(end.shadow_comparison, whole.shadow_comparison());
            assert_eq!(end.shadow_comparison[0].ticks, 2000);
            assert_eq!(end.late_messages, 0);
        }
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn the_tick_stream_holds_a_window_of_ticks_however_long_the_recording() {
        let config = rig_config();
        let mut held = Vec::new();
        for ticks in [20_000, 80_000] {
            let path = temp_file(
                &format!("stream-long-{ticks}"),
                &write_run(ticks, 250, None),
            );
            let mut records = 0u64;
            let (_, end) =
                Recording::stream_ticks(&path, &config, |_| {}, |_| records += 1).expect("streams");
            let _ = std::fs::remove_file(&path);
            assert_eq!(records, ticks);
            held.push(end.held_ticks_max);
        }
        // A batch is a few hundred ticks of messages; the window 2000 ticks.
        let bound = WINDOW_TICKS as usize + BATCH_MESSAGES;
        assert!(held.iter().all(|&h| h <= bound), "{held:?} > {bound}");
        assert_eq!(held[0], held[1], "the same window at 4 times the length");
    }

    #[test]
    fn a_torn_recording_streams_its_complete_chunks() {
        let bytes = write_run(1000, 50, None);
        let cut = &bytes[..bytes.len() / 2];
        let whole = Recording::from_bytes(cut).expect("reads");
        let path = temp_file("stream-torn", cut);
        let mut frames = 0;
        let (rest, _) =
            Recording::stream_ticks(&path, &rig_config(), |b| frames += b.sensor.len(), |_| {})
                .expect("streams");
        let _ = std::fs::remove_file(&path);
        assert!(rest.torn_tail && rest.tail_error.is_some());
        assert_eq!(rest.tail_error, whole.tail_error);
        assert_eq!(frames, whole.sensor.len());
        assert!(frames > 400, "{frames}");
    }
}
