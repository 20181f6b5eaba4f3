//! What every rigstack process stands on: iceoryx2 ports over the topic table
//! ([`ipc`]), the lock a supervisor holds on its prefix ([`namespace`]), and
//! the process's arguments, heartbeat, stop flag and exit codes
//! ([`process`]); a session's run specs ([`session`]); the start and stop
//! of a child process ([`child`]).

pub mod child;
pub mod ipc;
pub mod log;
pub mod namespace;
pub mod process;
pub mod service;
pub mod session;
