"""The bulk reader (one numpy gather per channel and chunk) against a
per-message decoding of the same file: the official ``mcap`` package's
record stream, each message decoded on its own with
:func:`rigstack.messages.decode_cdr`. Same bytes in every array, same log
times, gaps and metadata: whole files, torn files cut wherever a writer can
leave them, and files of another writer (no message index, lz4, no
compression, no chunks).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import pytest
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from rigstack import messages, recording


@dataclass
class PerMessage:
    """What a per-message decoding of a file finds."""

    payloads: Dict[str, List[bytes]] = field(default_factory=dict)
    log_times: Dict[str, List[int]] = field(default_factory=dict)
    gaps: List[dict] = field(default_factory=list)
    metadata: Dict[str, Dict[str, str]] = field(default_factory=dict)
    unknown: int = 0
    stopped_at: Optional[str] = None


def per_message(path: Path) -> PerMessage:
    out = PerMessage()
    topics: Dict[int, str] = {}
    with open(path, "rb") as f:
        stream = iter(StreamReader(f).records)
        while True:
            try:
                record = next(stream)
            except StopIteration:
                break
            except Exception as e:  # the torn tail
                out.stopped_at = f"{type(e).__name__}: {e}"
                break
            if isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Message):
                topic = topics[record.channel_id]
                if topic in messages.TOPICS:
                    decoded = messages.decode_cdr(topic, record.data)
                    out.payloads.setdefault(topic, []).append(bytes(decoded))
                    out.log_times.setdefault(topic, []).append(record.log_time)
                elif topic == recording.GAP_TOPIC:
                    out.gaps.append(recording.decode_gap(record.data))
                else:
                    out.unknown += 1
            elif isinstance(record, Metadata):
                out.metadata[record.name] = dict(record.metadata)
    return out


def assert_same(bulk: recording.Recording, reference: PerMessage) -> None:
    for topic in messages.TOPICS:
        expected = b"".join(reference.payloads.get(topic, []))
        assert bulk.arrays[topic].tobytes() == expected, topic
        assert bulk.log_time_ns[topic].tolist() == reference.log_times.get(topic, []), topic
        assert bulk.arrays[topic].dtype == messages.numpy_dtype(messages.TOPICS[topic])
    assert bulk.gaps == reference.gaps
    assert bulk.unknown_messages == reference.unknown
    found = dict(bulk.metadata)
    if bulk.logger is not None:
        found[recording._LOGGER_METADATA] = bulk.logger
    assert found == reference.metadata


def top_level_records(data: bytes) -> List[Tuple[int, int, int]]:
    """(opcode, start, end) of each record after the magic, up to the footer."""
    out = []
    pos = 8
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        out.append((op, pos, pos + 9 + length))
        pos += 9 + length
        if op == 0x02:
            break
    return out


@pytest.fixture(scope="module")
def recording_bytes(run_dir) -> bytes:
    return (Path(run_dir) / "recording.mcap").read_bytes()


def test_a_whole_recording_reads_bit_for_bit_as_its_per_message_decoding(run_dir):
    path = Path(run_dir) / "recording.mcap"
    bulk = recording.read(path)
    reference = per_message(path)
    assert reference.stopped_at is None
    assert sum(len(a) for a in bulk.arrays.values()) > 20_000
    assert not bulk.torn
    assert_same(bulk, reference)


def _cuts(data: bytes) -> Dict[str, int]:
    """Where a killed writer may have left the file, around its first chunk
    of messages (the one before it holds the schemas and channels)."""
    records = top_level_records(data)
    with_index = [i for i, r in enumerate(records[:-1]) if (r[0], records[i + 1][0]) == (6, 7)]
    assert with_index, "a chunk followed by its message index"
    i = with_index[0]
    _, start, end = records[i]
    _, index_start, index_end = records[i + 1]
    return {
        "before the chunk": start,
        "inside the chunk's head": start + 5,
        "inside the chunk": (start + end) // 2,
        "right after the chunk, before its index": end,
        "inside its index": (index_start + index_end) // 2,
        "between its index records": index_end,
    }


@pytest.mark.parametrize(
    "where",
    [
        "before the chunk",
        "inside the chunk's head",
        "inside the chunk",
        "right after the chunk, before its index",
        "inside its index",
        "between its index records",
    ],
)
def test_a_torn_recording_reads_bit_for_bit_as_its_per_message_decoding(
    recording_bytes, tmp_path, where
):
    cuts = _cuts(recording_bytes)
    path = tmp_path / "torn.mcap"
    path.write_bytes(recording_bytes[: cuts[where]])
    bulk = recording.read(path)
    reference = per_message(path)
    assert bulk.torn
    assert_same(bulk, reference)
    # The chunk is read once it is whole, its index cut off or not.
    before = tmp_path / "before.mcap"
    before.write_bytes(recording_bytes[: cuts["before the chunk"]])
    has_chunk = cuts[where] >= cuts["right after the chunk, before its index"]
    assert (len(bulk["sensor"]) > len(recording.read(before)["sensor"])) == has_chunk


def rewrite(source: Path, out: Path, **writer_options) -> List[dict]:
    """``source`` through the ``mcap`` package's writer with
    ``writer_options``, with gap records and a message on a topic outside
    the table added after the 1000th message; returns the gap records."""
    from mcap.writer import Writer
    from mcap_ros2._dynamic import serialize_dynamic

    gaps = [
        dict(
            topic="rigstack/sensor",
            first_missing_tick=17,
            last_missing_tick=20,
            missing_ticks=4,
            reason="not received by the logger",
        ),
        dict(
            topic="*",
            first_missing_tick=31,
            last_missing_tick=30,
            missing_ticks=0,
            reason="logger killed; part torn",
        ),
    ]
    with open(source, "rb") as f, open(out, "wb") as o:
        writer = Writer(o, **writer_options)
        writer.start(profile="ros2", library="test")
        schemas: Dict[int, int] = {}
        schema_records: Dict[int, Schema] = {}
        channels: Dict[int, int] = {}
        gap_channel = extra_channel = None
        written = 0
        for record in StreamReader(f).records:
            if isinstance(record, Schema) and record.id not in schemas:
                schemas[record.id] = writer.register_schema(
                    record.name, record.encoding, record.data
                )
                schema_records[record.id] = record
            elif isinstance(record, Channel) and record.id not in channels:
                channels[record.id] = writer.register_channel(
                    record.topic,
                    record.message_encoding,
                    schemas[record.schema_id],
                    record.metadata,
                )
                if record.topic == recording.GAP_TOPIC:
                    gap_channel = channels[record.id]
                    gap_schema = schema_records[record.schema_id]
                    encode = serialize_dynamic(gap_schema.name, gap_schema.data.decode())[
                        gap_schema.name
                    ]
                    extra_channel = writer.register_channel(
                        "rigstack/extra", "cdr", schemas[record.schema_id], {}
                    )
            elif isinstance(record, Message):
                writer.add_message(
                    channels[record.channel_id],
                    record.log_time,
                    record.data,
                    record.publish_time,
                    record.sequence,
                )
                written += 1
                if written == 1000:
                    assert gap_channel is not None and extra_channel is not None
                    for gap in gaps:
                        writer.add_message(
                            gap_channel, record.log_time, encode(gap), record.log_time
                        )
                    writer.add_message(
                        extra_channel, record.log_time, encode(gaps[0]), record.log_time
                    )
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, record.metadata)
        writer.finish()
    return gaps


@pytest.mark.parametrize(
    "options",
    [
        pytest.param(dict(index_types=0), id="no message index"),
        pytest.param(dict(compression="lz4"), id="lz4 chunks"),
        pytest.param(dict(compression="none", chunk_size=4096), id="small uncompressed chunks"),
        pytest.param(dict(use_chunking=False), id="no chunks"),
    ],
)
def test_a_file_of_another_writer_reads_bit_for_bit_as_its_per_message_decoding(
    run_dir, tmp_path, options
):
    from mcap.writer import CompressionType, IndexType

    if "index_types" in options:
        options["index_types"] = IndexType.CHUNK | IndexType.METADATA
    if "compression" in options:
        options["compression"] = CompressionType[options["compression"].upper()]
    path = tmp_path / "other.mcap"
    gaps = rewrite(Path(run_dir) / "recording.mcap", path, **options)
    bulk = recording.read(path)
    reference = per_message(path)
    assert reference.stopped_at is None and not bulk.torn
    assert_same(bulk, reference)
    assert bulk.gaps == gaps
    assert bulk.unknown_messages == 1
    assert len(bulk["sensor"]) == len(recording.read(Path(run_dir) / "recording.mcap")["sensor"])


def test_a_message_of_another_length_is_refused_naming_its_topic_and_index(run_dir, tmp_path):
    data = (Path(run_dir) / "recording.mcap").read_bytes()
    source = tmp_path / "source.mcap"
    source.write_bytes(data)
    path = tmp_path / "long.mcap"
    # Uncompressed and unchunked, so that one message can be lengthened in place.
    rewrite(source, path, use_chunking=False)
    reference = per_message(path)
    with open(path, "rb") as f:
        raw = f.read()
    # The 10th sensor message: its record, found by its CDR payload.
    target = reference.payloads["rigstack/sensor"][9]
    at = raw.index(messages.CDR_LE_HEADER + target)
    head = at - (9 + 2 + 4 + 8 + 8)
    assert raw[head] == 0x05
    (length,) = struct.unpack_from("<Q", raw, head + 1)
    patched = (
        raw[: head + 1]
        + struct.pack("<Q", length + 1)
        + raw[head + 9 : at + 4 + len(target)]
        + b"\x00"
        + raw[at + 4 + len(target) :]
    )
    path.write_bytes(patched)
    with pytest.raises(
        messages.CdrError,
        match=r"rigstack/sensor message 9: 85 bytes starting 00 01 00 00, "
        r"not the CDR header and 80 bytes",
    ):
        recording.read(path)
