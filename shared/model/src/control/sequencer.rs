//! The test sequencer: hold speed, apply the brake at a time or a speed, ramp
//! the supply pressure, hold it through the stop, release.

use rig_config::scenario::{ApplyTrigger, SequenceSpec};
use rig_msgs::Phase;

/// Wheel-cylinder pressure below which the brake counts as released, bar.
pub const RELEASED_BAR: f64 = 0.5;

#[derive(Debug, Clone)]
pub struct Sequencer {
    spec: SequenceSpec,
    phase: Phase,
    supply_bar: f64,
    phase_start_s: f64,
}

impl Sequencer {
    pub fn new(spec: SequenceSpec) -> Self {
        Sequencer {
            spec,
            phase: Phase::HoldSpeed,
            supply_bar: 0.0,
            phase_start_s: 0.0,
        }
    }

    /// A sequencer that takes over a running sequence mid-way: a braking
    /// controller that starts in shadow during a stop resumes the active
    /// one's phase, supply and phase start instead of starting over.
    pub fn resume(spec: SequenceSpec, phase: Phase, supply_bar: f64, phase_start_s: f64) -> Self {
        Sequencer {
            spec,
            phase,
            supply_bar,
            phase_start_s,
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    pub fn phase_start_s(&self) -> f64 {
        self.phase_start_s
    }

    pub fn supply_bar(&self) -> f64 {
        self.supply_bar
    }

    /// One tick at `time_s` with the measured drum speed and brake pressure;
    /// returns the phase. The test is done once the supply is off and the
    /// wheel cylinder has drained below [`RELEASED_BAR`].
    pub fn step(
        &mut self,
        time_s: f64,
        period_s: f64,
        drum_speed_m_per_s: f64,
        brake_pressure_bar: f64,
    ) -> Phase {
        let s = self.spec;
        let next = match self.phase {
            Phase::HoldSpeed => match s.trigger {
                ApplyTrigger::AtTime { time_s: at } if time_s >= at => Some(Phase::Apply),
                ApplyTrigger::AtSpeed { speed_m_per_s } if drum_speed_m_per_s <= speed_m_per_s => {
                    Some(Phase::Apply)
                }
                _ => None,
            },
            Phase::Apply | Phase::Braking if drum_speed_m_per_s <= s.stop_speed_m_per_s => {
                Some(Phase::Stopped)
            }
            Phase::Apply if self.supply_bar >= s.pressure_bar => Some(Phase::Braking),
            Phase::Stopped if time_s - self.phase_start_s >= s.hold_after_stop_s => {
                Some(Phase::Release)
            }
            Phase::Release if self.supply_bar <= 0.0 && brake_pressure_bar < RELEASED_BAR => {
                Some(Phase::Done)
            }
            _ => None,
        };
        if let Some(phase) = next {
            self.phase = phase;
            self.phase_start_s = time_s;
        }
        let ramp = s.ramp_bar_per_s * period_s;
        self.supply_bar = match self.phase {
            Phase::HoldSpeed | Phase::Done => 0.0,
            Phase::Apply => (self.supply_bar + ramp).min(s.pressure_bar),
            Phase::Braking | Phase::Stopped => s.pressure_bar,
            Phase::Release => (self.supply_bar - ramp).max(0.0),
        };
        self.phase
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_holds_applies_ramps_stops_and_releases_in_order() {
        let mut seq = Sequencer::new(SequenceSpec {
            trigger: ApplyTrigger::AtTime { time_s: 0.1 },
            pressure_bar: 10.0,
            ramp_bar_per_s: 1000.0,
            stop_speed_m_per_s: 0.1,
            hold_after_stop_s: 0.05,
        });
        let dt = 0.001;
        let mut seen = vec![];
        let mut speed = 10.0;
        let mut pressure = 0.0;
        for k in 0..1000 {
            let t = k as f64 * dt;
            if seq.phase().braking() {
                speed = (speed - 50.0 * dt).max(0.0);
            }
            // The wheel cylinder follows the supply with a 10 ms line lag.
            pressure += (seq.supply_bar() - pressure) * dt / 0.01;
            let phase = seq.step(t, dt, speed, pressure);
            if seen.last() != Some(&phase) {
                seen.push(phase);
            }
            if phase == Phase::Braking {
                assert_eq!(seq.supply_bar(), 10.0);
            }
            if phase == Phase::Done {
                assert!(
                    pressure < RELEASED_BAR,
                    "done only once the brake has drained: {pressure} bar"
                );
            }
        }
        use Phase::*;
        assert_eq!(
            seen,
            vec![HoldSpeed, Apply, Braking, Stopped, Release, Done]
        );
    }
}
