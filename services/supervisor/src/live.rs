//! The live status of a realtime run: one line with the tick (a session's
//! idle tick as one, counted from its first), the drum
//! speed, the slip, the sequencer's phase and the watchdog's state, redrawn
//! in place a few times a second.
//!
//! [`spawn`] starts a thread with an iceoryx2 node of its own on the run's
//! prefix and root. It waits until the set has made the sensor topic (it
//! never creates a service: the supervisor owns the namespace and what is
//! made in it), then reads `SENSOR`, `SEQUENCE` and `SAFETY` without
//! waiting (`Receiver::open_unwoken`: no listener, so no publisher
//! notifies it) from buffers of one sample each, drained every
//! [`POLL`]: it keeps only the newest sample, and a reader that falls
//! behind loses samples, never slows the set (subscribers overwrite).
//! On the run's last frame (`status::RUN_COMPLETE`) it closes its ports and
//! its node, before the supervisor removes the set's files. A run without a
//! last frame (its tick owner died) leaves them open until the status is
//! stopped, after the supervisor's cleanup: iceoryx2 then warns that their
//! files are gone, which says only what the cleanup did, so the ports of an
//! ended run are closed with this thread's log silenced.
//!
//! Where the line goes, [`LiveOutput::for_stderr`]:
//! - stderr a terminal: redrawn in place with `\r` every [`REDRAW`]
//!   ([`rig_node::log::status_line`]; a log line erases it and it is drawn
//!   again below), erased when the status stops;
//! - otherwise (a pipe, a file, the journal): one plain `info` log line
//!   every [`PLAIN_EVERY`], so a long run under systemd shows progress; a
//!   log filtered to warnings (the tests', the CAN guest's) shows nothing,
//!   and `rig test` then starts no status at all.
//!
//! Subscriber slots: `SENSOR` allows 8 subscribers (`rig_msgs::topics`).
//! A set with a standby controller uses 5 (emulator, watchdog, logger, two
//! controllers), the live status one more, 6; a restarted logger or
//! controller needs one more until its dead predecessor is cleaned up, and
//! one more tool (`iox2`, a Python reader) fits beside that.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::service::ipc;
use rig_msgs::topics::{SAFETY, SENSOR, SEQUENCE};
use rig_msgs::{Phase, SafetyState, SensorFrame, SequenceState, safe_state_cause, slot, status};
use rig_node::ipc::{IpcError, IpcNode, IpcSettings, Receiver};

/// How often the thread drains its subscribers (and checks for its stop).
pub const POLL: Duration = Duration::from_millis(50);
/// How often the terminal line is redrawn.
pub const REDRAW: Duration = Duration::from_millis(250);
/// How often a plain line is logged when stderr is no terminal.
pub const PLAIN_EVERY: Duration = Duration::from_secs(5);
/// How often the thread looks for the set's sensor topic until it exists.
const OPEN_RETRY: Duration = Duration::from_millis(100);
/// The iceoryx2 node's name (`iox2 node list` shows it).
pub const NODE_NAME: &str = "rig-live";

/// Where the status goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LiveOutput {
    /// Redrawn in place on a terminal stderr.
    Terminal,
    /// One `info` log line every `every`.
    Log { every: Duration },
    /// Read, not shown (tests; [`LiveStatus::stop`] still reports).
    Off,
}

impl LiveOutput {
    /// A terminal stderr gets the line redrawn in place; anything else a
    /// plain log line every [`PLAIN_EVERY`], or nothing (and no reading at
    /// all: the caller need not [`spawn`]) when the log is filtered to
    /// above `info`, as under the tests and the CAN guest (`RUST_LOG=warn`).
    pub fn for_stderr() -> Self {
        if std::io::stderr().is_terminal() {
            LiveOutput::Terminal
        } else if tracing::enabled!(tracing::Level::INFO) {
            LiveOutput::Log { every: PLAIN_EVERY }
        } else {
            LiveOutput::Off
        }
    }
}

/// What the live status needs besides the run's prefix and root.
#[derive(Debug, Clone, Copy)]
pub struct LiveSettings {
    /// The tire's rolling radius (`wheel.rolling_radius_m`), for the slip;
    /// without it no slip is shown.
    pub wheel_radius_m: Option<f64>,
    pub output: LiveOutput,
}

/// The newest state of the run the status has seen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Snapshot {
    pub tick: u64,
    pub time_s: f64,
    pub drum_speed_m_per_s: f64,
    /// (drum speed - wheel speed × radius) / drum speed; None without the
    /// radius or at standstill.
    pub slip: Option<f64>,
    pub brake_pressure_bar: f64,
    /// The active controller's sequencer phase (from the slot the watchdog
    /// names active, else the newest of either slot).
    pub phase: Option<Phase>,
    /// The watchdog's latched trip (`rig_msgs::trip::name`), if tripped.
    pub trip: Option<&'static str>,
    /// The tick owner's safe-state cause (`safe_state_cause::name`), if in
    /// its safe state.
    pub safe_state: Option<&'static str>,
    /// The frame says the run is over.
    pub run_complete: bool,
}

/// What the status thread saw, when it stopped.
#[derive(Debug, Clone, Default)]
pub struct LiveReport {
    /// Sensor frames read (the newest of each poll: most are skipped).
    pub frames_read: u64,
    pub latest: Option<Snapshot>,
    /// Lines drawn or logged.
    pub lines_shown: u64,
    /// Whether it had opened the set's topics.
    pub opened: bool,
    /// The last error opening or reading (it retried).
    pub error: Option<String>,
}

/// The running live status: stops, erases its line and joins its thread
/// when dropped or [`stop`](LiveStatus::stop)ped.
pub struct LiveStatus {
    stop: Arc<AtomicBool>,
    latest: Arc<Mutex<Option<Snapshot>>>,
    thread: Option<JoinHandle<LiveReport>>,
}

impl LiveStatus {
    /// The newest state seen so far (None before the first frame).
    pub fn latest(&self) -> Option<Snapshot> {
        self.latest.lock().map_or(None, |s| *s)
    }

    /// Stops the thread and returns what it saw.
    pub fn stop(mut self) -> LiveReport {
        self.finish()
    }

    fn finish(&mut self) -> LiveReport {
        self.stop.store(true, Ordering::Relaxed);
        let report = self
            .thread
            .take()
            .map(|t| t.join().unwrap_or_default())
            .unwrap_or_default();
        rig_node::log::clear_status_line();
        report
    }
}

impl Drop for LiveStatus {
    fn drop(&mut self) {
        if self.thread.is_some() {
            self.finish();
        }
    }
}

/// Starts the live status of the run on `ipc` (see the module's docs). A
/// thread that cannot be started leaves a status that shows nothing.
pub fn spawn(ipc: IpcSettings, settings: LiveSettings) -> LiveStatus {
    let stop = Arc::new(AtomicBool::new(false));
    let latest = Arc::new(Mutex::new(None));
    let (flag, shared) = (Arc::clone(&stop), Arc::clone(&latest));
    let thread = std::thread::Builder::new()
        .name("rig-live".to_owned())
        .spawn(move || run(&ipc, settings, &flag, &shared))
        .inspect_err(|e| tracing::warn!(error = %e, "no live status: thread not started"))
        .ok();
    LiveStatus {
        stop,
        latest,
        thread,
    }
}

/// The set's topics, opened.
struct Ports {
    // Dropped before the node (field order).
    sensor: Receiver<SensorFrame>,
    sequence: Receiver<SequenceState>,
    safety: Receiver<SafetyState>,
    _node: IpcNode,
}

impl Ports {
    /// The ports once the set has made the sensor topic; None before.
    fn open(ipc: &IpcSettings) -> Result<Option<Ports>, IpcError> {
        let config = ipc.config()?;
        let name = ServiceName::new(SENSOR.name).map_err(|e| IpcError::Port {
            what: "service name",
            topic: SENSOR.name,
            detail: format!("{e:?}"),
        })?;
        let exists = ipc::Service::does_exist(&name, &config, MessagingPattern::PublishSubscribe)
            .map_err(|e| IpcError::Port {
            what: "service lookup",
            topic: SENSOR.name,
            detail: format!("{e:?}"),
        })?;
        if !exists {
            return Ok(None);
        }
        let node = ipc.node(NODE_NAME)?;
        Ok(Some(Ports {
            sensor: Receiver::open_unwoken(&node, SENSOR, 1)?,
            sequence: Receiver::open_unwoken(&node, SEQUENCE, 1)?,
            safety: Receiver::open_unwoken(&node, SAFETY, 1)?,
            _node: node,
        }))
    }
}

/// The newest of what `receiver` has buffered.
fn newest<T: core::fmt::Debug + ZeroCopySend + Copy + 'static>(
    receiver: &Receiver<T>,
) -> Result<Option<T>, IpcError> {
    let mut last = None;
    // Bounded: the buffers hold one sample per publisher.
    for _ in 0..64 {
        match receiver.try_receive()? {
            Some(v) => last = Some(v),
            None => break,
        }
    }
    Ok(last)
}

/// What the thread keeps between polls.
#[derive(Default)]
struct Seen {
    frame: Option<SensorFrame>,
    /// The newest sequence state of each slot.
    sequence: [Option<SequenceState>; slot::COUNT],
    safety: Option<SafetyState>,
}

impl Seen {
    fn snapshot(&self, wheel_radius_m: Option<f64>) -> Option<Snapshot> {
        let f = self.frame?;
        let slip = wheel_radius_m
            .filter(|_| f.drum_speed_m_per_s > 0.1)
            .map(|r| (f.drum_speed_m_per_s - f.wheel_speed_rad_per_s * r) / f.drum_speed_m_per_s);
        let active = self
            .safety
            .map(|s| usize::from(s.active_slot))
            .filter(|s| *s < slot::COUNT);
        let sequence = active.and_then(|s| self.sequence[s]).or_else(|| {
            self.sequence
                .iter()
                .flatten()
                .max_by_key(|s| s.tick)
                .copied()
        });
        Some(Snapshot {
            tick: f.tick,
            time_s: f.time_s,
            drum_speed_m_per_s: f.drum_speed_m_per_s,
            slip,
            brake_pressure_bar: f.brake_pressure_bar,
            phase: sequence.and_then(|s| Phase::ALL.get(usize::from(s.phase)).copied()),
            trip: self
                .safety
                .filter(|s| s.tripped != 0)
                .map(|s| rig_msgs::trip::name(s.trip_reason)),
            safe_state: (f.status & status::SAFE_STATE != 0)
                .then(|| safe_state_cause::name(f.safe_state_cause)),
            run_complete: f.status & status::RUN_COMPLETE != 0,
        })
    }
}

fn run(
    ipc: &IpcSettings,
    settings: LiveSettings,
    stop: &AtomicBool,
    latest: &Mutex<Option<Snapshot>>,
) -> LiveReport {
    let mut report = LiveReport::default();
    let mut ports: Option<Ports> = None;
    let mut seen = Seen::default();
    let mut next_open = Instant::now();
    let mut last_shown: Option<(Instant, Snapshot)> = None;
    let mut done = false;
    while !stop.load(Ordering::Relaxed) {
        if ports.is_none() && !done && Instant::now() >= next_open {
            match Ports::open(ipc) {
                Ok(Some(p)) => {
                    ports = Some(p);
                    report.opened = true;
                }
                Ok(None) => {}
                Err(e) => report.error = Some(e.to_string()),
            }
            next_open = Instant::now() + OPEN_RETRY;
        }
        if let Some(p) = &ports {
            match read(p, &mut seen) {
                Ok(frames) => report.frames_read += frames,
                Err(e) => {
                    // Reopened at the next try: the set may have restarted
                    // a service's last user.
                    report.error = Some(e.to_string());
                    ports = None;
                }
            }
        }
        if let Some(snapshot) = seen.snapshot(settings.wheel_radius_m) {
            report.latest = Some(snapshot);
            if let Ok(mut shared) = latest.lock() {
                *shared = Some(snapshot);
            }
            if snapshot.run_complete {
                // The last frame: let go of the set's services before the
                // supervisor removes them, and take the line away.
                quietly(|| ports = None);
                done = true;
                rig_node::log::clear_status_line();
            } else if show(settings.output, snapshot, &mut last_shown) {
                report.lines_shown += 1;
            }
        }
        std::thread::sleep(POLL);
    }
    quietly(|| drop(ports));
    report
}

/// Runs `f` with this thread's log dropped: for closing the ports of a run
/// that has ended, whose files the supervisor may have removed already.
fn quietly(f: impl FnOnce()) {
    tracing::subscriber::with_default(tracing::subscriber::NoSubscriber::default(), f);
}

/// Drains the ports into `seen`; returns how many new frames came.
fn read(ports: &Ports, seen: &mut Seen) -> Result<u64, IpcError> {
    let mut frames = 0;
    if let Some(f) = newest(&ports.sensor)? {
        if seen.frame.is_none_or(|old| old.tick != f.tick) {
            frames = 1;
        }
        seen.frame = Some(f);
    }
    // Both slots' newest: a buffer of one keeps one per publisher.
    for _ in 0..64 {
        let Some(s) = ports.sequence.try_receive()? else {
            break;
        };
        if let Some(entry) = seen.sequence.get_mut(usize::from(s.slot)) {
            *entry = Some(s);
        }
    }
    if let Some(s) = newest(&ports.safety)? {
        seen.safety = Some(s);
    }
    Ok(frames)
}

/// Draws or logs the line when it is due; true if it did.
fn show(output: LiveOutput, snapshot: Snapshot, last: &mut Option<(Instant, Snapshot)>) -> bool {
    let now = Instant::now();
    let (every, changed) = match (output, last.as_ref()) {
        (LiveOutput::Off, _) => return false,
        (LiveOutput::Terminal, l) => (REDRAW, l.is_none_or(|(_, s)| *s != snapshot)),
        (LiveOutput::Log { every }, l) => (every, l.is_none_or(|(_, s)| s.tick != snapshot.tick)),
    };
    // A run's first frame after idle ticks (a `rig test` is a session of
    // one run), or the first idle tick after a run, is shown at once: else
    // a run shorter than `every` would show only the idle ticks around it.
    let crossed = last.is_some_and(|(_, s)| {
        rig_msgs::is_idle_tick(s.tick) != rig_msgs::is_idle_tick(snapshot.tick)
    });
    if !changed || (!crossed && last.is_some_and(|(at, _)| now.duration_since(at) < every)) {
        return false;
    }
    *last = Some((now, snapshot));
    match output {
        LiveOutput::Terminal => {
            rig_node::log::status_line(&render_line(&snapshot, terminal_width()));
        }
        LiveOutput::Log { .. } => {
            tracing::info!("live: {}", render_line(&snapshot, usize::MAX));
        }
        LiveOutput::Off => {}
    }
    true
}

/// The terminal's width in columns (80 if it cannot be asked).
fn terminal_width() -> usize {
    // SAFETY: TIOCGWINSZ fills the zeroed winsize this function owns.
    let mut size: libc::winsize = unsafe { std::mem::zeroed() };
    let ok = unsafe { libc::ioctl(libc::STDERR_FILENO, libc::TIOCGWINSZ, &mut size) } == 0;
    if ok && size.ws_col > 0 {
        usize::from(size.ws_col)
    } else {
        80
    }
}

/// The status line, cut to `width - 1` columns (a line as wide as the
/// terminal wraps, and `\r` then redraws only its last row). A session's
/// idle tick is shown as one, counted from the session's first
/// ([`rig_msgs::IDLE_TICK_BASE`]), its time too: the raw number means
/// nothing to the operator.
pub fn render_line(s: &Snapshot, width: usize) -> String {
    let tick = if rig_msgs::is_idle_tick(s.tick) {
        format!("idle tick {}", s.tick - rig_msgs::IDLE_TICK_BASE)
    } else {
        format!("tick {}", s.tick)
    };
    let mut line = format!(
        "{tick} ({:.1} s)  drum {:.1} km/h",
        s.time_s,
        s.drum_speed_m_per_s * 3.6
    );
    if let Some(slip) = s.slip {
        line.push_str(&format!("  slip {:.1} %", 100.0 * slip));
    }
    line.push_str(&format!(
        "  {:.0} bar  {}",
        s.brake_pressure_bar,
        s.phase.map_or("-", Phase::as_str)
    ));
    match (s.trip, s.safe_state) {
        (Some(trip), _) => line.push_str(&format!("  TRIPPED {trip}")),
        (None, Some(cause)) => line.push_str(&format!("  SAFE STATE {cause}")),
        (None, None) => line.push_str("  watchdog ok"),
    }
    let max = width.saturating_sub(1).max(1);
    if line.chars().count() > max {
        line = line.chars().take(max).collect();
    }
    line
}

#[cfg(test)]
#[path = "live/tests.rs"]
mod tests;
