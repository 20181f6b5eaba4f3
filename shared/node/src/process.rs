//! What every rigstack process has in common: its command line, loading the
//! run's configuration, its heartbeat, and its stop flag.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use iceoryx2::node::Node;
use iceoryx2::service::ipc;

use rig_config::{ConfigSource, Override, RigConfig};

use rig_msgs::topics::HEARTBEAT;

use crate::ipc::{Connect, IpcError, IpcSettings, Receiver, Sender, connect_all};
use rig_config::scenario::{Scenario, ScenarioError};
use rig_msgs::{Heartbeat, SensorFrame, is_idle_tick, process_state, status};
use rig_rt::RealtimeArgs;

pub use crate::service::{
    ADDRESS_IN_USE, BAD_INPUT, DISK_FULL, REALTIME_REFUSED, apply_realtime, error_chain,
    is_disk_full, service_main, service_main_with,
};
use crate::session::{BeatTimer, IDLE_BEAT_PERIOD};
pub use crate::session::{Corner, RunInput, RunSpec};

/// How the set keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// The plant publishes tick k and advances only when the tick-k outputs
    /// of emulator, braking controller and watchdog have arrived.
    Lockstep,
    /// The plant ticks at the emulation rate on the wall clock and never waits.
    Realtime,
}

impl Clock {
    pub fn as_str(self) -> &'static str {
        match self {
            Clock::Lockstep => "lockstep",
            Clock::Realtime => "realtime",
        }
    }
}

/// The arguments every service takes; the launcher passes them on.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessArgs {
    /// Rig configuration file.
    #[arg(long, default_value = "config/rig.toml")]
    pub config: PathBuf,
    /// The test scenario.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Override a configuration key (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<Override>,
    #[arg(long, value_enum, default_value_t = Clock::Lockstep)]
    pub clock: Clock,
    /// iceoryx2 name prefix of this process set.
    #[arg(long, default_value = "rigstack_", value_parser = parse_ipc_prefix)]
    pub ipc_prefix: String,
    /// iceoryx2 root directory of this process set.
    #[arg(long, default_value = "/tmp/rigstack/")]
    pub ipc_root: String,
    /// Session mode: stay up across runs, loading run N's spec from
    /// `DIR/run-N.toml` on `PREPARE(N)` (tick owner, emulator, watchdog;
    /// the book's `docs/src/architecture.md`, "Sessions"). Without it: one
    /// run, as ever.
    #[arg(long, value_name = "DIR")]
    pub session_runs: Option<PathBuf>,
    /// Real-time settings this process applies to itself at start; the
    /// supervisor passes them per process (not part of [`Self::to_args`]).
    #[command(flatten)]
    pub realtime: RealtimeArgs,
}

impl ProcessArgs {
    /// How this process waits for the tick's inputs: spinning briefly in
    /// lockstep, where the set's next message is microseconds away; blocking
    /// in realtime ([`crate::ipc::Wait`]).
    pub fn wait(&self) -> crate::ipc::Wait {
        match self.clock {
            Clock::Lockstep => crate::ipc::Wait::SpinThenBlock(crate::ipc::LOCKSTEP_SPIN),
            Clock::Realtime => crate::ipc::Wait::Block,
        }
    }

    /// How many ticks apart this process beats while nothing changes
    /// ([`Heartbeats::every`]): [`LOCKSTEP_BEAT_EVERY_TICKS`] in lockstep,
    /// every tick in realtime.
    pub fn beat_every_ticks(&self) -> u64 {
        match self.clock {
            Clock::Lockstep => LOCKSTEP_BEAT_EVERY_TICKS,
            Clock::Realtime => 1,
        }
    }

    pub fn ipc(&self) -> IpcSettings {
        IpcSettings {
            prefix: self.ipc_prefix.clone(),
            root: self.ipc_root.clone(),
        }
    }

    /// The scenario and the validated configuration it runs with.
    pub fn load(&self) -> Result<(RigConfig, Scenario), ScenarioError> {
        let scenario = Scenario::load(&self.scenario)?;
        let source = ConfigSource::read(&self.config)?;
        let config = scenario.rig_config(&source, &self.overrides)?;
        Ok((config, scenario))
    }

    /// Session mode: the spec file of run `run`, if there is a session.
    pub fn run_spec_path(&self, run: u16) -> Option<PathBuf> {
        self.session_runs.as_deref().map(|d| RunSpec::path(d, run))
    }

    /// Session mode: run `run`'s scenario, configuration and corner, from
    /// `--session-runs DIR/run-<run>.toml` on this process's `--config` and
    /// `--set` (the run's `set` after them). Errors name the file they come
    /// from, as [`Self::load`]'s do. Outside a session: [`Self::load`], the
    /// corner carried (a process that just started has only the fresh one).
    pub fn load_run(&self, run: u16) -> Result<RunInput, ScenarioError> {
        match self.run_spec_path(run) {
            None => self.load().map(|(config, scenario)| RunInput {
                config,
                scenario,
                corner: Corner::Carried,
            }),
            Some(path) => self.load_spec(&path),
        }
    }

    fn load_spec(&self, path: &Path) -> Result<RunInput, ScenarioError> {
        RunSpec::read(path)?.load(path, &self.config, &self.overrides)
    }

    /// The arguments as a command line, for the launcher to pass on.
    pub fn to_args(&self) -> Vec<String> {
        let mut out = vec![
            "--config".to_owned(),
            self.config.display().to_string(),
            "--scenario".to_owned(),
            self.scenario.display().to_string(),
            "--clock".to_owned(),
            self.clock.as_str().to_owned(),
            "--ipc-prefix".to_owned(),
            self.ipc_prefix.clone(),
            "--ipc-root".to_owned(),
            self.ipc_root.clone(),
        ];
        for o in &self.overrides {
            out.push("--set".to_owned());
            out.push(o.raw().to_owned());
        }
        if let Some(dir) = &self.session_runs {
            out.push("--session-runs".to_owned());
            out.push(dir.display().to_string());
        }
        out
    }
}

/// The longest `--ipc-prefix`: it heads every iceoryx2 file name, and
/// iceoryx2 adds its own suffixes within a file name's 255 bytes.
pub const MAX_IPC_PREFIX_LEN: usize = 64;

/// Checks an `--ipc-prefix` (clap's value parser: a bad one exits 2 with
/// the option named). 1 to [`MAX_IPC_PREFIX_LEN`] of `A-Z a-z 0-9 _ . -`,
/// not `.` or `..`: the prefix becomes part of file names in `/dev/shm` and
/// the root, and the cleanup removes files by it, so an empty prefix would
/// match everyone's files.
pub fn parse_ipc_prefix(prefix: &str) -> Result<String, String> {
    if prefix.is_empty() {
        return Err("must not be empty: the cleanup removes files by their prefix".to_owned());
    }
    if prefix.len() > MAX_IPC_PREFIX_LEN {
        return Err(format!(
            "is {} bytes long, at most {MAX_IPC_PREFIX_LEN} fit in iceoryx2's file names",
            prefix.len()
        ));
    }
    if let Some(bad) = prefix
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-')))
    {
        return Err(format!(
            "has {bad:?}: a prefix is part of file names, use only A-Z a-z 0-9 _ . -"
        ));
    }
    if prefix == "." || prefix == ".." {
        return Err(format!("`{prefix}` is not a file name"));
    }
    Ok(prefix.to_owned())
}

/// How many ticks apart a lockstep process beats while nothing changes.
/// A beat is one iceoryx2 publish to every heartbeat reader (supervisor,
/// watchdog, tick owner, logger): one per process per tick was a quarter
/// of a lockstep tick's cost. Ten ticks are microseconds of wall time
/// there, far inside every hang limit, and a divisor of the logger's
/// record interval.
pub const LOCKSTEP_BEAT_EVERY_TICKS: u64 = 10;

/// Whether beat `next` may be left out after `last` (the one before, sent
/// or left out: a change is always sent, so its state and counts are the
/// last sent's; None: none since the run changed): the same state and
/// counts, a later tick, and not a multiple of `every_ticks`.
fn says_nothing_new(last: Option<&Heartbeat>, next: &Heartbeat, every_ticks: u64) -> bool {
    last.is_some_and(|b| {
        (b.state, b.lost_samples, b.deadline_misses, b.log_drops)
            == (
                next.state,
                next.lost_samples,
                next.deadline_misses,
                next.log_drops,
            )
            && next.tick > b.tick
            && !next.tick.is_multiple_of(every_ticks)
    })
}

/// A process's heartbeat on the shared heartbeat topic.
pub struct Heartbeats {
    sender: Sender<Heartbeat>,
    beat: Heartbeat,
    /// [`Self::beat`] publishes a beat that says nothing new only at ticks
    /// that are multiples of this (1: every beat).
    every_ticks: u64,
    /// Nothing published since the last change of `run`.
    fresh: bool,
    /// The log lines dropped before the beats' run was prepared: a beat
    /// counts its run's alone (0 outside a session).
    log_drops_before: u64,
}

impl Connect for Heartbeats {
    fn connect(&self) -> Result<(), IpcError> {
        self.sender.connect()
    }
}

impl Heartbeats {
    pub fn open(node: &Node<ipc::Service>, role: u8) -> Result<Self, IpcError> {
        Ok(Heartbeats {
            sender: Sender::open(node, HEARTBEAT)?,
            beat: Heartbeat {
                pid: std::process::id(),
                role,
                ..Heartbeat::default()
            },
            every_ticks: 1,
            fresh: true,
            log_drops_before: 0,
        })
    }

    /// Beats that say nothing new (the same state and counts, the next
    /// tick) go out only every `ticks` ticks; a change goes out at once.
    #[must_use]
    pub fn every(mut self, ticks: u64) -> Self {
        self.every_ticks = ticks.max(1);
        self
    }

    /// The session's run the beats from now on are about
    /// (`Heartbeat::run`; 0 outside a session). Their `log_drops` count
    /// from the first call for `run` (its PREPARE) on.
    pub fn set_run(&mut self, run: u16) {
        if run != self.beat.run {
            self.log_drops_before = crate::log::dropped();
        }
        self.beat.run = run;
        self.fresh = true;
    }

    /// The log lines dropped since the beats' run was prepared.
    fn log_drops(&self) -> u64 {
        crate::log::dropped().saturating_sub(self.log_drops_before)
    }

    /// Sends a beat: the last tick handled, the state, and the counts. Beats
    /// wake no one; readers drain them when they wake for their data.
    pub fn beat(
        &mut self,
        tick: u64,
        time_s: f64,
        state: u8,
        lost: u64,
        misses: u64,
    ) -> Result<(), IpcError> {
        let last = (!self.fresh).then_some(&self.beat);
        let next = Heartbeat {
            tick,
            state,
            lost_samples: lost,
            deadline_misses: misses,
            log_drops: self.log_drops(),
            ..self.beat
        };
        if says_nothing_new(last, &next, self.every_ticks) {
            // Kept for `beat_again`, but not counted: `counter` numbers the
            // beats sent, and readers count lost beats by its gaps.
            self.beat.tick = tick;
            self.beat.time_s = time_s;
            return Ok(());
        }
        self.fill(tick, time_s, state, lost, misses);
        self.fresh = false;
        self.sender.publish(self.beat)
    }

    /// A beat that wakes the readers blocked on heartbeats: the logger's, on
    /// which a lockstep plant waits when it runs too far ahead.
    pub fn beat_and_notify(
        &mut self,
        tick: u64,
        time_s: f64,
        state: u8,
        lost: u64,
        misses: u64,
    ) -> Result<(), IpcError> {
        self.fill(tick, time_s, state, lost, misses);
        self.sender.send(self.beat)
    }

    /// The last beat again (tick, time and counts unchanged): a process
    /// that waits says it is alive.
    pub fn beat_again(&mut self) -> Result<(), IpcError> {
        self.beat.counter += 1;
        self.beat.log_drops = self.log_drops();
        self.sender.publish(self.beat)
    }

    fn fill(&mut self, tick: u64, time_s: f64, state: u8, lost_samples: u64, deadline_misses: u64) {
        self.beat.counter += 1;
        self.beat.tick = tick;
        self.beat.time_s = time_s;
        self.beat.state = state;
        self.beat.lost_samples = lost_samples;
        self.beat.deadline_misses = deadline_misses;
        self.beat.log_drops = self.log_drops();
    }
}

/// Set by SIGINT or SIGTERM; processes check it between waits. It keeps
/// which signal came, so that a stop can say who asked for it, and it can
/// be taken ([`StopFlag::take`]) so that a second signal is seen apart from
/// the first.
#[derive(Debug, Clone)]
pub struct StopFlag(Arc<AtomicUsize>);

impl StopFlag {
    /// Installs the handlers (iceoryx2's own are disabled on our nodes).
    pub fn install() -> std::io::Result<Self> {
        let flag = Arc::new(AtomicUsize::new(0));
        for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            // The handler only stores the number: async-signal-safe.
            signal_hook::flag::register_usize(signal, Arc::clone(&flag), signal as usize)?;
        }
        Ok(StopFlag(flag))
    }

    /// A flag no signal raises (a stop driven from code, e.g. a test's).
    pub fn never() -> Self {
        StopFlag(Arc::new(AtomicUsize::new(0)))
    }

    /// Raises the flag as `signal` would have.
    pub fn raise(&self, signal: i32) {
        self.0.store(signal as usize, Ordering::Relaxed);
    }

    pub fn raised(&self) -> bool {
        self.0.load(Ordering::Relaxed) != 0
    }

    /// The signal that raised the flag, if it is raised; the flag stays
    /// raised (to pass the stop on to flags of its own, [`StopFlag::raise`]).
    pub fn signal(&self) -> Option<i32> {
        match self.0.load(Ordering::Relaxed) {
            0 => None,
            n => i32::try_from(n).ok(),
        }
    }

    /// The signal that raised the flag, by name (`SIGINT`, `SIGTERM`), and
    /// the flag lowered: the next signal raises it anew.
    pub fn take(&self) -> Option<&'static str> {
        match self.0.swap(0, Ordering::Relaxed) {
            0 => None,
            n => Some(signal_name(n)),
        }
    }
}

fn signal_name(signal: usize) -> &'static str {
    match i32::try_from(signal) {
        Ok(signal_hook::consts::SIGINT) => "SIGINT",
        Ok(signal_hook::consts::SIGTERM) => "SIGTERM",
        _ => "a signal",
    }
}

/// What a frame-driven service did over its run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameStats {
    pub ticks: u64,
    /// Sensor frames that never reached this process (tick gaps).
    pub lost_frames: u64,
}

/// The loop of a service that answers every sensor frame: beats READY until
/// the first frame, with its `ports` and `sensor` connected ([`Connect`]), calls `on_frame` for each frame in order and beats
/// RUNNING after it, counts the frames it never saw, and returns on the
/// run-complete frame (after beating DONE) or when `stop` is raised.
///
/// A session's idle frames (`status::IDLE`, an idle tick: a realtime set
/// between runs, while this per-run process waits for its run) are not
/// its: no `on_frame`, no RUNNING beat, no lost-frame count across them;
/// it beats READY every [`IDLE_BEAT_PERIOD`] while only they come.
pub fn for_each_frame<E: From<IpcError>>(
    sensor: &Receiver<SensorFrame>,
    ports: &[&dyn Connect],
    heartbeats: &mut Heartbeats,
    stop: &StopFlag,
    mut on_frame: impl FnMut(&SensorFrame) -> Result<(), E>,
) -> Result<FrameStats, E> {
    let mut stats = FrameStats::default();
    let mut last_tick: Option<u64> = None;
    let mut last_time_s = 0.0;
    let mut idle_beat = BeatTimer::default();
    while !stop.raised() {
        if !sensor.wait(IDLE_BEAT_PERIOD)? {
            // Beats while it waits too (READY before the run, then its last
            // tick), so that silence means this process is hung, not that
            // the set waits on someone else (the supervisor's hang check).
            match last_tick {
                None => ready(sensor, ports, heartbeats)?,
                Some(_) => heartbeats.beat_again()?,
            }
            continue;
        }
        while let Some(frame) = sensor.try_receive()? {
            if is_idle_frame(&frame) && last_tick.is_some() {
                // The owner idles again: the run is over, its run-complete
                // frame lost to this slow reader (counted as lost).
                let tick = last_tick.map_or(0, |t| t + 1);
                stats.lost_frames += 1;
                tracing::warn!(tick, "the run ended unseen: idle frames again");
                heartbeats.beat(tick, last_time_s, process_state::DONE, stats.lost_frames, 0)?;
                return Ok(stats);
            }
            if is_idle_frame(&frame) {
                if idle_beat.due() {
                    match last_tick {
                        None => ready(sensor, ports, heartbeats)?,
                        Some(_) => heartbeats.beat_again()?,
                    }
                }
                continue;
            }
            if frame.status & status::RUN_COMPLETE != 0 {
                heartbeats.beat(
                    frame.tick,
                    frame.time_s,
                    process_state::DONE,
                    stats.lost_frames,
                    0,
                )?;
                return Ok(stats);
            }
            if let Some(last) = last_tick
                && frame.tick > last + 1
            {
                stats.lost_frames += frame.tick - last - 1;
            }
            last_tick = Some(frame.tick);
            last_time_s = frame.time_s;
            on_frame(&frame)?;
            stats.ticks += 1;
            heartbeats.beat(
                frame.tick,
                frame.time_s,
                process_state::RUNNING,
                stats.lost_frames,
                0,
            )?;
        }
    }
    Ok(stats)
}

/// Before the run's first frame: the ports connected, then a READY beat.
fn ready(
    sensor: &Receiver<SensorFrame>,
    ports: &[&dyn Connect],
    heartbeats: &mut Heartbeats,
) -> Result<(), IpcError> {
    connect_all(ports)?;
    sensor.connect()?;
    heartbeats.connect()?;
    heartbeats.beat(0, 0.0, process_state::READY, 0, 0)
}

/// Whether a frame is a session's idle frame (between runs), not a run's.
pub fn is_idle_frame(frame: &SensorFrame) -> bool {
    frame.status & status::IDLE != 0 || is_idle_tick(frame.tick)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sessions_beats_count_the_log_lines_dropped_since_their_run_was_prepared() {
        let ipc = IpcSettings {
            prefix: format!("hbt{}_", std::process::id()),
            root: format!("/tmp/hbt{}/", std::process::id()),
        };
        let node = ipc.node("beats").expect("node");
        let reader = Receiver::<Heartbeat>::open(&node, HEARTBEAT, 16).expect("receiver");
        let mut beats = Heartbeats::open(&node, rig_msgs::role::PLANT).expect("beats");
        let drops_said = |beats: &mut Heartbeats, tick: u64| {
            beats
                .beat(tick, 0.0, process_state::RUNNING, 0, 0)
                .expect("beat");
            let mut newest = None;
            while let Some(b) = reader.try_receive().expect("receive") {
                newest = Some(b.log_drops);
            }
            newest.expect("a beat came")
        };
        // Lines dropped before the session's first run (or by a run
        // before) are not the run's; a second set_run of the same run (its
        // START after its PREPARE) keeps counting.
        crate::log::count_drop_for_test();
        beats.set_run(1);
        assert_eq!(drops_said(&mut beats, 1), 0);
        crate::log::count_drop_for_test();
        crate::log::count_drop_for_test();
        beats.set_run(1);
        assert_eq!(drops_said(&mut beats, 2), 2);
        beats.set_run(2);
        assert_eq!(drops_said(&mut beats, 3), 0, "run 2 starts from none");
        crate::log::count_drop_for_test();
        assert_eq!(drops_said(&mut beats, 4), 1);
        drop(reader);
        drop(beats);
        drop(node);
        ipc.remove_files();
        let _ = std::fs::remove_dir_all(&ipc.root);
    }

    fn beat(tick: u64, state: u8, deadline_misses: u64) -> Heartbeat {
        Heartbeat {
            tick,
            state,
            deadline_misses,
            ..Heartbeat::default()
        }
    }

    /// The ticks a process beating every tick 0..=`last` sends, with a
    /// deadline miss from `miss_at` on.
    fn sent(every: u64, last: u64, miss_at: u64) -> Vec<u64> {
        let mut before: Option<Heartbeat> = None;
        let mut out = Vec::new();
        for tick in 0..=last {
            let next = beat(tick, process_state::RUNNING, u64::from(tick >= miss_at));
            if !says_nothing_new(before.as_ref(), &next, every) {
                out.push(tick);
            }
            before = Some(next);
        }
        out
    }

    #[test]
    fn a_lockstep_process_beats_every_tenth_tick_and_at_once_when_a_count_changes() {
        assert_eq!(sent(10, 35, 13), [0, 10, 13, 20, 30]);
    }

    #[test]
    fn a_realtime_process_beats_every_tick() {
        assert_eq!(sent(1, 5, 100), [0, 1, 2, 3, 4, 5]);
    }

    #[test]
    fn a_new_state_a_tick_that_goes_back_and_a_new_run_are_always_sent() {
        let running = beat(7, process_state::RUNNING, 0);
        let done = beat(8, process_state::DONE, 0);
        assert!(!says_nothing_new(Some(&running), &done, 10));
        assert!(!says_nothing_new(
            Some(&running),
            &beat(3, process_state::RUNNING, 0),
            10
        ));
        assert!(!says_nothing_new(
            None,
            &beat(8, process_state::RUNNING, 0),
            10
        ));
        assert!(says_nothing_new(
            Some(&running),
            &beat(8, process_state::RUNNING, 0),
            10
        ));
    }
}
