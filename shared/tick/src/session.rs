//! A session (`--session-runs DIR`): the tick owner stays up across runs,
//! and the rig keeps its state between them. Between runs it idles (in
//! lockstep it publishes nothing and beats IDLE every
//! [`IDLE_BEAT_PERIOD`](rig_node::session::IDLE_BEAT_PERIOD); in realtime
//! it ticks idle frames through the run's tick, `TickOwner::tick`, as an
//! idle stretch: `stretch.rs`), loads run N's spec on `PREPARE(N)` (a run
//! with `corner = "reset"` is refused there by a rig that cannot reset its
//! corner) and starts it on `START(N)` after [`RigBackend::start_run`],
//! which carries the corner over or resets it; a safe state a stop of the
//! run before entered is left first (`safe_state::leave_stopped`). What each
//! run-control command does, idle and in a run: the book's run protocol,
//! `docs/src/architecture.md`, "Sessions".

use rig_config::scenario::ScenarioError;
use rig_msgs::{IDLE_TICK_BASE, RunControl, process_state, run_command};
use rig_node::process::{Clock, ProcessArgs};
use rig_node::session::{self, Corner, RunInput};

use crate::safe_state::{self, SafeStateCause};
use crate::stretch::IdleBeats;
use crate::tick::TickOwner;
use crate::{OwnerStats, RigBackend, TickOwnerError};

type Result<T, B> = core::result::Result<T, TickOwnerError<<B as RigBackend>::Error>>;

/// How long a lockstep idle owner waits for run control at a time.
const LOCKSTEP_IDLE_POLL: core::time::Duration = core::time::Duration::from_millis(2);

/// How an idle stretch ended.
enum IdleEnd {
    /// STOP or a signal: the session is over.
    Down,
    /// START of the prepared run.
    Start { run: u16, input: Box<RunInput> },
}

/// The session's state between runs.
struct Idle {
    prepared: Option<(u16, Box<RunInput>)>,
    /// The next idle tick's `n` (`IDLE_TICK_BASE + n`), on over the session.
    next_idle: u64,
    /// What the next idle's beats say first.
    beats: IdleBeats,
    /// The deadline misses of the session's idles, on over the session.
    misses: u64,
}

/// The session: idle, run, idle, ... until STOP.
pub(crate) fn run<B: RigBackend>(
    owner: &mut TickOwner<'_, B>,
    args: &ProcessArgs,
) -> Result<OwnerStats, B> {
    let mut idle = Idle {
        prepared: None,
        next_idle: 0,
        // Tick 0 before the first run.
        beats: IdleBeats::at(0, 0.0, 0),
        misses: 0,
    };
    let mut last = OwnerStats::default();
    loop {
        match idle_stretch(owner, args, &mut idle)? {
            IdleEnd::Down => {
                session_over(owner, idle.misses)?;
                last.idle_deadline_misses = idle.misses;
                return Ok(last);
            }
            IdleEnd::Start { run, input } => {
                let at_tick;
                (last, at_tick) = session_run(owner, idle.misses, run, &input)?;
                // Idle beats carry the run-complete frame's tick, the run's
                // last, and the run's misses (the summary's).
                let time_s = owner.stretch.time_s(at_tick);
                idle.beats = IdleBeats::at(at_tick, time_s, last.deadline_misses);
                idle.prepared = None;
            }
        }
    }
}

/// The session's end (its STOP, or a signal, while idle): DONE with the
/// counts of the run it names, as every beat; the idles' misses logged.
fn session_over<B: RigBackend>(owner: &mut TickOwner<'_, B>, idle_misses: u64) -> Result<(), B> {
    let (tick, time_s) = idle_tick(owner);
    let misses = owner
        .stretch
        .idle_beats()
        .map_or(0, |beats| beats.deadline_misses());
    let state = process_state::DONE;
    owner.heartbeats.beat(tick, time_s, state, 0, misses)?;
    tracing::info!(idle_deadline_misses = idle_misses, "session over");
    Ok(())
}

/// Idles until run control ends the idle.
fn idle_stretch<B: RigBackend>(
    owner: &mut TickOwner<'_, B>,
    args: &ProcessArgs,
    idle: &mut Idle,
) -> Result<IdleEnd, B> {
    owner.inputs.begin(true);
    let first = IDLE_TICK_BASE + idle.next_idle;
    owner.stretch = owner.stretch.idle(owner.clock, first, idle.beats);
    // An idle's stats: its misses count on from the idles before (apart
    // from every run's: its beats carry the last run's); the safe state,
    // and why, carry over.
    owner.stats = OwnerStats {
        deadline_misses: idle.misses,
        ..owner.stats
    };
    let _idle = tracing::info_span!("idle").entered();
    let end = match owner.clock {
        Clock::Lockstep => idle_lockstep(owner, args, idle),
        Clock::Realtime => idle_realtime(owner, args, idle),
    };
    idle.misses = owner.stats.deadline_misses;
    end
}

/// Run `run` of the session, START to its run-complete frame; returns its
/// stats (`idle_misses`: the session's idle deadline misses so far) and
/// the run-complete frame's tick.
fn session_run<B: RigBackend>(
    owner: &mut TickOwner<'_, B>,
    idle_misses: u64,
    run: u16,
    input: &RunInput,
) -> Result<(OwnerStats, u64), B> {
    let (config, scenario) = (&input.config, &input.scenario);
    tracing::info!(run, corner = input.corner.as_str(), "session run starts");
    owner.heartbeats.set_run(run);
    owner.run = run;
    // A stop's safe state is no fault's: the run starts out of it, as runs
    // start.
    if safe_state::leave_stopped(owner.backend, &mut owner.stats)? {
        tracing::info!(run, "the stop's safe state left for the run");
    }
    owner
        .backend
        .start_run(config, scenario, input.corner)
        .map_err(TickOwnerError::Backend)?;
    owner.inputs.begin(false);
    // Per run: the counts, the latency and the first safe-state tick.
    // The safe state itself, and why, carry over (a trip stays until
    // its reset clears it).
    let in_safe_state = owner.backend.in_safe_state();
    owner.stats = OwnerStats {
        safe_state_cause: owner.stats.safe_state_cause.filter(|_| in_safe_state),
        safe_state_at: in_safe_state.then_some(0),
        idle_deadline_misses: idle_misses,
        runs: owner.stats.runs,
        ..OwnerStats::default()
    };
    owner.begin_run(config, scenario);
    let (stats, at_tick) = owner.run_ticks()?;
    owner.stats.runs += 1;
    owner.backend.end_run().map_err(TickOwnerError::Backend)?;
    tracing::info!(run, ticks = stats.ticks, "session run done");
    let stats = OwnerStats {
        runs: owner.stats.runs,
        ..stats
    };
    Ok((stats, at_tick))
}

/// The tick the idle's beats carry.
fn idle_tick<B: RigBackend>(owner: &mut TickOwner<'_, B>) -> (u64, f64) {
    owner
        .stretch
        .idle_beats()
        .map_or((0, 0.0), |beats| beats.tick())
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
        run_command::PREPARE => prepare(owner, args, idle, command.run),
        run_command::START => return Ok(idle.start(command.run)),
        // STOP for the session (run 0: `down`); a run's own STOP that
        // arrives after its run ended is no `down`.
        run_command::STOP if command.run == 0 => return Ok(Some(IdleEnd::Down)),
        run_command::STOP => {}
        run_command::SAFE_STOP => {
            tracing::error!("supervisor: safe stop");
            enter_safe_stop(owner, at_tick)?;
        }
        // RESET is the watchdog's to judge.
        _ => {}
    }
    Ok(None)
}

/// PREPARE(`run`): loads its spec; the beats say READY, or FAILED if it
/// does not load or asks a reset of a corner the rig cannot reset, at once.
fn prepare<B: RigBackend>(
    owner: &mut TickOwner<'_, B>,
    args: &ProcessArgs,
    idle: &mut Idle,
    run: u16,
) {
    let resets_corner = owner.backend.resets_corner();
    let spec = args.run_spec_path(run);
    let loaded = args
        .load_run(run)
        .and_then(|input| startable(input, spec.as_deref(), resets_corner));
    let (loaded, state) = session::prepared(run, loaded);
    idle.prepared = loaded.map(|input| (run, Box::new(input)));
    owner.heartbeats.set_run(run);
    if let Some(beats) = owner.stretch.idle_beats() {
        beats.say(state);
    }
}

impl Idle {
    /// START(`run`): the idle ends if `run` is the one prepared.
    fn start(&mut self, run: u16) -> Option<IdleEnd> {
        match self.prepared.take() {
            Some((prepared, input)) if prepared == run => Some(IdleEnd::Start { run, input }),
            other => {
                tracing::error!(
                    start = run,
                    prepared = ?other.as_ref().map(|p| p.0),
                    "START of a run not prepared: ignored"
                );
                self.prepared = other;
                None
            }
        }
    }
}

/// A run loaded from `spec` as a rig that can (`resets_corner`) or cannot
/// put its corner back starts it: a reset it cannot do is refused, naming
/// the spec file and the key.
fn startable(
    input: RunInput,
    spec: Option<&std::path::Path>,
    resets_corner: bool,
) -> core::result::Result<RunInput, ScenarioError> {
    match spec {
        Some(spec) if input.corner == Corner::Reset && !resets_corner => {
            Err(session::corner_reset_refused(spec, &owner_binary()))
        }
        _ => Ok(input),
    }
}

/// This process's binary, as the refusal names it.
fn owner_binary() -> String {
    std::env::args_os()
        .next()
        .as_deref()
        .map(std::path::Path::new)
        .and_then(|p| p.file_name())
        .map_or_else(
            || "the tick owner".to_owned(),
            |n| n.to_string_lossy().into_owned(),
        )
}

/// The safe state for a safe stop while idle, unless the rig is in it (for
/// a cause other than a stop: that one it takes the place of).
fn enter_safe_stop<B: RigBackend>(owner: &mut TickOwner<'_, B>, at_tick: u64) -> Result<(), B> {
    let in_safe_state = owner.backend.in_safe_state();
    if safe_state::takes_new_cause(in_safe_state, owner.stats.safe_state_cause) {
        let cause = SafeStateCause::SafeStop;
        safe_state::enter(owner.backend, &mut owner.stats, at_tick, cause)?;
    }
    Ok(())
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
        tracing::error!("stop signal (supervisor gone?): safe state, then the end");
        enter_safe_stop(owner, at_tick)?;
        return Ok(Some(IdleEnd::Down));
    }
    Ok(None)
}

/// Lockstep idle: nothing is published, the rig stands still; the owner
/// listens for run control and for the watchdog (a reset while idle).
fn idle_lockstep<B: RigBackend>(
    owner: &mut TickOwner<'_, B>,
    args: &ProcessArgs,
    idle: &mut Idle,
) -> Result<IdleEnd, B> {
    loop {
        if let Some(b) = owner.stretch.idle_beats().and_then(IdleBeats::due) {
            let (tick, time_s, state) = (b.tick, b.time_s, b.state);
            owner
                .heartbeats
                .beat(tick, time_s, state, 0, b.deadline_misses)?;
        }
        owner.inputs.control.wait(LOCKSTEP_IDLE_POLL)?;
        owner.inputs.drain()?;
        let (at_tick, _) = idle_tick(owner);
        owner.follow_watchdog(at_tick)?;
        if let Some(end) = look(owner, args, idle, at_tick)? {
            return Ok(end);
        }
    }
}

/// Realtime idle: idle frames at the emulation rate through the run's
/// tick, as an idle stretch (the brake released, the newest idle actuator
/// command applied, the fail-safe armed); run control is looked at after
/// each.
fn idle_realtime<B: RigBackend>(
    owner: &mut TickOwner<'_, B>,
    args: &ProcessArgs,
    idle: &mut Idle,
) -> Result<IdleEnd, B> {
    loop {
        let tick = IDLE_TICK_BASE + idle.next_idle;
        owner.tick(tick)?;
        idle.next_idle += 1;
        if let Some(end) = look(owner, args, idle, tick)? {
            return Ok(end);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    fn abs_stop(corner: Corner) -> RunInput {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let source =
            rig_config::ConfigSource::read(root.join("config/rig.toml")).expect("rig.toml");
        let scenario =
            rig_config::scenario::Scenario::load(root.join("config/scenarios/abs-stop.toml"))
                .expect("abs-stop");
        let config = scenario.rig_config(&source, &[]).expect("config");
        RunInput {
            config,
            scenario,
            corner,
        }
    }

    #[test]
    fn a_rig_that_cannot_reset_its_corner_refuses_a_reset_run_naming_the_spec_and_the_key() {
        let spec = Path::new("/session/specs/run-5.toml");
        let e = startable(abs_stop(Corner::Reset), Some(spec), false).expect_err("refused");
        let text = e.to_string();
        assert!(text.contains("/session/specs/run-5.toml"), "{text}");
        assert!(text.contains("corner = \"reset\""), "{text}");
        let carried = startable(abs_stop(Corner::Carried), Some(spec), false);
        assert!(carried.is_ok(), "a carried run goes on any rig");
        let reset = startable(abs_stop(Corner::Reset), Some(spec), true).expect("a simulated rig");
        assert_eq!(reset.corner, Corner::Reset);
    }
}
