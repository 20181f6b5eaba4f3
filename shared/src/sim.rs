//! The in-process runner: every model at its real rate, deterministic.
//!
//! Each 1 ms tick, in the order the rig runs it:
//! 1. the sensors are read (load cell, actuator, drum, wheel, brake pressure);
//! 2. the emulation law integrates the load-cell force into the next
//!    reference, which reaches the drive after the configured I/O latency;
//! 3. the sequencer and the wheel controller decide supply pressure and valves;
//! 4. the plant advances one tick in drive-rate sub-steps (8 kHz by default):
//!    drive loops, vertical mechanics, brake hydraulics, wheel and drum.
//!
//! No wall clock is read; the same inputs give the same bits.

use crate::config::{ReferenceMode, RigConfig};
use crate::control::sequencer::{Phase, Sequencer};
use crate::control::{BrakeMeasurement, ControllerKind, WheelController, abs, measured_slip};
use crate::emulation::{DrumDecelEstimator, EmulatedState, EmulationLaw, ReferenceDelay};
use crate::models::brake::{BrakeHydraulics, ValveState};
use crate::models::longitudinal::{DrumMode, Longitudinal};
use crate::models::vertical::VerticalCorner;
use crate::scenario::Scenario;

/// Everything one tick shows, as measured at its start and decided in it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickRecord {
    pub tick: u64,
    pub time_s: f64,
    pub phase: Phase,
    pub controller: ControllerKind,
    pub valves: ValveState,
    pub supply_pressure_bar: f64,
    pub brake_pressure_bar: f64,
    /// NaN where the controller does not work with a pressure demand.
    pub pressure_demand_bar: f64,
    pub drum_speed_m_per_s: f64,
    pub drum_distance_m: f64,
    /// Wheel circumferential speed omega r, m/s.
    pub wheel_speed_m_per_s: f64,
    /// Slip from the measured speeds.
    pub slip: f64,
    pub wheel_locked: bool,
    pub tire_force_n: f64,
    pub tire_normal_force_n: f64,
    /// Compression positive.
    pub load_cell_force_n: f64,
    pub actuator_position_m: f64,
    pub actuator_velocity_m_per_s: f64,
    pub on_end_stop: bool,
    pub force_saturated: bool,
    pub emulated_position_m: f64,
    pub emulated_velocity_m_per_s: f64,
    pub load_transfer_n: f64,
    pub drum_decel_m_per_s2: f64,
    /// The reference the drive applies this tick.
    pub applied_reference: f64,
}

pub struct Simulation {
    config: RigConfig,
    period_s: f64,
    max_ticks: u64,
    vertical: VerticalCorner,
    longitudinal: Longitudinal,
    hydraulics: BrakeHydraulics,
    emulation: EmulationLaw,
    decel: DrumDecelEstimator,
    delay: ReferenceDelay,
    sequencer: Option<Sequencer>,
    controller: Box<dyn WheelController>,
    was_braking: bool,
    tick: u64,
    done: bool,
}

impl Simulation {
    /// The rig at rest on its static equilibrium (the plate moved by the
    /// scenario's offset), the drum and wheel rolling at the initial speed.
    pub fn new(config: RigConfig, scenario: &Scenario) -> Self {
        let mut vertical = VerticalCorner::at_equilibrium(&config);
        vertical.offset_plate(scenario.start.plate_offset_m);
        let plate_m = vertical.mechanics().plate_position_m;
        // The emulation starts where the actuator is, at rest.
        let emulation = EmulationLaw::new(
            &config,
            EmulatedState {
                position_m: plate_m,
                velocity_m_per_s: 0.0,
            },
        );
        let idle_reference = match config.emulation.reference_mode {
            ReferenceMode::Velocity => 0.0,
            ReferenceMode::Position => plate_m,
        };
        let mut longitudinal = Longitudinal::rolling(&config, scenario.initial_speed_m_per_s());
        let sequencer = scenario.sequence().map(Sequencer::new);
        if sequencer.is_some() {
            longitudinal.set_mode(DrumMode::HoldSpeed);
        }
        Simulation {
            period_s: config.sample_period_s(),
            max_ticks: (scenario.max_duration_s / config.sample_period_s()).ceil() as u64,
            hydraulics: BrakeHydraulics::new(&config),
            decel: DrumDecelEstimator::new(&config),
            delay: ReferenceDelay::new(config.emulation.io_latency_samples, idle_reference),
            controller: abs::controller(scenario.controller, &config),
            vertical,
            longitudinal,
            emulation,
            sequencer,
            was_braking: false,
            tick: 0,
            done: false,
            config,
        }
    }

    pub fn config(&self) -> &RigConfig {
        &self.config
    }

    pub fn finished(&self) -> bool {
        self.done
    }

    pub fn vertical(&self) -> &VerticalCorner {
        &self.vertical
    }

    pub fn longitudinal_mut(&mut self) -> &mut Longitudinal {
        &mut self.longitudinal
    }

    /// Replaces the wheel controller; the new one takes over at the next tick
    /// from the measured state alone.
    pub fn swap_controller(&mut self, mut controller: Box<dyn WheelController>) {
        controller.reset();
        self.controller = controller;
    }

    /// Runs one tick and returns what it measured and decided.
    pub fn step(&mut self) -> TickRecord {
        let time_s = self.tick as f64 * self.period_s;
        let vs = self.vertical.sensors();
        let ls = self.longitudinal.sensors();
        let radius_m = self.config.wheel.rolling_radius_m;
        let brake_pressure_bar = self.hydraulics.pressure_bar();

        let drum_decel = self.decel.update(ls.drum_speed_m_per_s);
        let emulated = self.emulation.step(vs.load_cell_force_n, drum_decel);
        let applied_reference = self.delay.push(emulated.reference.value);

        let (phase, supply_bar) = match &mut self.sequencer {
            Some(seq) => {
                let phase = seq.step(time_s, self.period_s, ls.drum_speed_m_per_s);
                (phase, seq.supply_bar())
            }
            None => (Phase::HoldSpeed, 0.0),
        };
        let braking = phase.braking();
        if braking && !self.was_braking {
            // The brake goes on: the dyno switches from speed control to
            // emulating the vehicle's inertia.
            self.longitudinal.set_mode(DrumMode::Inertia);
            self.controller.reset();
        }
        self.was_braking = braking;
        let valves = if braking {
            self.controller.step(&BrakeMeasurement {
                tick: self.tick,
                time_s,
                period_s: self.period_s,
                wheel_speed_rad_per_s: ls.wheel_speed_rad_per_s,
                drum_speed_m_per_s: ls.drum_speed_m_per_s,
                brake_pressure_bar,
                supply_pressure_bar: supply_bar,
            })
        } else {
            ValveState::Build
        };

        let record = TickRecord {
            tick: self.tick,
            time_s,
            phase,
            controller: self.controller.kind(),
            valves,
            supply_pressure_bar: supply_bar,
            brake_pressure_bar,
            pressure_demand_bar: if braking {
                self.controller.pressure_demand_bar().unwrap_or(f64::NAN)
            } else {
                f64::NAN
            },
            drum_speed_m_per_s: ls.drum_speed_m_per_s,
            drum_distance_m: ls.drum_distance_m,
            wheel_speed_m_per_s: ls.wheel_speed_rad_per_s * radius_m,
            slip: measured_slip(ls.drum_speed_m_per_s, ls.wheel_speed_rad_per_s, radius_m),
            wheel_locked: ls.wheel_locked,
            tire_force_n: ls.tire_force_n,
            tire_normal_force_n: vs.tire_normal_force_n,
            load_cell_force_n: vs.load_cell_force_n,
            actuator_position_m: vs.actuator_position_m,
            actuator_velocity_m_per_s: vs.actuator_velocity_m_per_s,
            on_end_stop: vs.on_end_stop,
            force_saturated: vs.force_saturated,
            emulated_position_m: emulated.state.position_m,
            emulated_velocity_m_per_s: emulated.state.velocity_m_per_s,
            load_transfer_n: emulated.load_transfer_n,
            drum_decel_m_per_s2: drum_decel,
            applied_reference,
        };

        let mode = self.config.emulation.reference_mode;
        let substeps = self.vertical.substeps();
        let h = self.period_s / substeps as f64;
        for _ in 0..substeps {
            self.vertical.substep(mode, applied_reference);
            self.hydraulics.step(supply_bar, valves, h);
            self.longitudinal.step(
                h,
                self.hydraulics.torque_n_m(),
                self.vertical.tire_normal_force_n(),
            );
        }

        self.tick += 1;
        let blown_up = !(vs.actuator_position_m.is_finite() && vs.load_cell_force_n.is_finite());
        self.done = self.tick >= self.max_ticks || phase == Phase::Done || blown_up;
        record
    }

    /// Runs to the end, calling `progress(tick, max_ticks)` every 1000 ticks.
    pub fn run(mut self, mut progress: impl FnMut(u64, u64)) -> Vec<TickRecord> {
        let mut records = Vec::with_capacity(self.max_ticks as usize);
        while !self.done {
            records.push(self.step());
            if self.tick.is_multiple_of(1000) {
                progress(self.tick, self.max_ticks);
            }
        }
        records
    }
}
