//! Helpers of the system tests: the real `rig` and the set's binaries,
//! started on an iceoryx2 prefix, root and control socket of their own.

#![allow(dead_code)] // Each test file uses its own part of this.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

use rig_node::ipc::IpcSettings;

pub mod live;

#[allow(unused_imports)] // Each test file uses its part.
pub use rig_testkit::{check_mcap, isolation, shm_leftovers, workspace_root};

/// The `rig` executable, with the set's binaries built beside it.
pub fn rig() -> PathBuf {
    rig_testkit::binary("rig")
}

/// A command running `rig` in the workspace root. Without `CARGO`: the
/// binaries are built already, and a `rig` that sees `CARGO` would build
/// them again (services/supervisor/src/binaries.rs).
pub fn rig_command() -> Command {
    let mut command = Command::new(rig());
    command.current_dir(workspace_root()).env_remove("CARGO");
    command
}

/// A `rig test` of `config/scenarios/SCENARIO.toml` running in the
/// background, writing to `out`.
pub fn rig_test(scenario: &str, out: &Path, ipc: &IpcSettings, extra: &[&str]) -> Child {
    rig_command()
        .args([
            "test",
            &format!("config/scenarios/{scenario}.toml"),
            "--out",
        ])
        .arg(out)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .args(extra)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig starts")
}

/// `rig test SCENARIO EXTRA...` (any scenario file) to `out`, to its end, on
/// an iceoryx2 prefix, root and control socket of its own (`tag`); fails if
/// the run left shared memory behind.
pub fn rig_test_to_end(scenario: &Path, out: &Path, tag: &str, extra: &[&str]) -> Output {
    let ipc = isolation(tag);
    let socket = format!("{}.sock", ipc.root.trim_end_matches('/'));
    let output = rig_command()
        .arg("test")
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .args(["--ctl-socket", &socket])
        .args(extra)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .expect("rig runs");
    let leftovers = shm_leftovers(&ipc);
    assert!(leftovers.is_empty(), "left in /dev/shm: {leftovers:?}");
    output
}

/// Waits for a `rig test` and returns its output.
pub fn finish(child: Child) -> Output {
    child.wait_with_output().expect("rig runs")
}

/// The `summary.json` a `rig test` wrote to `out`.
pub fn summary_json(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json written");
    serde_json::from_str(&text).expect("summary is JSON")
}

/// A small tmpfs, unmounted on drop: a disk that really fills (ENOSPC).
pub struct SmallDisk(PathBuf);

impl SmallDisk {
    pub fn path(&self) -> &Path {
        &self.0
    }

    pub fn mount(size: &str) -> Self {
        let dir = tempfile::tempdir().expect("tempdir").keep();
        let status = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .status()
            .expect("mount runs");
        assert!(
            status.success(),
            "mounting a {size} tmpfs on {} needs root (CAP_SYS_ADMIN): {status}",
            dir.display()
        );
        SmallDisk(dir)
    }

    /// Another writer fills the disk until `leave_bytes` (or less) are
    /// free; returns the filler file.
    pub fn fill_leaving(&self, leave_bytes: u64) -> PathBuf {
        let filler = self.0.join(format!("filler-{}", std::process::id()));
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&filler)
            .expect("filler");
        let block = vec![0xa5u8; 64 * 1024];
        loop {
            let stat = nix::sys::statvfs::statvfs(&self.0).expect("statvfs");
            let free = stat.blocks_available() as u64 * stat.fragment_size() as u64;
            if free <= leave_bytes {
                break;
            }
            let n = (free - leave_bytes).min(block.len() as u64) as usize;
            if std::io::Write::write_all(&mut file, &block[..n]).is_err() {
                break;
            }
        }
        if leave_bytes == 0 {
            // What is left of the last page, a byte at a time.
            while std::io::Write::write(&mut file, &[0xa5]).is_ok_and(|n| n == 1) {}
        }
        filler
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

/// The pid of the set's process running `binary` on `ipc`'s prefix, from
/// /proc.
pub fn pid_of(binary: &str, ipc: &IpcSettings) -> Option<i32> {
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: i32 = e.file_name().to_str()?.parse().ok()?;
        let cmdline = std::fs::read(e.path().join("cmdline")).ok()?;
        let text = String::from_utf8_lossy(&cmdline);
        (text.contains(binary) && text.contains(&ipc.prefix)).then_some(pid)
    })
}
