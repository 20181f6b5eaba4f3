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
