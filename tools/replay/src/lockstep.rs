//! The replay as the tick owner of a set of one: it publishes recorded
//! frame k on the rig's sensor topic, waits for the controller's brake
//! command k, and only then publishes frame k+1 (the run protocol of
//! `docs/src/architecture.md`, with the replay in the plant's place and no
//! emulator or watchdog). Nothing the controller computes reaches the next
//! frame: the loop is open.

use std::time::{Duration, Instant};

use rig_msgs::topics::{BRAKE, BRAKE_SELECT, HEARTBEAT, SENSOR, SEQUENCE};
use rig_msgs::{
    BrakeCommand, BrakeSelect, Heartbeat, SensorFrame, SequenceState, process_state, role, slot,
    status,
};
use rig_node::ipc::{IpcNode, IpcSettings, LOCKSTEP_SPIN, Receiver, Sender, Wait};
use rig_node::process::StopFlag;

use crate::ReplayError;
use crate::controller::ControllerProcess;
use crate::plan::Segment;

/// How long a controller may take to open its ports and beat READY (a
/// debug build loading its configuration on a busy machine).
pub const READY_TIMEOUT: Duration = Duration::from_secs(30);

/// How long one wait lasts before the controller is looked at again: a
/// dead one is noticed within it.
const WAIT_SLICE: Duration = Duration::from_millis(50);

/// The replay's ports on the rig's topics.
pub struct Driver {
    sensor: Sender<SensorFrame>,
    select: Sender<BrakeSelect>,
    sequence: Sender<SequenceState>,
    brake: Receiver<BrakeCommand>,
    heartbeat: Receiver<Heartbeat>,
    selections: u64,
    /// SIGINT or SIGTERM: the replay stops at its next wait and cleans up.
    stop: Option<StopFlag>,
    // Last: the ports go before their node.
    _node: IpcNode,
}

/// One segment replayed.
#[derive(Debug, Clone)]
pub struct SegmentRun {
    /// The controller's command of each frame, in tick order.
    pub commands: Vec<BrakeCommand>,
    /// Wall time of the frames' lockstep, from the first frame to the last
    /// command.
    pub lockstep_s: f64,
}

impl Driver {
    /// Opens the ports; do it before a controller starts, so that its
    /// subscribers find the services and the replay's publishers.
    pub fn open(ipc: &IpcSettings, stop: Option<StopFlag>) -> Result<Self, ReplayError> {
        let node = ipc.node("replay")?;
        let wait = Wait::SpinThenBlock(LOCKSTEP_SPIN);
        Ok(Driver {
            sensor: Sender::open(&node, SENSOR)?,
            select: Sender::open(&node, BRAKE_SELECT)?,
            sequence: Sender::open(&node, SEQUENCE)?,
            brake: Receiver::open(&node, BRAKE, 64)?.with_wait(wait),
            heartbeat: Receiver::open_unwoken(&node, HEARTBEAT, 256)?,
            selections: 0,
            stop,
            _node: node,
        })
    }

    /// Drops the beats received so far: call it before a controller
    /// starts, so that [`Self::wait_ready`] sees only the new one's (an
    /// earlier segment's has exited by then).
    pub fn forget_beats(&self) -> Result<(), ReplayError> {
        while self.heartbeat.try_receive()?.is_some() {}
        Ok(())
    }

    /// Waits for the controller's first beat (it beats once its ports are
    /// open, READY until the first frame).
    pub fn wait_ready(&self, controller: &mut ControllerProcess) -> Result<(), ReplayError> {
        let by = Instant::now() + READY_TIMEOUT;
        loop {
            while let Some(beat) = self.heartbeat.try_receive()? {
                // Any braking controller's beat since [`Self::forget_beats`]:
                // the prefix is the replay's own, so it is this one's (or,
                // under a wrapper script, its child's).
                if beat.role == role::BRAKE {
                    if beat.state == process_state::FAILED {
                        return Err(not_ready(controller, "it beat FAILED".to_owned()));
                    }
                    return Ok(());
                }
            }
            self.check_stop(None)?;
            if let Some(status) = controller.exited() {
                let why = format!(
                    "it exited ({})",
                    crate::controller::describe_exit(Some(status))
                );
                return Err(not_ready(controller, why));
            }
            if Instant::now() > by {
                let why = format!("no heartbeat within {READY_TIMEOUT:?}");
                return Err(not_ready(controller, why));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Replays `frames` (one segment, consecutive ticks) through the ready
    /// `controller` on `segment.slot`: the selection naming its slot from
    /// the first tick, the sequence state to resume from, then frame by
    /// frame, and the run-complete frame one period after the last.
    pub fn run_segment(
        &mut self,
        segment: &Segment,
        frames: &[SensorFrame],
        controller: &mut ControllerProcess,
        period_s: f64,
        tick_timeout: Duration,
    ) -> Result<SegmentRun, ReplayError> {
        while self.brake.try_receive()?.is_some() {}
        self.selections += 1;
        self.select.send(BrakeSelect {
            sequence: self.selections,
            from_tick: segment.first_tick,
            active_slot: segment.slot,
            standby_slot: slot::NONE,
            ..BrakeSelect::default()
        })?;
        if let Some(state) = segment.resume {
            // As the other slot's: a controller joining mid-run resumes
            // only from a slot not its own (`rig_brake`).
            self.sequence.send(SequenceState {
                slot: slot::other(segment.slot),
                ..state
            })?;
        }
        let started = Instant::now();
        let mut commands = Vec::with_capacity(frames.len());
        for frame in frames {
            self.sensor.send(*frame)?;
            commands.push(self.await_command(
                frame.tick,
                segment.slot,
                controller,
                tick_timeout,
            )?);
        }
        let lockstep_s = started.elapsed().as_secs_f64();
        if let Some(last) = frames.last() {
            self.sensor.send(SensorFrame {
                tick: last.tick + 1,
                time_s: last.time_s + period_s,
                status: last.status | status::RUN_COMPLETE,
                ..*last
            })?;
        }
        Ok(SegmentRun {
            commands,
            lockstep_s,
        })
    }

    fn await_command(
        &self,
        tick: u64,
        own_slot: u8,
        controller: &mut ControllerProcess,
        timeout: Duration,
    ) -> Result<BrakeCommand, ReplayError> {
        let by = Instant::now() + timeout;
        // Whether the last wait found nothing: only then is the controller
        // looked at (a syscall), so a dead one is noticed within a slice.
        let mut quiet = false;
        loop {
            while let Some(command) = self.brake.try_receive()? {
                if command.tick == tick && command.slot == own_slot {
                    return Ok(command);
                }
            }
            self.check_stop(Some(tick))?;
            if quiet && let Some(status) = controller.exited() {
                return Err(ReplayError::ControllerDied {
                    controller: controller.label.clone(),
                    pid: controller.pid,
                    tick,
                    status: crate::controller::describe_exit(Some(status)),
                    log: controller.log_tail(),
                });
            }
            let left = by.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(ReplayError::TickTimeout {
                    controller: controller.label.clone(),
                    pid: controller.pid,
                    tick,
                    timeout,
                    log: controller.log_tail(),
                });
            }
            // A wait may end without a sample (a notification taken with an
            // earlier one): the loop looks again.
            quiet = !self.brake.wait(left.min(WAIT_SLICE))?;
        }
    }
}

impl Driver {
    fn check_stop(&self, tick: Option<u64>) -> Result<(), ReplayError> {
        match &self.stop {
            Some(stop) if stop.raised() => Err(ReplayError::Interrupted { tick }),
            _ => Ok(()),
        }
    }
}

fn not_ready(controller: &ControllerProcess, why: String) -> ReplayError {
    ReplayError::ControllerNotReady {
        controller: controller.label.clone(),
        pid: controller.pid,
        why,
        log: controller.log_tail(),
    }
}
