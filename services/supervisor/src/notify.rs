//! systemd's readiness protocol (`sd_notify(3)`): `rig up` under a
//! `Type=notify` unit (config/systemd/rigstack.service) tells systemd once
//! the set is up, and again when it starts to stop.
//!
//! The message is one datagram to the Unix socket named by `$NOTIFY_SOCKET`
//! (a leading `@` names an address in the abstract namespace), newline-
//! separated `KEY=VALUE` lines:
//!
//! - [`ready`] sends `READY=1\nSTATUS=<status>`;
//! - [`stopping`] sends `STOPPING=1`.
//!
//! Without `$NOTIFY_SOCKET` (not started by systemd, or by a unit of another
//! type) nothing is sent. std's `UnixDatagram` does it all; the `sd-notify`
//! crate would too, but reads the address only from the environment, which
//! tests cannot set per thread.

use std::ffi::{OsStr, OsString};
use std::io;
use std::os::linux::net::SocketAddrExt;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};

/// The environment variable systemd names its notification socket in.
pub const NOTIFY_SOCKET: &str = "NOTIFY_SOCKET";

/// Whether a notification went out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sent {
    /// Sent to the socket `$NOTIFY_SOCKET` names.
    Sent,
    /// `$NOTIFY_SOCKET` is unset: not under a notify unit, nothing to do.
    NoSocket,
}

/// Tells systemd the service is up (`READY=1`), with a one-line `status`
/// for `systemctl status` (newlines in it become spaces: each line of the
/// datagram is a key). An error names the socket; the caller decides
/// whether a unit that will time out waiting for readiness is worth more
/// than a log line.
pub fn ready(status: &str) -> io::Result<Sent> {
    send_to(
        std::env::var_os(NOTIFY_SOCKET).as_deref(),
        &ready_message(status),
    )
}

/// Tells systemd the service is stopping (`STOPPING=1`).
pub fn stopping() -> io::Result<Sent> {
    send_to(std::env::var_os(NOTIFY_SOCKET).as_deref(), STOPPING)
}

const STOPPING: &str = "STOPPING=1";

/// The datagram of [`ready`].
pub fn ready_message(status: &str) -> String {
    let one_line: String = status
        .chars()
        .map(|c| if c == '\n' || c == '\r' { ' ' } else { c })
        .collect();
    format!("READY=1\nSTATUS={one_line}")
}

/// Sends `message` as one datagram to `socket` (a path, or `@name` in the
/// abstract namespace); `None` (no `$NOTIFY_SOCKET`) sends nothing.
pub fn send_to(socket: Option<&OsStr>, message: &str) -> io::Result<Sent> {
    let Some(socket) = socket.filter(|s| !s.is_empty()) else {
        return Ok(Sent::NoSocket);
    };
    let address = address(socket)?;
    let named = |e: io::Error| {
        io::Error::new(
            e.kind(),
            format!(
                "sd_notify to {} (${NOTIFY_SOCKET}): {e}",
                socket.to_string_lossy()
            ),
        )
    };
    let sender = UnixDatagram::unbound().map_err(named)?;
    let sent = sender
        .send_to_addr(message.as_bytes(), &address)
        .map_err(named)?;
    if sent != message.len() {
        return Err(named(io::Error::new(
            io::ErrorKind::WriteZero,
            format!("sent {sent} of {} bytes", message.len()),
        )));
    }
    Ok(Sent::Sent)
}

fn address(socket: &OsStr) -> io::Result<SocketAddr> {
    let bytes = socket.as_bytes();
    let invalid = |e: io::Error| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "${NOTIFY_SOCKET} = {:?} is no Unix socket address: {e}",
                OsString::from(socket)
            ),
        )
    };
    match bytes.strip_prefix(b"@") {
        Some(name) => SocketAddr::from_abstract_name(name).map_err(invalid),
        None => SocketAddr::from_pathname(socket).map_err(invalid),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn receive(listener: &UnixDatagram) -> String {
        listener
            .set_read_timeout(Some(Duration::from_secs(5)))
            .expect("timeout set");
        let mut buffer = [0u8; 4096];
        let n = listener.recv(&mut buffer).expect("a datagram arrives");
        String::from_utf8(buffer[..n].to_vec()).expect("UTF-8")
    }

    #[test]
    fn ready_sends_ready_and_the_status_in_one_datagram_to_the_socket_path() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("notify.sock");
        let listener = UnixDatagram::bind(&path).expect("bind");

        let sent = send_to(
            Some(path.as_os_str()),
            &ready_message("set up: 6 processes"),
        )
        .expect("sent");

        assert_eq!(sent, Sent::Sent);
        assert_eq!(receive(&listener), "READY=1\nSTATUS=set up: 6 processes");
    }

    #[test]
    fn an_address_with_a_leading_at_is_sent_to_the_abstract_namespace() {
        let name = format!("rigstack-notify-test-{}", std::process::id());
        let bound = SocketAddr::from_abstract_name(name.as_bytes()).expect("abstract address");
        let listener = UnixDatagram::bind_addr(&bound).expect("bind abstract");

        let at_name = OsString::from(format!("@{name}"));
        send_to(Some(&at_name), STOPPING).expect("sent");

        assert_eq!(receive(&listener), "STOPPING=1");
    }

    #[test]
    fn nothing_is_sent_without_a_notify_socket() {
        assert_eq!(send_to(None, STOPPING).expect("no error"), Sent::NoSocket);
        assert_eq!(
            send_to(Some(OsStr::new("")), STOPPING).expect("no error"),
            Sent::NoSocket
        );
    }

    #[test]
    fn a_status_with_newlines_stays_one_status_line() {
        assert_eq!(
            ready_message("up\nsecond line"),
            "READY=1\nSTATUS=up second line"
        );
    }

    #[test]
    fn a_socket_nobody_listens_on_is_an_error_naming_it() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("nobody.sock");
        let error = send_to(Some(path.as_os_str()), STOPPING).expect_err("nobody listens");
        assert!(
            error.to_string().contains("nobody.sock"),
            "error names the socket: {error}"
        );
    }
}
