//! The plant process: the simulated rig standing in for the hardware I/O
//! process. It owns the tick and publishes sensor frames exactly as the I/O
//! process does: both run [`rig_tick::run`], the plant around
//! [`PlantCore`].

use std::convert::Infallible;

use rig_config::RigConfig;
use rig_config::scenario::Scenario;
use rig_model::cores::PlantCore;
use rig_msgs::{ActuatorCommand, BrakeCommand, SensorFrame, is_idle_tick, role};
use rig_node::process::{ProcessArgs, StopFlag};
use rig_node::session::Corner;
use rig_tick::{OwnerStats, RigBackend, TickOwnerError};

pub type PlantError = TickOwnerError<Infallible>;

/// The simulated rig as a tick owner's backend. Its tick is its own count of
/// advances, which the loop keeps in step with the loop's.
pub struct SimulatedRig(pub PlantCore);

impl RigBackend for SimulatedRig {
    type Error = Infallible;

    fn sample(&mut self, tick: u64, time_s: f64) -> Result<SensorFrame, Infallible> {
        let mut frame = self.0.sensors();
        if is_idle_tick(tick) {
            // A session's realtime idle: the core counts on from the run's
            // end, the frame carries the idle tick and time.
            frame.tick = tick;
            frame.time_s = time_s;
        } else {
            debug_assert_eq!(tick, self.0.tick());
        }
        Ok(frame)
    }

    fn apply(
        &mut self,
        actuator: &ActuatorCommand,
        brake: &BrakeCommand,
    ) -> Result<(), Infallible> {
        self.0.advance(actuator, brake);
        Ok(())
    }

    fn enter_safe_state(&mut self) -> Result<(), Infallible> {
        self.0.enter_safe_state();
        Ok(())
    }

    fn leave_safe_state(&mut self) -> Result<(), Infallible> {
        self.0.leave_safe_state();
        Ok(())
    }

    fn in_safe_state(&self) -> bool {
        self.0.in_safe_state()
    }

    fn start_run(
        &mut self,
        config: &RigConfig,
        scenario: &Scenario,
        corner: Corner,
    ) -> Result<(), Infallible> {
        match corner {
            Corner::Carried => self.0.start_run(config, scenario),
            Corner::Reset => self.0.start_fresh_run(config, scenario),
        }
        Ok(())
    }

    fn resets_corner(&self) -> bool {
        true
    }

    fn end_run(&mut self) -> Result<(), Infallible> {
        self.0.end_run();
        Ok(())
    }
}

/// Waits for START, runs the scenario, publishes the run-complete frame
/// (with `--session-runs`: a session's runs, keeping the rig's state or,
/// for a run with `corner = "reset"`, from the scenario's initial state).
pub fn run(args: &ProcessArgs, stop: &StopFlag) -> Result<OwnerStats, PlantError> {
    let (config, scenario) = args.load()?;
    let mut rig = SimulatedRig(PlantCore::new(&config, &scenario));
    rig_tick::run(args, stop, "plant", role::PLANT, &mut rig)
}
