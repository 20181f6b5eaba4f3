"""``rigstack.recording.read`` against the reader it replaced, on one recording.

The reader before the bulk one decoded message by message in Python
(``python/rigstack/recording.py`` at ``--baseline-rev``, by default the last
commit that had it). Each reader runs in a process of its own, ``--repeat``
times alternately, so that each one's peak RSS is its own and a loaded
machine slows both alike. Prints each run, then the medians, the ratio and
whether both read the same (a digest of every array, log time, gap record
and metadata record).

    target/release/rig test config/scenarios/velocity-mode-settle.toml ... --out /tmp/vms600
    target/py/bin/python python/benchmarks/read_recording.py /tmp/vms600/recording.mcap

Peak RSS is the process's (``ru_maxrss``): the interpreter, numpy and the
readers' imports included; "after imports" is the RSS before reading.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import importlib.util
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from types import ModuleType
from typing import Any, Dict, List

#: The last commit whose reader decoded message by message.
BASELINE_REV = "b2a136f"
ROOT = os.path.normpath(os.path.join(os.path.dirname(__file__), os.pardir, os.pardir))


def _rss_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def _baseline_module(rev: str) -> ModuleType:
    """The reader at ``rev``, as a module of the installed package (it
    imports ``rigstack.messages`` relatively)."""
    source = subprocess.run(
        ["git", "-C", ROOT, "show", f"{rev}:python/rigstack/recording.py"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    import rigstack

    name = "rigstack._recording_baseline"
    spec = importlib.util.spec_from_loader(name, loader=None)
    assert spec is not None
    module = importlib.util.module_from_spec(spec)
    module.__package__ = "rigstack"
    sys.modules[name] = module
    exec(compile(source, f"{rev}:python/rigstack/recording.py", "exec"), module.__dict__)
    rigstack.__dict__.setdefault("_recording_baseline", module)
    return module


def _digest(rec: Any) -> str:
    h = hashlib.sha256()
    for topic in rec.arrays:
        h.update(topic.encode())
        h.update(rec.arrays[topic].tobytes())
        h.update(rec.log_time_ns[topic].tobytes())
    h.update(repr((rec.gaps, rec.logger, rec.metadata, rec.torn, rec.unknown_messages)).encode())
    return h.hexdigest()


def child(reader: str, path: str, rev: str) -> None:
    # What each reader imports counts in "after imports", not in its reading.
    importlib.import_module("numpy")
    if reader == "bulk":
        from rigstack import recording as module
    else:
        importlib.import_module("mcap.stream_reader")
        module = _baseline_module(rev)
    after_imports_kb = _rss_kb()
    started = time.perf_counter()
    rec = module.read(path)
    wall_s = time.perf_counter() - started
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    arrays_bytes = sum(a.nbytes for a in rec.arrays.values()) + sum(
        t.nbytes for t in rec.log_time_ns.values()
    )
    report = dict(
        reader=reader,
        wall_s=wall_s,
        peak_rss_kb=peak_kb,
        after_imports_kb=after_imports_kb,
        arrays_bytes=arrays_bytes,
        messages=sum(len(a) for a in rec.arrays.values()),
        torn=rec.torn,
        digest=_digest(rec),
    )
    json.dump(report, sys.stdout)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recording")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--baseline-rev", default=BASELINE_REV)
    parser.add_argument("--child", choices=["bulk", "per-message"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.recording, args.baseline_rev)
        return 0
    size_mb = os.path.getsize(args.recording) / 1e6
    print(f"{args.recording}: {size_mb:.1f} MB; baseline: {args.baseline_rev}")
    runs: Dict[str, List[Dict[str, Any]]] = {"per-message": [], "bulk": []}
    for _ in range(args.repeat):
        for reader in runs:
            out = subprocess.run(
                [sys.executable, __file__, "--child", reader, args.recording]
                + ["--baseline-rev", args.baseline_rev],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            run = json.loads(out)
            runs[reader].append(run)
            print(
                f"  {reader:>11}: {run['wall_s']:7.3f} s, peak RSS {run['peak_rss_kb'] / 1024:6.0f} MiB"
                f" (after imports {run['after_imports_kb'] / 1024:.0f} MiB)"
            )
    first = runs["bulk"][0]
    arrays_mib = first["arrays_bytes"] / 2**20
    print(f"{first['messages']} messages; arrays and log times: {arrays_mib:.0f} MiB")
    medians = {}
    for reader, rs in runs.items():
        wall = statistics.median(r["wall_s"] for r in rs)
        peak = max(r["peak_rss_kb"] for r in rs) / 1024
        medians[reader] = wall
        print(
            f"{reader:>11}: median {wall:.3f} s, peak RSS {peak:.0f} MiB "
            f"({peak / arrays_mib:.2f}x the arrays)"
        )
    print(f"bulk is {medians['per-message'] / medians['bulk']:.1f}x as fast")
    digests = {r["digest"] for rs in runs.values() for r in rs}
    same = len(digests) == 1
    print("both read the same: " + ("yes" if same else "NO"))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
