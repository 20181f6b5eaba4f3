//! The live view (`rig-viewer`): every topic of the run, thinned to
//! `viewer.rate_hz`, on a Foxglove WebSocket server (`foxglove.websocket.v1`)
//! at `viewer.listen`, with a status channel of its own
//! ([`status::STATUS_TOPIC`]). The book's "Live view" (`docs/src/recordings.md`) says how to open it;
//! `config/foxglove/rig.json` is its layout.
//!
//! It never makes anyone wait, and no one waits for it:
//! - its receivers have no listener (it polls every [`POLL`]), so no
//!   publisher's notify goes to it, and iceoryx2's safe overflow drops the
//!   oldest of its samples when it falls behind ([`topics::VIEWER_BUFFER`]),
//!   never holding up the publisher ([`rig_observe::TopicObserver`]). It
//!   counts what it lost by the observers' one rule ([`rig_observe::loss`]:
//!   the gaps in each topic's ticks, per slot on the controllers' topics,
//!   per process by beat counter on heartbeats, that its full queue
//!   explains) and reports the count in its heartbeat (`lost_samples`), its
//!   status and at exit;
//! - it publishes nothing on iceoryx2 but its heartbeat (role
//!   `rig_msgs::role::VIEWER`, which the watchdog does not watch and the
//!   lockstep tick owner does not wait for), so it is in no tick chain;
//! - the WebSocket server runs on its own threads (tokio); each client has a
//!   bounded queue that drops its oldest messages, so a slow client costs
//!   only its own messages.
//!
//! Channels: one per topic, named as the iceoryx2 service
//! (`rigstack/sensor`), schema `rigstack/msg/SensorFrame` in `ros2msg`,
//! messages in CDR (`rig_cdr`), the iceoryx2 type name in the channel's
//! metadata — as the recordings have them, so one layout serves both.
//! Thinning is by tick ([`rig_observe::Decimator`]). Log times are the wall clock of the
//! run's start plus tick time ([`topics::RunClock`]): a realtime run shows
//! its real date and time, a lockstep run its real start and simulated time.
//!
//! Its place in the run: it beats READY once its ports are open, before it
//! binds its address, so a taken port never holds up the run; then it beats
//! RUNNING every `rig_node::session::IDLE_BEAT_PERIOD` with the newest tick
//! it saw, DONE after the run-complete frame ([`rig_observe::ObserverBeats`]),
//! and exits 0 then or on SIGINT/SIGTERM. An
//! address it cannot listen on ends it with
//! `rig_node::process::ADDRESS_IN_USE`, which the supervisor does not
//! restart.

pub mod derived;
pub mod status;
pub mod topics;

use core::time::Duration;
use std::net::SocketAddr;

use rig_config::RigConfig;
use rig_config::scenario::ScenarioError;
use rig_msgs::{role, status as frame_status};
use rig_node::ipc::{IpcError, IpcSettings};
use rig_observe::ObserverBeats;

use status::Tracker;
use topics::{Output, RunClock, TopicCounts, Topics};

/// How long the viewer sleeps between two drains of its topics.
pub const POLL: Duration = Duration::from_millis(2);

#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    /// The run's configuration or scenario.
    #[error(transparent)]
    Input(#[from] ScenarioError),
    /// `viewer.listen` is no IP:PORT.
    #[error("`viewer.listen` = {0:?} is not IP:PORT")]
    ListenSetting(String),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Cdr(#[from] rig_cdr::CdrError),
    /// The configured address cannot be listened on: taken, or not this
    /// machine's.
    #[error("cannot listen on {addr} (`viewer.listen`)")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("foxglove server: {0}")]
    Server(String),
}

/// What the viewer runs with, from the run's configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewerSettings {
    pub listen: SocketAddr,
    /// Every this many ticks is shown (`emulation.rate_hz / viewer.rate_hz`,
    /// rounded, at least 1).
    pub step_ticks: u64,
    pub wheel_radius_m: f64,
    pub slip_min_speed_m_per_s: f64,
    /// The run's wall-clock start as its recording has it (ns since the
    /// Unix epoch; the supervisor's `--wall-start-unix-ns`), so that the
    /// live view and the recording show a tick at the same time. Without
    /// it, taken from the first frame ([`topics::RunClock`]).
    pub wall_start_unix_ns: Option<u64>,
}

impl ViewerSettings {
    /// From a validated configuration (`viewer.listen` parses there).
    pub fn from_config(config: &RigConfig) -> Option<Self> {
        let ratio = config.emulation.rate_hz / config.viewer.rate_hz;
        Some(ViewerSettings {
            listen: config.viewer.listen_addr()?,
            // `as` saturates; validation keeps the ratio finite and >= 1.
            step_ticks: (ratio.round() as u64).max(1),
            wheel_radius_m: config.wheel.rolling_radius_m,
            slip_min_speed_m_per_s: config.viewer.slip_min_speed_m_per_s,
            wall_start_unix_ns: None,
        })
    }
}

/// Why the viewer stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    RunComplete,
    Stopped,
}

/// What a finished viewer saw.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewerReport {
    pub end: End,
    /// Where it listened (the port taken, if `viewer.listen` said 0).
    pub listen: SocketAddr,
    pub last_tick: Option<u64>,
    /// Samples that never reached it, over every topic.
    pub lost: u64,
    pub topics: Vec<(&'static str, TopicCounts)>,
    /// Status messages sent to a client.
    pub statuses_sent: u64,
}

/// Serves the run until its run-complete frame or until `stop()`;
/// `listening` is called with the address once the server is up.
pub fn run(
    ipc: &IpcSettings,
    settings: &ViewerSettings,
    stop: impl Fn() -> bool,
    listening: impl FnOnce(SocketAddr),
) -> Result<ViewerReport, ViewerError> {
    let node = ipc.node("viewer")?;
    let context = foxglove::Context::new();
    let mut topics = Topics::open(&node, &context, settings.step_ticks)?;
    let mut beats = ObserverBeats::open(&node, role::VIEWER)?;
    beats.beat(None, 0)?;
    let server = context
        .websocket_server()
        .name("rigstack")
        .bind(settings.listen.ip().to_string(), settings.listen.port())
        .start_blocking()
        .map_err(|e| match e {
            foxglove::FoxgloveError::Bind(source) => ViewerError::Bind {
                addr: settings.listen,
                source,
            },
            other => ViewerError::Server(other.to_string()),
        })?;
    let listen = SocketAddr::new(settings.listen.ip(), server.port());
    tracing::info!(
        url = %format!("ws://{listen}"),
        step_ticks = settings.step_ticks,
        "viewer listening"
    );
    listening(listen);
    let tracker = Tracker::new(settings.wheel_radius_m, settings.slip_min_speed_m_per_s);
    let mut out = Output::new(&context, tracker)?;
    out.clock = RunClock::starting_at(settings.wall_start_unix_ns);
    let mut newest = None;
    let result = serve(&mut topics, &mut out, &mut beats, &mut newest, &stop);
    beats.end(result.is_ok(), newest, topics.lost())?;
    // The last messages on their way out, then the clients are closed.
    std::thread::sleep(Duration::from_millis(50));
    drop(server.stop());
    let report = ViewerReport {
        end: result?,
        listen,
        last_tick: newest.map(|(tick, _)| tick),
        lost: topics.lost(),
        topics: topics.counts(),
        statuses_sent: out.statuses_sent,
    };
    if report.lost > 0 {
        tracing::warn!(
            lost = report.lost,
            "the viewer lost samples (its own: no other process waited for it)"
        );
    }
    Ok(report)
}

/// The poll loop; returns how it ended, with the newest run tick and its
/// time in `newest`.
fn serve(
    topics: &mut Topics,
    out: &mut Output,
    beats: &mut ObserverBeats,
    newest: &mut Option<(u64, f64)>,
    stop: &impl Fn() -> bool,
) -> Result<End, ViewerError> {
    loop {
        if stop() {
            return Ok(End::Stopped);
        }
        // The others first: the status of a frame then has the safety
        // state and brake commands of the ticks before it.
        topics.drain_others(out)?;
        let mut complete = false;
        let lost = topics.lost();
        topics.sensor.drain(out, |frame, shown, out| {
            out.clock.start_at(frame.time_s);
            *newest = Some((frame.tick, frame.time_s));
            let last = frame.status & frame_status::RUN_COMPLETE != 0;
            complete |= last;
            if shown || last {
                out.send_status(frame, lost)?;
            }
            Ok(())
        })?;
        if complete {
            // What came with the last frame (its tick's commands).
            topics.drain_others(out)?;
            return Ok(End::RunComplete);
        }
        beats.beat_when_due(*newest, topics.lost())?;
        std::thread::sleep(POLL);
    }
}

/// The settings a `--set` or the file gave, checked again at the edge.
pub fn settings_of(config: &RigConfig) -> Result<ViewerSettings, ViewerError> {
    ViewerSettings::from_config(config)
        .ok_or_else(|| ViewerError::ListenSetting(config.viewer.listen.clone()))
}
