//! Log output that can neither kill nor stall the process that writes it.
//!
//! Every rigstack process logs through `tracing` to its stderr, which the
//! supervisor points at `OUT/logs/NAME.log`. That file may sit on a full
//! disk, stderr may be a pipe whose reader has gone, or a journald socket
//! that is slow. The 1 kHz processes (the tick owner, the emulator, the
//! watchdog) must go on ticking in every one of those cases, so:
//!
//! - each log line is one `write(2)` (or `send(2)`) from the logging
//!   thread, with no lock and no extra thread (no lock shared with a
//!   non-real-time thread, nothing for the real-time checks of
//!   `rig_rt::inspect` to find at another priority);
//! - that write never blocks: a pipe, FIFO or terminal is reopened with
//!   `O_NONBLOCK` in a description of its own, a socket is written with
//!   `MSG_DONTWAIT`; a regular file has no reader to wait for;
//! - a write that fails (ENOSPC, EDQUOT, EPIPE, EAGAIN, ...) drops the line
//!   and counts it ([`dropped`]); it is never reported by writing once more
//!   (tracing-subscriber's `log_internal_errors` is off: its `eprintln!`
//!   panics when stderr fails, which is what killed the plant on a full
//!   disk, issue 13);
//! - every heartbeat carries the count (`Heartbeat::log_drops`), so a
//!   process's lost log lines are visible without its stderr.
//!
//! [`stderr_line`] and [`stdout_text`] are the non-panicking replacements for
//! `eprintln!` and `println!` on the processes' exit paths.
//!
//! Colour: log lines carry ANSI colour codes only when stderr is a terminal
//! (and `NO_COLOR` is unset, [`colour_for`]); a log file, a pipe or the
//! journal gets plain text. The processes of a set log to files, so theirs
//! never have colour.
//!
//! A terminal may also show one status line that redraws in place
//! ([`status_line`], `rig test`'s live status): a log line written while it
//! is shown first erases it, in the same write, so the two never share a
//! line; the status line's owner redraws it below.

use std::io;
use std::os::fd::RawFd;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Log lines (and [`stderr_line`] messages) that could not be written.
static DROPPED: AtomicU64 = AtomicU64::new(0);

/// Whether a [`status_line`] is on the terminal now (the cursor is at its
/// end, not at the start of a line).
static STATUS_SHOWN: AtomicBool = AtomicBool::new(false);

/// Returns the cursor to the start of the line and erases it (ANSI EL).
const ERASE_LINE: &[u8] = b"\r\x1b[K";

/// Where log lines go, chosen once from what stderr is.
static SINK: OnceLock<Sink> = OnceLock::new();

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sink {
    /// `write(2)` on this descriptor: stderr itself (a regular file, a
    /// device) or stderr reopened non-blocking (a pipe, FIFO, terminal).
    Write(RawFd),
    /// `send(2)` with `MSG_DONTWAIT` on stderr: a socket (journald).
    Send(RawFd),
}

const STDERR: RawFd = 2;

/// How many log lines this process has dropped so far.
pub fn dropped() -> u64 {
    DROPPED.load(Ordering::Relaxed)
}

/// Sets up `tracing` for a process: `RUST_LOG` (default `info`) to stderr
/// through the lossy writer, coloured only on a terminal ([`colour_for`]).
/// A second call (tests) keeps the first set-up.
pub fn init() {
    use std::io::IsTerminal;
    let _ = sink();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_writer(|| LossyStderr)
        .with_ansi(colour_for(io::stderr().is_terminal()))
        .with_env_filter(filter)
        .log_internal_errors(false)
        .try_init();
}

/// Whether output to a stream may carry ANSI colour: only a terminal, and
/// not when `NO_COLOR` is set to anything but the empty string
/// (no-color.org). Escape codes in a file or a pipe are noise to its reader.
pub fn colour_for(stream_is_terminal: bool) -> bool {
    stream_is_terminal && std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty())
}

/// Draws `text` as the terminal's status line: back to the start of the
/// line, the text, the rest of the line erased; no newline, so the next
/// call redraws it in place. Only for a terminal stderr: the caller checks
/// (`rig_supervisor::live`). Never blocks, like every log line; returns
/// whether it was written.
pub fn status_line(text: &str) -> bool {
    draw_status(sink(), &STATUS_SHOWN, text)
}

fn draw_status(sink: Sink, shown: &AtomicBool, text: &str) -> bool {
    let mut bytes = Vec::with_capacity(text.len() + 8);
    bytes.push(b'\r');
    bytes.extend_from_slice(text.as_bytes());
    bytes.extend_from_slice(b"\x1b[K");
    shown.store(true, Ordering::Relaxed);
    write_to(sink, &bytes)
}

/// Erases the status line, if one is shown, leaving the cursor at the start
/// of the empty line.
pub fn clear_status_line() {
    if STATUS_SHOWN.swap(false, Ordering::Relaxed) {
        write_to(sink(), ERASE_LINE);
    }
}

/// Writes `line` and a newline to stderr, never panicking: the replacement
/// of `eprintln!` for exit paths. Returns whether it was written; a line
/// that was not is counted in [`dropped`].
pub fn stderr_line(line: impl std::fmt::Display) -> bool {
    let mut text = line.to_string();
    text.push('\n');
    write_or_drop(text.as_bytes())
}

/// Writes `text` to stdout, never panicking (a closed pipe, a full disk):
/// the replacement of `println!` for a result a caller reads. Returns
/// whether it was written; stdout is not the log, so nothing is counted.
pub fn stdout_text(text: &str) -> bool {
    use std::io::Write;
    let mut out = io::stdout().lock();
    out.write_all(text.as_bytes()).is_ok() && out.flush().is_ok()
}

/// The `MakeWriter` of [`init`]: every event is one write to the sink.
#[derive(Debug, Clone, Copy)]
pub struct LossyStderr;

impl io::Write for LossyStderr {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        // A dropped line is counted, not reported: reporting it would be one
        // more write to the same broken output.
        write_or_drop(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

fn sink() -> Sink {
    *SINK.get_or_init(choose_sink)
}

/// A regular file or a device is written as it is (a full disk fails at
/// once, and reopening a file would write at another offset than stderr's
/// own description); anything a reader can hold up is made non-blocking.
fn choose_sink() -> Sink {
    // SAFETY: fstat on a descriptor number with a zeroed, owned buffer.
    let mut stat: libc::stat = unsafe { std::mem::zeroed() };
    if unsafe { libc::fstat(STDERR, &mut stat) } != 0 {
        return Sink::Write(STDERR);
    }
    let kind = stat.st_mode & libc::S_IFMT;
    if kind == libc::S_IFSOCK {
        return Sink::Send(STDERR);
    }
    let holds_up =
        kind == libc::S_IFIFO || (kind == libc::S_IFCHR && unsafe { libc::isatty(STDERR) } == 1);
    if !holds_up {
        return Sink::Write(STDERR);
    }
    // A description of our own: setting O_NONBLOCK on fd 2 itself would
    // change it for the parent and the shell that share it.
    let path = c"/proc/self/fd/2";
    // SAFETY: open with a valid C string; the result is checked.
    let fd = unsafe {
        libc::open(
            path.as_ptr(),
            libc::O_WRONLY | libc::O_APPEND | libc::O_NONBLOCK | libc::O_CLOEXEC,
        )
    };
    if fd >= 0 {
        Sink::Write(fd)
    } else {
        // ENXIO: a pipe without a reader already; its writes fail at once.
        Sink::Write(STDERR)
    }
}

/// Writes all of `bytes` or counts one drop; never blocks, never panics.
fn write_or_drop(bytes: &[u8]) -> bool {
    write_line(sink(), &STATUS_SHOWN, bytes)
}

fn write_line(sink: Sink, status_shown: &AtomicBool, bytes: &[u8]) -> bool {
    if status_shown.swap(false, Ordering::Relaxed) {
        // One write: the status line erased, then the line in its place.
        // Only ever in a process that draws one (`rig`), never on the 1 kHz
        // path, so the allocation costs nothing that matters.
        let mut joined = Vec::with_capacity(ERASE_LINE.len() + bytes.len());
        joined.extend_from_slice(ERASE_LINE);
        joined.extend_from_slice(bytes);
        return write_to(sink, &joined);
    }
    write_to(sink, bytes)
}

fn write_to(sink: Sink, bytes: &[u8]) -> bool {
    let mut rest = bytes;
    while !rest.is_empty() {
        // SAFETY: the pointer and length describe `rest`, which outlives the call.
        let n = unsafe {
            match sink {
                Sink::Write(fd) => libc::write(fd, rest.as_ptr().cast(), rest.len()),
                Sink::Send(fd) => libc::send(
                    fd,
                    rest.as_ptr().cast(),
                    rest.len(),
                    libc::MSG_DONTWAIT | libc::MSG_NOSIGNAL,
                ),
            }
        };
        if n > 0 {
            rest = &rest[n.unsigned_abs()..];
            continue;
        }
        if n < 0 && io::Error::last_os_error().kind() == io::ErrorKind::Interrupted {
            continue;
        }
        DROPPED.fetch_add(1, Ordering::Relaxed);
        return false;
    }
    true
}

#[cfg(test)]
mod tests {
    use std::os::fd::AsRawFd;

    use super::*;

    #[test]
    fn a_line_to_a_full_disk_is_dropped_and_counted() {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .expect("/dev/full");
        let before = dropped();
        assert!(!write_to(Sink::Write(full.as_raw_fd()), b"a line\n"));
        assert!(dropped() > before);
    }

    #[test]
    fn a_line_to_a_closed_or_full_pipe_is_dropped_at_once() {
        let mut fds = [0; 2];
        // SAFETY: pipe2 fills the two descriptors, which are closed below.
        assert_eq!(
            unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_NONBLOCK) },
            0
        );
        let [read, write] = fds;
        let line = [b'x'; 4096];
        // Full: a non-blocking pipe takes 64 kB, then refuses instead of
        // waiting for its reader.
        let mut written = 0;
        while write_to(Sink::Write(write), &line) {
            written += 1;
            assert!(written < 1000, "a full pipe never refused a line");
        }
        // SAFETY: closes the read end this test opened.
        unsafe { libc::close(read) };
        let before = dropped();
        assert!(!write_to(Sink::Write(write), b"after the reader left\n"));
        assert!(dropped() > before);
        // SAFETY: closes the write end this test opened.
        unsafe { libc::close(write) };
    }

    /// What a pipe's reader has, as text (the write end stays open).
    fn drain(read: RawFd) -> String {
        let mut buf = [0u8; 4096];
        // SAFETY: reads into a buffer this function owns; the pipe is
        // non-blocking, so an empty one returns at once.
        let n = unsafe { libc::read(read, buf.as_mut_ptr().cast(), buf.len()) };
        String::from_utf8_lossy(&buf[..usize::try_from(n).unwrap_or(0)]).into_owned()
    }

    #[test]
    fn a_log_line_under_a_status_line_erases_it_in_the_same_write_and_the_next_does_not() {
        let mut fds = [0; 2];
        // SAFETY: pipe2 fills the two descriptors, which are closed below.
        assert_eq!(
            unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_NONBLOCK) },
            0
        );
        let [read, write] = fds;
        let shown = AtomicBool::new(false);
        assert!(draw_status(Sink::Write(write), &shown, "tick 5"));
        assert_eq!(drain(read), "\rtick 5\x1b[K");
        assert!(write_line(Sink::Write(write), &shown, b"a log line\n"));
        assert_eq!(drain(read), "\r\x1b[Ka log line\n");
        assert!(write_line(Sink::Write(write), &shown, b"the next\n"));
        assert_eq!(drain(read), "the next\n");
        // SAFETY: closes the two ends this test opened.
        unsafe {
            libc::close(read);
            libc::close(write);
        }
    }

    #[test]
    fn colour_is_only_for_a_terminal() {
        assert!(!colour_for(false));
        // NO_COLOR is the environment's; with it unset a terminal gets colour.
        let no_color = std::env::var_os("NO_COLOR").is_some_and(|v| !v.is_empty());
        assert_eq!(colour_for(true), !no_color);
    }

    #[test]
    fn the_writer_tells_tracing_every_line_went_out() {
        let mut w = LossyStderr;
        assert_eq!(io::Write::write(&mut w, b"").expect("never fails"), 0);
        assert!(stderr_line("a line on the test's stderr") || dropped() > 0);
    }
}
