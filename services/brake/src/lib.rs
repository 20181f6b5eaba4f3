//! The braking-controller process: the test sequencer and a wheel
//! controller, between the sensor frames and the brake commands.
//!
//! Each controller process publishes on its own slot (0 or 1); the watchdog
//! names the slot that applies at each tick, so a second process can run in
//! shadow beside the active one and take over at a tick boundary (a hot
//! swap). A process that starts mid-run resumes the running sequence from
//! the other slot's `SequenceState` and its wheel controller starts from the
//! measured state. [`run_with`] takes any [`WheelController`], so another
//! binary (a newer build, another algorithm) is a small `main` around it.
//!
//! A standby (a set's `standby = true` controller, ros2_control's fallback
//! controller) is this same process on `--slot 1` from the start: it
//! computes on every frame beside the active one, so at the tick the
//! watchdog hands it the brake its controller state is the active one's
//! (in lockstep bit for bit: the watchdog waits for both). A restarted
//! controller joins mid-run as above and stands by in its turn.

use core::time::Duration;

use rig_config::RigConfig;
use rig_config::scenario::{Scenario, ScenarioError};
use rig_model::control::{WheelController, abs};
use rig_model::cores::BrakeCore;
use rig_msgs::ControllerKind;
use rig_msgs::topics::{BRAKE, BRAKE_SELECT, SENSOR, SEQUENCE};
use rig_msgs::{BrakeCommand, BrakeSelect, SensorFrame, SequenceState, role, slot};
use rig_node::ipc::{IpcError, Receiver, Sender};
use rig_node::process::{FrameStats, Heartbeats, ProcessArgs, StopFlag, for_each_frame};

#[derive(Debug, thiserror::Error)]
pub enum BrakeError {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("--slot {0}: the slots are 0 and 1")]
    Slot(u8),
}

/// Faults a controller process can be told to have, for the swap tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Fault {
    /// Aborts right after opening its ports (it leaves its iceoryx2
    /// resources behind, like a crash).
    CrashAtStart,
    /// Stops answering once its slot has become the active one: no more
    /// commands, no more beats, until it is killed.
    HangWhenActive,
}

/// How a controller process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BrakeOptions {
    pub slot: u8,
    /// Overrides the scenario's controller.
    pub controller: Option<ControllerKind>,
    pub fault: Option<Fault>,
}

/// Runs with the scenario's (or the option's) controller from `rig_model`.
pub fn run(
    args: &ProcessArgs,
    options: BrakeOptions,
    stop: &StopFlag,
) -> Result<FrameStats, BrakeError> {
    run_with(args, options, stop, |config, scenario| {
        abs::controller(options.controller.unwrap_or(scenario.controller), config)
    })
}

/// Runs until the run-complete frame or a stop signal, with the wheel
/// controller `make` builds.
pub fn run_with(
    args: &ProcessArgs,
    options: BrakeOptions,
    stop: &StopFlag,
    make: impl FnOnce(&RigConfig, &Scenario) -> Box<dyn WheelController>,
) -> Result<FrameStats, BrakeError> {
    if usize::from(options.slot) >= slot::COUNT {
        return Err(BrakeError::Slot(options.slot));
    }
    let (config, scenario) = args.load()?;
    let node = args.ipc().node(&format!("brake{}", options.slot))?;
    let sensor = Receiver::<SensorFrame>::open(&node, SENSOR, 16)?.with_wait(args.wait());
    let command = Sender::<BrakeCommand>::open(&node, BRAKE)?;
    let sequence = Sender::<SequenceState>::open(&node, SEQUENCE)?;
    // The other slot's sequence, to resume from when joining mid-run.
    let peer_sequence = Receiver::<SequenceState>::open_unwoken(&node, SEQUENCE, 64)?;
    let select = Receiver::<BrakeSelect>::open_unwoken(&node, BRAKE_SELECT, 16)?;
    let mut heartbeats = Heartbeats::open(&node, role::BRAKE)?.every(args.beat_every_ticks());
    if options.fault == Some(Fault::CrashAtStart) {
        tracing::error!("fault injection: crashing at start");
        std::process::abort();
    }
    let controller = make(&config, &scenario);
    let kind = controller.kind();
    let mut core = BrakeCore::with_controller(&config, &scenario, controller);
    core.set_slot(options.slot);
    tracing::info!(
        slot = options.slot,
        controller = kind.as_str(),
        "braking controller"
    );
    let mut first = true;
    let mut active_from: Option<u64> = None;
    let result = for_each_frame(&sensor, &mut heartbeats, stop, |frame| {
        if first {
            first = false;
            if frame.tick > 0 {
                join_running_sequence(&mut core, &peer_sequence, options.slot, frame.tick)?;
            }
        }
        while let Some(s) = select.try_receive()? {
            active_from = (s.active_slot == options.slot).then_some(s.from_tick);
        }
        if options.fault == Some(Fault::HangWhenActive)
            && active_from.is_some_and(|t| t <= frame.tick)
        {
            tracing::error!(
                tick = frame.tick,
                "fault injection: hanging now that this slot is active"
            );
            while !stop.raised() {
                std::thread::sleep(Duration::from_millis(50));
            }
            return Ok(());
        }
        let (brake, seq) = core.step(frame);
        // The sequence state goes first: once the watchdog has the command,
        // the tick may end, and the last tick's state must already be out.
        // Nobody blocks on it; the logger drains it.
        sequence.publish(seq)?;
        command.send(brake)?;
        Ok::<(), BrakeError>(())
    })?;
    Ok(result)
}

/// A controller that starts mid-run takes the sequence over from the other
/// slot's newest state before this tick; with none, it starts the sequence
/// afresh (it is then a shadow that may disagree, which the comparison shows).
fn join_running_sequence(
    core: &mut BrakeCore,
    peer_sequence: &Receiver<SequenceState>,
    own_slot: u8,
    tick: u64,
) -> Result<(), IpcError> {
    let mut newest: Option<SequenceState> = None;
    while let Some(s) = peer_sequence.try_receive()? {
        if s.slot != own_slot && s.tick < tick && newest.is_none_or(|n| s.tick >= n.tick) {
            newest = Some(s);
        }
    }
    match newest {
        Some(state) => {
            tracing::info!(
                tick,
                from_tick = state.tick,
                phase = state.phase,
                "joined mid-run: resuming the running sequence"
            );
            core.resume_sequence(&state);
        }
        None => tracing::warn!(tick, "joined mid-run with no sequence to resume from"),
    }
    Ok(())
}
