//! Child processes of a rigstack tool: how the supervisor starts its set's
//! processes and `rig replay` its controller, and how they end.
//!
//! - **Start** ([`spawn`]): stdin from `/dev/null`, stdout and stderr into
//!   one log file, and SIGTERM to the child when its parent goes, however
//!   it goes (`PR_SET_PDEATHSIG`), so that no child runs on without the
//!   process that watches it, in its own process group (a terminal's
//!   Ctrl-C reaches the parent alone). Every rigstack process stops on SIGTERM (the
//!   tick owner in its safe state).
//! - **End**: [`wait_until`] polls for the exit up to a deadline, never
//!   blocking past it; [`stop`] asks with SIGTERM, gives a grace period,
//!   then kills ([`kill`]).
//!
//! What to start (binary, arguments, environment) and what an exit means
//! stay with the caller.

use std::fs::File;
use std::io;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill as send_signal};
use nix::unistd::Pid;
use thiserror::Error;

/// How often [`stop`] looks for the exit during its grace period.
const STOP_POLL: Duration = Duration::from_millis(5);

/// How a child's log file is opened.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogMode {
    /// Appended to: one log over a process's restarts.
    Append,
    /// Emptied first: one log per start.
    Truncate,
}

#[derive(Debug, Error)]
pub enum SpawnError {
    #[error("opening {}", path.display())]
    Log {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("starting {}", program.display())]
    Start {
        program: PathBuf,
        #[source]
        source: io::Error,
    },
}

/// Starts `command` (its program, arguments and environment as the caller
/// set them) with stdin from `/dev/null` and stdout and stderr into `log`,
/// and SIGTERM when this process goes.
///
/// `PR_SET_PDEATHSIG` fires when the *thread* that forked exits, not the
/// process: call it from a thread that lives as long as the child should
/// (the supervisor's and the replay's main thread).
pub fn spawn(command: &mut Command, log: &Path, mode: LogMode) -> Result<Child, SpawnError> {
    let log_error = |source| SpawnError::Log {
        path: log.to_owned(),
        source,
    };
    let stdout = File::options()
        .create(true)
        .write(mode == LogMode::Truncate)
        .truncate(mode == LogMode::Truncate)
        .append(mode == LogMode::Append)
        .open(log)
        .map_err(log_error)?;
    let stderr = stdout.try_clone().map_err(log_error)?;
    let parent = std::process::id();
    // SAFETY: the closure runs between fork and exec and makes only
    // async-signal-safe calls (prctl, getppid), allocating nothing.
    unsafe {
        command.pre_exec(move || die_with_parent(parent));
    }
    // Its own process group: a terminal's Ctrl-C reaches the parent alone,
    // which stops its children in order (the supervisor: a stop, as `rig
    // ctl stop`), instead of every process ending at once on its own.
    command
        .process_group(0)
        .stdin(Stdio::null())
        .stdout(stdout)
        .stderr(stderr)
        .spawn()
        .map_err(|source| SpawnError::Start {
            program: PathBuf::from(command.get_program()),
            source,
        })
}

/// In the child before exec: SIGTERM when `parent` goes. A parent that has
/// gone before the prctl sends nothing: the child refuses to run.
fn die_with_parent(parent: u32) -> io::Result<()> {
    // SAFETY: plain syscalls on this process, no pointers.
    let rc = unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong) };
    if rc != 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: getppid cannot fail.
    if u32::try_from(unsafe { libc::getppid() }).ok() != Some(parent) {
        return Err(io::Error::from_raw_os_error(libc::ESRCH));
    }
    Ok(())
}

/// Asks `child` to stop: SIGTERM. Nothing to ask of one that has exited
/// (and not been reaped: its pid is still its own).
pub fn terminate(child: &Child) -> io::Result<()> {
    let pid = i32::try_from(child.id()).map_err(|_| io::Error::from_raw_os_error(libc::ESRCH))?;
    send_signal(Pid::from_raw(pid), Signal::SIGTERM).map_err(io::Error::from)
}

/// `child`'s exit status once it has exited, looking every `poll` until
/// `by` at the latest; None if it still runs then. Never blocks past `by`
/// (by more than one `poll`).
pub fn wait_until(
    child: &mut Child,
    by: Instant,
    poll: Duration,
) -> io::Result<Option<ExitStatus>> {
    loop {
        if let Some(status) = child.try_wait()? {
            return Ok(Some(status));
        }
        if Instant::now() >= by {
            return Ok(None);
        }
        std::thread::sleep(poll);
    }
}

/// Kills `child` (SIGKILL) unless it has exited, and reaps it: its exit
/// status, None if it cannot be had.
pub fn kill(child: &mut Child) -> Option<ExitStatus> {
    if let Ok(Some(status)) = child.try_wait() {
        return Some(status);
    }
    let _ = child.kill();
    child.wait().ok()
}

/// Stops `child`: SIGTERM, `grace` to exit, then SIGKILL; its exit status
/// (None if it cannot be had).
pub fn stop(child: &mut Child, grace: Duration) -> Option<ExitStatus> {
    if let Ok(Some(status)) = child.try_wait() {
        return Some(status);
    }
    let _ = terminate(child);
    match wait_until(child, Instant::now() + grace, STOP_POLL) {
        Ok(Some(status)) => Some(status),
        _ => kill(child),
    }
}

#[cfg(test)]
mod tests {
    use std::os::unix::process::ExitStatusExt;

    use super::*;

    fn sh(script: &str) -> Command {
        let mut command = Command::new("/bin/sh");
        command.args(["-c", script]);
        command
    }

    #[test]
    fn a_childs_stdout_and_stderr_go_to_its_log_appended_or_afresh() {
        let dir = tempfile::tempdir().expect("tempdir");
        let log = dir.path().join("child.log");
        for _ in 0..2 {
            let mut child =
                spawn(&mut sh("echo out; echo err >&2"), &log, LogMode::Append).expect("spawn");
            assert!(child.wait().expect("wait").success());
        }
        let text = std::fs::read_to_string(&log).expect("log");
        assert_eq!(text, "out\nerr\nout\nerr\n", "both starts, both streams");
        let mut child = spawn(&mut sh("echo again"), &log, LogMode::Truncate).expect("spawn");
        assert!(child.wait().expect("wait").success());
        assert_eq!(std::fs::read_to_string(&log).expect("log"), "again\n");
    }

    #[test]
    fn a_childs_stdin_is_empty() {
        let dir = tempfile::tempdir().expect("tempdir");
        let log = dir.path().join("stdin.log");
        let mut child = spawn(&mut sh("wc -c"), &log, LogMode::Truncate).expect("spawn");
        assert!(child.wait().expect("wait").success());
        let text = std::fs::read_to_string(&log).expect("log");
        assert_eq!(text.trim(), "0", "it read nothing: {text}");
    }

    #[test]
    fn a_child_gets_sigterm_when_the_thread_that_started_it_ends() {
        // The death signal follows the forking thread: a thread that ends
        // stands in for a parent that dies, without killing the test.
        let dir = tempfile::tempdir().expect("tempdir");
        let log = dir.path().join("orphan.log");
        let script = "trap 'echo terminated; exit 3' TERM; echo up; \
                      while :; do sleep 0.05; done";
        let mut child = std::thread::scope(|s| {
            s.spawn(|| spawn(&mut sh(script), &log, LogMode::Truncate))
                .join()
                .expect("thread")
        })
        .expect("spawn");
        // Generous: it ends long before, or the death signal never came.
        let status = wait_until(
            &mut child,
            Instant::now() + Duration::from_secs(30),
            STOP_POLL,
        )
        .expect("wait");
        let status = status.unwrap_or_else(|| {
            kill(&mut child);
            panic!("the child ran on after its parent thread ended");
        });
        // sh runs its trap once its `sleep` returns, or dies of the signal
        // if it came before the trap was set.
        assert!(
            status.code() == Some(3) || status.signal() == Some(libc::SIGTERM),
            "{status}"
        );
    }

    #[test]
    fn a_missing_program_or_log_directory_is_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let log = dir.path().join("x.log");
        let err = spawn(&mut Command::new("/no/such/rig-x"), &log, LogMode::Append)
            .expect_err("no such program");
        assert!(matches!(err, SpawnError::Start { .. }), "{err:?}");
        assert_eq!(err.to_string(), "starting /no/such/rig-x");
        let missing = dir.path().join("no-dir/x.log");
        let err = spawn(&mut sh("true"), &missing, LogMode::Append).expect_err("no such directory");
        assert_eq!(err.to_string(), format!("opening {}", missing.display()));
    }

    #[test]
    fn stop_asks_with_sigterm_first_and_kills_one_that_ignores_it() {
        let dir = tempfile::tempdir().expect("tempdir");
        let log = dir.path().join("stop.log");
        let polite = "trap 'exit 7' TERM; echo up; while :; do sleep 0.05; done";
        let mut child = spawn(&mut sh(polite), &log, LogMode::Truncate).expect("spawn");
        wait_for_line(&log, "up");
        let status = stop(&mut child, Duration::from_secs(30)).expect("status");
        assert_eq!(status.code(), Some(7), "it ran its TERM trap: {status}");

        let stubborn = "trap '' TERM; echo up; while :; do sleep 0.05; done";
        let mut child = spawn(&mut sh(stubborn), &log, LogMode::Truncate).expect("spawn");
        wait_for_line(&log, "up");
        let status = stop(&mut child, Duration::from_millis(100)).expect("status");
        assert_eq!(status.signal(), Some(libc::SIGKILL), "{status}");
    }

    #[test]
    fn wait_until_returns_none_for_a_child_still_running_at_the_deadline() {
        let dir = tempfile::tempdir().expect("tempdir");
        let log = dir.path().join("wait.log");
        let mut child = spawn(&mut sh("exec sleep 60"), &log, LogMode::Truncate).expect("spawn");
        let status = wait_until(&mut child, Instant::now(), STOP_POLL).expect("wait");
        assert_eq!(status, None);
        let status = kill(&mut child).expect("reaped");
        assert_eq!(status.signal(), Some(libc::SIGKILL));
        assert_eq!(
            kill(&mut child),
            Some(status),
            "an exited child is only reaped"
        );
    }

    /// Waits until `log` has `line` (the child's trap is set).
    fn wait_for_line(log: &Path, line: &str) {
        let by = Instant::now() + Duration::from_secs(30);
        while !std::fs::read_to_string(log).is_ok_and(|t| t.lines().any(|l| l == line)) {
            assert!(Instant::now() < by, "{} never said {line}", log.display());
            std::thread::sleep(STOP_POLL);
        }
    }
}
