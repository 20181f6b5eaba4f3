//! The operator control channel behind `rig ctl`: a Unix stream socket on
//! which the supervisor takes one command at a time.
//!
//! - [`protocol`]: the requests and responses and their wire format (one
//!   JSON object each way per connection).
//! - [`server`]: the supervisor's end ([`CtlServer`]): the socket's directory
//!   and permissions, the peer's uid check, stale sockets, a poll that never
//!   blocks.
//! - [`client`]: one request, one answer ([`request`]).
//! - [`cli`]: the `rig ctl` subcommands ([`CtlCommand`], [`run_ctl`]) and the
//!   status table.
//! - [`iox2`]: the set's iceoryx2 config file for iceoryx2's own tools
//!   (`rig ctl iox2-config`, and `config/iceoryx2.toml` in a run's directory).

pub mod cli;
pub mod client;
pub mod iox2;
pub mod protocol;
pub mod server;

use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

use nix::unistd::geteuid;

pub use cli::{CtlCommand, format_status, realtime_summary, run_ctl};
pub use client::{CLIENT_TIMEOUT, request};
pub use protocol::{
    MAX_MESSAGE_BYTES, ProcessStatus, Request, Response, RunEntry, RunState, StatusReport,
};
pub use server::{CtlServer, MAX_CONNECTIONS, REQUEST_TIMEOUT, admits};

/// `sun_path` holds 108 bytes including the terminating NUL.
const MAX_SOCKET_PATH_BYTES: usize = 107;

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
    #[error("{what} {path}")]
    Io {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("no supervisor listening on {path}")]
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
    #[error("unreadable response from the supervisor on {path}")]
    BadResponse {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("encoding the request")]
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

pub(crate) fn check_path_len(path: &Path) -> Result<(), CtlError> {
    let len_bytes = path.as_os_str().len();
    if len_bytes > MAX_SOCKET_PATH_BYTES {
        return Err(CtlError::PathTooLong {
            path: path.to_owned(),
            len_bytes,
        });
    }
    Ok(())
}
