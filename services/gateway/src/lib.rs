//! The zenoh gateway (`rig-gateway`): every topic of the run, read-only,
//! for other machines. Each iceoryx2 topic `rigstack/<topic>` goes out on
//! zenoh as `rigstack/<rig_id>/<topic>` (`gateway.rig_id`), each message in
//! the recordings' encoding (CDR: the 4-byte `CDR_LE` header, then the
//! payload's own `#[repr(C)]` bytes; `rig_cdr`), the sample's encoding
//! `application/cdr;<iceoryx2 type name>`, and the ros2msg schema at
//! `rigstack/<rig_id>/<topic>/schema` ([`schema`]). zenoh's own
//! configuration (mode, endpoints, scouting) is the file
//! `gateway.zenoh_config` (`config/zenoh.json5`).
//!
//! It never makes anyone wait, and no one waits for it, as the live view:
//! - its receivers have no listener (it polls every [`POLL`]), so no
//!   publisher's notify goes to it, and iceoryx2's safe overflow drops the
//!   oldest of its samples when it falls behind
//!   ([`topics::GATEWAY_BUFFER`]: four seconds at 1 kHz), never holding up the
//!   publisher ([`rig_observe::TopicObserver`]). It counts what it lost by
//!   the observers' one rule ([`rig_observe::loss`]: the gaps in each
//!   topic's ticks, per slot on the controllers' topics, per process by beat
//!   counter on heartbeats, that its full queue explains; other gaps are
//!   samples never published, counted apart) and reports it in its
//!   heartbeat (`lost_samples`), its status and at exit;
//! - it publishes nothing on iceoryx2 but its heartbeat, with the observer
//!   role code (`rig_msgs::role::VIEWER`, which the watchdog does not watch
//!   and the lockstep tick owner does not wait for; the set names it with
//!   `role = "viewer"`), so it is in no tick chain. Commands from other
//!   machines are out of scope: it declares no subscriber and no
//!   queryable that writes;
//! - its zenoh puts use congestion control `Drop`: a slow network or a
//!   slow remote reader costs the gateway its own messages and never
//!   blocks its loop (a remote reader sees such a loss as a gap in ticks).
//!
//! Rate: every tick (the full `emulation.rate_hz`) of the topics whose
//! `gateway.decimation` is 1, else every n-th tick on the grid of its
//! multiples ([`rig_observe::Decimator`]); commands always go out, every one,
//! and so does the run's last sensor frame (`RUN_COMPLETE`).
//!
//! Its place in the run: it reads zenoh's configuration file (a bad one
//! ends it with exit 2 before it is ready, which fails the run's start
//! naming the file, as any bad input does), opens its iceoryx2 ports and
//! beats READY, so the run's start never waits on the network; then it
//! opens its zenoh session (with `connect` endpoints zenoh waits up to its
//! `scouting.delay`, 500 ms, for those peers and their subscriptions; the
//! frames meanwhile wait in its queues), beats RUNNING every
//! `rig_node::session::IDLE_BEAT_PERIOD` with the newest tick it saw, DONE
//! after the run-complete frame ([`rig_observe::ObserverBeats`]), and exits 0 then or on SIGINT/SIGTERM. A listen
//! endpoint it cannot bind ends it with
//! `rig_node::process::ADDRESS_IN_USE`, which the supervisor does not
//! restart; the run goes on without it.

pub mod schema;
pub mod topics;

use core::time::Duration;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};

use rig_config::scenario::ScenarioError;
use rig_config::{GatewayDecimation, RigConfig};
use rig_msgs::{role, status as frame_status};
use rig_node::ipc::{IpcError, IpcSettings};
use rig_observe::ObserverBeats;
use serde::Serialize;
use zenoh::Wait;
use zenoh::bytes::Encoding;

use schema::TopicSchema;
use topics::{TopicCounts, Topics};

/// How long the gateway sleeps between two drains of its topics: half a
/// millisecond of latency on average, a wake-up per tick at 1 kHz.
pub const POLL: Duration = Duration::from_millis(1);
/// After the run-complete frame: time for the last messages to leave
/// before the session closes.
pub const LINGER: Duration = Duration::from_millis(200);

#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    /// The run's configuration or scenario.
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Cdr(#[from] rig_cdr::CdrError),
    /// zenoh's configuration file is missing or invalid.
    #[error("zenoh configuration {path} (`gateway.zenoh_config`): {message}")]
    ZenohConfig { path: PathBuf, message: String },
    /// A listen endpoint of the zenoh configuration cannot be bound: taken,
    /// or not this machine's address.
    #[error("zenoh cannot listen as {path} says: {message}")]
    Listen { path: PathBuf, message: String },
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// What the gateway runs with, from the run's configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct GatewaySettings {
    pub rig_id: String,
    /// zenoh's configuration file, resolved.
    pub zenoh_config: PathBuf,
    pub decimation: GatewayDecimation,
    /// The run's wall-clock start (ns since the Unix epoch; the
    /// supervisor's `--wall-start-unix-ns`, as the recording's): a remote
    /// reader dates tick time `t` as this plus `t`. In the status.
    pub wall_start_unix_ns: Option<u64>,
}

impl GatewaySettings {
    /// From a validated configuration read from `config_file` (a relative
    /// `gateway.zenoh_config` is taken from its directory).
    pub fn from_config(config: &RigConfig, config_file: &Path) -> Self {
        let dir = config_file.parent().unwrap_or(Path::new("."));
        let dir = if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        };
        GatewaySettings {
            rig_id: config.gateway.rig_id.clone(),
            zenoh_config: config.gateway.zenoh_config_path(dir),
            decimation: config.gateway.decimation,
            wall_start_unix_ns: None,
        }
    }
}

/// Why the gateway stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum End {
    RunComplete,
    Stopped,
}

/// What the status queryable answers (JSON), refreshed every beat.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GatewayStatus {
    pub rig_id: String,
    pub pid: u32,
    pub last_tick: Option<u64>,
    pub wall_start_unix_ns: Option<u64>,
    /// Samples that never reached the gateway, over every topic.
    pub lost: u64,
    pub topics: Vec<TopicStatus>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TopicStatus {
    pub topic: &'static str,
    pub key: String,
    #[serde(flatten)]
    pub counts: TopicCounts,
}

/// What a finished gateway saw.
#[derive(Debug, Clone, PartialEq)]
pub struct GatewayReport {
    pub end: End,
    pub last_tick: Option<u64>,
    pub lost: u64,
    pub topics: Vec<(&'static str, TopicCounts)>,
}

/// zenoh's configuration from `path`.
pub fn zenoh_config(path: &Path) -> Result<zenoh::Config, GatewayError> {
    zenoh::Config::from_file(path).map_err(|e| GatewayError::ZenohConfig {
        path: path.to_owned(),
        message: e.to_string(),
    })
}

/// Whether a failed `zenoh::open` failed to bind a listen endpoint (zenoh
/// says so only in its message).
fn is_listen_failure(message: &str) -> bool {
    let m = message.to_ascii_lowercase();
    m.contains("address already in use")
        || m.contains("cannot assign requested address")
        || m.contains("can not create a new tcp listener")
}

/// Serves the run until its run-complete frame or until `stop()`.
pub fn run(
    ipc: &IpcSettings,
    settings: &GatewaySettings,
    stop: impl Fn() -> bool,
) -> Result<GatewayReport, GatewayError> {
    let config = zenoh_config(&settings.zenoh_config)?;
    let node = ipc.node("gateway")?;
    let mut beats = ObserverBeats::open(&node, role::VIEWER)?;
    let mut topics = Topics::open(&node, &settings.rig_id, &settings.decimation)?;
    // Ready once its queues are in place, before zenoh opens: the run's
    // start never waits on the network (a taken port, a peer that does not
    // answer), and what comes meanwhile waits in the queues.
    beats.beat(None, 0)?;
    let session = zenoh::open(config).wait().map_err(|e| {
        let message = e.to_string();
        if is_listen_failure(&message) {
            GatewayError::Listen {
                path: settings.zenoh_config.clone(),
                message,
            }
        } else {
            GatewayError::Zenoh(format!("opening the session: {message}"))
        }
    })?;
    topics.connect(&session)?;
    let status = Arc::new(Mutex::new(String::new()));
    let _queryables = declare_queryables(&session, &settings.rig_id, &topics.schemas(), &status)?;
    beats.beat(None, 0)?;
    tracing::info!(
        rig_id = %settings.rig_id,
        zid = %session.zid(),
        config = %settings.zenoh_config.display(),
        "gateway up"
    );
    let mut state = Serving {
        topics: &mut topics,
        beats: &mut beats,
        status: &status,
        settings,
        buf: Vec::with_capacity(256),
        newest: None,
    };
    let result = state.serve(&stop);
    let newest = state.newest;
    state.publish_status();
    beats.end(result.is_ok(), newest, topics.lost())?;
    std::thread::sleep(LINGER);
    if let Err(e) = session.close().wait() {
        tracing::warn!(error = %e, "closing the zenoh session");
    }
    let end = result?;
    let report = GatewayReport {
        end,
        last_tick: newest.map(|(tick, _)| tick),
        lost: topics.lost(),
        topics: topics.counts(),
    };
    if report.lost > 0 {
        let per_topic: Vec<String> = report
            .topics
            .iter()
            .filter(|(_, c)| c.lost > 0)
            .map(|(topic, c)| format!("{topic}: {}", c.lost))
            .collect();
        tracing::warn!(
            lost = report.lost,
            topics = %per_topic.join(", "),
            "the gateway lost samples (its own: no other process waited for it)"
        );
    }
    Ok(report)
}

/// The schema queryable of every topic and the status queryable. Each
/// answers under its own key, so a wildcard query
/// (`rigstack/rig-1/*/schema`) gets every one.
fn declare_queryables(
    session: &zenoh::Session,
    rig_id: &str,
    schemas: &[TopicSchema],
    status: &Arc<Mutex<String>>,
) -> Result<Vec<zenoh::query::Queryable<()>>, GatewayError> {
    let mut out = Vec::with_capacity(schemas.len() + 1);
    let declare = |key: String, answer: Box<dyn Fn() -> String + Send + Sync>| {
        let reply_key = key.clone();
        session
            .declare_queryable(key.clone())
            .callback(move |query| {
                if let Err(e) = query
                    .reply(reply_key.clone(), answer())
                    .encoding(Encoding::APPLICATION_JSON)
                    .wait()
                {
                    tracing::debug!(key = %reply_key, error = %e, "a query's reply");
                }
            })
            .wait()
            .map_err(|e| GatewayError::Zenoh(format!("queryable {key}: {e}")))
    };
    for schema in schemas {
        let text = serde_json::to_string(schema)
            .map_err(|e| GatewayError::Zenoh(format!("schema of {}: {e}", schema.topic)))?;
        out.push(declare(schema.query_key(), Box::new(move || text.clone()))?);
    }
    let status = Arc::clone(status);
    out.push(declare(
        schema::status_key(rig_id),
        Box::new(move || {
            status
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .clone()
        }),
    )?);
    Ok(out)
}

/// The poll loop's state.
struct Serving<'a> {
    topics: &'a mut Topics,
    beats: &'a mut ObserverBeats,
    status: &'a Mutex<String>,
    settings: &'a GatewaySettings,
    buf: Vec<u8>,
    /// The newest run tick and its time.
    newest: Option<(u64, f64)>,
}

impl Serving<'_> {
    fn serve(&mut self, stop: &impl Fn() -> bool) -> Result<End, GatewayError> {
        self.publish_status();
        loop {
            if stop() {
                return Ok(End::Stopped);
            }
            // The others first: a remote reader then has a tick's commands
            // and safety state by the time its next frame comes.
            self.topics.drain_others(&mut self.buf)?;
            let mut complete = false;
            let newest = &mut self.newest;
            self.topics.sensor.drain(&mut self.buf, |frame| {
                *newest = Some((frame.tick, frame.time_s));
                complete |= frame.status & frame_status::RUN_COMPLETE != 0;
            })?;
            if complete {
                // What came with the last frame (its tick's commands).
                self.topics.drain_others(&mut self.buf)?;
                return Ok(End::RunComplete);
            }
            // The status is refreshed with every beat.
            if self.beats.beat_when_due(self.newest, self.topics.lost())? {
                self.publish_status();
            }
            std::thread::sleep(POLL);
        }
    }

    fn publish_status(&self) {
        let status = GatewayStatus {
            rig_id: self.settings.rig_id.clone(),
            pid: std::process::id(),
            last_tick: self.newest.map(|(tick, _)| tick),
            wall_start_unix_ns: self.settings.wall_start_unix_ns,
            lost: self.topics.lost(),
            topics: self
                .topics
                .counts()
                .into_iter()
                .map(|(topic, counts)| TopicStatus {
                    topic,
                    key: schema::topic_key(&self.settings.rig_id, topic),
                    counts,
                })
                .collect(),
        };
        match serde_json::to_string(&status) {
            Ok(text) => *self.status.lock().unwrap_or_else(PoisonError::into_inner) = text,
            Err(e) => tracing::debug!(error = %e, "the gateway's status"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_relative_zenoh_config_is_taken_from_the_rig_configs_directory() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/rig.toml");
        let config = rig_config::ConfigSource::read(&path)
            .and_then(|s| s.load(&[]))
            .expect("config/rig.toml");
        let s = GatewaySettings::from_config(&config, &path);
        assert_eq!(
            s.zenoh_config,
            path.parent().expect("dir").join("zenoh.json5")
        );
        let bare = GatewaySettings::from_config(&config, Path::new("rig.toml"));
        assert_eq!(bare.zenoh_config, Path::new("./zenoh.json5"));
        let mut absolute = config.clone();
        absolute.gateway.zenoh_config = "/etc/rigstack/zenoh.json5".to_owned();
        let s = GatewaySettings::from_config(&absolute, &path);
        assert_eq!(s.zenoh_config, Path::new("/etc/rigstack/zenoh.json5"));
    }

    #[test]
    fn the_shipped_zenoh_config_parses_with_multicast_scouting_off() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/zenoh.json5");
        let config = zenoh_config(&path).expect("config/zenoh.json5");
        let json = |key: &str| config.get_json(key).expect(key);
        assert_eq!(json("scouting/multicast/enabled"), "false");
        assert_eq!(json("mode"), "\"peer\"");
    }

    #[test]
    fn a_missing_zenoh_config_is_an_error_naming_the_file() {
        let e = zenoh_config(Path::new("/nonexistent/zenoh.json5")).expect_err("missing");
        assert!(e.to_string().contains("/nonexistent/zenoh.json5"), "{e}");
    }

    #[test]
    fn a_taken_listen_address_is_told_from_other_failures_by_zenohs_message() {
        let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("a port");
        let port = taken.local_addr().expect("address").port();
        let config = zenoh::Config::from_json5(&format!(
            r#"{{ mode: "peer", listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},
                 scouting: {{ multicast: {{ enabled: false }} }} }}"#
        ))
        .expect("config");
        let message = match zenoh::open(config).wait() {
            Ok(_) => panic!("zenoh listened on a taken port"),
            Err(e) => e.to_string(),
        };
        assert!(is_listen_failure(&message), "{message}");
        assert!(!is_listen_failure(
            "Unable to connect to any of [tcp/10.0.0.1:7447]"
        ));
    }
}
