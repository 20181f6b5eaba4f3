//! Real SocketCAN: the binaries below run inside a QEMU guest with a Debian kernel and vcan
//! (the host kernel has no AF_CAN). The guest boots once per run of this test binary; every
//! test here reads the same boot's console. `vm/guest/can-tests.sh` is the guest side.
//!
//! When the VM assets or QEMU are missing, these tests fail and say how to fix it
//! (`bash vm/setup.sh target/vm`); they never skip.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const GUEST_SCRIPT: &str = "vm/guest/can-tests.sh";
const SETUP_HINT: &str = "run `bash vm/setup.sh target/vm` (installs QEMU and downloads the \
                          Debian kernel; .ci/run does this before cargo test)";

/// Binaries put on the guest's PATH. `option_env!` entries join once their `[[bin]]` is
/// declared in the root Cargo.toml, so this file builds before and after they land.
const GUEST_BINS: &[(&str, Option<&str>)] = &[
    ("rig-vcan-check", Some(env!("CARGO_BIN_EXE_rig-vcan-check"))),
    ("rig-io", option_env!("CARGO_BIN_EXE_rig-io")),
    ("rig-can-peer", option_env!("CARGO_BIN_EXE_rig-can-peer")),
    // ("rig", Some(env!("CARGO_BIN_EXE_rig"))), // add with the process-set step in the script
];

/// Checks the guest must report as ok besides rig-vcan-check's own selftest checks.
const EXPECTED_SCRIPT_CHECKS: &[&str] = &["vcan.bench"];

/// Guest size: one vCPU, because cross-vCPU wake-ups under TCG cost ~2 ms each (vm/README.md).
const GUEST_SMP: &str = "1";
const GUEST_MEM_MB: &str = "1024";
const GUEST_TIMEOUT_S: &str = "300";
/// Frames per bench phase: enough for a rate, short enough for a debug build under TCG.
/// Unknown `KEY=VALUE` kernel arguments reach the guest's /init as environment variables.
const GUEST_ENV: &str = "RIG_VCAN_BENCH_FRAMES=5000";

#[derive(Debug)]
struct GuestRun {
    run_vm_status: Option<i32>,
    run_vm_stderr: String,
    console: String,
    /// Check name -> `None` for ok, `Some(reason)` for FAIL.
    checks: BTreeMap<String, Option<String>>,
    bench_json: Vec<String>,
    extracted: PathBuf,
    _dir: tempfile::TempDir,
}

impl GuestRun {
    fn failure_context(&self) -> String {
        let tail: Vec<&str> = self.console.lines().rev().take(40).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        format!(
            "run-vm.sh exit {:?}\n--- run-vm.sh stderr ---\n{}\n--- console (last 40 lines) ---\n{}",
            self.run_vm_status,
            self.run_vm_stderr.trim_end(),
            tail.join("\n")
        )
    }
}

fn vm_dir() -> PathBuf {
    std::env::var_os("RIG_VM_DIR").map_or_else(|| Path::new(ROOT).join("target/vm"), PathBuf::from)
}

/// What stops the VM from starting at all, with the fix.
fn missing_assets() -> Option<String> {
    let dir = vm_dir();
    let missing: Vec<String> = ["vmlinux", "busybox", "modules/ORDER"]
        .iter()
        .map(|f| dir.join(f))
        .filter(|p| !p.exists())
        .map(|p| p.display().to_string())
        .collect();
    if !missing.is_empty() {
        return Some(format!(
            "VM assets missing: {}; {SETUP_HINT}",
            missing.join(", ")
        ));
    }
    let qemu = Command::new("qemu-system-x86_64").arg("--version").output();
    if !qemu.is_ok_and(|o| o.status.success()) {
        return Some(format!("qemu-system-x86_64 cannot run; {SETUP_HINT}"));
    }
    None
}

fn boot() -> Result<GuestRun, String> {
    if let Some(why) = missing_assets() {
        return Err(why);
    }
    let dir = tempfile::tempdir().map_err(|e| format!("tempdir: {e}"))?;
    // lz4: the cheapest for the guest to unpack under TCG (vm/README.md).
    let image = dir.path().join("can-tests.cpio.lz4");
    let extracted = dir.path().join("out");

    let mut mkinitrd = Command::new("bash");
    mkinitrd
        .current_dir(ROOT)
        .arg("vm/mkinitrd.sh")
        .arg(&image)
        .args(["--script", GUEST_SCRIPT])
        .arg("--vm-dir")
        .arg(vm_dir());
    for (name, path) in GUEST_BINS {
        match path {
            Some(path) => {
                mkinitrd.arg("--bin").arg(path);
            }
            None => {
                eprintln!("can_vm: {name} is not built by this workspace yet; not in the guest")
            }
        }
    }
    let packed = mkinitrd
        .output()
        .map_err(|e| format!("run mkinitrd.sh: {e}"))?;
    if !packed.status.success() {
        return Err(format!(
            "vm/mkinitrd.sh failed: {}",
            String::from_utf8_lossy(&packed.stderr)
        ));
    }

    let log = dir.path().join("console.log");
    let ran = Command::new("bash")
        .current_dir(ROOT)
        .arg("vm/run-vm.sh")
        .arg(&image)
        .args([
            "--smp",
            GUEST_SMP,
            "--mem",
            GUEST_MEM_MB,
            "--timeout",
            GUEST_TIMEOUT_S,
        ])
        .arg("--vm-dir")
        .arg(vm_dir())
        .arg("--extract")
        .arg(&extracted)
        .arg("--log")
        .arg(&log)
        .args(["--append", GUEST_ENV])
        .output()
        .map_err(|e| format!("run run-vm.sh: {e}"))?;
    let console = String::from_utf8_lossy(&ran.stdout).into_owned();
    let run_vm_stderr = String::from_utf8_lossy(&ran.stderr).into_owned();
    eprintln!("can_vm: {}", run_vm_stderr.trim_end());
    let run = GuestRun {
        run_vm_status: ran.status.code(),
        checks: parse_checks(&console),
        bench_json: console
            .lines()
            .filter_map(|l| l.strip_prefix("BENCH_JSON "))
            .map(str::to_owned)
            .collect(),
        console,
        run_vm_stderr,
        extracted,
        _dir: dir,
    };
    // Exit 3/4/5: nothing ran to the end (no QEMU, no kernel, no /init, timeout).
    if !matches!(run.run_vm_status, Some(0 | 1)) {
        return Err(format!(
            "the SocketCAN guest did not run to the end; if QEMU or the kernel is missing, \
             {SETUP_HINT}\n{}",
            run.failure_context()
        ));
    }
    Ok(run)
}

/// `CHECK name ok` / `CHECK name FAIL reason...`; a name reported twice keeps its worst result.
fn parse_checks(console: &str) -> BTreeMap<String, Option<String>> {
    let mut checks = BTreeMap::new();
    for line in console.lines() {
        let Some(rest) = line.strip_prefix("CHECK ") else {
            continue;
        };
        let mut parts = rest.splitn(3, ' ');
        let (Some(name), Some(verdict)) = (parts.next(), parts.next()) else {
            continue;
        };
        let result = match verdict {
            "ok" => None,
            _ => Some(
                format!("{verdict} {}", parts.next().unwrap_or(""))
                    .trim()
                    .to_owned(),
            ),
        };
        let slot = checks.entry(name.to_owned()).or_insert(None);
        if result.is_some() {
            *slot = result;
        }
    }
    checks
}

/// The one boot shared by every test in this file.
fn guest() -> &'static GuestRun {
    static RUN: OnceLock<Result<GuestRun, String>> = OnceLock::new();
    match RUN.get_or_init(boot) {
        Ok(run) => run,
        Err(why) => panic!("{why}"),
    }
}

fn expected_checks() -> Vec<&'static str> {
    let mut names = rig_vcan_check::selftest::check_names(true);
    names.extend_from_slice(EXPECTED_SCRIPT_CHECKS);
    names
}

#[test]
fn every_expected_check_passes_inside_the_socketcan_guest() {
    let run = guest();
    let mut problems = Vec::new();
    for name in expected_checks() {
        match run.checks.get(name) {
            None => problems.push(format!("{name}: not reported")),
            Some(Some(reason)) => problems.push(format!("{name}: {reason}")),
            Some(None) => {}
        }
    }
    assert!(
        problems.is_empty(),
        "guest checks failed:\n  {}\n{}",
        problems.join("\n  "),
        run.failure_context()
    );
}

#[test]
fn the_guest_reports_no_failed_check_and_exits_zero() {
    let run = guest();
    let failed: Vec<String> = run
        .checks
        .iter()
        .filter_map(|(name, r)| r.as_ref().map(|why| format!("{name}: {why}")))
        .collect();
    assert!(
        failed.is_empty(),
        "failed: {failed:?}\n{}",
        run.failure_context()
    );
    assert!(
        run.console.contains("VM_TESTS_RC=0"),
        "no VM_TESTS_RC=0\n{}",
        run.failure_context()
    );
    assert_eq!(run.run_vm_status, Some(0), "{}", run.failure_context());
}

#[test]
fn the_vcan_bench_in_the_guest_reports_positive_frame_rates() {
    let run = guest();
    let [json] = run.bench_json.as_slice() else {
        panic!(
            "want one BENCH_JSON line, got {:?}\n{}",
            run.bench_json,
            run.failure_context()
        );
    };
    let v: serde_json::Value = serde_json::from_str(json).expect("bench JSON parses");
    assert_eq!(v["interface"], "vcan0");
    assert!(v["frames"].as_u64().is_some_and(|n| n > 0), "{v}");
    for key in [
        "write_read_frames_per_s",
        "round_trips_per_s",
        "one_way_frames_per_s",
    ] {
        let rate = v[key].as_f64().unwrap_or(0.0);
        assert!(rate > 0.0 && rate.is_finite(), "{key} = {rate} in {v}");
    }
    eprintln!("can_vm: vcan bench in the guest: {v}");
}

#[test]
fn files_the_guest_writes_to_its_out_directory_arrive_on_the_host() {
    let run = guest();
    let path = run.extracted.join("vcan-bench.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}\n{}", path.display(), run.failure_context()));
    assert_eq!(
        Some(text.trim_end()),
        run.bench_json.first().map(String::as_str),
        "the extracted file differs from what the guest printed"
    );
}

#[test]
fn rig_vcan_check_on_a_kernel_without_can_fails_naming_eafnosupport() {
    // The host has no AF_CAN; if it ever gets one, /proc/net/can exists and this test has to
    // be rewritten rather than silently pass.
    assert!(
        !Path::new("/proc/net/can").exists(),
        "this host kernel has CAN now: test rig-vcan-check on the host directly"
    );
    for args in [
        &["selftest", "--interface", "vcan0"][..],
        &["bench", "--frames", "10"][..],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_rig-vcan-check"))
            .args(args)
            .output()
            .expect("rig-vcan-check starts");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(3), "{args:?}: {stderr}");
        assert!(stderr.contains("EAFNOSUPPORT"), "{args:?}: {stderr}");
        assert!(
            out.stdout.is_empty(),
            "{args:?} printed results without CAN: {:?}",
            out.stdout
        );
    }
}

#[test]
fn check_lines_parse_into_ok_and_failed_checks() {
    let checks = parse_checks(
        "noise\nCHECK a ok\nCHECK b FAIL exit 1: boom\nCHECK a FAIL later\nCHECK c ok\r\nCHECKX d ok\n",
    );
    assert_eq!(checks.get("a"), Some(&Some("FAIL later".to_owned())));
    assert_eq!(checks.get("b"), Some(&Some("FAIL exit 1: boom".to_owned())));
    assert_eq!(
        checks.get("c"),
        Some(&None),
        "a CRLF line end is not part of the verdict"
    );
    assert!(!checks.contains_key("d"));
}
