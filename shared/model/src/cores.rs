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
//!
//! The three cores below are what the processes run: the plant (or, on the
//! rig, the hardware), the emulator and the braking controller. They talk
//! only through the message types of [`rig_msgs`], so a process set
//! running them in lockstep reproduces this runner bit for bit.

use crate::control::sequencer::Sequencer;
use crate::control::{BrakeMeasurement, WheelController, abs};
use crate::emulation::{DrumDecelEstimator, EmulatedState, EmulationLaw, ReferenceDelay};
use crate::plant::brake::BrakeHydraulics;
use crate::plant::longitudinal::{DrumMode, Longitudinal};
use crate::plant::tire::FrictionCurve;
use crate::plant::vertical::VerticalCorner;
use rig_config::scenario::Scenario;
use rig_config::scenario::SequenceSpec;
use rig_config::scenario::SurfaceChange;
use rig_config::{ReferenceMode, RigConfig};
use rig_msgs::ControllerKind;
use rig_msgs::Phase;
use rig_msgs::ValveState;
use rig_msgs::{
    ActuatorCommand, BrakeCommand, EmulatorState, SensorFrame, SequenceState, phase_from_code,
    reference_mode, status, valves_code, valves_from_code,
};

/// The simulated plant: vertical corner with its drive, wheel, drum and brake
/// hydraulics, plus the I/O latency of the reference path.
pub struct PlantCore {
    period_s: f64,
    mode: ReferenceMode,
    vertical: VerticalCorner,
    longitudinal: Longitudinal,
    hydraulics: BrakeHydraulics,
    delay: ReferenceDelay,
    inertia_engaged: bool,
    safe_state: bool,
    tick: u64,
    applied_reference: f64,
    /// The scenario's surface schedule with each curve and its peak mu,
    /// computed here so a change costs nothing on the tick path.
    surface_changes: Vec<(SurfaceChange, FrictionCurve, f64)>,
    next_surface_change: usize,
}

impl PlantCore {
    /// The rig at rest on its static equilibrium (the plate moved by the
    /// scenario's offset), the drum and wheel rolling at the initial speed;
    /// with a brake test, the dyno holds that speed until the brake goes on.
    pub fn new(config: &RigConfig, scenario: &Scenario) -> Self {
        let mut vertical = VerticalCorner::at_equilibrium(config);
        vertical.offset_plate(scenario.start.plate_offset_m);
        let mode = config.emulation.reference_mode;
        let idle_reference = match mode {
            ReferenceMode::Velocity => 0.0,
            ReferenceMode::Position => vertical.mechanics().plate_position_m,
        };
        let mut longitudinal = Longitudinal::rolling(config, scenario.initial_speed_m_per_s());
        if scenario.sequence().is_some() {
            longitudinal.set_mode(DrumMode::HoldSpeed);
        }
        PlantCore {
            period_s: config.sample_period_s(),
            mode,
            vertical,
            longitudinal,
            hydraulics: BrakeHydraulics::new(config),
            delay: ReferenceDelay::new(config.emulation.io_latency_samples, idle_reference),
            inertia_engaged: false,
            safe_state: false,
            tick: 0,
            applied_reference: idle_reference,
            surface_changes: scenario
                .surface_changes
                .iter()
                .map(|change| {
                    let curve = FrictionCurve::for_surface(config, change.surface);
                    (*change, curve, curve.peak().1)
                })
                .collect(),
            next_surface_change: 0,
        }
    }

    /// A session's next run begins, on the same rig: what a run's start
    /// sets is set, the rest carries over.
    ///
    /// Set (as [`PlantCore::new`] sets them): the drum (vehicle) and wheel
    /// speed to the scenario's initial speed (the drum motor brings them to
    /// speed before tick 0), the road (the configuration's surface and the
    /// scenario's surface schedule from its first entry), the dyno holding
    /// speed for a brake test, the run's counters (tick and time 0, drum
    /// distance 0), the reference mode and the tick period.
    ///
    /// Carried over: the vertical state (suspension, tire deflection, plate
    /// position and velocity; the scenario's `start.plate_offset_m` is not
    /// applied, the plate is where it is), the brake's hydraulic state, the
    /// references in flight in the I/O delay (unless the run's latency
    /// differs: then it is refilled with the last applied reference), the
    /// safe state. The simulated corner and brake take the run's parameters
    /// (a scenario's `[rig]` table and `--set` configure the simulated rig,
    /// as in a `rig test`), keeping their state: a run that changes the
    /// damping starts from the same plate position with the new damper.
    pub fn start_run(&mut self, config: &RigConfig, scenario: &Scenario) {
        let fresh = PlantCore::new(config, scenario);
        self.vertical = self.vertical.with_parameters_of(config);
        self.hydraulics = self.hydraulics.with_parameters_of(config);
        self.period_s = fresh.period_s;
        self.mode = fresh.mode;
        self.longitudinal = fresh.longitudinal;
        self.inertia_engaged = false;
        self.tick = 0;
        self.surface_changes = fresh.surface_changes;
        self.next_surface_change = 0;
        let latency = ReferenceDelay::new(config.emulation.io_latency_samples, 0.0);
        if self.delay.delay_samples() != latency.delay_samples() {
            self.delay =
                ReferenceDelay::new(config.emulation.io_latency_samples, self.applied_reference);
        }
    }

    /// A session's next run from the scenario's initial state: everything
    /// as [`PlantCore::new`] builds it (the corner at its static equilibrium
    /// with the scenario's plate offset, the drum and wheel, the brake's
    /// hydraulics, the I/O delay and the applied reference, the road, the
    /// counters), so that the run is a fresh one bit for bit. Only the safe
    /// state carries over: a safe state is left by the watchdog's reset, not
    /// by a run's start.
    pub fn start_fresh_run(&mut self, config: &RigConfig, scenario: &Scenario) {
        let safe_state = self.safe_state;
        *self = PlantCore::new(config, scenario);
        self.safe_state = safe_state;
    }

    /// A session's run is over: the road stays as the run left it (no
    /// further surface change while idle).
    pub fn end_run(&mut self) {
        self.next_surface_change = self.surface_changes.len();
    }

    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// The hydraulics of the brake.
    pub fn hydraulics(&self) -> &BrakeHydraulics {
        &self.hydraulics
    }

    pub fn vertical(&self) -> &VerticalCorner {
        &self.vertical
    }

    pub fn longitudinal(&self) -> &Longitudinal {
        &self.longitudinal
    }

    pub fn longitudinal_mut(&mut self) -> &mut Longitudinal {
        &mut self.longitudinal
    }

    pub fn applied_reference(&self) -> f64 {
        self.applied_reference
    }

    /// Latches the safe state: the drive holds the actuator still (velocity
    /// reference zero) and the brake is released.
    pub fn enter_safe_state(&mut self) {
        self.safe_state = true;
    }

    /// Leaves the safe state (after the watchdog cleared its trip); the
    /// drive takes the emulator's reference again at the next tick.
    pub fn leave_safe_state(&mut self) {
        self.safe_state = false;
    }

    pub fn in_safe_state(&self) -> bool {
        self.safe_state
    }

    /// What the rig's sensors read at the start of this tick.
    pub fn sensors(&self) -> SensorFrame {
        let vs = self.vertical.sensors();
        let ls = self.longitudinal.sensors();
        let mut bits = status::SIMULATED;
        if vs.on_end_stop {
            bits |= status::END_STOP;
        }
        if vs.force_saturated {
            bits |= status::FORCE_SATURATED;
        }
        if self.safe_state {
            bits |= status::SAFE_STATE;
        }
        SensorFrame {
            tick: self.tick,
            time_s: self.tick as f64 * self.period_s,
            load_cell_force_n: vs.load_cell_force_n,
            actuator_position_m: vs.actuator_position_m,
            actuator_velocity_m_per_s: vs.actuator_velocity_m_per_s,
            drum_speed_m_per_s: ls.drum_speed_m_per_s,
            drum_distance_m: ls.drum_distance_m,
            wheel_speed_rad_per_s: ls.wheel_speed_rad_per_s,
            brake_pressure_bar: self.hydraulics.pressure_bar(),
            status: bits,
            safe_state_cause: 0,
        }
    }

    /// Advances one tick under this tick's actuator and brake commands.
    pub fn advance(&mut self, actuator: &ActuatorCommand, brake: &BrakeCommand) {
        let braking = phase_from_code(brake.phase).is_some_and(Phase::braking);
        if braking && !self.inertia_engaged {
            // The brake goes on: the dyno switches from speed control to
            // emulating the vehicle's inertia.
            self.longitudinal.set_mode(DrumMode::Inertia);
            self.inertia_engaged = true;
        }
        let delayed = self.delay.push(actuator.value);
        let (mode, reference, supply_bar, valves) = if self.safe_state {
            (ReferenceMode::Velocity, 0.0, 0.0, ValveState::Dump)
        } else {
            let valves = valves_from_code(brake.valves).unwrap_or(ValveState::Dump);
            (self.mode, delayed, brake.supply_pressure_bar, valves)
        };
        self.applied_reference = reference;
        // The road under the tire changes at the tick where the schedule says.
        let time_s = self.tick as f64 * self.period_s;
        let distance_m = self.longitudinal.sensors().drum_distance_m;
        while let Some((change, curve, mu_peak)) =
            self.surface_changes.get(self.next_surface_change)
            && change.reached(time_s, distance_m)
        {
            self.longitudinal.set_curve(*curve, *mu_peak);
            self.next_surface_change += 1;
        }
        let substeps = self.vertical.substeps();
        let h = self.period_s / substeps as f64;
        for _ in 0..substeps {
            // Anti-dive: the vertical corner feels the tire's braking force
            // of the previous drive cycle (the longitudinal step below needs
            // this cycle's normal load, so one of the two must lag a cycle).
            self.vertical
                .set_braking_force(self.longitudinal.sensors().tire_force_n);
            self.vertical.substep(mode, reference);
            self.hydraulics.step(supply_bar, valves, h);
            self.longitudinal.step(
                h,
                self.hydraulics.torque_n_m(),
                self.vertical.tire_normal_force_n(),
            );
        }
        self.tick += 1;
    }
}

/// The emulation process's work per tick: drum deceleration estimate and the
/// emulation law.
pub struct EmulatorCore {
    law: EmulationLaw,
    decel: DrumDecelEstimator,
    mode: u8,
}

impl EmulatorCore {
    /// Starts the emulated mass where the actuator is, at rest.
    pub fn new(config: &RigConfig, first: &SensorFrame) -> Self {
        EmulatorCore {
            law: EmulationLaw::new(
                config,
                EmulatedState {
                    position_m: first.actuator_position_m,
                    velocity_m_per_s: 0.0,
                },
            ),
            decel: DrumDecelEstimator::new(config),
            mode: match config.emulation.reference_mode {
                ReferenceMode::Velocity => reference_mode::VELOCITY,
                ReferenceMode::Position => reference_mode::POSITION,
            },
        }
    }

    /// A session's next run: the law takes the run's configuration (mass,
    /// load transfer, aero, reference mode, period) and keeps its emulated
    /// state (position and velocity of the mass). The drum-deceleration
    /// estimate starts afresh, as in a new run: the drum was brought to the
    /// run's speed before tick 0, and that jump is no deceleration.
    pub fn reconfigure(&mut self, config: &RigConfig) {
        let state = self.law.state();
        let mode = match config.emulation.reference_mode {
            ReferenceMode::Velocity => reference_mode::VELOCITY,
            ReferenceMode::Position => reference_mode::POSITION,
        };
        *self = EmulatorCore {
            law: EmulationLaw::new(config, state),
            decel: DrumDecelEstimator::new(config),
            mode,
        };
    }

    /// The emulated mass's state.
    pub fn state(&self) -> EmulatedState {
        self.law.state()
    }

    pub fn step(&mut self, frame: &SensorFrame) -> (ActuatorCommand, EmulatorState) {
        let drum_decel = self.decel.update(frame.drum_speed_m_per_s);
        let out = self.law.step(
            frame.load_cell_force_n,
            drum_decel,
            frame.drum_speed_m_per_s,
        );
        (
            ActuatorCommand {
                tick: frame.tick,
                time_s: frame.time_s,
                value: out.reference.value,
                mode: self.mode,
                padding: [0; 7],
            },
            EmulatorState {
                tick: frame.tick,
                time_s: frame.time_s,
                position_m: out.state.position_m,
                velocity_m_per_s: out.state.velocity_m_per_s,
                load_transfer_n: out.load_transfer_n,
                drum_decel_m_per_s2: drum_decel,
            },
        )
    }
}

/// The braking process's work per tick: the sequencer and the wheel controller.
pub struct BrakeCore {
    period_s: f64,
    spec: Option<SequenceSpec>,
    sequencer: Option<Sequencer>,
    controller: Box<dyn WheelController>,
    was_braking: bool,
    slot: u8,
}

impl BrakeCore {
    pub fn new(config: &RigConfig, scenario: &Scenario) -> Self {
        Self::with_controller(
            config,
            scenario,
            abs::controller(scenario.controller, config),
        )
    }

    /// The scenario's sequence with a wheel controller of the caller's choice
    /// (a controller process started by a swap, or another binary's).
    pub fn with_controller(
        config: &RigConfig,
        scenario: &Scenario,
        controller: Box<dyn WheelController>,
    ) -> Self {
        let spec = scenario.sequence();
        BrakeCore {
            period_s: config.sample_period_s(),
            spec,
            sequencer: spec.map(Sequencer::new),
            controller,
            was_braking: false,
            slot: 0,
        }
    }

    /// Publishes on `slot` (0 or 1).
    pub fn set_slot(&mut self, slot: u8) {
        self.slot = slot;
    }

    pub fn slot(&self) -> u8 {
        self.slot
    }

    /// Takes over the running sequence from another controller process's
    /// state (a controller joining mid-run): same phase, supply and phase
    /// start, and the wheel controller starts from the measured state. When
    /// the sequence is already braking, the controller is reset now rather
    /// than at a braking edge it will never see.
    pub fn resume_sequence(&mut self, state: &SequenceState) {
        let (Some(spec), Some(phase)) = (self.spec, phase_from_code(state.phase)) else {
            return;
        };
        self.sequencer = Some(Sequencer::resume(
            spec,
            phase,
            state.supply_pressure_bar,
            state.phase_start_s,
        ));
        self.controller.reset();
        self.was_braking = phase.braking();
    }

    pub fn controller_kind(&self) -> ControllerKind {
        self.controller.kind()
    }

    /// Replaces the wheel controller; the new one takes over at the next tick
    /// from the measured state alone.
    pub fn swap_controller(&mut self, mut controller: Box<dyn WheelController>) {
        controller.reset();
        self.controller = controller;
    }

    pub fn step(&mut self, frame: &SensorFrame) -> (BrakeCommand, SequenceState) {
        let (phase, supply_bar, phase_start_s) = match &mut self.sequencer {
            Some(seq) => {
                let phase = seq.step(
                    frame.time_s,
                    self.period_s,
                    frame.drum_speed_m_per_s,
                    frame.brake_pressure_bar,
                );
                (phase, seq.supply_bar(), seq.phase_start_s())
            }
            None => (Phase::HoldSpeed, 0.0, 0.0),
        };
        let braking = phase.braking();
        if braking && !self.was_braking {
            self.controller.reset();
        }
        self.was_braking = braking;
        let valves = if braking {
            self.controller.step(&BrakeMeasurement {
                tick: frame.tick,
                time_s: frame.time_s,
                period_s: self.period_s,
                wheel_speed_rad_per_s: frame.wheel_speed_rad_per_s,
                drum_speed_m_per_s: frame.drum_speed_m_per_s,
                brake_pressure_bar: frame.brake_pressure_bar,
                supply_pressure_bar: supply_bar,
            })
        } else {
            ValveState::Build
        };
        let demand = if braking {
            self.controller.pressure_demand_bar().unwrap_or(f64::NAN)
        } else {
            f64::NAN
        };
        (
            BrakeCommand {
                tick: frame.tick,
                time_s: frame.time_s,
                supply_pressure_bar: supply_bar,
                pressure_demand_bar: demand,
                controller: self.controller.kind() as u8,
                valves: valves_code(valves),
                phase: phase as u8,
                slot: self.slot,
                padding: 0,
            },
            SequenceState {
                tick: frame.tick,
                time_s: frame.time_s,
                supply_pressure_bar: supply_bar,
                phase_start_s,
                phase: phase as u8,
                slot: self.slot,
                padding: [0; 6],
            },
        )
    }
}

/// Whether the run is over after the tick that produced `brake`.
pub fn run_complete(frame: &SensorFrame, brake: &BrakeCommand, max_ticks: u64) -> bool {
    let blown_up = !(frame.actuator_position_m.is_finite() && frame.load_cell_force_n.is_finite());
    frame.tick + 1 >= max_ticks || brake.phase == Phase::Done as u8 || blown_up
}

/// Ticks in the safe state after a watchdog trip that end the run
/// (`Scenario::hold_after_trip_s`).
pub fn hold_after_trip_ticks(config: &RigConfig, scenario: &Scenario) -> u64 {
    (scenario.hold_after_trip_s / config.sample_period_s()).ceil() as u64
}

/// Ticks a scenario may run at most.
pub fn max_ticks(config: &RigConfig, scenario: &Scenario) -> u64 {
    (scenario.max_duration_s / config.sample_period_s()).ceil() as u64
}
