#!/usr/bin/env python3
"""Compares two `rig test` output directories: the physics keys of their
summary.json, and the data topics of their recording.mcap, value for value.

    tools/compare_runs.py BEFORE_DIR AFTER_DIR [--keys-from SIM_SUMMARY.json]

Physics keys are the keys of the in-process runner's summary (`rig-sim
--summary-json`), which `rig test` flattens into its own; without
--keys-from, the keys the two summaries share minus the process set's own
(wall time, processes, latency and the like). Data topics are every topic
but the heartbeats, whose counts and times are wall-clock liveness; a field
only one side's schema has is listed and not compared, and `padding` is
never compared. Exit 0 when nothing differs, 1 otherwise.

Recordings are read as check_mcap.py reads them (ros2msg + cdr), or as JSON
where a channel is (recordings from before the switch to CDR), so that a
run of either format compares with one of the other; a NaN equals a NaN
(and JSON's null, which is how JSON wrote it).

Needs the `mcap` and `mcap-ros2-support` packages
(tools/requirements-test.txt; the tests keep them in target/py:
`target/py/bin/python tools/compare_runs.py ...`)."""

import argparse
import json
import math
import sys
from pathlib import Path

from mcap.reader import make_reader

from check_mcap import TICK_TOPICS, CdrDecoderFactory

DATA_TOPICS = list(TICK_TOPICS)
# Keys of `rig test`'s summary that describe the process set, not the physics.
SET_KEYS = {
    "clock", "mode", "lost_samples", "deadline_misses", "safety_trip", "safe_stop",
    "processes", "deaths", "swaps", "controller_swaps", "shadow_comparison",
    "recording_gaps", "recording_parts", "recording_complete", "command_latency",
    "run_wall_s", "start_wall_s", "real_time_factor", "recording_cost",
    # Why a safe stop, what an earlier run on the prefix left, why rig test
    # failed, why there is no recording.
    "safe_stop_cause", "cleaned_at_start", "error", "no_recording",
    "recording_problem", "log_drops", "test_outcome", "incomplete",
    # When and why the tick owner entered its safe state; who stopped the
    # run before its end.
    "safe_state", "stopped_by",
    # The stability preflight: the analysis of the configuration before the
    # run, not the run's physics.
    "preflight",
    # Where the results came from, and the tick owner's own view of the run
    # (equal to the recording's results when it is complete).
    "sources", "recorded_ticks", "tick_owner",
    # Whether `rig recover` made the summary of a dead run.
    "recovered", "recovered_from",
}


def messages(path):
    out = {t: [] for t in DATA_TOPICS}
    cdr = CdrDecoderFactory()
    decoders = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=DATA_TOPICS):
            if channel.message_encoding == "json":
                out[channel.topic].append(json.loads(message.data))
                continue
            decode = decoders.get(channel.id)
            if decode is None:
                decode = decoders[channel.id] = cdr.decoder_for(channel.message_encoding, schema)
            out[channel.topic].append(decode(message.data))
    return out


def _same(x, y):
    """Equal, or both NaN (JSON wrote a NaN as null)."""
    def nan(v):
        return v is None or (isinstance(v, float) and math.isnan(v))
    return x == y or (nan(x) and nan(y))


def compare_summaries(a, b, keys):
    differ = [k for k in keys if a.get(k) != b.get(k)]
    print(f"summary: {len(keys)} physics keys, {len(differ)} differ" + (f": {differ}" if differ else ""))
    return len(differ)


def compare_recordings(a, b):
    bad = 0
    for topic in DATA_TOPICS:
        xa, xb = a[topic], b[topic]
        if len(xa) != len(xb):
            print(f"{topic}: {len(xa)} vs {len(xb)} messages")
            bad += 1
            continue
        fields_a = set(xa[0]) if xa else set()
        fields_b = set(xb[0]) if xb else set()
        common = sorted((fields_a & fields_b) - {"padding"})
        differ = sum(1 for p, q in zip(xa, xb) if any(not _same(p[k], q[k]) for k in common))
        only = sorted((fields_a ^ fields_b) - {"padding"})
        print(f"{topic}: {len(xa)} messages, {len(common)} fields compared, {differ} differ"
              + (f"; only one side has {only}" if only else ""))
        bad += differ
    return bad


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--keys-from", type=Path, help="a rig-sim --summary-json file")
    args = parser.parse_args()
    sa = json.loads((args.before / "summary.json").read_text())
    sb = json.loads((args.after / "summary.json").read_text())
    if args.keys_from:
        keys = sorted(json.loads(args.keys_from.read_text()))
    else:
        keys = sorted((set(sa) & set(sb)) - SET_KEYS)
    bad = compare_summaries(sa, sb, keys)
    bad += compare_recordings(messages(args.before / "recording.mcap"),
                              messages(args.after / "recording.mcap"))
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
