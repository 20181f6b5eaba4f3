"""The recording reader on a real run, against the run's own summary and
against a per-message decoding of the same file.

``run_dir`` (conftest) is the directory of a lockstep ``rig test
config/scenarios/abs-stop.toml``: its ``recording.mcap`` and the
``summary.json`` the Rust side computed from it.
"""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from rigstack import messages, recording

EXAMPLES = os.path.join(os.path.dirname(__file__), os.pardir, "examples")


@pytest.fixture(scope="module")
def recording_path(run_dir):
    return os.path.join(run_dir, "recording.mcap")


@pytest.fixture(scope="module")
def summary(run_dir):
    with open(os.path.join(run_dir, "summary.json")) as f:
        return json.load(f)


@pytest.fixture(scope="module")
def rec(run_dir):
    started = time.perf_counter()
    rec = recording.read(os.path.join(run_dir, "recording.mcap"))
    wall_s = time.perf_counter() - started
    messages_read = sum(len(a) for a in rec.arrays.values())
    print(f"\nrigstack.recording.read: {wall_s:.3f} s for {messages_read} messages")
    return rec


def test_the_arrays_give_the_summarys_tick_count_and_stop(rec, summary):
    assert not rec.torn and rec.tail_error is None
    assert summary["test_outcome"] == "completed"
    ticks = rec.ticks()
    assert len(ticks) == summary["ticks"]
    assert np.array_equal(ticks["tick"], np.arange(summary["ticks"]))
    stop = rec.stop()
    assert stop["stopping_distance_m"] == summary["stopping_distance_m"]
    assert stop["stop_time_s"] == summary["stop_time_s"]
    # The sensor frames end with the closing RUN_COMPLETE frame.
    frames = rec["sensor"]
    assert frames["status"][-1] & messages.Status.RUN_COMPLETE
    assert len(frames) == summary["ticks"] + 1
    assert rec.rig_value("wheel.rolling_radius_m") == 0.31
    slip = rec.slip(ticks)
    braking = (ticks["drum_speed_m_per_s"] > 2.0) & (ticks["phase"] == 2)
    assert np.nanmax(slip[braking]) == pytest.approx(summary["max_slip_above_cutoff"], abs=0.02)


def test_each_topic_has_as_many_messages_as_the_logger_recorded(rec):
    assert rec.logger is not None
    for topic, array in rec.arrays.items():
        assert len(array) == int(rec.logger[f"{topic}.messages"]), topic
        assert len(rec.log_time_ns[topic]) == len(array)
    assert rec.unknown_messages == 0
    assert rec.gaps == []
    assert rec.metadata["rigstack.run"]["scenario"].endswith("config/scenarios/abs-stop.toml")


def test_a_topic_reads_as_a_pandas_frame_by_its_short_name(rec):
    frame = rec.frame("emulator")
    assert list(frame.columns) == [
        "tick",
        "time_s",
        "position_m",
        "velocity_m_per_s",
        "load_transfer_n",
        "drum_decel_m_per_s2",
        "log_time_ns",
    ]
    assert len(frame) == len(rec["rigstack/emulator"])
    assert (frame["tick"].diff().dropna() == 1).all()
    ticks = rec.ticks_frame()
    assert len(ticks) == len(rec.ticks())


def test_a_torn_file_reads_up_to_its_cut(rec, run_dir, tmp_path):
    full = os.path.join(run_dir, "recording.mcap")
    data = open(full, "rb").read()
    cut = tmp_path / "torn.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    torn = recording.read(str(cut))
    assert torn.torn
    assert torn.tail_error is not None
    assert torn.logger is None, "the closing record is past the cut"
    n = len(torn["sensor"])
    assert 0 < n < len(rec["sensor"])
    # What it has is the start of the run, exactly.
    assert np.array_equal(torn["sensor"], rec["sensor"][:n])
    # Cut right after the header: nothing, but no error.
    head = tmp_path / "head.mcap"
    head.write_bytes(data[:40])
    empty = recording.read(str(head))
    assert empty.torn and len(empty["sensor"]) == 0


def test_a_file_that_is_no_mcap_is_refused(tmp_path):
    path = tmp_path / "not.mcap"
    path.write_bytes(b"this is no recording at all")
    with pytest.raises(recording.RecordingError, match="not an MCAP file"):
        recording.read(str(path))


def test_a_gap_record_decodes_as_the_ros2_decoder_reads_its_schema(rec, run_dir):
    from mcap.reader import make_reader
    from mcap_ros2._dynamic import serialize_dynamic

    with open(os.path.join(run_dir, "recording.mcap"), "rb") as f:
        summary = make_reader(f).get_summary()
    (channel,) = [c for c in summary.channels.values() if c.topic == recording.GAP_TOPIC]
    schema = summary.schemas[channel.schema_id]
    encode = serialize_dynamic(schema.name, schema.data.decode())[schema.name]
    gap = dict(
        topic="rigstack/sensor",
        first_missing_tick=17,
        last_missing_tick=20,
        missing_ticks=4,
        reason="not received by the logger",
    )
    assert recording.decode_gap(encode(gap)) == gap


def test_a_channel_of_another_layout_version_is_refused(run_dir, tmp_path):
    data = open(os.path.join(run_dir, "recording.mcap"), "rb").read()
    old = b"rigstack::SafetyState/3"
    assert old in data
    path = tmp_path / "old.mcap"
    path.write_bytes(data.replace(old, b"rigstack::SafetyState/2"))
    with pytest.raises(
        recording.RecordingError, match="rigstack/safety has layout rigstack::SafetyState/2"
    ):
        recording.read(str(path))


def test_the_fig10_example_draws_the_run_to_a_png(run_dir, tmp_path):
    out = tmp_path / "fig10.png"
    result = subprocess.run(
        [
            sys.executable,
            os.path.join(EXAMPLES, "fig10.py"),
            os.path.join(run_dir, "recording.mcap"),
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    png = out.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(png) > 50_000, "a figure of five panels of curves"
