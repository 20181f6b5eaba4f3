//! The supervisor's end of the control channel ([`CtlServer`]); the
//! protocol is in [`super::protocol`].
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

use std::io::{self, Read, Write};
use std::os::unix::fs::{DirBuilderExt, FileTypeExt, MetadataExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nix::sys::socket::{getsockopt, sockopt::PeerCredentials};
use nix::unistd::geteuid;

use super::protocol::{MAX_MESSAGE_BYTES, Request, Response, trim_ascii};
use super::{CtlError, check_path_len};

/// How long a connection may take to deliver its request (and then to take
/// its response) before the server drops it.
pub const REQUEST_TIMEOUT: Duration = Duration::from_millis(100);
/// Connections the server keeps open at once.
pub const MAX_CONNECTIONS: usize = 16;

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
                // A following `rig ctl run` asks ten times a second.
                if matches!(request, Request::RunResult { .. }) {
                    tracing::debug!(command = request.name(), ?peer_pid, "control command");
                } else {
                    tracing::info!(command = request.name(), ?peer_pid, "control command");
                }
                handle(request)
            }
            Err(why) => Response::refused(why),
        },
        Err(e) => Response::refused(format!("cannot parse the request: {e}")),
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::thread;

    use crate::ctl::client::{CLIENT_TIMEOUT, request};
    use crate::ctl::protocol::fixture::sample_status;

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
                        other => Response::refused(format!("{}: no session", other.name())),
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
    fn peers_of_the_same_user_or_root_are_admitted_and_others_not() {
        assert!(admits(1000, 1000));
        assert!(admits(0, 1000));
        assert!(admits(0, 0));
        assert!(!admits(1001, 1000));
        assert!(!admits(65534, 0));
    }

    const OTHER_USER_SOCKET_ENV: &str = "RIGSTACK_CTL_TEST_OTHER_USER_SOCKET";
    const NOBODY_UID: u32 = 65534;

    /// The client's part of `a_client_of_another_user_is_refused_by_its_uid`,
    /// which re-runs itself as uid 65534 to play it.
    fn connect_as_the_other_user(path: &Path) {
        let response =
            request(path, &Request::Stop, CLIENT_TIMEOUT).expect("an answer, not an error");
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
        if let Some(path) = std::env::var_os(OTHER_USER_SOCKET_ENV) {
            connect_as_the_other_user(Path::new(&path));
            return;
        }
        assert!(
            geteuid().is_root(),
            "this test runs a client as another user, which needs root \
             (the tests run as root in CI and on the rig PC)"
        );
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("ctl.sock");
        let mut server = CtlServer::bind(&path).expect("bind");
        // Open the file system's door so that only the uid check stands in
        // the other user's way.
        std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755))
            .expect("chmod dir");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o666))
            .expect("chmod socket");
        // This very test, re-run alone as the other user (libtest names each
        // test's thread after the test's path), from a copy of the test
        // binary in the open directory: the other user may not be able to
        // reach the workspace (a clone in a 0700 directory).
        let exe = dir.path().join("test-binary");
        std::fs::copy(std::env::current_exe().expect("test binary"), &exe)
            .expect("copy the test binary");
        std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755))
            .expect("chmod the copy");
        let test = thread::current()
            .name()
            .expect("libtest names the test thread")
            .to_owned();
        let spawn = || {
            std::process::Command::new(&exe)
                .args([test.as_str(), "--exact", "--nocapture"])
                .env(OTHER_USER_SOCKET_ENV, &path)
                .uid(NOBODY_UID)
                .gid(NOBODY_UID)
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
        };
        // A thread of this process that forked while the copy was open for
        // writing holds it until its exec: "text file busy" for a moment.
        let mut child = spawn();
        for _ in 0..100 {
            match &child {
                Err(e) if e.kind() == std::io::ErrorKind::ExecutableFileBusy => {
                    thread::sleep(Duration::from_millis(10));
                    child = spawn();
                }
                _ => break,
            }
        }
        let mut child = child.expect("spawn the helper");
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
}
