"""A recording read as a ROS 2 bag by ``rosbags`` (the pure-Python rosbag2
reader), with nothing but the schemas the file carries: every channel's
``ros2msg`` definition registered in an empty type store, then every
message deserialised from its CDR. Counts against the recording's own,
values against the Rust side's summary and this package's reader.

``run_dir`` (conftest): a lockstep ``rig test`` of abs-stop, its
``recording.mcap`` merged by ``rig`` from the logger's part.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any, Dict

import numpy as np
import pytest
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

from rigstack import messages, recording


@pytest.fixture(scope="module")
def bag(run_dir):
    """Every message of the recording as ``rosbags`` deserialises it, by topic."""
    path = Path(run_dir) / "recording.mcap"
    store = get_typestore(Stores.EMPTY)
    out: Dict[str, Any] = {"messages": {}, "connections": {}}
    with Reader(path) as reader:
        types = {}
        for connection in reader.connections:
            assert connection.msgdef.format.name == "MSG", connection.topic
            types.update(get_types_from_msg(connection.msgdef.data, connection.msgtype))
        store.register(types)
        out["message_count"] = reader.message_count
        out["connections"] = {c.topic: c for c in reader.connections}
        for connection, _, data in reader.messages():
            message = store.deserialize_cdr(data, connection.msgtype)
            out["messages"].setdefault(connection.topic, []).append(message)
    return out


def test_every_message_deserialises_from_the_recordings_own_schemas_in_the_recordings_counts(
    bag, run_dir
):
    rec = recording.read(Path(run_dir) / "recording.mcap")
    assert rec.logger is not None
    counts = Counter({topic: len(m) for topic, m in bag["messages"].items()})
    for topic in messages.TOPICS:
        recorded = int(rec.logger[f"{topic}.messages"])
        assert counts[topic] == recorded == len(rec[topic]), topic
        # The bag's own count (the summary's statistics) says the same.
        assert bag["connections"][topic].msgcount == recorded, topic
    assert counts[recording.GAP_TOPIC] == len(rec.gaps) == 0
    assert sum(counts.values()) == bag["message_count"] == int(rec.logger["total.messages"])
    assert sum(counts.values()) > 20_000


def test_each_channel_offers_ros2s_default_qos_and_is_typed_by_its_schema_name(bag):
    for topic, connection in bag["connections"].items():
        type_name = connection.msgtype
        assert type_name.startswith("rigstack/msg/"), topic
        if topic in messages.TOPICS:
            assert type_name == "rigstack/msg/" + messages.TOPICS[topic].__name__
        (qos,) = connection.ext.offered_qos_profiles
        assert (qos.history, qos.depth) == (QosHistory.KEEP_LAST, 10), topic
        assert qos.reliability == QosReliability.RELIABLE, topic
        assert qos.durability == QosDurability.VOLATILE, topic
        assert connection.ext.serialization_format == "cdr"


def test_the_deserialised_values_are_the_recordings_bit_for_bit(bag, run_dir):
    rec = recording.read(Path(run_dir) / "recording.mcap")
    for topic in messages.TOPICS:
        decoded = bag["messages"].get(topic, [])
        expected = rec[topic]
        got = np.zeros(len(decoded), dtype=expected.dtype)
        for name in expected.dtype.names if decoded else ():
            got[name] = [getattr(m, name) for m in decoded]
        # rosbags yields in log-time order, which for messages of one time
        # (each process's heartbeat of a tick) need not be the file's.
        rows = lambda a: sorted(a[i].tobytes() for i in range(len(a)))  # noqa: E731
        assert rows(got) == rows(expected), topic


def test_the_stop_the_bag_shows_is_the_rust_summarys(bag, run_dir):
    """The stop measured from the bag's messages alone: the drum distance
    from the first tick whose applied brake phase is past hold_speed to the
    first after it that is stopped, release or done (``rig_analysis``)."""
    summary = json.loads((Path(run_dir) / "summary.json").read_text())
    frames = {m.tick: m for m in bag["messages"]["rigstack/sensor"]}
    slot_of = {m.tick: m.brake_slot for m in bag["messages"]["rigstack/safety"]}
    phase = {
        m.tick: m.phase for m in bag["messages"]["rigstack/brake"] if slot_of.get(m.tick) == m.slot
    }
    ticks = sorted(phase)
    apply = next(t for t in ticks if phase[t] != 0)
    stop = next(t for t in ticks if t > apply and phase[t] in (3, 4, 5))
    assert (
        frames[stop].drum_distance_m - frames[apply].drum_distance_m
        == summary["stopping_distance_m"]
    )
    assert frames[stop].time_s - frames[apply].time_s == summary["stop_time_s"]
    last = bag["messages"]["rigstack/sensor"][-1]
    assert last.status & messages.Status.RUN_COMPLETE
    assert last.tick == summary["ticks"]


def test_a_recording_without_the_ros2_profile_is_refused_by_rosbags(run_dir, tmp_path):
    """What the profile is for: ``rosbags`` takes nothing else."""
    data = (Path(run_dir) / "recording.mcap").read_bytes()
    header = data.index(b"\x04\x00\x00\x00ros2")
    assert header < 32, "the profile is the header's first field"
    path = tmp_path / "no-profile.mcap"
    path.write_bytes(data[:header] + b"\x04\x00\x00\x00ros1" + data[header + 8 :])
    from rosbags.rosbag2 import ReaderError

    with pytest.raises(ReaderError, match="Profile is not ros2"):
        with Reader(path):
            pass
