//! The braking-controller process: the test sequencer and a wheel
//! controller, between the sensor frames and the brake commands.
//!
//! Each controller process publishes on its own slot (0 or 1); the watchdog
//! names the slot that applies at each tick, so a second process can run in
//! shadow beside the active one and take over at a tick boundary (a hot
//! swap). A process that starts mid-run resumes the running sequence from
//! the other slot's `SequenceState` of a tick before its first frame (its
//! first frame comes without one when it started after the other slot
//! published the tick before, as a lockstep swap's candidate started while
//! the ticks are held does: it then publishes nothing for that frame and
//! joins at the next), and its wheel controller starts from the measured
//! state. [`run_with`] takes any [`WheelController`], so another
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
    let mut join = Join::default();
    let mut active_from: Option<u64> = None;
    let result = for_each_frame(
        &sensor,
        &[&command, &sequence, &peer_sequence, &select],
        &mut heartbeats,
        stop,
        |frame| {
            if !join.joined {
                join.take(&peer_sequence, options.slot)?;
                match join.at(frame.tick) {
                    JoinAt::Fresh => {}
                    JoinAt::Skip => return Ok(()),
                    JoinAt::Resume(state) => resume(&mut core, &state, frame.tick),
                    JoinAt::Alone => {
                        tracing::warn!(
                            tick = frame.tick,
                            "joined mid-run with no sequence to resume from"
                        );
                    }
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
        },
    )?;
    Ok(result)
}

/// How a controller that starts mid-run joins: it takes the running
/// sequence over from the other slot's newest state of a tick before the
/// frame. Its first frame's tick may have none yet (it started after the
/// other slot published the tick before: a lockstep swap's candidate,
/// started while the ticks are held, always does): it publishes nothing for
/// that frame, and at the next one takes the state the other slot published
/// for it. A frame with none even then (no other slot runs) starts the
/// sequence afresh: a shadow that may disagree, which the comparison shows.
#[derive(Debug, Default)]
struct Join {
    joined: bool,
    /// Frames seen before joining.
    frames: u64,
    /// The other slot's newest state, and the newest before it (states of
    /// the frame being handled may come before the frame: they serve the
    /// next one).
    newest: Option<SequenceState>,
    previous: Option<SequenceState>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum JoinAt {
    /// Tick 0: the run's start, nothing to join.
    Fresh,
    /// Nothing to resume from yet: publish nothing for this frame.
    Skip,
    Resume(SequenceState),
    /// No other slot's state: the sequence starts afresh.
    Alone,
}

impl Join {
    /// Takes the other slot's states that came in.
    fn take(&mut self, peer: &Receiver<SequenceState>, own_slot: u8) -> Result<(), IpcError> {
        while let Some(s) = peer.try_receive()? {
            self.seen(s, own_slot);
        }
        Ok(())
    }

    fn seen(&mut self, s: SequenceState, own_slot: u8) {
        if s.slot == own_slot || self.newest.is_some_and(|n| s.tick <= n.tick) {
            return;
        }
        self.previous = self.newest.replace(s);
    }

    /// What frame `tick` does about joining.
    fn at(&mut self, tick: u64) -> JoinAt {
        self.frames += 1;
        if tick == 0 {
            self.joined = true;
            return JoinAt::Fresh;
        }
        let before = [self.newest, self.previous]
            .into_iter()
            .flatten()
            .find(|s| s.tick < tick);
        match before {
            Some(state) => {
                self.joined = true;
                JoinAt::Resume(state)
            }
            None if self.frames == 1 => JoinAt::Skip,
            None => {
                self.joined = true;
                JoinAt::Alone
            }
        }
    }
}

fn resume(core: &mut BrakeCore, state: &SequenceState, tick: u64) {
    tracing::info!(
        tick,
        from_tick = state.tick,
        phase = state.phase,
        "joined mid-run: resuming the running sequence"
    );
    core.resume_sequence(state);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(tick: u64, slot: u8) -> SequenceState {
        SequenceState {
            tick,
            slot,
            ..SequenceState::default()
        }
    }

    #[test]
    fn a_controller_starting_at_tick_0_joins_nothing() {
        let mut join = Join::default();
        assert_eq!(join.at(0), JoinAt::Fresh);
        assert!(join.joined);
    }

    #[test]
    fn a_controller_joins_with_the_other_slots_newest_state_of_a_tick_before_its_frame() {
        let mut join = Join::default();
        join.seen(state(40, 0), 1);
        join.seen(state(41, 0), 1);
        join.seen(state(41, 1), 1);
        assert_eq!(join.at(42), JoinAt::Resume(state(41, 0)));
    }

    #[test]
    fn a_first_frame_without_the_tick_before_is_skipped_and_the_next_takes_the_state_published_for_it()
     {
        let mut join = Join::default();
        // Held before tick 1650: started after the other slot's state of
        // 1649. Frame 1650 and the other slot's state of it race.
        join.seen(state(1650, 0), 1);
        assert_eq!(join.at(1650), JoinAt::Skip);
        assert!(!join.joined);
        join.seen(state(1651, 0), 1);
        assert_eq!(join.at(1651), JoinAt::Resume(state(1650, 0)));
        // The other order of the race: the same join.
        let mut join = Join::default();
        assert_eq!(join.at(1650), JoinAt::Skip);
        join.seen(state(1650, 0), 1);
        assert_eq!(join.at(1651), JoinAt::Resume(state(1650, 0)));
    }

    #[test]
    fn with_no_other_slot_the_second_frame_starts_the_sequence_afresh() {
        let mut join = Join::default();
        join.seen(state(7, 1), 1);
        assert_eq!(join.at(8), JoinAt::Skip);
        assert_eq!(join.at(9), JoinAt::Alone);
        assert!(join.joined);
    }
}
