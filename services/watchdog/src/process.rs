//! The watchdog process around the check core: ports, the per-frame loop,
//! the lockstep wait for a tick's inputs, the brake-slot decision
//! (`rig_arbiter`) and the published `SafetyState`.

use std::time::Instant;

use rig_arbiter::{Arbiter, Timing};
use rig_config::scenario::ScenarioError;
use rig_msgs::topics::{
    ACTUATOR, BRAKE, BRAKE_SELECT, EMULATOR, HEARTBEAT, RUN_CONTROL, SAFETY, SENSOR,
};
use rig_msgs::{SafetyState, SensorFrame, process_state, role, slot, slot_event, status, trip};
use rig_node::ipc::{IpcError, Receiver, Sender, connect_all};
use rig_node::process::{Clock, Heartbeats, ProcessArgs, StopFlag, is_idle_frame};

use crate::session::{Session, idle_reset, idle_state, log_new_trip, log_reset, reset_monitor};
use crate::{
    HeartbeatTracker, LOCKSTEP_FALLBACK_WAIT, LOCKSTEP_WAIT_TIMEOUT, Limits, READY_BEAT_PERIOD,
    RECEIVE_BUFFER, STOP_CHECK_PERIOD, SafetyMonitor, Trip,
};

#[derive(Debug, thiserror::Error)]
pub enum WatchdogError {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// Counts of a finished run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WatchdogStats {
    /// Safety states published.
    pub ticks: u64,
    /// Sensor frames that never reached the watchdog (tick gaps).
    pub lost_frames: u64,
    /// Ticks published without that tick's actuator command, emulator state
    /// or brake command (realtime: without the previous tick's).
    pub deadline_misses: u64,
    pub trip: Option<Trip>,
}

use crate::ports::{DUE, Early, INPUTS, Input, Ports};

/// A wait that a signal interrupted is a wake-up like any other; the caller
/// checks the stop flag next. `IpcError` only carries iceoryx2's message, so
/// the interruption is recognised by its name.
fn wait_result(result: Result<bool, IpcError>, stop: &StopFlag) -> Result<bool, IpcError> {
    match result {
        Ok(woke) => Ok(woke),
        Err(_) if stop.raised() => Ok(false),
        Err(IpcError::Port { detail, .. }) if detail.contains("InterruptSignal") => Ok(false),
        Err(e) => Err(e),
    }
}

/// Runs until the run-complete frame or a stop signal.
pub fn run(args: &ProcessArgs, stop: &StopFlag) -> Result<WatchdogStats, WatchdogError> {
    let (mut config, _scenario) = args.load()?;
    let clock = args.clock;
    let mut monitor = SafetyMonitor::new(&config, clock);
    let mut limits = *monitor.limits();
    // A session idles on its base configuration's limits: a run's own
    // (its `--set`, its scenario's `[rig]`) last to its end.
    let base_limits = limits;
    let mut session = Session::new(args.session_runs.is_some());
    tracing::info!(
        clock = clock.as_str(),
        stroke_centre_m = limits.stroke_centre_m,
        stroke_margin_m = limits.stroke_margin_m,
        actuator_velocity_m_per_s = limits.actuator_velocity_m_per_s,
        load_cell_force_n = limits.load_cell_force_n,
        brake_pressure_bar = limits.brake_pressure_bar,
        max_command_age_ticks = limits.max_command_age_ticks,
        heartbeat_timeout_ms = limits.heartbeat_timeout.as_millis() as u64,
        "watchdog limits"
    );

    let node = args.ipc().node("watchdog")?;
    let mut ports = Ports {
        sensor: Receiver::open(&node, SENSOR, RECEIVE_BUFFER)?.with_wait(args.wait()),
        actuator: Receiver::open(&node, ACTUATOR, RECEIVE_BUFFER)?.with_wait(args.wait()),
        emulator: Receiver::open(&node, EMULATOR, RECEIVE_BUFFER)?.with_wait(args.wait()),
        brake: Receiver::open(&node, BRAKE, RECEIVE_BUFFER)?.with_wait(args.wait()),
        heartbeat: Receiver::open(&node, HEARTBEAT, RECEIVE_BUFFER)?,
        select: Receiver::open_unwoken(&node, BRAKE_SELECT, 16)?,
        control: Receiver::open_unwoken(&node, RUN_CONTROL, 16)?,
        latest_actuator: None,
        latest_emulator: None,
        latest_brake: [None; slot::COUNT],
        arbiter: Arbiter::default(),
        reset_requested: false,
        heartbeats: HeartbeatTracker::default(),
        idle: false,
        prepare: None,
        stop_requested: false,
        early: Early::default(),
    };
    let safety = Sender::<SafetyState>::open(&node, SAFETY)?;
    let mut beats = Heartbeats::open(&node, role::WATCHDOG)?.every(args.beat_every_ticks());

    let mut stats = WatchdogStats::default();
    let mut last_tick: Option<u64> = None;
    // Lockstep: inputs that timed out are not waited for again until they
    // come back, so a dead process costs one timeout, not one per tick.
    let mut given_up = [false; INPUTS.len()];
    let mut last_ready_beat: Option<Instant> = None;
    // When the newest frame came in: the watchdog's own clock, which names
    // a silent tick owner (no frames, so no per-frame check runs).
    let mut last_frame_at: Option<Instant> = None;
    // The newest frame's tick, run or idle: what a silence is judged after.
    let mut silence_tick: Option<u64> = None;
    if session.on {
        ports.idle = true;
    }

    while !stop.raised() {
        if session.between_runs() {
            ports.drain()?;
            if let Some(run) = ports.prepare.take() {
                session.prepare(run, args, &mut beats);
            }
            if ports.stop_requested {
                tracing::info!("session: stop");
                let (tick, time_s) = session.beat_at;
                beats.beat(tick, time_s, process_state::DONE, 0, 0)?;
                return Ok(stats);
            }
            if clock == Clock::Lockstep && std::mem::take(&mut ports.reset_requested) {
                idle_reset(&mut monitor, &mut stats, &ports, &session, &safety, limits)?;
            }
            if session.timer.due() {
                let (tick, time_s) = session.beat_at;
                beats.beat(tick, time_s, session.state, 0, 0)?;
            }
        }
        // Before the first frame: beat READY every READY_BEAT_PERIOD.
        let timeout = if session.between_runs() {
            READY_BEAT_PERIOD
        } else if last_tick.is_none() {
            let now = Instant::now();
            let due = last_ready_beat
                .is_none_or(|t| now.saturating_duration_since(t) >= READY_BEAT_PERIOD);
            if due {
                // Connected before tick 0, not at it (`Connect`).
                connect_all(&[&ports, &safety, &beats])?;
                beats.beat(0, 0.0, process_state::READY, 0, 0)?;
                last_ready_beat = Some(now);
            }
            READY_BEAT_PERIOD
        } else {
            STOP_CHECK_PERIOD
        };
        wait_result(ports.sensor.wait(timeout), stop)?;
        ports.drain_heartbeats()?;

        let mut frames_this_wake = 0u64;
        while let Some(frame) = ports.sensor.try_receive()? {
            frames_this_wake += 1;
            last_frame_at = Some(Instant::now());
            if frame.status & status::RUN_COMPLETE != 0 {
                tracing::info!(tick = frame.tick, "run complete");
                if !session.on {
                    return finish(&mut beats, &frame, stats);
                }
                beats.beat(
                    frame.tick,
                    frame.time_s,
                    process_state::DONE,
                    stats.lost_frames,
                    stats.deadline_misses,
                )?;
                session.end_run(&frame);
                ports.end_run();
                limits = base_limits;
                monitor.set_limits(limits);
                last_tick = None;
                // Lockstep idle: no frames by design, no silence to judge.
                last_frame_at = None;
                silence_tick = None;
                continue;
            }
            if session.on && is_idle_frame(&frame) {
                silence_tick = Some(frame.tick);
                ports.drain()?;
                let ages = ports.heartbeats.ages(Instant::now());
                let first = *session.idle_first.get_or_insert(frame.tick);
                if std::mem::take(&mut ports.reset_requested) && monitor.tripped() {
                    monitor = reset_monitor(limits, &frame, &ports, &ages, first);
                    stats.trip = None;
                }
                let was_tripped = monitor.tripped();
                let state = idle_state(&mut monitor, &frame, &ports, &ages, first);
                safety.send(state)?;
                log_new_trip(&monitor, was_tripped, &mut stats, true);
                session.idle_frame(&frame);
                if session.timer.due() {
                    let (tick, time_s) = session.beat_at;
                    beats.beat(tick, time_s, session.state, 0, 0)?;
                }
                continue;
            }
            if session.between_runs() {
                // A run's first frame: its configuration and limits, its
                // own counts and waits; the latched trip stays.
                let run = session.start_run();
                if let Some((run, run_config)) = run {
                    config = *run_config;
                    limits = Limits::new(&config, clock);
                    monitor.set_limits(limits);
                    beats.set_run(run);
                } else {
                    tracing::error!(
                        tick = frame.tick,
                        "a run's frame without PREPARE: on the limits in use"
                    );
                }
                ports.begin_run();
                given_up = [false; INPUTS.len()];
                stats = WatchdogStats {
                    trip: stats.trip,
                    ..WatchdogStats::default()
                };
            }
            silence_tick = Some(frame.tick);
            if let Some(last) = last_tick
                && frame.tick > last + 1
            {
                stats.lost_frames += frame.tick - last - 1;
            }
            if last_tick.is_none() {
                ports.heartbeats.start_run(Instant::now());
            }
            let last_beat_tick = last_tick;
            last_tick = Some(frame.tick);

            ports.drain()?;
            ports.arbiter.at_tick(frame.tick);
            match clock {
                Clock::Lockstep => {
                    let waiting = IdleBeat {
                        tick: last_beat_tick.unwrap_or(0),
                        rate_hz: config.emulation.rate_hz,
                        lost_frames: stats.lost_frames,
                        deadline_misses: stats.deadline_misses,
                    };
                    if !await_inputs(
                        &mut ports,
                        frame.tick,
                        &mut given_up,
                        stop,
                        &mut beats,
                        waiting,
                    )? {
                        // Stopped while waiting: no state for this tick.
                        return finish(&mut beats, &frame, stats);
                    }
                }
                Clock::Realtime => ports.drain()?,
            }
            // Lockstep: the tick's own inputs must be in. Realtime: the
            // watchdog answers at once, so the previous tick's will do.
            let due_tick = match clock {
                Clock::Lockstep => frame.tick,
                Clock::Realtime => frame.tick.saturating_sub(1),
            };
            if DUE.iter().any(|&i| !ports.has(i, due_tick)) {
                stats.deadline_misses += 1;
            }

            let ages = ports.heartbeats.ages(Instant::now());
            let timing = match clock {
                Clock::Lockstep => Timing::Lockstep {
                    wait_over: given_up[Input::Brake.index()],
                },
                Clock::Realtime => Timing::Realtime,
            };
            let decision = ports
                .arbiter
                .decide(frame.tick, &ports.latest_brake, timing);
            let brake = decision.command;
            if decision.event == slot_event::FELL_BACK {
                tracing::error!(
                    tick = frame.tick,
                    now_active = decision.active,
                    "active braking controller missed its deadline: fell back to the standby"
                );
                given_up[Input::Brake.index()] = false;
            }
            if std::mem::take(&mut ports.reset_requested) && monitor.tripped() {
                // Re-arm: a fresh monitor judges this tick on its own.
                let mut fresh = SafetyMonitor::with_limits(limits);
                fresh.check(
                    &frame,
                    ports.latest_actuator.as_ref(),
                    ports.latest_emulator.as_ref(),
                    brake.as_ref(),
                    &ages,
                );
                log_reset(&fresh, frame.tick);
                monitor = fresh;
                stats.trip = None;
            }
            let was_tripped = monitor.tripped();
            let mut state = monitor.check(
                &frame,
                ports.latest_actuator.as_ref(),
                ports.latest_emulator.as_ref(),
                brake.as_ref(),
                &ages,
            );
            state.brake_slot = decision.applied;
            state.active_slot = decision.active;
            state.standby_slot = decision.standby;
            state.select_sequence = decision.select_sequence;
            state.slot_event = decision.event;
            safety.send(state)?;
            session.checked(&frame);
            stats.ticks += 1;
            log_new_trip(&monitor, was_tripped, &mut stats, false);
            beats.beat(
                frame.tick,
                frame.time_s,
                process_state::RUNNING,
                stats.lost_frames,
                stats.deadline_misses,
            )?;
        }
        // A wake without a frame (the wait timed out): judge the silence on
        // the watchdog's own clock only then, so a watchdog that was itself
        // held up and finds frames waiting never blames the tick owner.
        if frames_this_wake == 0
            && let (Some(tick), Some(at)) = (silence_tick, last_frame_at)
        {
            let now = Instant::now();
            let silence = now.saturating_duration_since(at);
            // Held by the supervisor (a lockstep swap): waiting, not silent.
            let held = ports
                .heartbeats
                .tick_owner_held(now, monitor.limits().heartbeat_timeout);
            if held {
                last_frame_at = Some(now);
            } else if let Some(t) = monitor.check_silence(tick, silence) {
                tracing::error!(
                    reason = trip::name(t.reason),
                    tick = t.tick,
                    value = t.value,
                    quantity = t.quantity,
                    "watchdog tripped: no sensor frame on its own clock; the tick owner is silent"
                );
                stats.trip = Some(t);
            }
            // Waiting, not hung: the supervisor tells the two apart by beats
            // (a session's idle beats are its own, above).
            let time_s = tick as f64 / config.emulation.rate_hz;
            if !session.between_runs() {
                beats.beat(
                    tick,
                    time_s,
                    process_state::RUNNING,
                    stats.lost_frames,
                    stats.deadline_misses,
                )?;
            }
        }
    }
    tracing::info!("stop requested");
    let (tick, time_s) = last_tick.map_or((0, 0.0), |t| (t, t as f64 / config.emulation.rate_hz));
    beats.beat(
        tick,
        time_s,
        process_state::DONE,
        stats.lost_frames,
        stats.deadline_misses,
    )?;
    Ok(stats)
}

fn finish(
    beats: &mut Heartbeats,
    frame: &SensorFrame,
    stats: WatchdogStats,
) -> Result<WatchdogStats, WatchdogError> {
    beats.beat(
        frame.tick,
        frame.time_s,
        process_state::DONE,
        stats.lost_frames,
        stats.deadline_misses,
    )?;
    Ok(stats)
}

/// What a waiting watchdog beats: its last tick handled and its counts.
struct IdleBeat {
    tick: u64,
    rate_hz: f64,
    lost_frames: u64,
    deadline_misses: u64,
}

/// Lockstep: waits (event-driven) until the tick's actuator command,
/// emulator state and brake command (and the standby's, if there is one)
/// are in, or [`LOCKSTEP_WAIT_TIMEOUT`]
/// has passed, beating `idle` every [`STOP_CHECK_PERIOD`] meanwhile (so the
/// supervisor sees it waiting, not hung). Returns false if a stop was
/// requested meanwhile.
fn await_inputs(
    ports: &mut Ports,
    tick: u64,
    given_up: &mut [bool; INPUTS.len()],
    stop: &StopFlag,
    beats: &mut Heartbeats,
    idle: IdleBeat,
) -> Result<bool, IpcError> {
    let started = Instant::now();
    let mut last_beat = started;
    let full_deadline = started + LOCKSTEP_WAIT_TIMEOUT;
    loop {
        ports.drain()?;
        ports.arbiter.at_tick(tick);
        // With the standby's command in hand, the active slot gets only the
        // fallback wait.
        let only_brake_missing = DUE.iter().all(|&i| i == Input::Brake || ports.has(i, tick));
        let deadline = if only_brake_missing && ports.arbiter.standby_has(&ports.latest_brake, tick)
        {
            started + LOCKSTEP_FALLBACK_WAIT
        } else {
            full_deadline
        };
        for input in INPUTS {
            if ports.has(input, tick) {
                given_up[input.index()] = false;
            }
        }
        let Some(missing) = INPUTS
            .into_iter()
            .find(|&i| !given_up[i.index()] && !ports.has(i, tick))
        else {
            return Ok(true);
        };
        if stop.raised() {
            return Ok(false);
        }
        let now = Instant::now();
        if now >= deadline {
            for input in INPUTS {
                if !ports.has(input, tick) {
                    given_up[input.index()] = true;
                    tracing::warn!(tick, input = ?input, "input not in within the lockstep timeout");
                }
            }
            return Ok(true);
        }
        if now.saturating_duration_since(last_beat) >= STOP_CHECK_PERIOD {
            last_beat = now;
            beats.beat(
                idle.tick,
                idle.tick as f64 / idle.rate_hz,
                process_state::RUNNING,
                idle.lost_frames,
                idle.deadline_misses,
            )?;
        }
        let timeout = (deadline - now).min(STOP_CHECK_PERIOD);
        wait_result(ports.wait(missing, timeout), stop)?;
    }
}
