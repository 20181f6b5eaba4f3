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
//! builds (`RUSTFLAGS=-Ctarget-feature=+crt-static cargo build
//! --release --target x86_64-unknown-linux-gnu`: a no-op when they are fresh; `--target` keeps the static
//! artifacts and the flag away from the ordinary build and from build scripts; debug builds
//! take ~4 min per set run under TCG). If the VM assets are missing, it runs `bash
//! tools/can-vm/setup.sh target/vm` (idempotent; it downloads QEMU and the Debian kernel
//! and unpacks them there, installing nothing and needing no root). When either fails, or
//! the VM cannot start, these tests fail and say why; they never skip.

mod checks;
mod guest;
mod runs;
mod set;
