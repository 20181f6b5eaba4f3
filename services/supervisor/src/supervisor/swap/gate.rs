//! The shadow gate of a swap: the compared ticks counted, and whether the
//! newest of them agree enough for the switch.

use super::{GATE_LIMIT_TICKS, GateWindow, SHADOW_TICKS, Swap, SwapPhase, TickAgreement};

/// What the gate says of the shadow so far.
pub(super) enum Gate {
    Pass,
    /// Not passed (or not judged) yet, but it may still.
    NotYet,
    Refuse(String),
}

impl Swap {
    /// Counts a batch of compared shadow ticks; the first moves it into
    /// shadow.
    pub(super) fn on_shadow(&mut self, batch: &[TickAgreement]) {
        if !matches!(self.phase, SwapPhase::Starting | SwapPhase::Shadow) || batch.is_empty() {
            return;
        }
        if self.phase == SwapPhase::Starting {
            self.phase = SwapPhase::Shadow;
            tracing::info!(swap = self.record.plan.id, "swap: new controller in shadow");
        }
        for &tick in batch {
            self.counts.add(tick);
            if self.window.len() as u64 >= SHADOW_TICKS {
                self.window.pop_front();
            }
            self.window.push_back(tick);
        }
        self.record.shadow_ticks_compared = self.counts.compared;
        self.record.whole_shadow_valve_agreement = Some(self.counts.valves());
        self.record.whole_shadow_sequence_agreement = Some(self.counts.sequence());
    }

    /// The gate on the compared ticks so far: passed once [`SHADOW_TICKS`]
    /// are compared and the newest of them agree enough; refused once
    /// [`GATE_LIMIT_TICKS`] are compared and they still do not. The window
    /// it judged goes on record, so the record shows what it went by.
    pub(super) fn gate(&mut self) -> Gate {
        let Some(window) = GateWindow::of(&self.window) else {
            return Gate::NotYet;
        };
        self.record.gate_window = Some(window);
        match self.gate_refuses(&window) {
            None if self.counts.compared >= SHADOW_TICKS => Gate::Pass,
            Some(why) if self.counts.compared >= GATE_LIMIT_TICKS => Gate::Refuse(why),
            // It may still come round to the running sequence.
            _ => Gate::NotYet,
        }
    }

    /// Why `window` does not pass the gate, if it does not.
    fn gate_refuses(&self, window: &GateWindow) -> Option<String> {
        let (sequence, valves) = (window.sequence_agreement, window.valve_agreement);
        let (compared, newest) = (self.counts.compared, window.ticks);
        if sequence < self.settings.min_sequence_agreement {
            return Some(format!(
                "shadow sequence agreement {sequence:.3} over the newest {newest} of {compared} compared ticks is below the gate {} (another test sequence: phase or supply pressure differ)",
                self.settings.min_sequence_agreement
            ));
        }
        if valves < self.settings.min_valve_agreement {
            return Some(format!(
                "shadow valve agreement {valves:.3} over the newest {newest} of {compared} compared ticks is below the gate {}",
                self.settings.min_valve_agreement
            ));
        }
        None
    }
}
