//! A session (`--session-runs DIR`): the tick owner stays up across runs,
//! and the rig keeps its state between them. Between runs it idles (in
//! lockstep it publishes nothing and beats IDLE every
//! [`IDLE_BEAT_PERIOD`](rig_node::session::IDLE_BEAT_PERIOD); in realtime
//! it ticks idle frames), loads run N's spec on `PREPARE(N)` and starts it
//! on `START(N)` after [`RigBackend::start_run`]. What each run-control
//! command does, idle and in a run: the book's run protocol,
//! `docs/src/architecture.md`, "Sessions".

use std::time::Instant;

use rig_config::RigConfig;
use rig_config::scenario::Scenario;
use rig_msgs::{
    BrakeCommand, IDLE_TICK_BASE, RunControl, SensorFrame, process_state, run_command, status, trip,
};
use rig_node::process::{Clock, ProcessArgs};
use rig_node::session::BeatTimer;

use crate::pacing::{self, Realtime};
use crate::safe_state::{self, SafeStateCause, WatchdogTransition};
use crate::tick::TickOwner;
use crate::{OwnerStats, RigBackend, TickOwnerError};

type Result<T, B> = core::result::Result<T, TickOwnerError<<B as RigBackend>::Error>>;

/// How long a lockstep idle owner waits for run control at a time.
const LOCKSTEP_IDLE_POLL: core::time::Duration = core::time::Duration::from_millis(2);

/// What the owner says between runs.
#[derive(Debug, Clone, Copy)]
struct IdleBeatState {
    state: u8,
    run: u16,
    /// The tick and time the beats carry.
    tick: u64,
    time_s: f64,
}

/// How an idle stretch ended.
enum IdleEnd {
    /// STOP or a signal: the session is over.
    Down,
    /// START of the prepared run.
    Start {
        run: u16,
        config: Box<RigConfig>,
        scenario: Box<Scenario>,
    },
}

/// The session's state between runs.
struct Idle {
    beat: IdleBeatState,
    timer: BeatTimer,
    prepared: Option<(u16, Box<RigConfig>, Box<Scenario>)>,
    /// The next idle tick's `n` (`IDLE_TICK_BASE + n`), on over the session.
    next_idle: u64,
}

/// The session: idle, run, idle, ... until STOP.
pub(crate) fn run<B: RigBackend>(
    owner: &mut TickOwner<'_, B>,
    args: &ProcessArgs,
) -> Result<OwnerStats, B> {
    let mut idle = Idle {
        beat: IdleBeatState {
            state: process_state::IDLE,
            run: 0,
            tick: 0,
            time_s: 0.0,
        },
        timer: BeatTimer::default(),
        prepared: None,
        next_idle: 0,
    };
    let mut last = OwnerStats::default();
    loop {
        owner.inputs.begin(true);
        let end = match owner.clock {
            Clock::Lockstep => idle_lockstep(owner, args, &mut idle)?,
            Clock::Realtime => idle_realtime(owner, args, &mut idle)?,
        };
        let (run, config, scenario) = match end {
            IdleEnd::Down => {
                let b = idle.beat;
                owner.heartbeats.beat(
                    b.tick,
                    b.time_s,
                    process_state::DONE,
                    0,
                    owner.stats.idle_deadline_misses,
                )?;
                last.idle_deadline_misses = owner.stats.idle_deadline_misses;
                return Ok(last);
            }
            IdleEnd::Start {
                run,
                config,
                scenario,
            } => (run, config, scenario),
        };
        tracing::info!(run, "session run starts");
        owner.heartbeats.set_run(run);
        owner
            .backend
            .start_run(&config, &scenario)
            .map_err(TickOwnerError::Backend)?;
        owner.inputs.begin(false);
        // Per run: the counts, the latency and the first safe-state tick.
        // The safe state itself, and why, carry over (a trip stays until
        // its reset clears it).
        let in_safe_state = owner.backend.in_safe_state();
        owner.stats = OwnerStats {
            safe_state_cause: owner.stats.safe_state_cause.filter(|_| in_safe_state),
            safe_state_at: in_safe_state.then_some(0),
            idle_deadline_misses: owner.stats.idle_deadline_misses,
            runs: owner.stats.runs,
            ..OwnerStats::default()
        };
        owner.begin_run(&config, &scenario);
        let (stats, at_tick) = owner.run_ticks()?;
        owner.stats.runs += 1;
        owner.backend.end_run().map_err(TickOwnerError::Backend)?;
        last = OwnerStats {
            runs: owner.stats.runs,
            ..stats
        };
        tracing::info!(run, ticks = stats.ticks, "session run done");
        // Idle beats carry the run-complete frame's tick, the run's last.
        idle.beat = IdleBeatState {
            state: process_state::IDLE,
            run,
            tick: at_tick,
            time_s: at_tick as f64 / owner.rate_hz,
        };
        idle.prepared = None;
    }
}

/// What a run-control command does while idle.
fn on_command<B: RigBackend>(
    owner: &mut TickOwner<'_, B>,
    args: &ProcessArgs,
    idle: &mut Idle,
    command: RunControl,
    at_tick: u64,
) -> Result<Option<IdleEnd>, B> {
    match command.command {
        run_command::PREPARE => {
            let run = command.run;
            match args.load_run(run) {
                Ok((config, scenario)) => {
                    tracing::info!(run, "session run prepared");
                    idle.prepared = Some((run, Box::new(config), Box::new(scenario)));
                    idle.beat.state = process_state::READY;
                }
                Err(e) => {
                    tracing::error!(run, "session run refused: {e}");
                    idle.prepared = None;
                    idle.beat.state = process_state::FAILED;
                }
            }
            idle.beat.run = run;
            owner.heartbeats.set_run(run);
            // Said at once, not at the next beat's time.
            idle.timer = BeatTimer::default();
        }
        run_command::START => match idle.prepared.take() {
            Some((run, config, scenario)) if run == command.run => {
                return Ok(Some(IdleEnd::Start {
                    run,
                    config,
                    scenario,
                }));
            }
            other => {
                tracing::error!(
                    start = command.run,
                    prepared = ?other.as_ref().map(|p| p.0),
                    "START of a run not prepared: ignored"
                );
                idle.prepared = other;
            }
        },
        // STOP for the session (run 0: `down`); a run's own STOP that
        // arrives after its run ended is no `down`.
        run_command::STOP if command.run == 0 => return Ok(Some(IdleEnd::Down)),
        run_command::STOP => {}
        run_command::SAFE_STOP => {
            tracing::error!("supervisor: safe stop while idle");
            if !owner.backend.in_safe_state() {
                safe_state::enter(
                    owner.backend,
                    &mut owner.stats,
                    at_tick,
                    SafeStateCause::SafeStop,
                )?;
            }
        }
        // RESET is the watchdog's to judge.
        _ => {}
    }
    Ok(None)
}

/// The commands that came in, then the stop flag.
fn look<B: RigBackend>(
    owner: &mut TickOwner<'_, B>,
    args: &ProcessArgs,
    idle: &mut Idle,
    at_tick: u64,
) -> Result<Option<IdleEnd>, B> {
    let (commands, n) = owner.inputs.take_commands();
    for command in commands.into_iter().take(n) {
        if let Some(end) = on_command(owner, args, idle, command, at_tick)? {
            return Ok(Some(end));
        }
    }
    if owner.stop.raised() {
        tracing::error!("stop signal while idle (supervisor gone?): safe state, then the end");
        if !owner.backend.in_safe_state() {
            safe_state::enter(
                owner.backend,
                &mut owner.stats,
                at_tick,
                SafeStateCause::SafeStop,
            )?;
        }
        return Ok(Some(IdleEnd::Down));
    }
    Ok(None)
}

/// The watchdog's newest idle state: a trip enters the safe state, a
/// cleared one leaves a safe state a trip entered.
fn follow_watchdog<B: RigBackend>(owner: &mut TickOwner<'_, B>, at_tick: u64) -> Result<(), B> {
    let safety = owner.inputs.latest_safety;
    let in_safe_state = owner.backend.in_safe_state();
    match safe_state::on_watchdog(safety.as_ref(), in_safe_state, owner.stats.safe_state_cause) {
        Some(WatchdogTransition::Trip { reason }) => {
            tracing::error!(
                reason = trip::name(reason),
                "watchdog trip while idle: safe state"
            );
            safe_state::enter(
                owner.backend,
                &mut owner.stats,
                at_tick,
                SafeStateCause::WatchdogTrip,
            )?;
        }
        Some(WatchdogTransition::Cleared) => {
            tracing::warn!("watchdog trip cleared while idle: leaving the safe state");
            safe_state::leave(owner.backend, &mut owner.stats)?;
        }
        None => {}
    }
    Ok(())
}

fn beat_if_due<B: RigBackend>(owner: &mut TickOwner<'_, B>, idle: &mut Idle) -> Result<(), B> {
    if idle.timer.due() {
        let b = idle.beat;
        owner.heartbeats.beat(
            b.tick,
            b.time_s,
            b.state,
            0,
            owner.stats.idle_deadline_misses,
        )?;
    }
    Ok(())
}

/// Lockstep idle: nothing is published, the rig stands still; the owner
/// listens for run control and for the watchdog (a reset while idle).
fn idle_lockstep<B: RigBackend>(
    owner: &mut TickOwner<'_, B>,
    args: &ProcessArgs,
    idle: &mut Idle,
) -> Result<IdleEnd, B> {
    loop {
        beat_if_due(owner, idle)?;
        owner.inputs.control.wait(LOCKSTEP_IDLE_POLL)?;
        owner.inputs.drain()?;
        let at_tick = idle.beat.tick;
        follow_watchdog(owner, at_tick)?;
        if let Some(end) = look(owner, args, idle, at_tick)? {
            return Ok(end);
        }
    }
}

/// Realtime idle: idle frames at the emulation rate, the brake released,
/// the newest idle actuator command applied, the fail-safe armed.
fn idle_realtime<B: RigBackend>(
    owner: &mut TickOwner<'_, B>,
    args: &ProcessArgs,
    idle: &mut Idle,
) -> Result<IdleEnd, B> {
    let first = IDLE_TICK_BASE + idle.next_idle;
    let mut pacing = Realtime::from_tick(Instant::now(), owner.period, first);
    loop {
        let n = idle.next_idle;
        let tick = IDLE_TICK_BASE + n;
        let time_s = n as f64 / owner.rate_hz;
        let mut frame: SensorFrame = owner.sample(tick, time_s)?;
        frame.status |= status::IDLE;
        let sent_at = Instant::now();
        owner.sensor.send(frame)?;
        pacing.await_deadline(tick, sent_at, &mut owner.inputs)?;
        idle.next_idle += 1;
        // Ages count from this idle stretch's first tick.
        let local = |t: Option<u64>| t.map(|t| t.saturating_sub(first));
        if !owner.backend.in_safe_state()
            && let Some(cause) = owner.fail_safe.check(
                tick - first,
                local(owner.inputs.newest_command_tick()),
                local(owner.inputs.newest_safety_tick()),
            )
        {
            tracing::error!(tick, ?cause, "local fail-safe while idle: safe state");
            safe_state::enter(owner.backend, &mut owner.stats, tick, cause)?;
        }
        if pacing::missed_deadline(tick, owner.inputs.newest_command_tick()) {
            owner.stats.idle_deadline_misses += 1;
        }
        follow_watchdog(owner, tick)?;
        let actuator = owner.inputs.latest_actuator.unwrap_or_default();
        owner
            .backend
            .apply(&actuator, &BrakeCommand::released(tick, time_s))
            .map_err(TickOwnerError::Backend)?;
        if idle.beat.state == process_state::IDLE {
            idle.beat.tick = tick;
            idle.beat.time_s = time_s;
        }
        beat_if_due(owner, idle)?;
        if let Some(end) = look(owner, args, idle, tick)? {
            return Ok(end);
        }
    }
}
