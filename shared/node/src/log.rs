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
//! Journald: when stderr is the journal (`$JOURNAL_STREAM` names stderr's
//! device and inode, systemd.exec(5); a child whose stderr was pointed
//! elsewhere inherits the variable, hence the check), every line starts
//! with its syslog priority, `<3>` error, `<4>` warn, `<6>` info, `<7>`
//! debug and trace (sd-daemon(3)), so `journalctl -p warning` filters; the
//! journal stamps each line, so the log's own timestamp is left out. An
//! event of several lines (a message or a `%` field with a newline) gets
//! the prefix on each, since journald stores each line as an entry. Still
//! one `sendmsg(2)` per event, without allocating: the prefix and each line
//! are iovecs of a fixed array on the stack (32 lines per call). A file, a
//! pipe or a terminal gets no prefix.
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

use std::ffi::OsStr;
use std::io;
use std::os::fd::RawFd;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

pub use tracing::Level;
use tracing::Metadata;
use tracing_subscriber::fmt::MakeWriter;

/// Log lines (and [`stderr_line`] messages) that could not be written.
static DROPPED: AtomicU64 = AtomicU64::new(0);

/// Whether a [`status_line`] is on the terminal now (the cursor is at its
/// end, not at the start of a line).
static STATUS_SHOWN: AtomicBool = AtomicBool::new(false);

/// Returns the cursor to the start of the line and erases it (ANSI EL).
const ERASE_LINE: &[u8] = b"\r\x1b[K";

/// Where log lines go, chosen once from what stderr is.
static STDERR_OUT: OnceLock<Output> = OnceLock::new();

/// Lines of one journal event per `sendmsg(2)`: each takes two iovecs, its
/// priority and itself. A longer event takes more calls.
const JOURNAL_LINES_PER_CALL: usize = 32;

/// A log output: how it is written, and whether it is the journal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Output {
    sink: Sink,
    journal: bool,
}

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

/// Counts a dropped line, as a failed write does (tests of the count's
/// readers).
#[cfg(test)]
pub(crate) fn count_drop_for_test() {
    DROPPED.fetch_add(1, Ordering::Relaxed);
}

/// Sets up `tracing` for a process: `RUST_LOG` (default `info`) to stderr
/// through the lossy writer, coloured only on a terminal ([`colour_for`]),
/// with priorities and without timestamps on the journal. A second call
/// (tests) keeps the first set-up.
pub fn init() {
    use std::io::IsTerminal;
    let journal = stderr_output().journal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_writer(LossyStderr)
        .with_ansi(colour_for(io::stderr().is_terminal()))
        .with_env_filter(filter)
        .log_internal_errors(false);
    let _ = if journal {
        builder.without_time().try_init()
    } else {
        builder.try_init()
    };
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
    draw_status(stderr_output().sink, &STATUS_SHOWN, text)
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
        write_to(stderr_output().sink, ERASE_LINE);
    }
}

/// Writes `line` and a newline to stderr, never panicking: the replacement
/// of `eprintln!` for exit paths; on the journal at priority info. Returns
/// whether it was written; a line that was not is counted in [`dropped`].
pub fn stderr_line(line: impl std::fmt::Display) -> bool {
    stderr_line_at(Level::INFO, line)
}

/// `error: MESSAGE` as [`stderr_line`] writes it, on the journal at
/// priority error.
pub fn stderr_error(message: impl std::fmt::Display) -> bool {
    stderr_line_at(Level::ERROR, format_args!("error: {message}"))
}

/// [`stderr_line`] at the journal priority of `level`.
pub fn stderr_line_at(level: Level, line: impl std::fmt::Display) -> bool {
    let mut text = line.to_string();
    text.push('\n');
    stderr_output().write_event(Some(level), text.as_bytes())
}

/// Writes `text` to stdout, never panicking (a closed pipe, a full disk):
/// the replacement of `println!` for a result a caller reads. Returns
/// whether it was written; stdout is not the log, so nothing is counted.
pub fn stdout_text(text: &str) -> bool {
    use std::io::Write;
    let mut out = io::stdout().lock();
    out.write_all(text.as_bytes()).is_ok() && out.flush().is_ok()
}

/// The `MakeWriter` of [`init`]: every event is one write to stderr, with
/// its priority on the journal.
#[derive(Debug, Clone, Copy)]
pub struct LossyStderr;

impl<'a> MakeWriter<'a> for LossyStderr {
    type Writer = EventWriter;

    fn make_writer(&'a self) -> EventWriter {
        stderr_output().make_writer()
    }

    fn make_writer_for(&'a self, meta: &Metadata<'_>) -> EventWriter {
        stderr_output().make_writer_for(meta)
    }
}

/// Writes each event to its output at once, lossily; the fmt layer hands
/// it the whole event in one `write`.
#[derive(Debug, Clone, Copy)]
pub struct EventWriter {
    output: Output,
    level: Option<Level>,
}

impl io::Write for EventWriter {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        // A dropped line is counted, not reported: reporting it would be one
        // more write to the same broken output.
        self.output.write_event(self.level, buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl<'a> MakeWriter<'a> for Output {
    type Writer = EventWriter;

    /// Without an event's level: info on the journal.
    fn make_writer(&'a self) -> EventWriter {
        EventWriter {
            output: *self,
            level: None,
        }
    }

    fn make_writer_for(&'a self, meta: &Metadata<'_>) -> EventWriter {
        EventWriter {
            output: *self,
            level: Some(*meta.level()),
        }
    }
}

impl Output {
    /// The output for descriptor `fd`, and whether it is the journal by
    /// `journal_stream` (`$JOURNAL_STREAM`, "DEV:INO").
    fn for_fd(fd: RawFd, journal_stream: Option<&OsStr>) -> Output {
        // SAFETY: fstat on a descriptor number with a zeroed, owned buffer.
        let mut stat: libc::stat = unsafe { std::mem::zeroed() };
        if unsafe { libc::fstat(fd, &mut stat) } != 0 {
            return Output {
                sink: Sink::Write(fd),
                journal: false,
            };
        }
        Output {
            sink: choose_sink(fd, &stat),
            journal: journal_stream.is_some_and(|value| names_stream(value, &stat)),
        }
    }

    /// Writes one event (one or more lines), prefixing each line with the
    /// priority of `level` on the journal; never blocks, never panics, counts
    /// a drop. Returns whether all of it was written.
    fn write_event(self, level: Option<Level>, bytes: &[u8]) -> bool {
        if self.journal {
            write_prefixed(self.sink, priority(level), bytes)
        } else {
            write_line(self.sink, &STATUS_SHOWN, bytes)
        }
    }
}

/// Whether `$JOURNAL_STREAM`'s "DEV:INO" names the file `stat` describes.
fn names_stream(value: &OsStr, stat: &libc::stat) -> bool {
    let Some((dev, ino)) = value.to_str().and_then(|v| v.split_once(':')) else {
        return false;
    };
    match (dev.parse::<libc::dev_t>(), ino.parse::<libc::ino_t>()) {
        (Ok(dev), Ok(ino)) => stat.st_dev == dev && stat.st_ino == ino,
        _ => false,
    }
}

/// The syslog priority prefix journald reads (sd-daemon(3)); an event
/// without a level is info.
fn priority(level: Option<Level>) -> &'static [u8] {
    match level {
        Some(Level::ERROR) => b"<3>",
        Some(Level::WARN) => b"<4>",
        Some(Level::INFO) | None => b"<6>",
        Some(Level::DEBUG | Level::TRACE) => b"<7>",
    }
}

fn stderr_output() -> Output {
    *STDERR_OUT
        .get_or_init(|| Output::for_fd(STDERR, std::env::var_os("JOURNAL_STREAM").as_deref()))
}

/// A regular file or a device is written as it is (a full disk fails at
/// once, and reopening a file would write at another offset than stderr's
/// own description); anything a reader can hold up is made non-blocking.
fn choose_sink(fd: RawFd, stat: &libc::stat) -> Sink {
    let kind = stat.st_mode & libc::S_IFMT;
    if kind == libc::S_IFSOCK {
        return Sink::Send(fd);
    }
    // SAFETY: isatty on a descriptor number.
    let holds_up =
        kind == libc::S_IFIFO || (kind == libc::S_IFCHR && unsafe { libc::isatty(fd) } == 1);
    if !holds_up {
        return Sink::Write(fd);
    }
    // A description of our own: setting O_NONBLOCK on the descriptor itself
    // would change it for the parent and the shell that share it.
    let Ok(path) = std::ffi::CString::new(format!("/proc/self/fd/{fd}")) else {
        return Sink::Write(fd);
    };
    // SAFETY: open with a valid C string; the result is checked.
    let reopened = unsafe {
        libc::open(
            path.as_ptr(),
            libc::O_WRONLY | libc::O_APPEND | libc::O_NONBLOCK | libc::O_CLOEXEC,
        )
    };
    if reopened >= 0 {
        Sink::Write(reopened)
    } else {
        // ENXIO: a pipe without a reader already; its writes fail at once.
        Sink::Write(fd)
    }
}

/// Each line of `bytes` after `prefix`, in as few calls as
/// [`JOURNAL_LINES_PER_CALL`] allows: the iovecs are on the stack, nothing
/// is copied or allocated. A line that cannot be written drops the rest
/// and counts one drop.
fn write_prefixed(sink: Sink, prefix: &'static [u8], bytes: &[u8]) -> bool {
    let mut lines = bytes.split_inclusive(|&b| b == b'\n');
    loop {
        let mut iov = [libc::iovec {
            iov_base: std::ptr::null_mut(),
            iov_len: 0,
        }; 2 * JOURNAL_LINES_PER_CALL];
        let mut used = 0;
        for line in lines.by_ref().take(JOURNAL_LINES_PER_CALL) {
            iov[used] = iovec(prefix);
            iov[used + 1] = iovec(line);
            used += 2;
        }
        if used == 0 {
            return true;
        }
        if !write_all_vectored(sink, &mut iov[..used]) {
            return false;
        }
    }
}

/// After a write of `written` bytes from `iov[start..]`: the first iovec
/// not written in full, trimmed to what is left of it.
fn advance(iov: &mut [libc::iovec], mut start: usize, mut written: usize) -> usize {
    while start < iov.len() && written >= iov[start].iov_len {
        written -= iov[start].iov_len;
        start += 1;
    }
    if written > 0
        && let Some(first) = iov.get_mut(start)
    {
        // SAFETY: `written` is less than the length of the slice `first`
        // describes.
        first.iov_base = unsafe { first.iov_base.cast::<u8>().add(written).cast() };
        first.iov_len -= written;
    }
    start
}

fn iovec(bytes: &[u8]) -> libc::iovec {
    libc::iovec {
        // Only read from: writev and sendmsg take `*mut` for the one type.
        iov_base: bytes.as_ptr().cast_mut().cast(),
        iov_len: bytes.len(),
    }
}

/// Writes every byte `iov` points at, going on after a short write; never
/// blocks, counts one drop on failure.
fn write_all_vectored(sink: Sink, iov: &mut [libc::iovec]) -> bool {
    // Empty iovecs first skipped: a write of nothing returns 0, not a drop.
    let mut start = advance(iov, 0, 0);
    while start < iov.len() {
        let rest = &mut iov[start..];
        // SAFETY: every iovec describes a live slice of the caller's, which
        // the kernel only reads; the msghdr is zeroed but for the iovecs.
        let n = unsafe {
            match sink {
                Sink::Write(fd) => libc::writev(fd, rest.as_ptr(), rest.len() as libc::c_int),
                Sink::Send(fd) => {
                    let mut msg: libc::msghdr = std::mem::zeroed();
                    msg.msg_iov = rest.as_mut_ptr();
                    msg.msg_iovlen = rest.len() as _;
                    libc::sendmsg(fd, &msg, libc::MSG_DONTWAIT | libc::MSG_NOSIGNAL)
                }
            }
        };
        if n > 0 {
            start = advance(iov, start, n.unsigned_abs());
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

fn write_line(sink: Sink, status_shown: &AtomicBool, bytes: &[u8]) -> bool {
    if status_shown.swap(false, Ordering::Relaxed) {
        // One write: the status line erased, then the line in its place.
        return write_all_vectored(sink, &mut [iovec(ERASE_LINE), iovec(bytes)]);
    }
    write_to(sink, bytes)
}

fn write_to(sink: Sink, bytes: &[u8]) -> bool {
    write_all_vectored(sink, &mut [iovec(bytes)])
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
        let mut w = LossyStderr.make_writer();
        assert_eq!(io::Write::write(&mut w, b"").expect("never fails"), 0);
        assert!(stderr_line("a line on the test's stderr") || dropped() > 0);
    }

    /// `$JOURNAL_STREAM` as systemd sets it for `fd`: "DEV:INO".
    fn journal_stream_of(fd: RawFd) -> String {
        // SAFETY: fstat on a descriptor this test owns, into an owned buffer.
        let mut stat: libc::stat = unsafe { std::mem::zeroed() };
        assert_eq!(unsafe { libc::fstat(fd, &mut stat) }, 0);
        format!("{}:{}", stat.st_dev, stat.st_ino)
    }

    /// Events at every level, one of two lines, through `output`.
    fn log_every_level(output: Output) {
        let subscriber = tracing_subscriber::fmt()
            .with_writer(output)
            .with_ansi(false)
            .with_max_level(Level::TRACE)
            .finish();
        tracing::subscriber::with_default(subscriber, || {
            tracing::warn!("careful");
            tracing::error!("broken");
            tracing::info!("first line\nsecond line");
            tracing::debug!("detail");
            tracing::trace!("step");
        });
        assert!(output.write_event(Some(Level::ERROR), b"error: from stderr_error\n"));
    }

    #[test]
    fn on_the_journal_every_line_starts_with_its_events_priority() {
        use std::io::Read;
        let (journal, mut reader) = std::os::unix::net::UnixStream::pair().expect("socketpair");
        let stream = journal_stream_of(journal.as_raw_fd());
        let output = Output::for_fd(journal.as_raw_fd(), Some(OsStr::new(&stream)));
        assert_eq!(
            output,
            Output {
                sink: Sink::Send(journal.as_raw_fd()),
                journal: true
            }
        );
        log_every_level(output);
        drop(journal);
        let mut text = String::new();
        reader.read_to_string(&mut text).expect("reads");
        let lines: Vec<&str> = text.lines().collect();
        let expected = [
            ("<4>", "careful"),
            ("<3>", "broken"),
            ("<6>", "first line"),
            ("<6>", "second line"),
            ("<7>", "detail"),
            ("<7>", "step"),
            ("<3>", "error: from stderr_error"),
        ];
        assert_eq!(lines.len(), expected.len(), "{text}");
        for (line, (prefix, end)) in lines.iter().zip(expected) {
            assert!(
                line.starts_with(prefix) && line.ends_with(end),
                "{line:?} in\n{text}"
            );
        }
    }

    #[test]
    fn a_file_gets_no_priority_even_with_journal_stream_set() {
        let (journal, _reader) = std::os::unix::net::UnixStream::pair().expect("socketpair");
        let stream = journal_stream_of(journal.as_raw_fd());
        let file = tempfile::tempfile().expect("tempfile");
        let output = Output::for_fd(file.as_raw_fd(), Some(OsStr::new(&stream)));
        assert!(!output.journal);
        log_every_level(output);
        let text = std::fs::read_to_string(format!("/proc/self/fd/{}", file.as_raw_fd()))
            .expect("reads the file back");
        assert_eq!(text.lines().count(), 7, "{text}");
        assert!(text.lines().all(|l| !l.starts_with('<')), "{text}");
        assert!(
            text.contains(" WARN ") && text.contains("careful"),
            "{text}"
        );
    }

    #[test]
    fn a_socket_is_the_journal_only_when_journal_stream_names_it() {
        let (journal, _reader) = std::os::unix::net::UnixStream::pair().expect("socketpair");
        let (other, _other_reader) = std::os::unix::net::UnixStream::pair().expect("socketpair");
        let fd = journal.as_raw_fd();
        let stream = journal_stream_of(fd);
        assert!(Output::for_fd(fd, Some(OsStr::new(&stream))).journal);
        assert!(!Output::for_fd(fd, None).journal);
        let elsewhere = journal_stream_of(other.as_raw_fd());
        for value in [elsewhere.as_str(), "", "8", "8:", ":1", "a:b", "1:2:3"] {
            assert!(
                !Output::for_fd(fd, Some(OsStr::new(value))).journal,
                "{value:?}"
            );
        }
    }

    #[test]
    fn an_event_longer_than_one_call_is_prefixed_on_every_line() {
        use std::io::Read;
        let (journal, mut reader) = std::os::unix::net::UnixStream::pair().expect("socketpair");
        let lines = 3 * JOURNAL_LINES_PER_CALL + 1;
        let event: String = (0..lines).map(|i| format!("line {i}\n")).collect();
        assert!(write_prefixed(
            Sink::Send(journal.as_raw_fd()),
            b"<4>",
            event.as_bytes()
        ));
        // An event without a final newline is prefixed all the same.
        assert!(write_prefixed(
            Sink::Send(journal.as_raw_fd()),
            b"<3>",
            b"a\nb"
        ));
        drop(journal);
        let mut text = String::new();
        reader.read_to_string(&mut text).expect("reads");
        let expected: String = (0..lines).map(|i| format!("<4>line {i}\n")).collect();
        assert_eq!(text, format!("{expected}<3>a\n<3>b"));
    }

    #[test]
    fn after_a_short_write_the_rest_starts_where_it_stopped() {
        let bytes = *b"abcdefghij";
        let mut iov = [iovec(&bytes[..3]), iovec(&bytes[3..8]), iovec(&bytes[8..])];
        assert_eq!(advance(&mut iov, 0, 4), 1);
        assert_eq!(iov[1].iov_len, 4);
        assert_eq!(
            iov[1].iov_base.cast::<u8>().cast_const(),
            bytes[4..].as_ptr()
        );
        assert_eq!(advance(&mut iov, 1, 4), 2);
        assert_eq!(advance(&mut iov, 2, 2), 3);
    }
}
