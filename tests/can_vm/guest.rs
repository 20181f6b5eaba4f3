//! The guest: its assets, the static build of its binaries, the boot, and what it printed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

use rig_can::CanFrame;
use rig_recording::Recording;

pub(crate) const ROOT: &str = env!("CARGO_MANIFEST_DIR");
/// The harness: setup.sh, mkinitrd.sh, run-vm.sh and the guest script (its README says how).
pub(crate) const HARNESS: &str = "tools/can-vm";
pub(crate) const GUEST_SCRIPT: &str = "tools/can-vm/guest/can-tests.sh";
pub(crate) const SETUP_HINT: &str = "run `bash tools/can-vm/setup.sh target/vm` (unpacks QEMU and the \
                          Debian kernel there; this test runs it itself when they are missing)";

/// The set the guest script runs (in variants): every binary it names goes into the guest.
pub(crate) const GUEST_SET: &str = "config/sets/offline-vcan.toml";
/// Binaries on the guest's PATH besides the set's: the supervisor, its plotting tool (plot.png;
/// `rig test` fails without it), and the guest script's own tools.
pub(crate) const GUEST_TOOLS: &[&str] = &["rig", "rig-plot", "rig-vcan-check", "rig-candump"];
/// The guest's binaries are static (glibc static-pie: no musl target is installed), so the
/// image needs no shared libraries; built for this target so that the flag reaches neither
/// the ordinary build's artifacts nor build scripts and proc macros.
pub(crate) const GUEST_TARGET: &str = "x86_64-unknown-linux-gnu";
pub(crate) const STATIC_RUSTFLAGS: &str = "-C target-feature=+crt-static";

/// Host files the guest needs: the repository's config (sets, scenarios, rig.dbc) in the
/// work directory the script runs the set from (plot.png needs no font of the host's:
/// rig-plot has its own built in).
pub(crate) const GUEST_FILES: &[(&str, &str)] = &[("config", "/rig/work/config")];

/// Checks the guest must report as ok besides rig-vcan-check's own selftest checks.
pub(crate) const EXPECTED_SCRIPT_CHECKS: &[&str] = &[
    "vcan.bench",
    "can.abs_stop",
    "can.faults",
    "can.realtime",
    "can.stale_command",
    "can.stuck_drive",
];

/// The guest's clock counts its instructions (1 ns each) while it runs, so a host busy with
/// other builds slows the guest in wall time but not in guest time: the realtime runs see no
/// scheduling gaps of the host (tools/can-vm/README.md).
pub(crate) const GUEST_ICOUNT: &str = "shift=0,sleep=on";
/// Guest size: one vCPU, because cross-vCPU wake-ups under TCG cost ~2 ms each
/// (tools/can-vm/README.md).
pub(crate) const GUEST_SMP: &str = "1";
pub(crate) const GUEST_MEM_MB: &str = "1024";
/// The guest takes ~80 s of wall time on an idle host and ~170 s next to three busy loops;
/// room for a host busier still.
pub(crate) const GUEST_TIMEOUT_S: &str = "900";
/// Frames per vcan bench phase (the raw baseline next to the I/O process's figures).
/// Unknown `KEY=VALUE` kernel arguments reach the guest's /init as environment variables.
pub(crate) const GUEST_ENV: &str = "RIG_VCAN_BENCH_FRAMES=20000";

// The fault script of the `faults` run (the guest script passes these to rig-can-peer).
/// `--drop-daq-every`: the DAQ sends none of its three TPDOs at ticks 500, 1000, ...
pub(crate) const DROP_DAQ_EVERY: u64 = 500;
/// `--error-frame-at-tick`: an error frame after these ticks' TPDOs (read in tick K+1).
pub(crate) const ERROR_FRAME_AT: [u64; 2] = [1234, 2345];
/// `--unknown-id-at-tick`: a frame with an identifier the map lacks (read in tick K+1).
pub(crate) const UNKNOWN_ID_AT: u64 = 1700;
/// `--wrong-dlc-at-tick`: tick K's DAQ TPDO2 one byte short.
pub(crate) const WRONG_DLC_AT: u64 = 1800;
/// `--out-of-range-at-tick`: tick K's DAQ TPDO2 with a brake pressure beyond its range.
pub(crate) const OUT_OF_RANGE_AT: u64 = 2100;

#[derive(Debug)]
pub(crate) struct GuestRun {
    pub(crate) run_vm_status: Option<i32>,
    pub(crate) run_vm_stderr: String,
    pub(crate) console: String,
    /// Check name -> `None` for ok, `Some(reason)` for FAIL.
    pub(crate) checks: BTreeMap<String, Option<String>>,
    pub(crate) bench_json: Vec<String>,
    /// The guest's `$RIG_OUT`, unpacked.
    pub(crate) extracted: PathBuf,
    /// Where the image, the console log and `extracted` are; kept after the run.
    pub(crate) dir: PathBuf,
}

impl GuestRun {
    pub(crate) fn failure_context(&self) -> String {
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
    pub(crate) fn require_check(&self, name: &str) {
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
    pub(crate) fn out_path(&self, relative: &str) -> PathBuf {
        self.extracted.join(relative)
    }

    pub(crate) fn json(&self, relative: &str) -> serde_json::Value {
        let path = self.out_path(relative);
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{}: {e}\n{}", path.display(), self.failure_context()));
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }

    pub(crate) fn recording(&self, run: &str) -> Recording {
        let path = self.out_path(&format!("{run}/recording.mcap"));
        Recording::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }

    /// The BENCH_JSON line whose `bench` key is `name`.
    pub(crate) fn bench(&self, name: &str) -> serde_json::Value {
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

pub(crate) fn vm_dir() -> PathBuf {
    std::env::var_os("RIG_VM_DIR").map_or_else(|| Path::new(ROOT).join("target/vm"), PathBuf::from)
}

pub(crate) fn missing_assets() -> Vec<String> {
    let dir = vm_dir();
    ["vmlinux", "busybox", "modules/ORDER", "KERNEL"]
        .iter()
        .map(|f| dir.join(f))
        .filter(|p| !p.exists())
        .map(|p| p.display().to_string())
        .collect()
}

/// The QEMU that setup.sh unpacked into the VM directory.
pub(crate) fn qemu() -> PathBuf {
    vm_dir().join("qemu/qemu-system-x86_64")
}

pub(crate) fn qemu_runs() -> bool {
    Command::new(qemu())
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Runs `tools/can-vm/setup.sh` when the assets or QEMU are missing; fails saying what is wrong.
pub(crate) fn ensure_vm_assets() -> Result<(), String> {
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
pub(crate) fn guest_bins() -> Result<Vec<String>, String> {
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
pub(crate) fn build_release() -> Result<BTreeMap<String, PathBuf>, String> {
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
        "RUSTFLAGS='{rustflags}' cargo build --release --target \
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

pub(crate) fn boot() -> Result<GuestRun, String> {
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
    for (host, guest) in GUEST_FILES {
        if !Path::new(ROOT).join(host).exists() {
            return Err(format!("{host} is missing: the guest needs it at {guest}"));
        }
        mkinitrd.arg("--file").arg(format!("{host}:{guest}"));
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
pub(crate) fn parse_checks(console: &str) -> BTreeMap<String, Option<String>> {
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
pub(crate) fn parse_candump_line(line: &str) -> Option<CanFrame> {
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
pub(crate) fn guest() -> &'static GuestRun {
    static RUN: OnceLock<Result<GuestRun, String>> = OnceLock::new();
    match RUN.get_or_init(boot) {
        Ok(run) => run,
        Err(why) => panic!("{why}"),
    }
}

pub(crate) fn expected_checks() -> Vec<&'static str> {
    let mut names = rig_vcan_check::selftest::check_names(true);
    names.extend_from_slice(EXPECTED_SCRIPT_CHECKS);
    names
}
