//! The shadow comparison: the two slots' brake commands paired by tick, and
//! what agreed on each (valve states; the sequence's phase and supply).

use std::collections::BTreeMap;

use rig_msgs::{BrakeCommand, slot};

/// Brake commands kept for pairing, ticks behind the newest.
const SHADOW_PAIRING_TICKS: u64 = 256;
/// Two supply pressures this close are the same sequence: they are computed
/// alike from the same state, so only rounding separates them.
const SUPPLY_TOLERANCE_BAR: f64 = 0.01;

/// What one paired tick showed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickAgreement {
    pub tick: u64,
    /// The same valve states.
    pub valves: bool,
    /// The same sequence phase at the same supply pressure.
    pub sequence: bool,
}

/// Counts of paired ticks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ShadowCounts {
    /// Ticks both slots commanded.
    pub compared: u64,
    /// ... with the same valve states.
    pub valves_agreed: u64,
    /// ... in the same sequence phase at the same supply pressure.
    pub sequence_agreed: u64,
}

/// Pairs the two slots' brake commands by tick, for the shadow comparison.
#[derive(Debug, Default)]
pub struct ShadowCompare {
    by_tick: BTreeMap<u64, [Option<BrakeCommand>; slot::COUNT]>,
}

impl ShadowCounts {
    pub(super) fn add(&mut self, tick: TickAgreement) {
        self.compared += 1;
        self.valves_agreed += u64::from(tick.valves);
        self.sequence_agreed += u64::from(tick.sequence);
    }

    pub(super) fn of<'a>(ticks: impl IntoIterator<Item = &'a TickAgreement>) -> ShadowCounts {
        let mut counts = ShadowCounts::default();
        for &tick in ticks {
            counts.add(tick);
        }
        counts
    }

    pub(super) fn valves(&self) -> f64 {
        self.valves_agreed as f64 / self.compared.max(1) as f64
    }

    pub(super) fn sequence(&self) -> f64 {
        self.sequence_agreed as f64 / self.compared.max(1) as f64
    }
}

impl ShadowCompare {
    pub fn record(&mut self, command: BrakeCommand) {
        if let Some(entry) = self
            .by_tick
            .entry(command.tick)
            .or_default()
            .get_mut(usize::from(command.slot))
        {
            *entry = Some(command);
        }
    }

    /// The ticks both slots commanded since the last call, in tick order,
    /// each with what agreed. A tick only one slot commanded is kept for a
    /// while in case the other's command is late.
    pub fn take(&mut self) -> Vec<TickAgreement> {
        let newest = self.by_tick.keys().next_back().copied().unwrap_or(0);
        let mut paired = Vec::new();
        self.by_tick.retain(|&tick, both| {
            if let [Some(a), Some(b)] = both {
                paired.push(TickAgreement {
                    tick,
                    valves: a.valves == b.valves,
                    sequence: a.phase == b.phase
                        && (a.supply_pressure_bar - b.supply_pressure_bar).abs()
                            <= SUPPLY_TOLERANCE_BAR,
                });
                return false;
            }
            tick + SHADOW_PAIRING_TICKS > newest
        });
        paired
    }
}
