//! The real binaries on the in-memory CAN bus: `rig-io-mem` walks the
//! simulated drive up to Operation Enabled before it reports READY, and
//! down again at the end; a drive stuck in Switch On Disabled makes it
//! refuse at start-up, naming that state.

use std::process::Command;

use rig_testkit::{binary, isolation, remove_isolation, workspace_root};

#[test]
fn rig_io_mem_refuses_a_drive_stuck_in_switch_on_disabled_with_exit_2_naming_the_state() {
    let ipc = isolation("iomemstuck");
    let out = Command::new(binary("rig-io-mem"))
        .current_dir(workspace_root())
        .args([
            "--scenario",
            "config/scenarios/abs-stop.toml",
            "--ipc-prefix",
            &ipc.prefix,
            "--ipc-root",
            &ipc.root,
            "--stuck-switch-on-disabled",
            "--drive-step-timeout-s",
            "0.5",
        ])
        .output()
        .expect("rig-io-mem runs");
    remove_isolation(&ipc);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(
            "drive stayed in Switch On Disabled (0x0040) for 500ms after shutdown (0x0006)"
        ),
        "{stderr}"
    );
    assert!(
        !stderr.contains("Operation Enabled"),
        "never enabled: {stderr}"
    );
}

#[test]
fn a_rig_test_over_the_in_memory_bus_walks_the_drive_up_before_the_run_and_down_after_it() {
    let ipc = isolation("iomemup");
    let out_dir = std::env::temp_dir().join(format!("rig-io-mem-up-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out_dir);
    let out = Command::new(binary("rig"))
        .current_dir(workspace_root())
        .args(["test", "config/scenarios/abs-stop.toml"])
        .args(["--processes", "config/sets/offline-can-mem.toml"])
        .arg("--out")
        .arg(&out_dir)
        .args(["--ipc-prefix", &ipc.prefix, "--ipc-root", &ipc.root])
        .output()
        .expect("rig runs");
    remove_isolation(&ipc);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let log = std::fs::read_to_string(out_dir.join("logs/io.log")).expect("io.log");
    // In this order: the walk up, the tare and the approach, then (after
    // the run) the quick stop and the disable.
    let steps = [
        "drive bring-up: Switch On Disabled",
        "drive bring-up: Ready To Switch On",
        "drive bring-up: Switched On",
        "drive bring-up: Operation Enabled",
        "load cell tared with the plate off the corner",
        "plate approach: contact",
        "plate approach: static load reached",
        "drive shutdown: Quick Stop Active",
        "drive shutdown: Switch On Disabled",
    ];
    let mut from = 0;
    for step in steps {
        let at = log[from..]
            .find(step)
            .unwrap_or_else(|| panic!("{step:?} not logged after byte {from}:\n{log}"));
        from += at + step.len();
    }
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out_dir.join("summary.json")).expect("summary.json"),
    )
    .expect("summary JSON");
    assert_eq!(summary["test_outcome"], "completed", "{summary}");
    let _ = std::fs::remove_dir_all(&out_dir);
}
