"""The live subscriber and the live view on a realtime run of the rig's set.

Each test starts its own realtime ``rig test`` of abs-stop with the rig PC's
set (``config/sets/rig.toml``: its SCHED_FIFO priorities keep the set on
time while the machine builds), on an iceoryx2 prefix and root of its own.
``tests/python.rs`` runs this file while no other set of its runs.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import List

from conftest import ROOT, Ipc, rig_test
from rigstack import recording
from rigstack.messages import Status

RIG_SET = "config/sets/rig.toml"
HERE = Path(__file__).resolve().parent
#: The console script of ``rigstack.watch``, beside this interpreter.
RIGSTACK_WATCH = os.path.join(os.path.dirname(sys.executable), "rigstack-watch")


def python_client(args: List[str], ipc: Ipc) -> subprocess.Popen:
    """A client of the set on ``ipc``, started before the set: it waits for
    the set's topic to appear."""
    return subprocess.Popen(
        [*args, "--prefix", ipc.prefix, "--root", ipc.root],
        cwd=ROOT,
        env=dict(os.environ, PYTHONDONTWRITEBYTECODE="1"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def realtime_rig(bin_dir: Path, out: Path, ipc: Ipc) -> subprocess.Popen:
    return rig_test(
        bin_dir,
        "abs-stop",
        out,
        ipc,
        "--clock",
        "realtime",
        "--processes",
        RIG_SET,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def finish_run(rig: subprocess.Popen, out: Path):
    """The run's exit code, summary and a context for messages."""
    _, stderr = rig.communicate()
    summary = json.loads((out / "summary.json").read_text())
    context = (
        f"exit {rig.returncode}, trip {summary['safety_trip']}, safe stop "
        f"{summary['safe_stop']}, lost {summary['lost_samples']}, misses "
        f"{summary['deadline_misses']}; stderr: {stderr}"
    )
    return rig.returncode, summary, context


def test_a_python_subscriber_and_the_live_view_get_every_sensor_frame_of_a_realtime_run_in_order(
    bin_dir, ipc, processes, tmp_path
):
    subscriber = python_client([sys.executable, str(HERE / "live_subscriber.py")], ipc)
    watch = python_client([sys.executable, "-m", "rigstack.watch", "--rate-hz", "5"], ipc)
    rig = realtime_rig(bin_dir, tmp_path, ipc)
    processes.extend([subscriber, watch, rig])
    code, summary, context = finish_run(rig, tmp_path)
    sub_out, sub_err = subscriber.communicate()
    watch_out, watch_err = watch.communicate()
    assert ipc.shm_leftovers() == []

    # The set, with two Python readers on its sensor topic, ran as without:
    # no trip, and its own readers lost no frame.
    assert code == 0, context
    assert summary["safety_trip"] is None, context
    assert summary["lost_samples"]["rigstack/sensor"] == 0, f"the set lost frames: {context}"
    frames = recording.read(tmp_path / "recording.mcap")["sensor"]
    recorded = len(frames)
    last_tick = int(frames["tick"][-1])

    assert subscriber.returncode == 0, f"the subscriber: {sub_err}"
    report = json.loads(sub_out)
    print(
        f"python subscriber: {report['received']} of {recorded} frames (ticks "
        f"{report['first_tick']} to {report['last_tick']}), skipped {report['skipped']}; "
        f"the set: lost {summary['lost_samples']}, deadline misses {summary['deadline_misses']}"
    )
    assert report["increasing"] is True, report
    assert report["skipped"] == 0, f"frames missing in between: {report}"
    assert report["last_tick"] == last_tick, report
    assert report["last_run_complete"] is True, report
    assert 0 < report["received"] <= recorded, report
    assert frames["status"][-1] & Status.RUN_COMPLETE

    # The live view followed to the end and said so.
    assert watch.returncode == 0, f"watch: {watch_err}"
    assert f"run complete at tick {last_tick}" in watch_err and " 0 lost" in watch_err, watch_err
    last_line = watch_out.splitlines()[-1]
    assert f"tick: {last_tick} " in last_line, watch_out
    assert "state: run_complete" in last_line, watch_out
    assert "drum speed: " in last_line and "load-cell force: " in last_line, watch_out


def test_the_rigstack_watch_script_finds_a_run_by_its_iceoryx2_config_and_ends_cleanly_on_ctrl_c(
    bin_dir, ipc, processes, tmp_path
):
    rig = realtime_rig(bin_dir, tmp_path, ipc)
    processes.append(rig)
    # The view finds the set by the run's own iceoryx2 config, which the run
    # writes before it starts the set.
    config = tmp_path / "config" / "iceoryx2.toml"
    deadline = time.monotonic() + 120
    while not config.is_file():
        assert rig.poll() is None, f"the run ended before writing {config}: {rig.communicate()}"
        assert time.monotonic() < deadline, f"no {config}"
        time.sleep(0.01)
    watch = subprocess.Popen(
        [RIGSTACK_WATCH, "--rate-hz", "20", "--config", str(config)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    processes.append(watch)
    assert watch.stdout is not None
    # Its first line: it is drawing frames.
    first = watch.stdout.readline()
    assert first.startswith("tick: "), first
    watch.send_signal(signal.SIGINT)
    _, stderr = watch.communicate()
    code, summary, context = finish_run(rig, tmp_path)
    assert ipc.shm_leftovers() == []

    assert watch.returncode == 130, stderr
    assert "rigstack.watch: interrupted" in stderr, stderr
    assert "Traceback" not in stderr, stderr
    assert code == 0, context
    assert summary["safety_trip"] is None, context
