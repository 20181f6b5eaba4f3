//! Under systemd, stderr is a stream socket to journald and
//! `$JOURNAL_STREAM` names it ("DEV:INO"): a real `rig` writes each line
//! with its `<N>` priority then, so `journalctl -p warning` filters, and
//! without the journal it writes plain lines. The socket here stands for
//! journald's; the run fails on bad input before anything starts, which
//! logs a warning (no summary: `--out` cannot be made) and the error.

use std::io::Read;
use std::os::fd::OwnedFd;
use std::os::unix::fs::MetadataExt;
use std::os::unix::net::UnixStream;
use std::process::{Command, Stdio};

/// `$JOURNAL_STREAM` for a socket: its device and inode, as systemd
/// writes them.
fn journal_stream(socket: &UnixStream) -> String {
    use std::os::fd::AsRawFd;
    let meta = std::fs::metadata(format!("/proc/self/fd/{}", socket.as_raw_fd()))
        .expect("stat of the socket");
    format!("{}:{}", meta.dev(), meta.ino())
}

/// `rig test` on a scenario that does not exist, into a directory that
/// cannot be made, with stderr on `journal` and `JOURNAL_STREAM` as given;
/// what it wrote there.
fn failing_rig_test(journal: UnixStream, mut reader: UnixStream, stream: &str) -> String {
    let mut command = Command::new(env!("CARGO_BIN_EXE_rig"));
    command
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "test",
            "/nonexistent/scenario.toml",
            "--out",
            "/dev/null/out",
        ])
        .env_remove("CARGO")
        .env("RUST_LOG", "info")
        .env("JOURNAL_STREAM", stream)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(OwnedFd::from(journal)));
    let status = command.status().expect("rig runs");
    assert_eq!(status.code(), Some(2), "bad input");
    // Our copy of the child's end, so that the read below ends.
    drop(command);
    let mut text = String::new();
    reader.read_to_string(&mut text).expect("reads");
    text
}

#[test]
fn on_the_journal_rigs_error_line_is_priority_3_and_its_warning_priority_4() {
    let (journal, reader) = UnixStream::pair().expect("socketpair");
    let stream = journal_stream(&journal);
    let text = failing_rig_test(journal, reader, &stream);
    let lines: Vec<&str> = text.lines().collect();
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("<3>error: cannot read scenario /nonexistent/scenario.toml")),
        "{text}"
    );
    // The journal stamps each line: no timestamp of the log's own.
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("<4> WARN ") && l.contains("no summary")),
        "{text}"
    );
    for line in &lines {
        let priority = line.get(..3).unwrap_or_default();
        assert!(
            ["<3>", "<4>", "<6>"].contains(&priority),
            "{line:?} in\n{text}"
        );
    }
}

#[test]
fn a_socket_that_journal_stream_does_not_name_gets_plain_lines() {
    let (journal, reader) = UnixStream::pair().expect("socketpair");
    // The variable a child inherits whose stderr was pointed elsewhere.
    let (elsewhere, _other_end) = UnixStream::pair().expect("socketpair");
    let stream = journal_stream(&elsewhere);
    let text = failing_rig_test(journal, reader, &stream);
    let lines: Vec<&str> = text.lines().collect();
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("error: cannot read scenario /nonexistent/scenario.toml")),
        "{text}"
    );
    let warning = lines
        .iter()
        .find(|l| l.contains(" WARN ") && l.contains("no summary"))
        .unwrap_or_else(|| panic!("no warning in\n{text}"));
    // A timestamp first, as in a log file.
    assert!(
        warning.starts_with(|c: char| c.is_ascii_digit()),
        "{warning}"
    );
    assert!(lines.iter().all(|l| !l.starts_with('<')), "{text}");
}
