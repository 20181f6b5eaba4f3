//! Helpers of the system tests: the real `rig` and the set's binaries,
//! started on an iceoryx2 prefix, root and control socket of their own.

#![allow(dead_code)] // Each test file uses its own part of this.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

use rig_node::ipc::IpcSettings;

pub use rig_testkit::{isolation, shm_leftovers, workspace_root};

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

/// Waits for a `rig test` and returns its output.
pub fn finish(child: Child) -> Output {
    child.wait_with_output().expect("rig runs")
}

/// The `summary.json` a `rig test` wrote to `out`.
pub fn summary_json(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json written");
    serde_json::from_str(&text).expect("summary is JSON")
}

/// `tools/check_mcap.py` (the official Python MCAP reader) on a recording:
/// its exit code and its JSON report.
pub fn check_mcap(recording: &Path, allow_torn: bool) -> (i32, serde_json::Value, String) {
    let mut command = Command::new(rig_testkit::python());
    command.arg(workspace_root().join("tools/check_mcap.py"));
    if allow_torn {
        command.arg("--allow-torn");
    }
    let out = command.arg(recording).output().expect("python runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let report = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (out.status.code().unwrap_or(-1), report, stderr)
}
