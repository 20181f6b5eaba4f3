//! The in-process runner: the three cores of [`rig_model::cores`] composed in
//! one process, in the rig's order. Deterministic; no wall clock is read.

use rig_config::RigConfig;
use rig_config::scenario::Scenario;
use rig_model::control::WheelController;
use rig_model::cores::{BrakeCore, EmulatorCore, PlantCore, max_ticks, run_complete};
use rig_model::plant::longitudinal::Longitudinal;
use rig_model::plant::vertical::VerticalCorner;
use rig_model::record::{PlantInternals, TickRecord, tick_record};

/// The three cores composed in one process, in the rig's order.
pub struct Simulation {
    config: RigConfig,
    max_ticks: u64,
    plant: PlantCore,
    emulator: EmulatorCore,
    brake: BrakeCore,
    done: bool,
}

impl Simulation {
    pub fn new(config: RigConfig, scenario: &Scenario) -> Self {
        let plant = PlantCore::new(&config, scenario);
        let emulator = EmulatorCore::new(&config, &plant.sensors());
        Simulation {
            max_ticks: max_ticks(&config, scenario),
            brake: BrakeCore::new(&config, scenario),
            plant,
            emulator,
            done: false,
            config,
        }
    }

    /// A session's next run in lockstep, in process: the plant and the
    /// emulator keep their state and take the run's configuration
    /// ([`PlantCore::start_run`], [`EmulatorCore::reconfigure`]), the
    /// braking controller is a fresh one for the run, as in `rig up`.
    pub fn next_run(&mut self, config: RigConfig, scenario: &Scenario) {
        self.plant.start_run(&config, scenario);
        self.emulator.reconfigure(&config);
        self.brake = BrakeCore::new(&config, scenario);
        self.max_ticks = max_ticks(&config, scenario);
        self.done = false;
        self.config = config;
    }

    /// Runs to the end of the run and returns its records.
    pub fn run_to_end(&mut self) -> Vec<TickRecord> {
        let mut records = Vec::with_capacity(self.max_ticks.min(100_000) as usize);
        while !self.done {
            records.push(self.step());
        }
        records
    }

    pub fn config(&self) -> &RigConfig {
        &self.config
    }

    pub fn finished(&self) -> bool {
        self.done
    }

    pub fn vertical(&self) -> &VerticalCorner {
        self.plant.vertical()
    }

    pub fn longitudinal_mut(&mut self) -> &mut Longitudinal {
        self.plant.longitudinal_mut()
    }

    /// Replaces the wheel controller; the new one takes over at the next tick
    /// from the measured state alone.
    pub fn swap_controller(&mut self, controller: Box<dyn WheelController>) {
        self.brake.swap_controller(controller);
    }

    /// Runs one tick and returns what it measured and decided.
    pub fn step(&mut self) -> TickRecord {
        let frame = self.plant.sensors();
        let (actuator, emulated) = self.emulator.step(&frame);
        let (brake, _sequence) = self.brake.step(&frame);
        let vs = self.plant.vertical().sensors();
        let ls = self.plant.longitudinal().sensors();
        self.plant.advance(&actuator, &brake);
        let internals = PlantInternals {
            tire_force_n: ls.tire_force_n,
            tire_normal_force_n: vs.tire_normal_force_n,
            applied_reference: self.plant.applied_reference(),
        };
        self.done = run_complete(&frame, &brake, self.max_ticks);
        tick_record(
            &self.config,
            &frame,
            &emulated,
            &actuator,
            &brake,
            internals,
        )
    }

    /// Runs to the end, calling `progress(tick, max_ticks)` every 1000 ticks.
    pub fn run(mut self, mut progress: impl FnMut(u64, u64)) -> Vec<TickRecord> {
        // Reserve for typical runs only; a very long scenario grows as it goes.
        let mut records = Vec::with_capacity(self.max_ticks.min(100_000) as usize);
        while !self.done {
            let record = self.step();
            records.push(record);
            if (record.tick + 1).is_multiple_of(1000) {
                progress(record.tick + 1, self.max_ticks);
            }
        }
        records
    }
}
