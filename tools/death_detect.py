#!/usr/bin/env python3
"""How fast the supervisor sees a death: starts `rig test` (lockstep ABS stop),
waits for tick 100 through `rig ctl status --json`, SIGKILLs one process and
times until the supervisor logs "death detected". Wall-clock by nature: a
benchmark for this noisy VM, never a test.

    cargo build --release --bin rig && python3 tools/death_detect.py emulator [RUNS]
"""
import json
import os
import select
import subprocess
import sys
import time

RIG = os.environ.get("RIG", "./target/release/rig")


def one(process, run):
    name = f"dd{os.getpid()}_{run}"
    sock = f"/tmp/{name}.sock"
    env = dict(os.environ, RUST_LOG="warn")
    sup = subprocess.Popen(
        [RIG, "test", "config/scenarios/abs-stop.toml", "--out", f"/tmp/{name}",
         "--ipc-prefix", name + "_", "--ipc-root", f"/tmp/{name}/", "--ctl-socket", sock],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    pid = None
    while pid is None:
        try:
            out = subprocess.run([RIG, "ctl", "--socket", sock, "status", "--json"],
                                 capture_output=True, text=True).stdout
            status = json.loads(out)["status"]
            if status["tick"] > 100:
                pid = next(p["pid"] for p in status["processes"] if p["name"] == process)
        except (ValueError, KeyError, StopIteration):
            time.sleep(0.005)
    fd, seen = sup.stderr.fileno(), b""
    t0 = time.monotonic()
    os.kill(pid, 9)
    while b"death detected" not in seen:
        ready, _, _ = select.select([fd], [], [], 5)
        if not ready:
            return None
        seen += os.read(fd, 65536)
    elapsed_ms = (time.monotonic() - t0) * 1e3
    sup.communicate()
    return elapsed_ms


def main():
    process = sys.argv[1] if len(sys.argv) > 1 else "emulator"
    runs = int(sys.argv[2]) if len(sys.argv) > 2 else 8
    times = sorted(t for t in (one(process, r) for r in range(runs)) if t is not None)
    print(process, "SIGKILL to death detected, ms:", " ".join(f"{t:.1f}" for t in times))


if __name__ == "__main__":
    main()
