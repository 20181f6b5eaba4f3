//! Real SocketCAN: the process set runs inside a QEMU guest with a Debian kernel and vcan
//! (the host kernel has no AF_CAN). The guest boots once per run of this test binary; every
//! test here reads the same boot's console and the files it wrote to `$RIG_OUT`, which come
//! back to the host through `tools/can-vm/run-vm.sh --extract`. `tools/can-vm/guest/can-tests.sh`
//! is the guest side; it runs the full set (`config/sets/offline-vcan.toml`: rig-io on vcan0 with
//! rig-can-peer, the plant models behind the CAN map, on the other end) four times:
//! `abs-stop` (lockstep), `faults` (lockstep, scripted bus faults), `realtime` (1 s at
//! 1 kHz, benchmark) and `stale-command` (realtime, emulator and watchdog stopped mid-run).
//!
//! Before it boots, the test builds the binaries the guest runs: `rig`, every binary the set
//! names (each service is its own executable, which `rig` finds beside itself), `rig-plot`
//! (`rig test` draws plot.png with it), `rig-vcan-check` and `rig-candump`, as static release
//! builds (`RUSTFLAGS=-Ctarget-feature=+crt-static PKG_CONFIG_ALL_STATIC=1 cargo build
//! --release --target x86_64-unknown-linux-gnu`: a no-op when they are fresh; `--target` keeps the static
//! artifacts and the flag away from the ordinary build and from build scripts; debug builds
//! take ~4 min per set run under TCG). If the VM assets are missing, it runs `bash
//! tools/can-vm/setup.sh target/vm` (idempotent; it downloads QEMU and the Debian kernel
//! and unpacks them there, installing nothing and needing no root). When either fails, or the VM cannot start, these tests fail and say
//! why; they never skip.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

use rig_analysis::sim::Simulation;
use rig_analysis::summary::Summary;
use rig_can::rig::{ValveCommand, drive_mode};
use rig_can::{CanFrame, RigCanMap, RigMessage};
use rig_config::ConfigSource;
use rig_config::scenario::Scenario;
use rig_msgs::ValveState;
use rig_msgs::{SensorFrame, status};
use rig_recording::Recording;
use rig_tick::FailSafe;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
/// The harness: setup.sh, mkinitrd.sh, run-vm.sh and the guest script (its README says how).
const HARNESS: &str = "tools/can-vm";
const GUEST_SCRIPT: &str = "tools/can-vm/guest/can-tests.sh";
const SETUP_HINT: &str = "run `bash tools/can-vm/setup.sh target/vm` (unpacks QEMU and the \
                          Debian kernel there; this test runs it itself when they are missing)";

/// The set the guest script runs (in variants): every binary it names goes into the guest.
const GUEST_SET: &str = "config/sets/offline-vcan.toml";
/// Binaries on the guest's PATH besides the set's: the supervisor, its plotting tool (plot.png;
/// `rig test` fails without it), and the guest script's own tools.
const GUEST_TOOLS: &[&str] = &["rig", "rig-plot", "rig-vcan-check", "rig-candump"];
/// The guest's binaries are static (glibc static-pie: no musl target is installed), so the
/// image needs no shared libraries; built for this target so that the flag reaches neither
/// the ordinary build's artifacts nor build scripts and proc macros.
const GUEST_TARGET: &str = "x86_64-unknown-linux-gnu";
const STATIC_RUSTFLAGS: &str = "-C target-feature=+crt-static";

/// Host files the guest needs: the repository's config (sets, scenarios, rig.dbc) in the
/// work directory the script runs the set from, and fonts for plot.png (left out, with a
/// note, where the host has none).
const GUEST_FILES: &[(&str, &str, bool)] = &[
    ("config", "/rig/work/config", true),
    ("/etc/fonts", "/etc/fonts", false),
    (
        "/usr/share/fonts/truetype/dejavu",
        "/usr/share/fonts/truetype/dejavu",
        false,
    ),
];

/// Checks the guest must report as ok besides rig-vcan-check's own selftest checks.
const EXPECTED_SCRIPT_CHECKS: &[&str] = &[
    "vcan.bench",
    "can.abs_stop",
    "can.faults",
    "can.realtime",
    "can.stale_command",
];

/// The guest's clock counts its instructions (1 ns each) while it runs, so a host busy with
/// other builds slows the guest in wall time but not in guest time: the realtime runs see no
/// scheduling gaps of the host (tools/can-vm/README.md).
const GUEST_ICOUNT: &str = "shift=0,sleep=on";
/// Guest size: one vCPU, because cross-vCPU wake-ups under TCG cost ~2 ms each
/// (tools/can-vm/README.md).
const GUEST_SMP: &str = "1";
const GUEST_MEM_MB: &str = "1024";
/// The guest takes ~80 s of wall time on an idle host and ~170 s next to three busy loops;
/// room for a host busier still.
const GUEST_TIMEOUT_S: &str = "900";
/// Frames per vcan bench phase (the raw baseline next to the I/O process's figures).
/// Unknown `KEY=VALUE` kernel arguments reach the guest's /init as environment variables.
const GUEST_ENV: &str = "RIG_VCAN_BENCH_FRAMES=20000";

// The fault script of the `faults` run (the guest script passes these to rig-can-peer).
/// `--drop-daq-every`: the DAQ sends none of its three TPDOs at ticks 500, 1000, ...
const DROP_DAQ_EVERY: u64 = 500;
/// `--error-frame-at-tick`: an error frame after these ticks' TPDOs (read in tick K+1).
const ERROR_FRAME_AT: [u64; 2] = [1234, 2345];
/// `--unknown-id-at-tick`: a frame with an identifier the map lacks (read in tick K+1).
const UNKNOWN_ID_AT: u64 = 1700;
/// `--wrong-dlc-at-tick`: tick K's DAQ TPDO2 one byte short.
const WRONG_DLC_AT: u64 = 1800;
/// `--out-of-range-at-tick`: tick K's DAQ TPDO2 with a brake pressure beyond its range.
const OUT_OF_RANGE_AT: u64 = 2100;

#[derive(Debug)]
struct GuestRun {
    run_vm_status: Option<i32>,
    run_vm_stderr: String,
    console: String,
    /// Check name -> `None` for ok, `Some(reason)` for FAIL.
    checks: BTreeMap<String, Option<String>>,
    bench_json: Vec<String>,
    /// The guest's `$RIG_OUT`, unpacked.
    extracted: PathBuf,
    /// Where the image, the console log and `extracted` are; kept after the run.
    dir: PathBuf,
}

impl GuestRun {
    fn failure_context(&self) -> String {
        let tail: Vec<&str> = self.console.lines().rev().take(40).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        format!(
            "run-vm.sh exit {:?}; console log, image and the guest's files in {}\n\
             --- run-vm.sh stderr ---\n{}\n--- console (last 40 lines) ---\n{}",
            self.run_vm_status,
            self.dir.display(),
            self.run_vm_stderr.trim_end(),
            tail.join("\n")
        )
    }

    /// Panics unless the guest reported `name` as ok: the files of a failed run say little.
    fn require_check(&self, name: &str) {
        match self.checks.get(name) {
            Some(None) => {}
            Some(Some(why)) => panic!("guest check {name}: {why}\n{}", self.failure_context()),
            None => panic!(
                "guest check {name} not reported\n{}",
                self.failure_context()
            ),
        }
    }

    /// A file the guest wrote under `$RIG_OUT`.
    fn out_path(&self, relative: &str) -> PathBuf {
        self.extracted.join(relative)
    }

    fn json(&self, relative: &str) -> serde_json::Value {
        let path = self.out_path(relative);
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{}: {e}\n{}", path.display(), self.failure_context()));
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }

    fn recording(&self, run: &str) -> Recording {
        let path = self.out_path(&format!("{run}/recording.mcap"));
        Recording::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }

    /// The BENCH_JSON line whose `bench` key is `name`.
    fn bench(&self, name: &str) -> serde_json::Value {
        self.bench_json
            .iter()
            .filter_map(|line| serde_json::from_str::<serde_json::Value>(line).ok())
            .find(|v| v["bench"] == name)
            .unwrap_or_else(|| {
                panic!(
                    "no BENCH_JSON with bench {name:?} in {:?}\n{}",
                    self.bench_json,
                    self.failure_context()
                )
            })
    }
}

fn vm_dir() -> PathBuf {
    std::env::var_os("RIG_VM_DIR").map_or_else(|| Path::new(ROOT).join("target/vm"), PathBuf::from)
}

fn missing_assets() -> Vec<String> {
    let dir = vm_dir();
    ["vmlinux", "busybox", "modules/ORDER", "KERNEL"]
        .iter()
        .map(|f| dir.join(f))
        .filter(|p| !p.exists())
        .map(|p| p.display().to_string())
        .collect()
}

/// The QEMU that setup.sh unpacked into the VM directory.
fn qemu() -> PathBuf {
    vm_dir().join("qemu/qemu-system-x86_64")
}

fn qemu_runs() -> bool {
    Command::new(qemu())
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Runs `tools/can-vm/setup.sh` when the assets or QEMU are missing; fails saying what is wrong.
fn ensure_vm_assets() -> Result<(), String> {
    let missing = missing_assets();
    if missing.is_empty() && qemu_runs() {
        return Ok(());
    }
    let why = if missing.is_empty() {
        format!("{} cannot run", qemu().display())
    } else {
        format!("VM assets missing: {}", missing.join(", "))
    };
    eprintln!(
        "can_vm: {why}; running `bash {HARNESS}/setup.sh {}` (unpacks QEMU and the kernel)",
        vm_dir().display()
    );
    let status = Command::new("bash")
        .current_dir(ROOT)
        .arg(format!("{HARNESS}/setup.sh"))
        .arg(vm_dir())
        .stdout(Stdio::inherit())
        .stderr(Stdio::inherit())
        .status()
        .map_err(|e| format!("{why}, and {HARNESS}/setup.sh could not start: {e}; {SETUP_HINT}"))?;
    if !status.success() {
        return Err(format!(
            "{why}, and `bash {HARNESS}/setup.sh {}` failed ({status}); its output is above",
            vm_dir().display()
        ));
    }
    let missing = missing_assets();
    if !missing.is_empty() {
        return Err(format!(
            "{HARNESS}/setup.sh succeeded but these are still missing: {}",
            missing.join(", ")
        ));
    }
    if !qemu_runs() {
        return Err(format!(
            "{HARNESS}/setup.sh succeeded but {} cannot run; {SETUP_HINT}",
            qemu().display()
        ));
    }
    Ok(())
}

/// The guest's binaries: [`GUEST_TOOLS`] and every binary [`GUEST_SET`] names.
fn guest_bins() -> Result<Vec<String>, String> {
    let set = rig_supervisor::set::ProcessSet::load(&Path::new(ROOT).join(GUEST_SET))
        .map_err(|e| format!("{GUEST_SET}: {e}"))?;
    // The set's controllers are left out: only `rig ctl swap-abs` starts them.
    let mut bins: Vec<String> = GUEST_TOOLS.iter().map(|b| (*b).to_owned()).collect();
    for p in &set.processes {
        if p.binary.contains('/') {
            return Err(format!(
                "{GUEST_SET}: process {} names a path ({}); the guest has only the workspace's \
                 binaries",
                p.name, p.binary
            ));
        }
        if !bins.contains(&p.binary) {
            bins.push(p.binary.clone());
        }
    }
    Ok(bins)
}

/// Builds the guest's binaries static in release (the guest cannot afford debug builds) and
/// returns their paths as cargo reports them, wherever the target directory is.
fn build_release() -> Result<BTreeMap<String, PathBuf>, String> {
    let bins = guest_bins()?;
    let cargo = env!("CARGO");
    // Whatever RUSTFLAGS the caller set, plus static linking.
    let rustflags = match std::env::var("RUSTFLAGS") {
        Ok(flags) if !flags.trim().is_empty() => format!("{flags} {STATIC_RUSTFLAGS}"),
        _ => STATIC_RUSTFLAGS.to_owned(),
    };
    let mut command = Command::new(cargo);
    command
        .current_dir(ROOT)
        .env("RUSTFLAGS", &rustflags)
        // rig-plot's fontconfig and freetype, linked statically with what they need
        // (expat, libpng, zlib, brotli): pkg-config --static.
        .env("PKG_CONFIG_ALL_STATIC", "1")
        .args([
            "build",
            "--release",
            "--target",
            GUEST_TARGET,
            "--message-format=json-render-diagnostics",
        ]);
    for bin in &bins {
        command.args(["--bin", bin]);
    }
    let shown = format!(
        "RUSTFLAGS='{rustflags}' PKG_CONFIG_ALL_STATIC=1 cargo build --release --target \
         {GUEST_TARGET} --bin {}",
        bins.join(" --bin ")
    );
    eprintln!("can_vm: {shown} (in {ROOT}; a no-op when fresh)");
    let out = command
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .output()
        .map_err(|e| format!("could not run {cargo} build --release: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "`{shown}` failed ({}); the compiler's messages are above",
            out.status
        ));
    }
    let mut paths = BTreeMap::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let Ok(msg) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        if msg["reason"] != "compiler-artifact" {
            continue;
        }
        if let (Some(name), Some(exe)) =
            (msg["target"]["name"].as_str(), msg["executable"].as_str())
            && bins.iter().any(|b| b == name)
        {
            paths.insert(name.to_owned(), PathBuf::from(exe));
        }
    }
    let missing: Vec<&String> = bins.iter().filter(|b| !paths.contains_key(*b)).collect();
    if !missing.is_empty() {
        return Err(format!("`{shown}` reported no executable for {missing:?}"));
    }
    Ok(paths)
}

fn boot() -> Result<GuestRun, String> {
    let bins = build_release()?;
    ensure_vm_assets()?;
    // Kept after the run (and replaced by the next one), so a failure can be looked into.
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("can-vm");
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|e| format!("clearing {}: {e}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    // lz4: the cheapest for the guest to unpack under TCG (tools/can-vm/README.md).
    let image = dir.join("can-tests.cpio.lz4");
    let extracted = dir.join("out");

    let mut mkinitrd = Command::new("bash");
    mkinitrd
        .current_dir(ROOT)
        .arg(format!("{HARNESS}/mkinitrd.sh"))
        .arg(&image)
        .args(["--script", GUEST_SCRIPT])
        .arg("--vm-dir")
        .arg(vm_dir());
    for path in bins.values() {
        mkinitrd.arg("--bin").arg(path);
    }
    for (host, guest, required) in GUEST_FILES {
        if Path::new(ROOT).join(host).exists() {
            mkinitrd.arg("--file").arg(format!("{host}:{guest}"));
        } else if *required {
            return Err(format!("{host} is missing: the guest needs it at {guest}"));
        } else {
            eprintln!("can_vm: {host} does not exist here; the guest's plot.png has no text");
        }
    }
    let packed = mkinitrd
        .output()
        .map_err(|e| format!("run mkinitrd.sh: {e}"))?;
    if !packed.status.success() {
        return Err(format!(
            "{HARNESS}/mkinitrd.sh failed: {}",
            String::from_utf8_lossy(&packed.stderr)
        ));
    }
    eprintln!(
        "can_vm: {}",
        String::from_utf8_lossy(&packed.stderr).trim_end()
    );

    let log = dir.join("console.log");
    let ran = Command::new("bash")
        .current_dir(ROOT)
        .arg(format!("{HARNESS}/run-vm.sh"))
        .arg(&image)
        .args([
            "--smp",
            GUEST_SMP,
            "--mem",
            GUEST_MEM_MB,
            "--timeout",
            GUEST_TIMEOUT_S,
            "--icount",
            GUEST_ICOUNT,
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
    for line in console.lines().filter(|l| l.starts_with("guest: ")) {
        eprintln!("can_vm: {line}");
    }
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
        dir,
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

/// One line of `rig-candump` (candump -L): `(sec.usec) iface ID#DATA`; error frames carry
/// CAN_ERR_FLAG in an 8-digit id, extended frames an 8-digit id, standard ones 3 digits.
fn parse_candump_line(line: &str) -> Option<CanFrame> {
    const CAN_ERR_FLAG: u32 = 0x2000_0000;
    let mut fields = line.split_whitespace();
    let stamp = fields.next()?;
    if !(stamp.starts_with('(') && stamp.ends_with(')')) {
        return None;
    }
    let _iface = fields.next()?;
    let (id, data) = fields.next()?.split_once('#')?;
    let value = u32::from_str_radix(id, 16).ok()?;
    if data.starts_with('R') || data.len() % 2 != 0 || data.len() > 16 {
        return None;
    }
    let mut bytes = [0u8; 8];
    for (i, b) in bytes.iter_mut().enumerate().take(data.len() / 2) {
        *b = u8::from_str_radix(data.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    let dlc = (data.len() / 2) as u8;
    match id.len() {
        3 => Some(CanFrame::with_dlc(value, false, dlc, bytes)),
        8 if value & CAN_ERR_FLAG != 0 => Some(CanFrame::error(value & !CAN_ERR_FLAG, bytes)),
        8 => Some(CanFrame::with_dlc(value, true, dlc, bytes)),
        _ => None,
    }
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

fn rig_map() -> RigCanMap {
    RigCanMap::from_dbc_file(&Path::new(ROOT).join("config/rig.dbc")).expect("config/rig.dbc")
}

/// The plant run of a scenario in process (lockstep, no CAN): the reference.
fn plant_run(scenario: &str) -> serde_json::Value {
    let scenario =
        Scenario::load(format!("{ROOT}/config/scenarios/{scenario}.toml")).expect("scenario");
    let source = ConfigSource::read(format!("{ROOT}/config/rig.toml")).expect("config");
    let config = scenario.rig_config(&source, &[]).expect("valid");
    let records = Simulation::new(config.clone(), &scenario).run(|_, _| {});
    serde_json::to_value(Summary::from_records(&records, &config, &scenario)).expect("summary")
}

fn rate_hz(scenario: &str) -> f64 {
    let scenario =
        Scenario::load(format!("{ROOT}/config/scenarios/{scenario}.toml")).expect("scenario");
    let source = ConfigSource::read(format!("{ROOT}/config/rig.toml")).expect("config");
    scenario
        .rig_config(&source, &[])
        .expect("valid")
        .emulation
        .rate_hz
}

fn f64_of(v: &serde_json::Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"))
}

fn u64_of(v: &serde_json::Value, what: &str) -> u64 {
    v.as_u64()
        .unwrap_or_else(|| panic!("{what} is not a count: {v}"))
}

/// Sensor frames by tick; panics on a duplicate tick.
fn frames_by_tick(recording: &Recording) -> BTreeMap<u64, SensorFrame> {
    let mut frames = BTreeMap::new();
    for f in &recording.sensor {
        assert!(
            frames.insert(f.tick, *f).is_none(),
            "two sensor frames for tick {}",
            f.tick
        );
    }
    frames
}

/// The DAQ's fields of a frame, as bits (a held value is the same f64, bit for bit).
fn daq_fields(f: &SensorFrame) -> [u64; 5] {
    [
        f.load_cell_force_n.to_bits(),
        f.wheel_speed_rad_per_s.to_bits(),
        f.drum_speed_m_per_s.to_bits(),
        f.brake_pressure_bar.to_bits(),
        f.drum_distance_m.to_bits(),
    ]
}

fn degraded_ticks(frames: &BTreeMap<u64, SensorFrame>) -> BTreeSet<u64> {
    frames
        .values()
        .filter(|f| f.status & status::DEGRADED != 0)
        .map(|f| f.tick)
        .collect()
}

fn fault_run_drop_ticks(frames: &BTreeMap<u64, SensorFrame>) -> BTreeSet<u64> {
    frames
        .keys()
        .copied()
        .filter(|k| *k > 0 && k.is_multiple_of(DROP_DAQ_EVERY))
        .collect()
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

/// rig-vcan-check's own line: the raw vcan figures, the baseline for the I/O process's.
fn vcan_bench(run: &GuestRun) -> (String, serde_json::Value) {
    run.bench_json
        .iter()
        .find_map(|line| {
            let v: serde_json::Value = serde_json::from_str(line).ok()?;
            (v["interface"] == "vcan0").then(|| (line.clone(), v))
        })
        .unwrap_or_else(|| {
            panic!(
                "no rig-vcan-check BENCH_JSON in {:?}\n{}",
                run.bench_json,
                run.failure_context()
            )
        })
}

#[test]
fn the_vcan_bench_in_the_guest_reports_positive_frame_rates() {
    let (_, v) = vcan_bench(guest());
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
    let path = run.out_path("vcan-bench.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}\n{}", path.display(), run.failure_context()));
    let (line, _) = vcan_bench(run);
    assert_eq!(
        text.trim_end(),
        line,
        "the extracted file differs from what the guest printed"
    );
}

/// The full set over vcan0 in lockstep against the plant run of the same scenario in process.
///
/// Tolerances, and why: the only difference between the two runs is the CAN map's
/// quantisation of every sensor value and command (wheel speed 1e-4 rad/s, load cell 1 mN,
/// drum speed 1 um/s, drum distance 1 um, pressure 0.01 bar, velocity reference 0.1 um/s).
/// The ABS controller's valve decisions are thresholds on those values, so a decision can move
/// by a tick, which moves the stop a little:
/// - stopping distance within 0.1 % (36 mm of 36.5 m; one tick at 100 km/h is 28 mm),
/// - stop time within 5 ms (5 ticks), ticks within 5,
/// - the same wheel-lock verdict (no lock above the cutoff speed),
/// - no safety trip, no safe state, recording complete, no deadline miss (lockstep), and
///   no frame missing, late or faulty on the bus (rig-io's window is 1 s here).
#[test]
fn the_full_set_runs_an_abs_stop_over_socketcan_within_the_plant_run_tolerances() {
    let run = guest();
    run.require_check("can.abs_stop");
    let got = run.json("abs-stop/summary.json");
    let want = plant_run("abs-stop");

    let distance = f64_of(&got["stopping_distance_m"], "stopping_distance_m");
    let distance_ref = f64_of(
        &want["stopping_distance_m"],
        "reference stopping_distance_m",
    );
    assert!(
        (distance - distance_ref).abs() <= 1e-3 * distance_ref,
        "stopping distance {distance} m over CAN vs {distance_ref} m in the plant run"
    );
    let stop = f64_of(&got["stop_time_s"], "stop_time_s");
    let stop_ref = f64_of(&want["stop_time_s"], "reference stop_time_s");
    assert!(
        (stop - stop_ref).abs() <= 0.005 + 1e-9,
        "stop time {stop} s over CAN vs {stop_ref} s"
    );
    assert_eq!(
        got["wheel_locked_above_cutoff"], want["wheel_locked_above_cutoff"],
        "wheel-lock verdict"
    );
    assert_eq!(
        got["wheel_locked_above_cutoff"], false,
        "ABS keeps the wheel turning"
    );
    let ticks = u64_of(&got["ticks"], "ticks");
    let ticks_ref = u64_of(&want["ticks"], "reference ticks");
    assert!(
        ticks.abs_diff(ticks_ref) <= 5,
        "{ticks} ticks over CAN vs {ticks_ref}"
    );
    assert_eq!(got["clock"], "lockstep");
    assert!(got["safety_trip"].is_null(), "trip: {}", got["safety_trip"]);
    assert!(
        got["safe_stop"].is_null(),
        "safe stop: {}",
        got["safe_stop"]
    );
    assert_eq!(got["recording_complete"], true);
    assert_eq!(got["deadline_misses"], 0);

    let io = run.json("abs-stop/io-stats.json");
    let can = &io["can"];
    assert_eq!(can["degraded_ticks"], 0, "{can}");
    assert_eq!(can["late_frames"], 0, "{can}");
    for (name, count) in can["missing"].as_object().expect("missing per message") {
        assert_eq!(count, 0, "{name} missing in {can}");
    }
    for (kind, count) in can["bus_faults"].as_object().expect("faults by kind") {
        assert_eq!(count, 0, "{kind} faults in {can}");
    }
    assert!(io["safe_state_at"].is_null(), "{io}");
    let peer = run.json("abs-stop/peer-stats.json");
    assert_eq!(peer["stale_drive_commands"], 0, "{peer}");
    assert_eq!(peer["stale_valve_commands"], 0, "{peer}");

    // Every tick's frame is in the recording, each from rig-io (no SIMULATED bit: that is
    // the plant process's), none degraded or safe, the last one ending the run.
    let recording = run.recording("abs-stop");
    let frames = frames_by_tick(&recording);
    let want_ticks: Vec<u64> = (0..=ticks).collect();
    assert_eq!(
        frames.keys().copied().collect::<Vec<_>>(),
        want_ticks,
        "one sensor frame per tick 0..={ticks}"
    );
    for f in frames.values() {
        assert_eq!(
            f.status & status::SIMULATED,
            0,
            "tick {}: SIMULATED",
            f.tick
        );
        assert_eq!(
            f.status & (status::DEGRADED | status::SAFE_STATE),
            0,
            "tick {}: status {:#x}",
            f.tick,
            f.status
        );
        assert!(
            f.load_cell_force_n.is_finite() && f.wheel_speed_rad_per_s.is_finite(),
            "tick {}: {f:?}",
            f.tick
        );
    }
    assert_ne!(frames[&ticks].status & status::RUN_COMPLETE, 0);
    let commanded: BTreeSet<u64> = recording.actuator.iter().map(|a| a.tick).collect();
    assert!(
        (0..ticks).all(|k| commanded.contains(&k)),
        "an actuator command for every tick"
    );
    eprintln!(
        "can_vm: abs-stop over vcan: {distance} m, {stop} s, {ticks} ticks; plant run \
         {distance_ref} m, {stop_ref} s, {ticks_ref} ticks"
    );
}

/// The `faults` run (lockstep, rig-io's window 250 ms: long enough that no frame that is on
/// time misses it under TCG, short enough that the ten or so missing ones cost little).
#[test]
fn every_injected_bus_fault_is_counted_by_kind_and_marks_the_tick_that_reads_it_degraded() {
    let run = guest();
    run.require_check("can.faults");
    let summary = run.json("faults/summary.json");
    assert!(
        summary["safety_trip"].is_null(),
        "the faults do not trip the watchdog: {}",
        summary["safety_trip"]
    );
    assert_eq!(summary["recording_complete"], true);
    let io = run.json("faults/io-stats.json");
    let can = &io["can"];
    let faults = &can["bus_faults"];
    assert_eq!(
        faults["error_frame"],
        ERROR_FRAME_AT.len(),
        "error frames: {faults}"
    );
    assert_eq!(faults["unknown_id"], 1, "{faults}");
    assert_eq!(faults["wrong_dlc"], 1, "{faults}");
    assert_eq!(faults["out_of_range"], 1, "{faults}");
    assert_eq!(faults["bus_off"], 0, "{faults}");
    assert!(
        can["link_cause"].is_null() && io["safe_state_at"].is_null(),
        "no fault here puts the I/O in its safe state: {io}"
    );

    let frames = frames_by_tick(&run.recording("faults"));
    let degraded = degraded_ticks(&frames);
    // An error frame or unknown id after tick K's frames is read in tick K+1.
    for k in ERROR_FRAME_AT.iter().chain([&UNKNOWN_ID_AT]) {
        assert!(
            degraded.contains(&(k + 1)),
            "the fault sent after tick {k} marks tick {} degraded; degraded: {degraded:?}",
            k + 1
        );
    }
    // A spoiled DAQ TPDO2 is not used: its two fields are held from the tick before.
    for k in [WRONG_DLC_AT, OUT_OF_RANGE_AT] {
        assert!(degraded.contains(&k), "tick {k}; degraded: {degraded:?}");
        let (f, prev) = (frames[&k], frames[&(k - 1)]);
        assert_eq!(
            (
                f.drum_speed_m_per_s.to_bits(),
                f.brake_pressure_bar.to_bits()
            ),
            (
                prev.drum_speed_m_per_s.to_bits(),
                prev.brake_pressure_bar.to_bits()
            ),
            "tick {k}: drum speed and pressure held from tick {}",
            k - 1
        );
        assert!(
            f.brake_pressure_bar.is_finite() && f.brake_pressure_bar < 400.0,
            "tick {k}: the out-of-range raw value was not used: {} bar",
            f.brake_pressure_bar
        );
    }
    let mut expected = fault_run_drop_ticks(&frames);
    expected.extend(ERROR_FRAME_AT.iter().map(|k| k + 1));
    expected.extend([UNKNOWN_ID_AT + 1, WRONG_DLC_AT, OUT_OF_RANGE_AT]);
    assert_eq!(
        degraded, expected,
        "exactly the faulty ticks are degraded (late frames: {})",
        can["late_frames"]
    );
    assert_eq!(
        u64_of(&can["degraded_ticks"], "degraded_ticks"),
        degraded.len() as u64,
        "rig-io's count is the recording's"
    );
}

/// The `faults` run's DAQ drops: held, not invented (no NaN, no extrapolation), and marked.
#[test]
fn a_missing_daq_frame_is_held_from_the_previous_tick_marked_degraded_and_counted() {
    let run = guest();
    run.require_check("can.faults");
    let frames = frames_by_tick(&run.recording("faults"));
    let drops = fault_run_drop_ticks(&frames);
    assert!(drops.len() >= 5, "the run spans several drops: {drops:?}");
    let io = run.json("faults/io-stats.json");
    let missing = &io["can"]["missing"];
    assert_eq!(
        io["can"]["late_frames"], 0,
        "a frame came after the 250 ms window: the guest stalled (rerun on a quieter host)"
    );
    let n = drops.len() as u64;
    assert_eq!(missing["daq_tpdo1"], n, "{missing}");
    assert_eq!(missing["daq_tpdo3"], n, "{missing}");
    // TPDO2 also went missing where the wrong-DLC and out-of-range frames were rejected.
    assert_eq!(missing["daq_tpdo2"], n + 2, "{missing}");
    assert_eq!(missing["drive_tpdo1"], 0, "{missing}");
    assert_eq!(missing["drive_tpdo2"], 0, "{missing}");
    let peer = run.json("faults/peer-stats.json");
    assert_eq!(
        u64_of(&peer["faults_injected"], "faults_injected"),
        3 * n + 5,
        "the peer held back three TPDOs per drop, plus five single faults: {peer}"
    );

    let mut frozen_while_moving = 0;
    for k in &drops {
        let (f, prev) = (frames[k], frames[&(k - 1)]);
        assert_ne!(f.status & status::DEGRADED, 0, "tick {k} not degraded");
        assert_eq!(
            daq_fields(&f),
            daq_fields(&prev),
            "tick {k}: the DAQ's values are the previous tick's, not invented: {f:?} vs {prev:?}"
        );
        assert!(
            f.actuator_position_m.is_finite() && f.actuator_velocity_m_per_s.is_finite(),
            "tick {k}: the drive's frames still came"
        );
        if prev.drum_speed_m_per_s > 0.1 {
            frozen_while_moving += 1;
            // The tick after a drop has fresh values again: the drum moved on.
            let next = frames[&(k + 1)];
            assert!(
                next.drum_distance_m > f.drum_distance_m,
                "tick {}: drum distance {} after the held {}",
                k + 1,
                next.drum_distance_m,
                f.drum_distance_m
            );
        }
    }
    assert!(
        frozen_while_moving >= 2,
        "some drops fall while the drum turns, where a held distance shows"
    );
    let summary = run.json("faults/summary.json");
    assert_eq!(summary["recording_complete"], true, "the run completes");
    assert!(
        summary["stopping_distance_m"]
            .as_f64()
            .is_some_and(f64::is_finite)
    );
}

/// A tick of the stale-command run's bus log: what rig-io sent for it.
#[derive(Debug, Default)]
struct TickOnBus {
    valves: Vec<ValveCommand>,
    drive: Vec<(u8, f64)>,
}

/// The `stale-command` run (realtime): emulator and watchdog SIGSTOPped once the braking phase
/// is on the bus, until the e-stop is, so neither a command nor a safety state comes and no
/// other process can decide for rig-io.
#[test]
fn a_stale_actuator_command_puts_rig_io_in_its_safe_state_on_its_own_and_raises_the_e_stop_on_the_bus()
 {
    let run = guest();
    run.require_check("can.stale_command");
    let io = run.json("stale-command/io-stats.json");
    let summary = run.json("stale-command/summary.json");
    assert_eq!(
        io["safe_state_cause"], "stale_actuator_command",
        "with emulator and watchdog stopped, the I/O's tick owner decides alone: {io}; \
         trip: {}",
        summary["safety_trip"]
    );
    assert!(io["can"]["link_cause"].is_null(), "{io}");
    let safe_at = u64_of(&io["safe_state_at"], "safe_state_at");

    // The cause: no actuator command for more than the fail-safe's limit.
    let recording = run.recording("stale-command");
    let limit = FailSafe::realtime(rate_hz("abs-stop")).max_command_age_ticks;
    let last_command = recording
        .actuator
        .iter()
        .map(|a| a.tick)
        .filter(|t| *t < safe_at)
        .max()
        .expect("commands before the safe state");
    assert_eq!(
        safe_at,
        last_command + limit + 1,
        "safe state the first tick the newest command ({last_command}) is older than {limit} ticks"
    );
    let frames = frames_by_tick(&recording);
    let last = *frames.keys().last().expect("frames");
    assert!(
        safe_at + 100 < last,
        "the safe state came mid-run ({safe_at} of {last})"
    );
    for f in frames.values() {
        // Frame `safe_at` went out before the check that found the command stale.
        let safe = f.status & status::SAFE_STATE != 0;
        assert_eq!(
            safe,
            f.tick > safe_at,
            "tick {}: SAFE_STATE {safe}, safe state entered at {safe_at}",
            f.tick
        );
    }
    assert_ne!(
        frames[&last].status & status::RUN_COMPLETE,
        0,
        "the run completed"
    );

    // On the bus: rig-candump's log of SYNC, NMT and both RPDOs, ticks counted by SYNC.
    let map = rig_map();
    let path = run.out_path("stale-command/candump.log");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut ticks: BTreeMap<u64, TickOnBus> = BTreeMap::new();
    let mut syncs = 0u64;
    let mut lines = 0u64;
    for line in text.lines() {
        lines += 1;
        let frame = parse_candump_line(line).unwrap_or_else(|| panic!("bad log line {line:?}"));
        match map.decode(&frame) {
            Ok(RigMessage::Sync { .. }) => syncs += 1,
            Ok(RigMessage::Valves(v)) if syncs > 0 => {
                ticks.entry(syncs - 1).or_default().valves.push(v);
            }
            Ok(RigMessage::DriveCommand(d)) if syncs > 0 => {
                ticks
                    .entry(syncs - 1)
                    .or_default()
                    .drive
                    .push((d.mode, d.target));
            }
            Ok(_) => {}
            Err(fault) => panic!("rig-io sent a bad frame {line:?}: {fault:?}"),
        }
    }
    assert_eq!(
        lines,
        u64_of(&io["can"]["frames_sent"], "frames_sent"),
        "the log has every frame rig-io sent"
    );
    assert_eq!(syncs, last + 1, "one SYNC per tick");
    for (tick, bus) in &ticks {
        let estop: Vec<bool> = bus.valves.iter().map(|v| v.estop).collect();
        if *tick < safe_at {
            assert!(
                estop.iter().all(|e| !e),
                "tick {tick}: e-stop before the safe state"
            );
        } else {
            assert!(
                !estop.is_empty() && estop.iter().all(|e| *e),
                "tick {tick}: every valve frame raises the e-stop from tick {safe_at} on: {:?}",
                bus.valves
            );
            assert!(
                bus.valves
                    .iter()
                    .all(|v| v.valves == ValveState::Dump && v.supply_pressure_bar == 0.0),
                "tick {tick}: the brake released: {:?}",
                bus.valves
            );
        }
    }
    let first_estop = ticks
        .iter()
        .find(|(_, b)| b.valves.iter().any(|v| v.estop))
        .map(|(t, _)| *t);
    assert_eq!(
        first_estop,
        Some(safe_at),
        "the e-stop goes out in the tick the safe state is entered"
    );
    // The drive ramps from its last reference to zero in velocity mode, never away from it.
    let ramp: Vec<f64> = ticks
        .range(safe_at..)
        .flat_map(|(_, b)| b.drive.iter())
        .map(|(mode, target)| {
            assert_eq!(*mode, drive_mode::CYCLIC_SYNC_VELOCITY);
            *target
        })
        .collect();
    assert!(
        ramp.windows(2).all(|w| w[1].abs() <= w[0].abs()),
        "the fail-safe ramp only decelerates: {ramp:?}"
    );
    assert_eq!(ramp.last().copied(), Some(0.0), "the drive is held at last");
    let stopped =
        std::fs::read_to_string(run.out_path("stale-command/stopped.txt")).unwrap_or_default();
    eprintln!(
        "can_vm: stale command: {}; safe state at tick {safe_at} (last command {last_command}), \
         e-stop on the bus from tick {safe_at}",
        stopped.trim().replace('\n', "; ")
    );
}

/// The I/O process's figures from one run: frames on the bus per wall second, CPU per tick,
/// SYNC to sensor frame (rig-io's `--stats-json`).
fn io_figures(bench: &serde_json::Value) -> BTreeMap<&'static str, f64> {
    let io = &bench["io"];
    let can = &io["can"];
    let frames = u64_of(&can["frames_sent"], "frames_sent")
        + u64_of(&can["frames_received"], "frames_received");
    let wall_s = f64_of(&io["wall_s"], "wall_s");
    let ticks = f64_of(&io["ticks"], "ticks");
    let latency = &can["sync_to_frame_us"];
    BTreeMap::from([
        ("frames_per_s", frames as f64 / wall_s),
        ("ticks_per_s", ticks / wall_s),
        (
            "cpu_us_per_tick",
            f64_of(&io["cpu_us_per_tick"], "cpu_us_per_tick"),
        ),
        ("sync_to_frame_p50_us", f64_of(&latency["p50"], "p50")),
        ("sync_to_frame_p99_us", f64_of(&latency["p99"], "p99")),
        ("sync_to_frame_max_us", f64_of(&latency["max"], "max")),
    ])
}

#[test]
fn the_io_benchmark_figures_from_the_guest_are_positive_and_consistent() {
    let run = guest();
    let (_, vcan) = vcan_bench(run);
    for name in ["io_lockstep", "io_realtime"] {
        let bench = run.bench(name);
        let figures = io_figures(&bench);
        for (key, value) in &figures {
            assert!(
                value.is_finite() && *value > 0.0,
                "{name} {key} = {value} in {bench}"
            );
        }
        assert!(
            figures["sync_to_frame_p50_us"] <= figures["sync_to_frame_p99_us"]
                && figures["sync_to_frame_p99_us"] <= figures["sync_to_frame_max_us"] + 1.0,
            "{name}: percentiles in order: {figures:?}"
        );
        let can = &bench["io"]["can"];
        assert_eq!(
            can["sync_to_frame_us"]["count"], can["ticks"],
            "{name}: one SYNC-to-frame time per tick"
        );
        // Eight frames a tick: SYNC and two RPDOs out, five TPDOs in.
        let per_tick = figures["frames_per_s"] / figures["ticks_per_s"];
        assert!(
            (7.5..=8.5).contains(&per_tick),
            "{name}: {per_tick} frames per tick"
        );
        eprintln!(
            "can_vm: BENCH {name}: {:.0} frames/s ({:.0} ticks/s), {:.0} us CPU per tick, \
             SYNC->frame p50 {:.0} us p99 {:.0} us max {:.0} us",
            figures["frames_per_s"],
            figures["ticks_per_s"],
            figures["cpu_us_per_tick"],
            figures["sync_to_frame_p50_us"],
            figures["sync_to_frame_p99_us"],
            figures["sync_to_frame_max_us"],
        );
    }
    eprintln!(
        "can_vm: BENCH raw vcan baseline (rig-vcan-check): {:.0} write+read frames/s, {:.0} \
         round trips/s, {:.0} one-way frames/s",
        f64_of(&vcan["write_read_frames_per_s"], "write_read"),
        f64_of(&vcan["round_trips_per_s"], "round_trips"),
        f64_of(&vcan["one_way_frames_per_s"], "one_way"),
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
        let out = Command::new(rig_testkit::binary("rig-vcan-check"))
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

#[test]
fn candump_log_lines_parse_into_standard_extended_and_error_frames() {
    let f = parse_candump_line("(1797092561.252936) vcan0 203#0000000000000001").expect("frame");
    assert_eq!((f.id, f.extended, f.dlc), (0x203, false, 8));
    assert_eq!(f.data[7], 1);
    let f = parse_candump_line("(1.000001) vcan0 080#01").expect("frame");
    assert_eq!((f.id, f.dlc, f.data[0]), (0x80, 1, 1));
    let f = parse_candump_line("(1.000001) vcan0 12345678#AB").expect("frame");
    assert_eq!((f.id, f.extended), (0x1234_5678, true));
    let f = parse_candump_line("(1.000001) vcan0 20000088#0000000000000000").expect("frame");
    assert_eq!(f.kind, rig_can::FrameKind::Error);
    assert_eq!(f.id, 0x88);
    for bad in [
        "",
        "vcan0 203#00",
        "(1.0) vcan0 203#0",
        "(1.0) vcan0 2033#00",
        "(1.0) vcan0 203#R",
        "(1.0) vcan0 203#000000000000000000",
    ] {
        assert_eq!(parse_candump_line(bad), None, "{bad:?}");
    }
    // What rig-io sends, through the log format and back, decodes as the same message.
    let map = rig_map();
    let valves = ValveCommand {
        valves: ValveState::Dump,
        estop: true,
        dyno_inertia: true,
        supply_pressure_bar: 0.0,
        pressure_demand_bar: None,
        sync_counter: 7,
    };
    let frame = map.encode_valves(&valves).expect("encodes").frame;
    let hex: String = frame.payload().iter().map(|b| format!("{b:02X}")).collect();
    let line = format!("(1.000000) vcan0 {:03X}#{hex}", frame.id);
    let back = parse_candump_line(&line).expect("parses");
    assert_eq!(back, frame);
    assert_eq!(map.decode(&back), Ok(RigMessage::Valves(valves)));
}
