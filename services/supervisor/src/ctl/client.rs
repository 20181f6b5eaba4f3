//! `rig ctl`'s end of the control channel: one request, one answer.

use std::io::{self, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::{Duration, Instant};

use super::protocol::{MAX_MESSAGE_BYTES, Request, Response, trim_ascii};
use super::{CtlError, check_path_len};

/// How long `rig ctl` waits for the supervisor's answer.
pub const CLIENT_TIMEOUT: Duration = Duration::from_secs(5);

/// Sends one request to the supervisor listening on `path` and waits up to
/// `timeout` for its answer.
pub fn request(path: &Path, req: &Request, timeout: Duration) -> Result<Response, CtlError> {
    check_path_len(path)?;
    let stream = connect(path)?;
    let mut line = serde_json::to_vec(req)?;
    line.push(b'\n');
    let mut exchange = Exchange {
        stream,
        path,
        timeout,
        deadline: Instant::now() + timeout,
    };
    exchange.send(&line)?;
    let received = exchange.receive()?;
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

/// The supervisor's socket at `path`; Err says whether none listens, it
/// may not be reached, or what else failed.
fn connect(path: &Path) -> Result<UnixStream, CtlError> {
    UnixStream::connect(path).map_err(|source| match source.kind() {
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
    })
}

/// One request's connection: the request out, the answer's line in, both
/// within `timeout` (the answer by `deadline`).
struct Exchange<'a> {
    stream: UnixStream,
    path: &'a Path,
    timeout: Duration,
    deadline: Instant,
}

impl<'a> Exchange<'a> {
    /// Writes the request's `line`.
    fn send(&mut self, line: &[u8]) -> Result<(), CtlError> {
        self.stream
            .set_write_timeout(Some(self.timeout.max(Duration::from_millis(1))))
            .map_err(self.io_err("setting a timeout on"))?;
        match self.stream.write_all(line) {
            Ok(()) => Ok(()),
            // The supervisor answered (a refusal) and closed before reading:
            // its answer is still queued on this end, so read it after.
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::BrokenPipe | io::ErrorKind::ConnectionReset
                ) =>
            {
                Ok(())
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                Err(self.timed_out())
            }
            Err(e) => Err(self.io_err("writing to")(e)),
        }
    }

    /// The answer: what came up to its newline, or up to the end of the
    /// stream.
    fn receive(&mut self) -> Result<Vec<u8>, CtlError> {
        let mut received = Vec::new();
        let mut chunk = [0u8; 4096];
        loop {
            let remaining = self.deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                return Err(self.timed_out());
            }
            self.stream
                .set_read_timeout(Some(remaining))
                .map_err(self.io_err("setting a timeout on"))?;
            match self.stream.read(&mut chunk) {
                Ok(0) => break,
                Ok(n) => {
                    received.extend_from_slice(&chunk[..n]);
                    if let Some(i) = received.iter().position(|&b| b == b'\n') {
                        received.truncate(i);
                        break;
                    }
                    if received.len() > MAX_MESSAGE_BYTES {
                        return Err(CtlError::ResponseTooLong {
                            path: self.path.to_owned(),
                        });
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) =>
                {
                    return Err(self.timed_out());
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) if e.kind() == io::ErrorKind::ConnectionReset => break,
                Err(e) => return Err(self.io_err("reading from")(e)),
            }
        }
        Ok(received)
    }

    fn timed_out(&self) -> CtlError {
        CtlError::Timeout {
            path: self.path.to_owned(),
            timeout: self.timeout,
        }
    }

    fn io_err(&self, what: &'static str) -> impl FnOnce(io::Error) -> CtlError + use<'a> {
        let path = self.path;
        move |source| CtlError::Io {
            what,
            path: path.to_owned(),
            source,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::net::UnixListener;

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
}
