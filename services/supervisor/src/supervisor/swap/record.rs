//! What a swap leaves on record: its outcome, its figures and the window
//! of compared ticks its gate judged, for the summary and `rig ctl status`.

use std::collections::VecDeque;

use serde::Serialize;

use super::{ShadowCounts, SwapPlan, TickAgreement};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SwapOutcome {
    InProgress,
    Active,
    /// Failed before the switch: the previous controller never stopped.
    Failed,
    /// Its shadow disagreed beyond the gate: never switched, retired.
    Refused,
    /// Switched, then fell back to the previous controller.
    FellBack,
}

/// One `swap-abs`, for the summary and `rig ctl status`.
#[derive(Debug, Clone, Serialize)]
pub struct SwapRecord {
    /// What was asked for.
    #[serde(flatten)]
    pub plan: SwapPlan,
    /// Lockstep: the tick the owner held before while the candidate
    /// started, its first frame (the switch tick less
    /// [`JOIN_LEAD_TICKS`](super::JOIN_LEAD_TICKS) when the hold reached
    /// the owner in time).
    pub join_tick: Option<u64>,
    pub switch_tick: Option<u64>,
    /// Wall seconds from the request until the watchdog applied the new slot.
    pub request_to_active_s: Option<f64>,
    /// Every tick of the shadow compared so far (both slots commanded it).
    pub shadow_ticks_compared: u64,
    /// Over every compared tick: the same valve states, fraction.
    pub whole_shadow_valve_agreement: Option<f64>,
    /// Over every compared tick: the same phase and supply pressure,
    /// fraction. Not what the gate judges: a shadow that ramped up to the
    /// running sequence first agrees on few of its early ticks.
    pub whole_shadow_sequence_agreement: Option<f64>,
    /// What the gate judged last: the newest compared ticks (at most
    /// [`SHADOW_TICKS`](super::SHADOW_TICKS)) and their agreement, the
    /// figures the switch or the refusal went by. None: never judged.
    pub gate_window: Option<GateWindow>,
    /// The gate the switch had to pass (0: none).
    pub min_sequence_agreement: f64,
    pub min_valve_agreement: f64,
    pub outcome: SwapOutcome,
    pub message: String,
}

/// The compared ticks the gate judges (the newest, at most
/// [`SHADOW_TICKS`](super::SHADOW_TICKS)) and what agreed on them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GateWindow {
    /// The first and last compared tick of the window: `ticks` compared
    /// ticks between them (a tick one slot did not command is not counted).
    pub first_tick: u64,
    pub last_tick: u64,
    pub ticks: u64,
    /// The same phase and supply pressure, fraction of `ticks`: what
    /// `min_sequence_agreement` gates.
    pub sequence_agreement: f64,
    /// The same valve states, fraction of `ticks`: what
    /// `min_valve_agreement` gates.
    pub valve_agreement: f64,
}

impl GateWindow {
    /// The window of `ticks` (in tick order); None if there are none.
    pub(super) fn of(ticks: &VecDeque<TickAgreement>) -> Option<GateWindow> {
        let (first, last) = (ticks.front()?, ticks.back()?);
        let counts = ShadowCounts::of(ticks);
        Some(GateWindow {
            first_tick: first.tick,
            last_tick: last.tick,
            ticks: counts.compared,
            sequence_agreement: counts.sequence(),
            valve_agreement: counts.valves(),
        })
    }
}
