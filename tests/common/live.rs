//! A `rig test` running in the background with its own prefix, root,
//! control socket and output directory, watched through `rig ctl`'s
//! socket while it runs.

use std::path::PathBuf;
use std::process::{Child, Output};
use std::time::{Duration, Instant};

use rig_node::ipc::IpcSettings;
use rig_supervisor::ctl::{self, Request, StatusReport};

/// A running `rig test`; the test file spawns it with the options it needs.
pub struct Run {
    pub child: Child,
    pub ipc: IpcSettings,
    pub socket: PathBuf,
    pub out: tempfile::TempDir,
}

/// What a finished run left: its output, its summary and its directory.
pub struct Done {
    pub output: Output,
    pub summary: serde_json::Value,
    pub out: tempfile::TempDir,
}

impl Run {
    /// The control socket next to the isolation root of `ipc`.
    pub fn socket_of(ipc: &IpcSettings) -> PathBuf {
        PathBuf::from(format!("{}.sock", ipc.root.trim_end_matches('/')))
    }

    pub fn status(&self) -> Option<StatusReport> {
        ctl::request(&self.socket, &Request::Status, Duration::from_secs(5))
            .ok()
            .and_then(|r| r.status)
    }

    /// Waits until the set has reached `tick`.
    pub fn wait_for_tick(&self, tick: u64) {
        let deadline = Instant::now() + Duration::from_secs(120);
        while self.status().is_none_or(|s| s.tick < tick) {
            assert!(
                Instant::now() < deadline,
                "the set never reached tick {tick}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    pub fn pid_of(&self, process: &str) -> Option<u32> {
        self.status()?
            .processes
            .iter()
            .find(|p| p.name == process)
            .and_then(|p| p.pid)
    }

    /// Waits until `process` runs with another pid than `old` (restarted).
    pub fn wait_for_new_pid(&self, process: &str, old: u32) -> Option<u32> {
        let deadline = Instant::now() + Duration::from_secs(60);
        while Instant::now() < deadline {
            if let Some(pid) = self.pid_of(process).filter(|&p| p != old) {
                return Some(pid);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    /// Waits for the end, checks the set left nothing in `/dev/shm`, and
    /// removes the isolation root the test made.
    pub fn finish(self) -> Done {
        let output = self.child.wait_with_output().expect("rig runs");
        let text =
            std::fs::read_to_string(self.out.path().join("summary.json")).unwrap_or_else(|e| {
                panic!(
                    "summary.json: {e}; stderr: {}",
                    String::from_utf8_lossy(&output.stderr)
                )
            });
        let summary = serde_json::from_str(&text).expect("summary is JSON");
        let leftovers = rig_testkit::shm_leftovers(&self.ipc);
        assert!(leftovers.is_empty(), "left in /dev/shm: {leftovers:?}");
        rig_testkit::remove_isolation(&self.ipc);
        Done {
            output,
            summary,
            out: self.out,
        }
    }
}
