//! The tick loop, in the order a tick runs. Per tick k:
//!
//! 0. lockstep: wait while the supervisor **holds** frame k (a swap,
//!    `hold.rs`);
//! 1. **sample** the rig: sensor frame k;
//! 2. **publish** it, which starts the set's tick;
//! 3. **collect** the tick's inputs, as the pacing says (lockstep: wait
//!    for them, and for a swap's shadow command if SHADOW asks; realtime:
//!    until the deadline), then look at run control: STOP or SAFE_STOP end
//!    the run here, in the safe state;
//! 4. **arbitrate**: apply the watchdog's newest decision, its trip to the
//!    safe state and the brake slot it names
//!    ([`rig_arbiter::command_to_apply`]; the owner picks no slot itself);
//! 5. **apply** the actuator and brake commands to the rig;
//! 6. **beat**; after the last tick, the run-complete frame.
//!
//! A session's realtime idle between runs ticks the same way, as an idle
//! stretch (`stretch.rs`: idle frames, the brake released, no end of its
//! own); run control is looked at after each of its ticks (`session.rs`).

use std::time::Instant;

use rig_arbiter::command_to_apply;
use rig_config::RigConfig;
use rig_config::scenario::Scenario;
use rig_model::cores::{hold_after_trip_ticks, max_ticks, run_complete};
use rig_msgs::topics::{RUN_RESULT, SENSOR};
use rig_msgs::{BrakeCommand, RunResult, SensorFrame, process_state, slot, status, trip};
use rig_node::ipc::Sender;
use rig_node::process::{Clock, Heartbeats, ProcessArgs, StopFlag};

use crate::hold;
use crate::inputs::Inputs;
use crate::pacing::{self, Pacing, WaitBeat, Waited};
use crate::run_control::{self, Ending};
use crate::safe_state::{self, SafeStateCause, WatchdogTransition};
use crate::stretch::{RunLimits, Stretch};
use crate::view::RunView;
use crate::{LatencySummary, OwnerStats, RigBackend, SAFETY_TIMEOUT, TickOwnerError};

type Result<T, B> = core::result::Result<T, TickOwnerError<<B as RigBackend>::Error>>;

/// Waits for START, runs the scenario through `backend`, publishes the
/// run-complete frame. `node_name` names the iceoryx2 node ("plant", "io").
/// With `--session-runs` it stays up across a session's runs instead
/// (`session.rs`).
pub fn run<B: RigBackend>(
    args: &ProcessArgs,
    stop: &StopFlag,
    node_name: &str,
    owner_role: u8,
    backend: &mut B,
) -> Result<OwnerStats, B> {
    let (config, scenario) = args.load()?;
    let node = args.ipc().node(node_name)?;
    let sensor = Sender::<SensorFrame>::open(&node, SENSOR)?;
    let result = Sender::<RunResult>::open(&node, RUN_RESULT)?;
    let inputs = Inputs::open(&node, args.wait())?;
    let heartbeats = Heartbeats::open(&node, owner_role)?.every(args.beat_every_ticks());
    let mut owner = TickOwner {
        backend,
        stop,
        sensor,
        result,
        inputs,
        heartbeats,
        clock: args.clock,
        // No run yet: the configuration's rate, for an idle before one.
        stretch: Stretch::run(args.clock, &config, RunLimits::new(0, 0)),
        stats: OwnerStats::default(),
        view: RunView::default(),
        run: 0,
    };
    if args.session_runs.is_some() {
        return crate::session::run(&mut owner, args);
    }
    if !run_control::await_start(
        &owner.inputs.control,
        &[&owner.sensor, &owner.inputs],
        &mut owner.heartbeats,
        stop,
    )? {
        return Ok(OwnerStats::default());
    }
    owner.begin_run(&config, &scenario);
    Ok(owner.run_ticks()?.0)
}

/// What follows a tick.
pub(crate) enum Next {
    Tick,
    /// The run is over: the run-complete frame is tick `at_tick`.
    RunComplete {
        at_tick: u64,
    },
}

pub(crate) struct TickOwner<'a, B: RigBackend> {
    pub(crate) backend: &'a mut B,
    pub(crate) stop: &'a StopFlag,
    sensor: Sender<SensorFrame>,
    /// The run's [`RunResult`], to the supervisor at its end.
    result: Sender<RunResult>,
    pub(crate) inputs: Inputs,
    pub(crate) heartbeats: Heartbeats,
    pub(crate) clock: Clock,
    /// The run or idle being ticked.
    pub(crate) stretch: Stretch,
    /// The stretch's (an idle's: its deadline misses over the session's
    /// idles; `session.rs`).
    pub(crate) stats: OwnerStats,
    /// The run's own view of itself (`view.rs`); none of an idle's ticks.
    view: RunView,
    /// The session's run being ticked (0 outside a session).
    pub(crate) run: u16,
}

impl<B: RigBackend> TickOwner<'_, B> {
    /// The run's settings from its configuration; pacing starts now (a
    /// realtime run's deadlines count from here).
    pub(crate) fn begin_run(&mut self, config: &RigConfig, scenario: &Scenario) {
        let limits = RunLimits::new(
            max_ticks(config, scenario),
            hold_after_trip_ticks(config, scenario),
        );
        self.stretch = Stretch::run(self.clock, config, limits);
        self.view = RunView::default();
    }

    /// Ticks 0, 1, ... to the run-complete frame; returns the run's stats
    /// and the run-complete frame's tick.
    pub(crate) fn run_ticks(&mut self) -> Result<(OwnerStats, u64), B> {
        let mut tick = 0;
        // Wall time is reported, never acted on.
        let started = Instant::now();
        loop {
            match self.tick(tick)? {
                Next::Tick => tick += 1,
                Next::RunComplete { at_tick } => {
                    let stats = self.finish(at_tick)?;
                    let wall_s = started.elapsed().as_secs_f64();
                    tracing::info!(
                        ticks = at_tick,
                        wall_s,
                        us_per_tick = wall_s * 1e6 / at_tick.max(1) as f64,
                        "ticks done"
                    );
                    return Ok((stats, at_tick));
                }
            }
        }
    }

    /// Tick `tick` of the stretch (a run's, or an idle's), top to bottom.
    pub(crate) fn tick(&mut self, tick: u64) -> Result<Next, B> {
        if matches!(self.stretch.pacing, Pacing::Lockstep(_)) {
            let period_s = 1.0 / self.stretch.rate_hz;
            let misses = self.stats.deadline_misses;
            let (inputs, beats) = (&mut self.inputs, &mut self.heartbeats);
            hold::await_release(tick, period_s, misses, inputs, beats, self.stop)?;
            // A STOP before the frame (while held, say) ends the run here:
            // this tick's frame is the one in the safe state.
            if self.ending() == Ending::Stop {
                return self.stopped_before_frame(tick);
            }
        }
        let time_s = self.stretch.time_s(tick);
        let mut frame = self.sample(tick, time_s)?;
        frame.status |= self.stretch.status();
        self.publish(frame)?;
        self.collect(tick, Instant::now())?;
        match self.ending() {
            Ending::No => {}
            Ending::Stop => return self.stopped(tick),
            Ending::SafeStop => return self.safe_stop(tick),
        }
        if pacing::missed_deadline(tick, self.inputs.newest_command_tick()) {
            self.stats.deadline_misses += 1;
        }
        let brake = self.arbitrate(tick, time_s)?;
        if !self.stretch.is_idle() {
            self.view.applied(brake.phase);
        }
        self.apply(&brake)?;
        self.beat(tick, time_s)?;
        let complete = match self.stretch.max_ticks() {
            Some(max_ticks) => {
                run_complete(&frame, &brake, max_ticks) || self.stretch.trip_hold_over(tick)
            }
            None => false,
        };
        if complete {
            Ok(Next::RunComplete { at_tick: tick + 1 })
        } else {
            Ok(Next::Tick)
        }
    }

    /// How run control ends the run at this point of the tick. An idle
    /// ends by the session's look at run control after its tick instead.
    fn ending(&self) -> Ending {
        if self.stretch.is_idle() {
            Ending::No
        } else {
            self.inputs.requests.ending(self.stop.raised())
        }
    }

    /// Frame `tick`, with the cause of the safe state if the rig is in it.
    fn sample(&mut self, tick: u64, time_s: f64) -> Result<SensorFrame, B> {
        let mut frame = self
            .backend
            .sample(tick, time_s)
            .map_err(TickOwnerError::Backend)?;
        safe_state::stamp(&mut frame, self.stats.safe_state_cause);
        Ok(frame)
    }

    /// Frame k starts the set's tick k.
    fn publish(&mut self, frame: SensorFrame) -> Result<(), B> {
        if !self.stretch.is_idle() {
            self.view.published(&frame);
        }
        self.sensor.send(frame)?;
        Ok(())
    }

    /// Takes the tick's inputs, as the pacing says (a realtime owner times
    /// its command from `sent_at`, when frame `tick` went out); a lockstep
    /// wait that times out, or the realtime fail-safe, enters the safe state.
    fn collect(&mut self, tick: u64, sent_at: Instant) -> Result<(), B> {
        match &mut self.stretch.pacing {
            Pacing::Lockstep(lockstep) => {
                let period_s = 1.0 / self.stretch.rate_hz;
                let misses = self.stats.deadline_misses;
                let mut beat = WaitBeat::new(&mut self.heartbeats, tick, period_s, misses);
                let waited = lockstep.await_tick(tick, &mut self.inputs, self.stop, &mut beat)?;
                if waited == Waited::Complete {
                    hold::await_shadow(tick, &mut self.inputs, self.stop, &mut beat)?;
                }
                if waited == Waited::TimedOut {
                    tracing::error!(
                        tick,
                        "no actuator command or safety state within {SAFETY_TIMEOUT:?}: safe state"
                    );
                    self.stats.safety_timeouts += 1;
                    let cause = SafeStateCause::SafetyTimeout;
                    safe_state::enter(self.backend, &mut self.stats, tick, cause)?;
                }
                if lockstep.await_logger(tick, &mut self.inputs, self.stop, &mut beat)? {
                    self.stats.logger_timeouts += 1;
                }
            }
            Pacing::Realtime(realtime) => {
                realtime.await_deadline(tick, sent_at, &mut self.inputs)?;
                // Ages count from the stretch's first tick.
                let first = realtime.first_tick();
                let local = |t: Option<u64>| t.map(|t| t.saturating_sub(first));
                if !self.backend.in_safe_state()
                    && let Some(cause) = self.stretch.fail_safe.check(
                        tick - first,
                        local(self.inputs.newest_command_tick()),
                        local(self.inputs.newest_safety_tick()),
                    )
                {
                    tracing::error!(tick, ?cause, "local fail-safe: safe state");
                    safe_state::enter(self.backend, &mut self.stats, tick, cause)?;
                }
            }
        }
        Ok(())
    }

    /// Applies the watchdog's newest decision: its trip or cleared trip
    /// ([`Self::follow_watchdog`]), and the brake command of the slot it
    /// names (released if there is none, it is too old, or the owner idles).
    fn arbitrate(&mut self, tick: u64, time_s: f64) -> Result<BrakeCommand, B> {
        self.follow_watchdog(tick)?;
        // No decision yet, no brake.
        let named = self
            .inputs
            .newest
            .safety
            .map_or(slot::NONE, |s| s.brake_slot);
        let named = self.stretch.brake_slot(named);
        let latest = &self.inputs.newest.brake;
        let timing = self.stretch.arbiter_timing();
        let (brake, released) = command_to_apply(latest, named, tick, time_s, timing);
        if released {
            self.stats.brake_released += 1;
        }
        Ok(brake)
    }

    /// The watchdog's newest state at `tick`: a trip enters the safe state,
    /// a cleared trip leaves a safe state a trip entered.
    pub(crate) fn follow_watchdog(&mut self, tick: u64) -> Result<(), B> {
        let safety = self.inputs.newest.safety;
        let in_safe_state = self.backend.in_safe_state();
        match safe_state::on_watchdog(safety.as_ref(), in_safe_state, self.stats.safe_state_cause) {
            Some(WatchdogTransition::Trip { reason }) => {
                tracing::error!(
                    tick,
                    reason = trip::name(reason),
                    "watchdog trip: safe state"
                );
                let cause = SafeStateCause::WatchdogTrip;
                safe_state::enter(self.backend, &mut self.stats, tick, cause)?;
                self.stretch.tripped(tick);
            }
            Some(WatchdogTransition::Cleared) => {
                tracing::warn!(tick, "watchdog trip cleared: leaving the safe state");
                safe_state::leave(self.backend, &mut self.stats)?;
                self.stretch.trip_cleared();
            }
            None => {}
        }
        Ok(())
    }

    /// The newest actuator command (none yet: the default) and `brake`.
    fn apply(&mut self, brake: &BrakeCommand) -> Result<(), B> {
        let actuator = self.inputs.newest.actuator.unwrap_or_default();
        self.backend
            .apply(&actuator, brake)
            .map_err(TickOwnerError::Backend)?;
        self.stats.ticks += 1;
        Ok(())
    }

    /// The beat due after tick `tick`, if one is (a run's every tick, an
    /// idle's as it says).
    fn beat(&mut self, tick: u64, time_s: f64) -> Result<(), B> {
        let misses = self.stats.deadline_misses;
        if let Some(b) = self.stretch.beat_after(tick, time_s, misses) {
            let (tick, time_s, state) = (b.tick, b.time_s, b.state);
            self.heartbeats
                .beat(tick, time_s, state, 0, b.deadline_misses)?;
        }
        Ok(())
    }

    /// SAFE_STOP at `tick`: the safe state, one more tick of it on record.
    fn safe_stop(&mut self, tick: u64) -> Result<Next, B> {
        if self.stop.raised() {
            tracing::error!(
                tick,
                "stop signal (supervisor gone?): safe state, then the end"
            );
        } else {
            tracing::error!(tick, "supervisor: safe stop");
        }
        self.end_in_safe_state(tick, SafeStateCause::SafeStop, true)
    }

    /// The supervisor's STOP at `tick`, whose frame is out: as a safe stop,
    /// for the stop (no fault: a session's next run leaves it).
    fn stopped(&mut self, tick: u64) -> Result<Next, B> {
        tracing::info!(tick, "run stopped: safe state, then the end");
        self.end_in_safe_state(tick, SafeStateCause::Stopped, true)
    }

    /// Lockstep: the supervisor's STOP before frame `tick` went out (it
    /// was held): that frame is the tick of the safe state on record.
    fn stopped_before_frame(&mut self, tick: u64) -> Result<Next, B> {
        tracing::info!(
            tick,
            "run stopped before its frame: safe state, then the end"
        );
        self.end_in_safe_state(tick, SafeStateCause::Stopped, false)
    }

    /// The run ends at `tick` in the safe state for `cause`, one tick of it
    /// on record: the next frame if `tick`'s is out, else `tick`'s own.
    fn end_in_safe_state(
        &mut self,
        tick: u64,
        cause: SafeStateCause,
        frame_out: bool,
    ) -> Result<Next, B> {
        if frame_out {
            // Frame `tick`'s inputs are in: it is a tick on record.
            self.view_answer(tick);
        }
        let (sensor, view) = (&self.sensor, &mut self.view);
        let (backend, stats, rate_hz) = (&mut *self.backend, &mut self.stats, self.stretch.rate_hz);
        let publish = |f| {
            view.published(&f);
            sensor.send(f)
        };
        let at_tick = if frame_out {
            safe_state::end_run(backend, stats, tick, cause, rate_hz, publish)?
        } else {
            safe_state::end_run_before_frame(backend, stats, tick, cause, rate_hz, publish)?
        };
        // Lockstep: the set answers that last frame before the run ends, as
        // it answers every other (realtime: the logger takes what came).
        if let Pacing::Lockstep(lockstep) = &self.stretch.pacing {
            let misses = self.stats.deadline_misses;
            let mut beat = WaitBeat::new(&mut self.heartbeats, at_tick, 1.0 / rate_hz, misses);
            lockstep.await_last_answer(at_tick - 1, &mut self.inputs, &mut beat)?;
        }
        self.view_answer(at_tick - 1);
        Ok(Next::RunComplete { at_tick })
    }

    /// The view's phase of tick `tick`, which ends the run in the safe
    /// state: the rig applies a released brake to it, but the recording
    /// joins it with the command of the slot the watchdog named, and so
    /// does the view.
    fn view_answer(&mut self, tick: u64) {
        let named = self
            .inputs
            .newest
            .safety
            .map_or(slot::NONE, |s| s.brake_slot);
        let (brake, _) = command_to_apply(
            &self.inputs.newest.brake,
            named,
            tick,
            self.stretch.time_s(tick),
            self.stretch.arbiter_timing(),
        );
        self.view.applied(brake.phase);
    }

    /// The last frame, tick `at_tick` marked run-complete, so every process
    /// ends its run; a realtime owner prints its latency line first (one
    /// per run, so the newest is always the run's).
    fn finish(&mut self, at_tick: u64) -> Result<OwnerStats, B> {
        self.stats.command_latency = self.stretch.pacing.command_latency();
        let latency = self.stats.command_latency;
        if let Pacing::Realtime(_) = self.stretch.pacing
            && let Some(line) = LatencySummary::marker_line(latency.as_ref())
        {
            // Never a panic on a broken stderr (rig_node::log); the
            // supervisor parses this line from the owner's log.
            rig_node::log::stderr_line(line);
        }
        let mut last = self.sample(at_tick, self.stretch.time_s(at_tick))?;
        last.status |= status::RUN_COMPLETE;
        self.view.published(&last);
        // Before the run-complete frame and the DONE beat: whoever sees the
        // run end has the result too.
        let result = self.view.result(at_tick, last.time_s, self.run);
        if let Err(e) = self.result.send(result) {
            // The summary then has the recording's results alone.
            tracing::error!(error = %e, "the run's result was not sent");
        }
        self.sensor.send(last)?;
        let misses = self.stats.deadline_misses;
        self.heartbeats
            .beat(last.tick, last.time_s, process_state::DONE, 0, misses)?;
        Ok(self.stats)
    }
}
