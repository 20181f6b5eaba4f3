//! The operator control channel behind `rig ctl`: a Unix stream socket on
//! which the supervisor takes one command at a time.
//!
//! # Protocol
//!
//! One connection carries one request and one response, each a single JSON
//! object followed by a newline:
//!
//! ```text
//! -> {"command":"status"}
//! <- {"ok":true,"message":"...","status":{"mode":"rig","clock":"realtime","tick":1234,...}}
//! -> {"command":"swap-abs","controller":"slip-regulator","at_tick":5000}
//! -> {"command":"swap-abs","binary":"/opt/rig/abs-v2","args":["--gain","2"]}
//! -> {"command":"reset"}
//! -> {"command":"stop"}
//! <- {"ok":false,"message":"refused: tripped (wheel lock at tick 812); reset first","status":null}
//! ```
//!
//! Command names are kebab-case, field names snake_case; unknown fields are
//! refused (a mistyped `at-tick` must not turn into a swap right now), and
//! missing optional fields default to null / empty. `ok: false` means the
//! supervisor refused or could not parse the request; `message` says why.
//! `socat - UNIX-CONNECT:PATH` speaks the protocol too.
//!
//! # Access
//!
//! The socket file is 0600 in a directory that [`CtlServer::bind`] creates
//! 0700, and the server checks each peer's uid with `SO_PEERCRED`: only the
//! supervisor's own effective user and root get through. The permission bits
//! keep others from connecting at all; the uid check holds even where the
//! directory was not ours or a umask left the file open between bind and
//! chmod.
//!
//! # Never stalling the supervisor
//!
//! [`CtlServer::poll`] never blocks: the listener and every accepted
//! connection are non-blocking, partial requests stay buffered between polls,
//! and a connection that has not delivered a full request within the request
//! timeout (100 ms) gets an error response and is dropped. At most
//! [`MAX_CONNECTIONS`] connections are open at once; further ones wait in the
//! kernel's backlog until a slot frees.

use std::fmt::Write as _;
use std::io::{self, Read, Write};
use std::os::unix::fs::{DirBuilderExt, FileTypeExt, MetadataExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nix::sys::socket::{getsockopt, sockopt::PeerCredentials};
use nix::unistd::geteuid;
use serde::{Deserialize, Serialize};

/// How long a connection may take to deliver its request (and then to take
/// its response) before the server drops it.
pub const REQUEST_TIMEOUT: Duration = Duration::from_millis(100);
/// How long `rig ctl` waits for the supervisor's answer.
pub const CLIENT_TIMEOUT: Duration = Duration::from_secs(5);
/// Largest request or response accepted, bytes; a status report of a dozen
/// processes is a few kB.
pub const MAX_MESSAGE_BYTES: usize = 256 * 1024;
/// Connections the server keeps open at once.
pub const MAX_CONNECTIONS: usize = 16;
/// `sun_path` holds 108 bytes including the terminating NUL.
const MAX_SOCKET_PATH_BYTES: usize = 107;

/// One command from the operator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "command", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Request {
    /// Every process with its state and the set's mode, tick and trip.
    Status,
    /// Swap the ABS controller, to a named controller or to another binary
    /// (exactly one of the two), at tick `at_tick` or as soon as safe.
    SwapAbs {
        #[serde(default)]
        controller: Option<String>,
        #[serde(default)]
        binary: Option<PathBuf>,
        /// Arguments for `binary`.
        #[serde(default)]
        args: Vec<String>,
        #[serde(default)]
        at_tick: Option<u64>,
    },
    /// Clear a latched trip after its checks pass.
    Reset,
    /// Stop the run and the set.
    Stop,
}

impl Request {
    /// The command's name on the wire.
    pub fn name(&self) -> &'static str {
        match self {
            Request::Status => "status",
            Request::SwapAbs { .. } => "swap-abs",
            Request::Reset => "reset",
            Request::Stop => "stop",
        }
    }

    /// Checks the shape the types cannot express, so the supervisor's
    /// handler only sees well-formed requests: a swap names exactly one
    /// target, and arguments go only with a binary.
    pub fn check(&self) -> Result<(), String> {
        if let Request::SwapAbs {
            controller,
            binary,
            args,
            ..
        } = self
        {
            match (controller, binary) {
                (None, None) => return Err("swap-abs needs a controller or a binary".to_owned()),
                (Some(_), Some(_)) => {
                    return Err("swap-abs takes a controller or a binary, not both".to_owned());
                }
                (Some(name), None) if !args.is_empty() => {
                    return Err(format!(
                        "swap-abs: arguments go only with a binary, not with controller {name}"
                    ));
                }
                (Some(name), None) if name.trim().is_empty() => {
                    return Err("swap-abs: empty controller name".to_owned());
                }
                _ => {}
            }
        }
        Ok(())
    }
}

/// The supervisor's answer to one request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Response {
    /// False when the command was refused or could not be read.
    pub ok: bool,
    /// What happened, or why not.
    pub message: String,
    /// Filled in for `status` (and for any answer the supervisor chooses to
    /// attach its state to).
    #[serde(default)]
    pub status: Option<StatusReport>,
}

impl Response {
    pub fn ok(message: impl Into<String>) -> Self {
        Response {
            ok: true,
            message: message.into(),
            status: None,
        }
    }

    pub fn refused(message: impl Into<String>) -> Self {
        Response {
            ok: false,
            message: message.into(),
            status: None,
        }
    }

    pub fn with_status(message: impl Into<String>, status: StatusReport) -> Self {
        Response {
            ok: true,
            message: message.into(),
            status: Some(status),
        }
    }
}

/// The set as the supervisor sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusReport {
    /// "rig" or "offline".
    pub mode: String,
    /// "lockstep" or "realtime".
    pub clock: String,
    /// The plant's latest tick.
    pub tick: u64,
    /// The latched trip, described (reason, tick, value), if any.
    pub tripped: Option<String>,
    /// The braking-controller slot the plant reads.
    pub active_brake_slot: Option<u8>,
    /// A swap under way, described, if any.
    pub swap: Option<String>,
    pub processes: Vec<ProcessStatus>,
}

/// One process of the set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessStatus {
    pub name: String,
    pub role: String,
    /// None while not running.
    pub pid: Option<u32>,
    /// e.g. "starting", "ready", "running", "restarting", "exited 0".
    pub state: String,
    pub restarts: u32,
    /// Its latest heartbeat's tick.
    pub tick: u64,
    /// Ticks per second over the supervisor's last measurement window, Hz.
    pub tick_rate_hz: f64,
    pub lost_samples: u64,
    pub deadline_misses: u64,
    /// The real-time settings granted (`rig_rt::ProcessGrant`
    /// serialized), None when not inspected.
    pub realtime: Option<serde_json::Value>,
}

#[derive(Debug, thiserror::Error)]
pub enum CtlError {
    #[error(
        "control socket path {path} is {len_bytes} bytes; a Unix socket path holds at most {MAX_SOCKET_PATH_BYTES}"
    )]
    PathTooLong { path: PathBuf, len_bytes: usize },
    #[error("another supervisor is already listening on {path}")]
    AlreadyListening { path: PathBuf },
    #[error("{path} exists and is not a socket; not replacing it")]
    NotASocket { path: PathBuf },
    #[error(
        "directory {path} is owned by uid {owner_uid}, not by this user (uid {euid}) or root; \
         it could replace the control socket"
    )]
    UnsafeDirectory {
        path: PathBuf,
        owner_uid: u32,
        euid: u32,
    },
    #[error("{what} {path}: {source}")]
    Io {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("no supervisor listening on {path} ({source})")]
    NoSupervisor {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("permission denied on {path}: the control socket admits only the rig's user")]
    PermissionDenied {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("no answer from the supervisor on {path} within {timeout:?}")]
    Timeout { path: PathBuf, timeout: Duration },
    #[error("the supervisor on {path} closed the connection without answering")]
    NoResponse { path: PathBuf },
    #[error("the supervisor on {path} sent a response over {MAX_MESSAGE_BYTES} bytes")]
    ResponseTooLong { path: PathBuf },
    #[error("unreadable response from the supervisor on {path}: {source}")]
    BadResponse {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("encoding the request: {0}")]
    Encode(#[from] serde_json::Error),
}

/// Where `rig ctl` and the supervisor meet unless told otherwise:
/// `$XDG_RUNTIME_DIR/rigstack/ctl.sock` (a per-user 0700 directory) when set,
/// else `/tmp/rigstack-ctl-<euid>/ctl.sock`.
pub fn default_socket_path() -> PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR") {
        Some(dir) if !dir.is_empty() => PathBuf::from(dir).join("rigstack").join("ctl.sock"),
        _ => PathBuf::from(format!("/tmp/rigstack-ctl-{}", geteuid().as_raw())).join("ctl.sock"),
    }
}

fn check_path_len(path: &Path) -> Result<(), CtlError> {
    let len_bytes = path.as_os_str().len();
    if len_bytes > MAX_SOCKET_PATH_BYTES {
        return Err(CtlError::PathTooLong {
            path: path.to_owned(),
            len_bytes,
        });
    }
    Ok(())
}

/// Whether a peer running as `peer_uid` may command a supervisor running as
/// `server_euid`.
pub fn admits(peer_uid: u32, server_euid: u32) -> bool {
    peer_uid == server_euid || peer_uid == 0
}

/// The supervisor's end of the channel.
#[derive(Debug)]
pub struct CtlServer {
    listener: UnixListener,
    path: PathBuf,
    /// Device and inode of the socket file this server bound, so that drop
    /// removes only its own file, never one a later supervisor put there.
    file_id: (u64, u64),
    euid: u32,
    request_timeout: Duration,
    connections: Vec<Connection>,
}

impl CtlServer {
    /// Binds the control socket at `path`, creating its directory (0700) if
    /// missing. A socket file left by a dead supervisor is replaced; one that
    /// a live supervisor listens on, or a file that is not a socket, is not.
    pub fn bind(path: &Path) -> Result<CtlServer, CtlError> {
        check_path_len(path)?;
        let euid = geteuid().as_raw();
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            prepare_directory(parent, euid)?;
        }
        remove_stale_socket(path)?;
        let listener = UnixListener::bind(path).map_err(|source| {
            if source.kind() == io::ErrorKind::AddrInUse {
                // Another supervisor won the race since the probe.
                CtlError::AlreadyListening {
                    path: path.to_owned(),
                }
            } else {
                CtlError::Io {
                    what: "binding the control socket",
                    path: path.to_owned(),
                    source,
                }
            }
        })?;
        let io_err = |what: &'static str| {
            move |source| CtlError::Io {
                what,
                path: path.to_owned(),
                source,
            }
        };
        let meta = std::fs::symlink_metadata(path).map_err(io_err("inspecting"))?;
        // From here on drop cleans the file up on any error.
        let server = CtlServer {
            listener,
            path: path.to_owned(),
            file_id: (meta.dev(), meta.ino()),
            euid,
            request_timeout: REQUEST_TIMEOUT,
            connections: Vec::new(),
        };
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600))
            .map_err(io_err("restricting permissions of"))?;
        server
            .listener
            .set_nonblocking(true)
            .map_err(io_err("making the listener non-blocking on"))?;
        tracing::info!(path = %path.display(), "control socket listening");
        Ok(server)
    }

    /// Sets how long a connection may take to deliver its request; mainly
    /// for tests.
    pub fn with_request_timeout(mut self, timeout: Duration) -> Self {
        self.request_timeout = timeout;
        self
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Connections accepted and not yet answered and closed.
    pub fn open_connections(&self) -> usize {
        self.connections.len()
    }

    /// Serves whatever the clients have sent, without blocking: accepts
    /// pending connections, refuses peers of another user, hands each
    /// complete, well-formed request to `handle` and queues its response,
    /// answers bad or late requests with an error. Returns how many requests
    /// were answered in this call (handled, refused or rejected).
    ///
    /// Only a failure of the listener itself is an error; a misbehaving
    /// client is answered and dropped.
    pub fn poll(&mut self, mut handle: impl FnMut(Request) -> Response) -> Result<usize, CtlError> {
        let mut answered = self.accept_pending()?;
        let timeout = self.request_timeout;
        for conn in &mut self.connections {
            if conn.phase == Phase::Reading {
                let now = Instant::now();
                match conn.read_available() {
                    Ok(Some(line)) => {
                        let response = answer(&line, &mut handle, conn.peer_pid);
                        conn.respond(&response, now + timeout);
                        answered += 1;
                    }
                    Ok(None) if now >= conn.deadline => {
                        tracing::debug!(
                            peer_pid = conn.peer_pid,
                            "control client sent no complete request in time"
                        );
                        let message = format!(
                            "no complete request within {timeout:?}: send one JSON object and a newline"
                        );
                        conn.respond(&Response::refused(message), now + timeout);
                        answered += 1;
                    }
                    Ok(None) => {}
                    Err(ReadError::TooLong) => {
                        let message =
                            format!("request longer than {MAX_MESSAGE_BYTES} bytes; not read");
                        conn.respond(&Response::refused(message), now + timeout);
                        answered += 1;
                    }
                    Err(ReadError::Io(e)) => {
                        tracing::debug!(peer_pid = conn.peer_pid, error = %e, "control client read failed");
                        conn.phase = Phase::Done;
                    }
                }
            }
            if conn.phase == Phase::Writing {
                conn.flush();
            }
        }
        self.connections.retain(|c| c.phase != Phase::Done);
        Ok(answered)
    }

    /// Accepts until the backlog is empty or the connection table full.
    /// Returns how many peers were refused outright.
    fn accept_pending(&mut self) -> Result<usize, CtlError> {
        let mut refused = 0;
        while self.connections.len() < MAX_CONNECTIONS {
            let stream = match self.listener.accept() {
                Ok((stream, _)) => stream,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                // A client that gave up before we accepted it.
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::Interrupted | io::ErrorKind::ConnectionAborted
                    ) =>
                {
                    continue;
                }
                Err(source) => {
                    return Err(CtlError::Io {
                        what: "accepting on",
                        path: self.path.clone(),
                        source,
                    });
                }
            };
            let now = Instant::now();
            if let Err(e) = stream.set_nonblocking(true) {
                tracing::warn!(error = %e, "cannot make a control connection non-blocking; dropped");
                continue;
            }
            let mut conn = Connection {
                stream,
                peer_pid: None,
                input: Vec::new(),
                output: Vec::new(),
                written: 0,
                deadline: now + self.request_timeout,
                phase: Phase::Reading,
            };
            match getsockopt(&conn.stream, PeerCredentials) {
                Ok(cred) => {
                    conn.peer_pid = Some(cred.pid());
                    if !admits(cred.uid(), self.euid) {
                        tracing::warn!(
                            peer_uid = cred.uid(),
                            peer_pid = cred.pid(),
                            "control connection from another user refused"
                        );
                        let message = format!(
                            "refused: the client runs as uid {}; this supervisor takes commands \
                             only from its own user (uid {}) and root",
                            cred.uid(),
                            self.euid
                        );
                        conn.respond(&Response::refused(message), now + self.request_timeout);
                        refused += 1;
                    }
                }
                Err(e) => {
                    tracing::warn!(error = %e, "cannot read a control peer's credentials; refused");
                    let message = format!("refused: cannot read the client's credentials ({e})");
                    conn.respond(&Response::refused(message), now + self.request_timeout);
                    refused += 1;
                }
            }
            // Try to send a refusal at once; a connection still writing stays.
            if conn.phase == Phase::Writing {
                conn.flush();
            }
            if conn.phase != Phase::Done {
                self.connections.push(conn);
            }
        }
        Ok(refused)
    }
}

impl Drop for CtlServer {
    fn drop(&mut self) {
        let ours =
            std::fs::symlink_metadata(&self.path).is_ok_and(|m| (m.dev(), m.ino()) == self.file_id);
        if ours && let Err(e) = std::fs::remove_file(&self.path) {
            tracing::warn!(path = %self.path.display(), error = %e, "cannot remove the control socket");
        }
    }
}

/// Parses one request line and produces its answer.
fn answer(
    line: &[u8],
    handle: &mut impl FnMut(Request) -> Response,
    peer_pid: Option<i32>,
) -> Response {
    let text = trim_ascii(line);
    if text.is_empty() {
        return Response::refused("empty request: send one JSON object and a newline");
    }
    match serde_json::from_slice::<Request>(text) {
        Ok(request) => match request.check() {
            Ok(()) => {
                tracing::info!(command = request.name(), ?peer_pid, "control command");
                handle(request)
            }
            Err(why) => Response::refused(why),
        },
        Err(e) => Response::refused(format!("cannot parse the request: {e}")),
    }
}

fn trim_ascii(bytes: &[u8]) -> &[u8] {
    let start = bytes
        .iter()
        .position(|b| !b.is_ascii_whitespace())
        .unwrap_or(bytes.len());
    let end = bytes
        .iter()
        .rposition(|b| !b.is_ascii_whitespace())
        .map_or(start, |i| i + 1);
    &bytes[start..end]
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Reading,
    Writing,
    Done,
}

enum ReadError {
    TooLong,
    Io(io::Error),
}

#[derive(Debug)]
struct Connection {
    stream: UnixStream,
    peer_pid: Option<i32>,
    input: Vec<u8>,
    output: Vec<u8>,
    written: usize,
    /// When the current phase (reading the request, writing the response)
    /// must be over.
    deadline: Instant,
    phase: Phase,
}

impl Connection {
    /// Reads what is there. Some(line) once a newline (or end of stream)
    /// completes the request, None while it is incomplete.
    fn read_available(&mut self) -> Result<Option<Vec<u8>>, ReadError> {
        let mut chunk = [0u8; 4096];
        loop {
            match self.stream.read(&mut chunk) {
                // The client closed its side: what it sent is the request.
                Ok(0) => return Ok(Some(std::mem::take(&mut self.input))),
                Ok(n) => {
                    let old_len = self.input.len();
                    self.input.extend_from_slice(&chunk[..n]);
                    if let Some(i) = self.input[old_len..].iter().position(|&b| b == b'\n') {
                        self.input.truncate(old_len + i);
                        return Ok(Some(std::mem::take(&mut self.input)));
                    }
                    if self.input.len() > MAX_MESSAGE_BYTES {
                        return Err(ReadError::TooLong);
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(ReadError::Io(e)),
            }
        }
    }

    fn respond(&mut self, response: &Response, deadline: Instant) {
        self.output = match serde_json::to_vec(response) {
            Ok(bytes) => bytes,
            Err(e) => {
                tracing::error!(error = %e, "cannot encode a control response");
                format!(
                    "{{\"ok\":false,\"message\":{:?},\"status\":null}}",
                    format!("the supervisor could not encode its response: {e}")
                )
                .into_bytes()
            }
        };
        self.output.push(b'\n');
        self.written = 0;
        self.deadline = deadline;
        self.phase = Phase::Writing;
    }

    /// Writes what the socket takes; Done once all is out, the peer is gone,
    /// or the deadline has passed.
    fn flush(&mut self) {
        while self.written < self.output.len() {
            match self.stream.write(&self.output[self.written..]) {
                Ok(0) => break,
                Ok(n) => self.written += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    if Instant::now() >= self.deadline {
                        tracing::debug!(
                            peer_pid = self.peer_pid,
                            "control client did not take its response in time"
                        );
                        self.phase = Phase::Done;
                    }
                    return;
                }
                Err(e) => {
                    tracing::debug!(peer_pid = self.peer_pid, error = %e, "control client went away");
                    self.phase = Phase::Done;
                    return;
                }
            }
        }
        self.phase = Phase::Done;
    }
}

fn prepare_directory(dir: &Path, euid: u32) -> Result<(), CtlError> {
    match std::fs::metadata(dir) {
        Ok(meta) => {
            if !meta.is_dir() {
                return Err(CtlError::Io {
                    what: "using as the control socket's directory",
                    path: dir.to_owned(),
                    source: io::Error::new(io::ErrorKind::NotADirectory, "not a directory"),
                });
            }
            if meta.uid() != euid && meta.uid() != 0 {
                return Err(CtlError::UnsafeDirectory {
                    path: dir.to_owned(),
                    owner_uid: meta.uid(),
                    euid,
                });
            }
            Ok(())
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(dir)
            .map_err(|source| CtlError::Io {
                what: "creating",
                path: dir.to_owned(),
                source,
            }),
        Err(source) => Err(CtlError::Io {
            what: "inspecting",
            path: dir.to_owned(),
            source,
        }),
    }
}

/// Removes a socket file nobody listens on; refuses a live one.
fn remove_stale_socket(path: &Path) -> Result<(), CtlError> {
    let meta = match std::fs::symlink_metadata(path) {
        Ok(meta) => meta,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(()),
        Err(source) => {
            return Err(CtlError::Io {
                what: "inspecting",
                path: path.to_owned(),
                source,
            });
        }
    };
    if !meta.file_type().is_socket() {
        return Err(CtlError::NotASocket {
            path: path.to_owned(),
        });
    }
    match UnixStream::connect(path) {
        Ok(_) => Err(CtlError::AlreadyListening {
            path: path.to_owned(),
        }),
        Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {
            tracing::info!(path = %path.display(), "replacing a stale control socket");
            match std::fs::remove_file(path) {
                Ok(()) => Ok(()),
                Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
                Err(source) => Err(CtlError::Io {
                    what: "removing the stale control socket",
                    path: path.to_owned(),
                    source,
                }),
            }
        }
        Err(source) => Err(CtlError::Io {
            what: "probing the existing control socket",
            path: path.to_owned(),
            source,
        }),
    }
}

/// Sends one request to the supervisor listening on `path` and waits up to
/// `timeout` for its answer.
pub fn request(path: &Path, req: &Request, timeout: Duration) -> Result<Response, CtlError> {
    check_path_len(path)?;
    let mut stream = UnixStream::connect(path).map_err(|source| match source.kind() {
        io::ErrorKind::NotFound | io::ErrorKind::ConnectionRefused => CtlError::NoSupervisor {
            path: path.to_owned(),
            source,
        },
        io::ErrorKind::PermissionDenied => CtlError::PermissionDenied {
            path: path.to_owned(),
            source,
        },
        _ => CtlError::Io {
            what: "connecting to",
            path: path.to_owned(),
            source,
        },
    })?;
    let timed_out = || CtlError::Timeout {
        path: path.to_owned(),
        timeout,
    };
    let io_err = |what: &'static str| {
        move |source| CtlError::Io {
            what,
            path: path.to_owned(),
            source,
        }
    };
    let mut line = serde_json::to_vec(req)?;
    line.push(b'\n');
    let deadline = Instant::now() + timeout;
    stream
        .set_write_timeout(Some(timeout.max(Duration::from_millis(1))))
        .map_err(io_err("setting a timeout on"))?;
    stream.write_all(&line).map_err(|e| match e.kind() {
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut => timed_out(),
        // The supervisor answered (a refusal) and closed before reading.
        io::ErrorKind::BrokenPipe | io::ErrorKind::ConnectionReset => CtlError::NoResponse {
            path: path.to_owned(),
        },
        _ => io_err("writing to")(e),
    })?;

    let mut received = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        let remaining = deadline.saturating_duration_since(Instant::now());
        if remaining.is_zero() {
            return Err(timed_out());
        }
        stream
            .set_read_timeout(Some(remaining))
            .map_err(io_err("setting a timeout on"))?;
        match stream.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => {
                received.extend_from_slice(&chunk[..n]);
                if let Some(i) = received.iter().position(|&b| b == b'\n') {
                    received.truncate(i);
                    break;
                }
                if received.len() > MAX_MESSAGE_BYTES {
                    return Err(CtlError::ResponseTooLong {
                        path: path.to_owned(),
                    });
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                return Err(timed_out());
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) if e.kind() == io::ErrorKind::ConnectionReset => break,
            Err(e) => return Err(io_err("reading from")(e)),
        }
    }
    if trim_ascii(&received).is_empty() {
        return Err(CtlError::NoResponse {
            path: path.to_owned(),
        });
    }
    serde_json::from_slice(&received).map_err(|source| CtlError::BadResponse {
        path: path.to_owned(),
        source,
    })
}

/// `rig ctl <command>`.
#[derive(Debug, Clone, PartialEq, clap::Subcommand)]
pub enum CtlCommand {
    /// Shows every process: pid, state, restarts, tick rate, lost samples,
    /// deadline misses and the real-time settings granted.
    Status {
        /// Print the supervisor's whole response as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Swaps the ABS controller to a named controller or to another binary.
    /// The supervisor refuses while unsafe (e.g. tripped) and says why.
    #[command(group(
        clap::ArgGroup::new("target")
            .required(true)
            .args(["controller", "binary"])
    ))]
    SwapAbs {
        /// A controller the braking-controller binary knows by name.
        #[arg(long, value_name = "NAME")]
        controller: Option<String>,
        /// Another braking-controller binary, e.g. a newer build.
        #[arg(long, value_name = "PATH")]
        binary: Option<PathBuf>,
        /// Switch at this plant tick instead of as soon as the new
        /// controller is ready.
        #[arg(long, value_name = "N")]
        at_tick: Option<u64>,
        /// Arguments for the binary, after `--`.
        #[arg(last = true, conflicts_with = "controller", value_name = "ARGS")]
        args: Vec<String>,
    },
    /// Clears a latched trip after its checks pass.
    Reset,
    /// Stops the run and the process set.
    Stop,
}

impl CtlCommand {
    /// The request this command sends. A relative binary path is made
    /// absolute here, since the supervisor's working directory is not ours.
    pub fn to_request(&self) -> anyhow::Result<Request> {
        Ok(match self {
            CtlCommand::Status { .. } => Request::Status,
            CtlCommand::SwapAbs {
                controller,
                binary,
                at_tick,
                args,
            } => Request::SwapAbs {
                controller: controller.clone(),
                binary: binary
                    .as_deref()
                    .map(std::path::absolute)
                    .transpose()
                    .map_err(|e| anyhow::anyhow!("resolving the binary's path: {e}"))?,
                args: args.clone(),
                at_tick: *at_tick,
            },
            CtlCommand::Reset => Request::Reset,
            CtlCommand::Stop => Request::Stop,
        })
    }
}

/// Runs one `rig ctl` command against the supervisor on `socket` and prints
/// its answer. Ok(0) when the supervisor did it, Ok(1) when it refused;
/// Err when it could not be asked (none listening, timeout, bad answer).
pub fn run_ctl(socket: &Path, cmd: CtlCommand) -> anyhow::Result<i32> {
    let req = cmd.to_request()?;
    let response = request(socket, &req, CLIENT_TIMEOUT)?;
    match cmd {
        CtlCommand::Status { json: true } => {
            println!("{}", serde_json::to_string_pretty(&response)?);
        }
        CtlCommand::Status { json: false } if response.ok => match &response.status {
            Some(status) => print!("{}", format_status(status)),
            None => println!("{}", response.message),
        },
        _ if response.ok => println!("{}", response.message),
        _ => {}
    }
    if response.ok {
        Ok(0)
    } else {
        eprintln!("refused: {}", response.message);
        Ok(1)
    }
}

/// The status as `rig ctl status` prints it: a header line, then a table
/// with one line per process.
pub fn format_status(status: &StatusReport) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "mode {}  clock {}  tick {}  trip {}  active brake slot {}  swap {}",
        status.mode,
        status.clock,
        status.tick,
        status.tripped.as_deref().unwrap_or("none"),
        status
            .active_brake_slot
            .map_or_else(|| "-".to_owned(), |s| s.to_string()),
        status.swap.as_deref().unwrap_or("none"),
    );
    let header = [
        "PROCESS", "ROLE", "PID", "STATE", "RESTARTS", "TICK", "RATE_HZ", "LOST", "MISSES",
        "REALTIME",
    ];
    let rows: Vec<[String; 10]> = status
        .processes
        .iter()
        .map(|p| {
            [
                p.name.clone(),
                p.role.clone(),
                p.pid.map_or_else(|| "-".to_owned(), |pid| pid.to_string()),
                p.state.clone(),
                p.restarts.to_string(),
                p.tick.to_string(),
                format!("{:.1}", p.tick_rate_hz),
                p.lost_samples.to_string(),
                p.deadline_misses.to_string(),
                p.realtime
                    .as_ref()
                    .map_or_else(|| "-".to_owned(), realtime_summary),
            ]
        })
        .collect();
    let mut widths = header.map(str::len);
    for row in &rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let mut line = |cells: &[&str]| {
        let mut text = String::new();
        for (i, (cell, w)) in cells.iter().zip(widths).enumerate() {
            if i + 1 == cells.len() {
                text.push_str(cell);
            } else {
                let _ = write!(text, "{cell:<w$}  ");
            }
        }
        let _ = writeln!(out, "{}", text.trim_end());
    };
    line(&header);
    for row in &rows {
        let cells: Vec<&str> = row.iter().map(String::as_str).collect();
        line(&cells);
    }
    out
}

/// One short line for a granted real-time setting. Knows the shape of
/// `rig_rt::ProcessGrant` (`threads: [{tid, name, policy,
/// priority, cpus}]`, `mlocked`, `vm_locked_kb`); anything else is shown as
/// compact JSON.
pub fn realtime_summary(grant: &serde_json::Value) -> String {
    use serde_json::Value;
    let Some(threads) = grant.get("threads").and_then(Value::as_array) else {
        return match grant {
            Value::Null => "-".to_owned(),
            Value::String(s) => s.clone(),
            other => {
                let text = other.to_string();
                if text.chars().count() > 60 {
                    format!("{}...", text.chars().take(57).collect::<String>())
                } else {
                    text
                }
            }
        };
    };
    let mut parts = Vec::new();
    // Threads by (policy, priority), in first-seen order.
    let mut groups: Vec<(String, usize)> = Vec::new();
    let mut cpu_sets: Vec<Vec<u64>> = Vec::new();
    for thread in threads {
        let policy = thread
            .get("policy")
            .and_then(Value::as_str)
            .unwrap_or("?")
            .trim_start_matches("SCHED_");
        let label = match thread.get("priority").and_then(Value::as_u64) {
            Some(p) if p > 0 => format!("{policy} {p}"),
            _ => policy.to_owned(),
        };
        match groups.iter_mut().find(|(l, _)| *l == label) {
            Some((_, n)) => *n += 1,
            None => groups.push((label, 1)),
        }
        let mut cpus: Vec<u64> = thread
            .get("cpus")
            .and_then(Value::as_array)
            .map(|a| a.iter().filter_map(Value::as_u64).collect())
            .unwrap_or_default();
        cpus.sort_unstable();
        if !cpu_sets.contains(&cpus) {
            cpu_sets.push(cpus);
        }
    }
    let total = threads.len();
    match groups.as_slice() {
        [] => parts.push("no threads".to_owned()),
        [(label, _)] => parts.push(format!("{label} ({total} threads)")),
        many => parts.push(
            many.iter()
                .map(|(label, n)| format!("{label} {n}/{total}"))
                .collect::<Vec<_>>()
                .join(", "),
        ),
    }
    match cpu_sets.as_slice() {
        [] => {}
        [one] => parts.push(format!("cpus {}", cpu_list(one))),
        _ => parts.push("cpus differ by thread".to_owned()),
    }
    match grant.get("mlocked").and_then(Value::as_bool) {
        Some(true) => parts.push("mlocked".to_owned()),
        Some(false) => parts.push("not locked".to_owned()),
        None => {}
    }
    parts.join(", ")
}

/// `[0, 1, 2, 5]` as "0-2,5".
fn cpu_list(sorted: &[u64]) -> String {
    let mut out = Vec::new();
    let mut i = 0;
    while i < sorted.len() {
        let start = sorted[i];
        let mut end = start;
        while i + 1 < sorted.len() && sorted[i + 1] == end + 1 {
            i += 1;
            end = sorted[i];
        }
        out.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    if out.is_empty() {
        "-".to_owned()
    } else {
        out.join(",")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::thread;

    use clap::Parser;

    fn sample_status() -> StatusReport {
        StatusReport {
            mode: "offline".to_owned(),
            clock: "lockstep".to_owned(),
            tick: 4321,
            tripped: None,
            active_brake_slot: Some(0),
            swap: None,
            processes: vec![
                ProcessStatus {
                    name: "rig-plant".to_owned(),
                    role: "plant".to_owned(),
                    pid: Some(1234),
                    state: "running".to_owned(),
                    restarts: 0,
                    tick: 4321,
                    tick_rate_hz: 999.5,
                    lost_samples: 0,
                    deadline_misses: 2,
                    realtime: Some(serde_json::json!({
                        "threads": [
                            {"tid": 1234, "name": "rig-plant", "policy": "SCHED_FIFO", "priority": 80, "cpus": [1]},
                            {"tid": 1235, "name": "iox", "policy": "SCHED_FIFO", "priority": 80, "cpus": [1]}
                        ],
                        "mlocked": true,
                        "vm_locked_kb": 5120
                    })),
                },
                ProcessStatus {
                    name: "rig-logger".to_owned(),
                    role: "logger".to_owned(),
                    pid: None,
                    state: "restarting".to_owned(),
                    restarts: 1,
                    tick: 4000,
                    tick_rate_hz: 0.0,
                    lost_samples: 17,
                    deadline_misses: 0,
                    realtime: None,
                },
            ],
        }
    }

    /// Polls `server` in a thread until `stop` is raised; the thread returns
    /// the server and every request the handler saw.
    fn serve(
        mut server: CtlServer,
        stop: Arc<AtomicBool>,
    ) -> thread::JoinHandle<(CtlServer, Vec<Request>)> {
        thread::spawn(move || {
            let mut seen = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                let polled = server.poll(|req| {
                    seen.push(req.clone());
                    match req {
                        Request::Status => Response::with_status("status", sample_status()),
                        Request::SwapAbs {
                            controller,
                            at_tick,
                            ..
                        } => Response::ok(format!("swap to {controller:?} at {at_tick:?}")),
                        Request::Reset => Response::refused("refused: no trip to reset"),
                        Request::Stop => Response::ok("stopping"),
                    }
                });
                assert!(polled.is_ok(), "poll failed: {polled:?}");
                thread::sleep(Duration::from_millis(1));
            }
            (server, seen)
        })
    }

    /// Sends raw bytes and reads the one response line.
    fn raw_exchange(path: &Path, bytes: &[u8]) -> Response {
        let mut stream = UnixStream::connect(path).expect("connect");
        stream
            .set_read_timeout(Some(Duration::from_secs(10)))
            .expect("timeout");
        stream.write_all(bytes).expect("write");
        let mut text = String::new();
        stream.read_to_string(&mut text).expect("read");
        serde_json::from_str(text.trim_end()).expect("response is JSON")
    }

    #[test]
    fn requests_and_responses_round_trip_through_a_real_socket() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("ctl.sock");
        let server = CtlServer::bind(&path).expect("bind");
        let stop = Arc::new(AtomicBool::new(false));
        let worker = serve(server, stop.clone());

        let status = request(&path, &Request::Status, CLIENT_TIMEOUT).expect("status");
        let swap = Request::SwapAbs {
            controller: Some("slip-regulator".to_owned()),
            binary: None,
            args: vec![],
            at_tick: Some(5000),
        };
        let swapped = request(&path, &swap, CLIENT_TIMEOUT).expect("swap");
        let reset = request(&path, &Request::Reset, CLIENT_TIMEOUT).expect("reset");

        stop.store(true, Ordering::Relaxed);
        let (server, seen) = worker.join().expect("server thread");
        assert!(status.ok);
        assert_eq!(status.status, Some(sample_status()));
        assert!(swapped.ok);
        assert_eq!(
            swapped.message,
            "swap to Some(\"slip-regulator\") at Some(5000)"
        );
        assert!(!reset.ok);
        assert_eq!(reset.message, "refused: no trip to reset");
        assert_eq!(seen, vec![Request::Status, swap, Request::Reset]);
        assert_eq!(server.open_connections(), 0);
    }

    #[test]
    fn the_wire_format_is_kebab_case_commands_with_snake_case_fields() {
        let swap = Request::SwapAbs {
            controller: None,
            binary: Some(PathBuf::from("/opt/abs-v2")),
            args: vec!["--gain".to_owned()],
            at_tick: Some(7),
        };
        let text = serde_json::to_string(&swap).expect("encode");
        assert_eq!(
            text,
            r#"{"command":"swap-abs","controller":null,"binary":"/opt/abs-v2","args":["--gain"],"at_tick":7}"#
        );
        let short: Request =
            serde_json::from_str(r#"{"command":"swap-abs","controller":"rule-based"}"#)
                .expect("optional fields may be left out");
        assert_eq!(
            short,
            Request::SwapAbs {
                controller: Some("rule-based".to_owned()),
                binary: None,
                args: vec![],
                at_tick: None
            }
        );
        assert_eq!(
            serde_json::to_string(&Request::Stop).expect("encode"),
            r#"{"command":"stop"}"#
        );
    }

    #[test]
    fn the_socket_admits_only_its_owner_and_its_new_directory_is_private() {
        let dir = tempfile::tempdir().expect("tempdir");
        let sock_dir = dir.path().join("run").join("rigstack");
        let path = sock_dir.join("ctl.sock");
        let server = CtlServer::bind(&path).expect("bind");
        let socket_meta = std::fs::symlink_metadata(&path).expect("socket exists");
        assert!(socket_meta.file_type().is_socket());
        assert_eq!(socket_meta.permissions().mode() & 0o777, 0o600);
        assert_eq!(socket_meta.uid(), geteuid().as_raw());
        let dir_meta = std::fs::metadata(&sock_dir).expect("dir exists");
        assert_eq!(dir_meta.permissions().mode() & 0o777, 0o700);
        drop(server);
        assert!(
            !path.exists(),
            "dropping the server removes its socket file"
        );
    }

    #[test]
    fn a_second_bind_on_a_live_socket_is_refused_and_leaves_it_working() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("ctl.sock");
        let first = CtlServer::bind(&path).expect("first bind");
        let second = CtlServer::bind(&path);
        assert!(
            matches!(second, Err(CtlError::AlreadyListening { .. })),
            "{second:?}"
        );
        drop(second);
        // The refused bind neither removed nor replaced the live socket.
        let stop = Arc::new(AtomicBool::new(false));
        let worker = serve(first, stop.clone());
        let answer = request(&path, &Request::Stop, CLIENT_TIMEOUT).expect("first still serves");
        stop.store(true, Ordering::Relaxed);
        let (_first, seen) = worker.join().expect("server thread");
        assert!(answer.ok);
        assert_eq!(seen, vec![Request::Stop]);
    }

    #[test]
    fn a_stale_socket_is_replaced_but_a_regular_file_is_not() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("ctl.sock");
        // A socket file whose listener is gone, as a killed supervisor leaves.
        drop(UnixListener::bind(&path).expect("stale listener"));
        assert!(path.exists());
        let server = CtlServer::bind(&path).expect("stale socket replaced");
        let stop = Arc::new(AtomicBool::new(false));
        let worker = serve(server, stop.clone());
        let answer = request(&path, &Request::Status, CLIENT_TIMEOUT).expect("new server serves");
        stop.store(true, Ordering::Relaxed);
        worker.join().expect("server thread");
        assert!(answer.ok);

        let file = dir.path().join("not-a-socket");
        std::fs::write(&file, b"keep me").expect("write");
        let refused = CtlServer::bind(&file);
        assert!(
            matches!(refused, Err(CtlError::NotASocket { .. })),
            "{refused:?}"
        );
        assert_eq!(std::fs::read(&file).expect("still there"), b"keep me");
    }

    #[test]
    fn a_dropped_server_leaves_a_socket_that_replaced_its_own() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("ctl.sock");
        let old = CtlServer::bind(&path).expect("bind");
        // Someone removed the file and a new supervisor bound the path.
        std::fs::remove_file(&path).expect("remove");
        let new = CtlServer::bind(&path).expect("rebind");
        drop(old);
        assert!(path.exists(), "the old server removed the new one's socket");
        drop(new);
        assert!(!path.exists());
    }

    #[test]
    fn a_silent_client_does_not_stall_poll_and_never_reaches_the_handler() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("ctl.sock");
        let mut server = CtlServer::bind(&path).expect("bind");
        let mut silent = UnixStream::connect(&path).expect("connect");
        let mut calls = 0;
        let answered = server
            .poll(|_| {
                calls += 1;
                Response::ok("")
            })
            .expect("poll");
        assert_eq!(answered, 0);
        assert_eq!(calls, 0);
        assert_eq!(server.open_connections(), 1);

        // Once its time is up it gets an error and is dropped; the handler
        // still never ran.
        silent.set_nonblocking(true).expect("client non-blocking");
        let mut text = Vec::new();
        let mut answered_total = 0;
        for _ in 0..10_000 {
            answered_total += server
                .poll(|_| {
                    calls += 1;
                    Response::ok("")
                })
                .expect("poll");
            let mut chunk = [0u8; 1024];
            match silent.read(&mut chunk) {
                Ok(0) => break,
                Ok(n) => text.extend_from_slice(&chunk[..n]),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(e) => panic!("client read: {e}"),
            }
            thread::sleep(Duration::from_millis(1));
        }
        let response: Response =
            serde_json::from_slice(trim_ascii(&text)).expect("an error response");
        assert!(!response.ok);
        assert!(
            response.message.contains("no complete request"),
            "{}",
            response.message
        );
        assert_eq!(answered_total, 1);
        assert_eq!(calls, 0);
        assert_eq!(server.open_connections(), 0);
    }

    #[test]
    fn a_silent_client_does_not_delay_a_well_behaved_one() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("ctl.sock");
        // A timeout no test run reaches: the silent client stays pending.
        let server = CtlServer::bind(&path)
            .expect("bind")
            .with_request_timeout(Duration::from_secs(3600));
        let silent = UnixStream::connect(&path).expect("connect");
        let stop = Arc::new(AtomicBool::new(false));
        let worker = serve(server, stop.clone());
        let answer = request(&path, &Request::Status, CLIENT_TIMEOUT).expect("served");
        stop.store(true, Ordering::Relaxed);
        let (server, seen) = worker.join().expect("server thread");
        assert!(answer.ok);
        assert_eq!(seen, vec![Request::Status]);
        assert_eq!(server.open_connections(), 1, "the silent one is still open");
        drop(silent);
    }

    #[test]
    fn garbage_is_refused_with_the_parse_error_and_never_reaches_the_handler() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("ctl.sock");
        let server = CtlServer::bind(&path).expect("bind");
        let stop = Arc::new(AtomicBool::new(false));
        let worker = serve(server, stop.clone());

        let garbage = b"this is not json\n";
        let parse_error = serde_json::from_slice::<Request>(b"this is not json")
            .expect_err("garbage does not parse")
            .to_string();
        let garbled = raw_exchange(&path, garbage);
        let unknown = raw_exchange(&path, b"{\"command\":\"launch-missiles\"}\n");
        let typo = raw_exchange(
            &path,
            b"{\"command\":\"swap-abs\",\"controller\":\"x\",\"at-tick\":5}\n",
        );
        let both = raw_exchange(
            &path,
            b"{\"command\":\"swap-abs\",\"controller\":\"x\",\"binary\":\"/bin/x\"}\n",
        );
        // No newline, but the client closes its side: still one request.
        let unterminated = {
            let mut stream = UnixStream::connect(&path).expect("connect");
            stream.write_all(b"{\"command\":\"stop\"}").expect("write");
            stream
                .shutdown(std::net::Shutdown::Write)
                .expect("shutdown");
            let mut text = String::new();
            stream.read_to_string(&mut text).expect("read");
            serde_json::from_str::<Response>(text.trim_end()).expect("json")
        };

        stop.store(true, Ordering::Relaxed);
        let (_server, seen) = worker.join().expect("server thread");
        assert!(!garbled.ok);
        assert!(
            garbled.message.contains(&parse_error),
            "{} lacks {parse_error}",
            garbled.message
        );
        assert!(!unknown.ok);
        assert!(
            unknown.message.contains("launch-missiles"),
            "{}",
            unknown.message
        );
        assert!(!typo.ok);
        assert!(typo.message.contains("at-tick"), "{}", typo.message);
        assert!(!both.ok);
        assert!(both.message.contains("not both"), "{}", both.message);
        assert!(unterminated.ok);
        assert_eq!(seen, vec![Request::Stop]);
    }

    #[test]
    fn a_request_to_a_missing_socket_says_no_supervisor_is_listening() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("nobody-home.sock");
        let err = request(&path, &Request::Status, CLIENT_TIMEOUT).expect_err("nobody listens");
        assert!(matches!(err, CtlError::NoSupervisor { .. }), "{err:?}");
        let text = err.to_string();
        assert!(
            text.contains(&format!("no supervisor listening on {}", path.display())),
            "{text}"
        );

        // Same for a stale socket file nobody listens on.
        drop(UnixListener::bind(&path).expect("stale"));
        let err = request(&path, &Request::Status, CLIENT_TIMEOUT).expect_err("stale");
        assert!(matches!(err, CtlError::NoSupervisor { .. }), "{err:?}");
    }

    #[test]
    fn peers_of_the_same_user_or_root_are_admitted_and_others_not() {
        assert!(admits(1000, 1000));
        assert!(admits(0, 1000));
        assert!(admits(0, 0));
        assert!(!admits(1001, 1000));
        assert!(!admits(65534, 0));
    }

    const OTHER_USER_SOCKET_ENV: &str = "RIGSTACK_CTL_TEST_OTHER_USER_SOCKET";
    const NOBODY_UID: u32 = 65534;

    /// Run by `a_client_of_another_user_is_refused_by_its_uid` as uid 65534;
    /// does nothing when run otherwise.
    #[test]
    #[ignore = "helper, run as another user by a test"]
    fn helper_connect_as_another_user() {
        let Some(path) = std::env::var_os(OTHER_USER_SOCKET_ENV) else {
            return;
        };
        let response = request(Path::new(&path), &Request::Stop, CLIENT_TIMEOUT)
            .expect("an answer, not an error");
        println!("{}", serde_json::to_string(&response).expect("json"));
        assert!(!response.ok, "{response:?}");
        assert!(
            response.message.contains(&format!("uid {NOBODY_UID}")),
            "{response:?}"
        );
    }

    #[test]
    fn a_client_of_another_user_is_refused_by_its_uid() {
        use std::os::unix::process::CommandExt;
        if !geteuid().is_root() {
            eprintln!("skipped: needs root to run a client as another user");
            return;
        }
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("ctl.sock");
        let mut server = CtlServer::bind(&path).expect("bind");
        // Open the file system's door so that only the uid check stands in
        // the other user's way.
        std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755))
            .expect("chmod dir");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o666))
            .expect("chmod socket");
        let exe = std::env::current_exe().expect("test binary");
        let mut child = std::process::Command::new(exe)
            .args([
                "--ignored",
                "--exact",
                "ctl::tests::helper_connect_as_another_user",
                "--nocapture",
            ])
            .env(OTHER_USER_SOCKET_ENV, &path)
            .uid(NOBODY_UID)
            .gid(NOBODY_UID)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn the helper");
        let mut calls = 0;
        let mut answered = 0;
        let status = loop {
            answered += server
                .poll(|_| {
                    calls += 1;
                    Response::ok("stopping")
                })
                .expect("poll");
            if let Some(status) = child.try_wait().expect("wait") {
                break status;
            }
            thread::sleep(Duration::from_millis(1));
        };
        let output = child.wait_with_output().expect("output");
        assert!(
            status.success(),
            "helper failed: {}\n{}",
            String::from_utf8_lossy(&output.stdout),
            String::from_utf8_lossy(&output.stderr)
        );
        assert!(
            String::from_utf8_lossy(&output.stdout).contains("\"ok\":false"),
            "the helper ran no check: {}",
            String::from_utf8_lossy(&output.stdout)
        );
        assert_eq!(answered, 1);
        assert_eq!(calls, 0);
    }

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(subcommand)]
        command: CtlCommand,
    }

    fn parse(args: &[&str]) -> Result<CtlCommand, clap::Error> {
        Cli::try_parse_from(std::iter::once("ctl").chain(args.iter().copied())).map(|c| c.command)
    }

    #[test]
    fn swap_abs_takes_exactly_one_of_controller_or_binary() {
        assert!(parse(&["swap-abs"]).is_err());
        assert!(parse(&["swap-abs", "--controller", "a", "--binary", "/b"]).is_err());
        assert!(parse(&["swap-abs", "--controller", "a", "--", "--gain", "2"]).is_err());
        let by_name = parse(&[
            "swap-abs",
            "--controller",
            "slip-regulator",
            "--at-tick",
            "5000",
        ])
        .expect("parses");
        assert_eq!(
            by_name.to_request().expect("request"),
            Request::SwapAbs {
                controller: Some("slip-regulator".to_owned()),
                binary: None,
                args: vec![],
                at_tick: Some(5000)
            }
        );
        let by_binary =
            parse(&["swap-abs", "--binary", "bin/abs-v2", "--", "--gain", "2"]).expect("parses");
        let Request::SwapAbs { binary, args, .. } = by_binary.to_request().expect("request") else {
            panic!("not a swap");
        };
        let binary = binary.expect("binary");
        assert!(binary.is_absolute(), "{}", binary.display());
        assert!(binary.ends_with("bin/abs-v2"));
        assert_eq!(args, vec!["--gain".to_owned(), "2".to_owned()]);
        assert_eq!(
            parse(&["status", "--json"]).expect("parses"),
            CtlCommand::Status { json: true }
        );
    }

    #[test]
    fn the_status_table_has_one_line_per_process_with_its_grant() {
        let text = format_status(&sample_status());
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2 + 2, "{text}");
        assert!(lines[0].contains("tick 4321"), "{text}");
        assert!(lines[0].contains("trip none"), "{text}");
        assert!(lines[1].starts_with("PROCESS"), "{text}");
        let plant: Vec<&str> = lines[2].split_whitespace().collect();
        assert_eq!(
            &plant[..9],
            &[
                "rig-plant",
                "plant",
                "1234",
                "running",
                "0",
                "4321",
                "999.5",
                "0",
                "2"
            ]
        );
        assert!(
            lines[2].ends_with("FIFO 80 (2 threads), cpus 1, mlocked"),
            "{text}"
        );
        let logger: Vec<&str> = lines[3].split_whitespace().collect();
        assert_eq!(
            &logger,
            &[
                "rig-logger",
                "logger",
                "-",
                "restarting",
                "1",
                "4000",
                "0.0",
                "17",
                "0",
                "-"
            ]
        );
    }

    #[test]
    fn the_realtime_summary_shows_threads_that_missed_their_setting() {
        let grant = serde_json::json!({
            "threads": [
                {"tid": 1, "name": "main", "policy": "SCHED_FIFO", "priority": 80, "cpus": [0, 1, 2, 5]},
                {"tid": 2, "name": "helper", "policy": "SCHED_OTHER", "priority": 0, "cpus": [0, 1, 2, 5]}
            ],
            "mlocked": false,
            "vm_locked_kb": 0
        });
        assert_eq!(
            realtime_summary(&grant),
            "FIFO 80 1/2, OTHER 1/2, cpus 0-2,5, not locked"
        );
        assert_eq!(
            realtime_summary(&serde_json::json!("not inspected")),
            "not inspected"
        );
    }
}
