"""MCAP records read in bulk, for :func:`rigstack.recording.read`.

A recording's data section is chunks of records, each chunk followed by one
Message Index record per channel in it: the offset of each of its messages
inside the decompressed chunk (the MCAP specification, "Message Index").
Every payload of the rig has a fixed size, so with those offsets a channel's
messages in a chunk are one numpy gather, not a Python loop per message.

The index is trusted only as far as it is checked: every message it names
must be a Message record of that channel, and together with the records
between them (schemas, channels) the indexed messages must tile the chunk
exactly. A chunk without its index (the last one of a torn file, whose
writer was killed between the chunk and its index), or with one that does
not tile it, is walked record by record instead.

The top-level records are read one by one from the file: a torn tail (a
record cut short) ends the reading with :class:`TornTail`, everything
before it kept.
"""

from __future__ import annotations

import struct
from typing import BinaryIO, Dict, Iterator, List, NamedTuple, Optional, Tuple

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_METADATA = 0x0C

NAMES = {
    OP_HEADER: "header",
    OP_FOOTER: "footer",
    OP_SCHEMA: "schema",
    OP_CHANNEL: "channel",
    OP_MESSAGE: "message",
    OP_CHUNK: "chunk",
    OP_MESSAGE_INDEX: "message index",
    OP_METADATA: "metadata",
}

#: A record's opcode (u8) and content length (u64).
_RECORD_HEAD = 9
#: A Message record up to its data: the record head, channel id (u16),
#: sequence (u32), log and publish time (u64 each).
MESSAGE_DATA_AT = _RECORD_HEAD + 2 + 4 + 8 + 8
_LOG_TIME_AT = _RECORD_HEAD + 2 + 4


class TornTail(Exception):
    """The file ends inside a record, or a chunk does not decompress."""


class FormatError(Exception):
    """Bytes that are no MCAP file."""


class Channel(NamedTuple):
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: Dict[str, str]


class _Cursor:
    """Little-endian fields of one record's content."""

    def __init__(self, data: bytes, pos: int = 0):
        self.data = data
        self.pos = pos

    def _unpack(self, fmt: str, size: int) -> int:
        value: int = struct.unpack_from(fmt, self.data, self.pos)[0]
        self.pos += size
        return value

    def u16(self) -> int:
        return self._unpack("<H", 2)

    def u32(self) -> int:
        return self._unpack("<I", 4)

    def u64(self) -> int:
        return self._unpack("<Q", 8)

    def string(self) -> str:
        n = self.u32()
        text = self.data[self.pos : self.pos + n]
        if len(text) != n:
            raise struct.error(f"a string of {n} bytes past the record's end")
        self.pos += n
        return bytes(text).decode("utf-8")

    def string_map(self) -> Dict[str, str]:
        end = self.u32() + self.pos
        out = {}
        while self.pos < end:
            key = self.string()
            out[key] = self.string()
        return out


def records(f: BinaryIO) -> Iterator[Tuple[int, int, bytes]]:
    """The top-level records after the magic: (opcode, file offset, content).

    Raises :class:`FormatError` when the file does not start with the MCAP
    magic (a file shorter than the magic that starts like it is torn), and
    :class:`TornTail` where the file ends inside a record.
    """
    magic = f.read(len(MAGIC))
    if magic != MAGIC:
        if MAGIC.startswith(magic):
            raise TornTail(f"the file ends inside the magic ({len(magic)} bytes)")
        raise FormatError(f"it starts with {magic.hex(' ')}, not the MCAP magic")
    pos = len(MAGIC)
    while True:
        head = f.read(_RECORD_HEAD)
        if not head:
            return
        if len(head) < _RECORD_HEAD:
            raise TornTail(f"the file ends inside a record's head at byte {pos}")
        op = head[0]
        (length,) = struct.unpack_from("<Q", head, 1)
        content = f.read(length)
        if len(content) < length:
            name = NAMES.get(op, f"opcode 0x{op:02x}")
            raise TornTail(
                f"the file ends inside a {name} record at byte {pos} "
                f"({len(content)} of its {length} bytes)"
            )
        yield op, pos, content
        pos += _RECORD_HEAD + length


def channel(content: bytes) -> Channel:
    c = _Cursor(content)
    return Channel(c.u16(), c.u16(), c.string(), c.string(), c.string_map())


def metadata(content: bytes) -> Tuple[str, Dict[str, str]]:
    c = _Cursor(content)
    return c.string(), c.string_map()


def message_index(content: bytes) -> Tuple[int, np.ndarray]:
    """A Message Index record: its channel and the chunk offsets of its messages."""
    c = _Cursor(content)
    channel_id = c.u16()
    length = c.u32()
    if c.pos + length > len(content):
        raise struct.error(f"{length} bytes of entries in a record of {len(content)}")
    entries = np.frombuffer(content, dtype="<u8", count=length // 8, offset=c.pos)
    # (log_time, offset) pairs
    return channel_id, entries[1::2].astype(np.int64)


def chunk_records(content: bytes, pos: int) -> bytes:
    """The decompressed records of the chunk record at file offset ``pos``."""
    c = _Cursor(content)
    c.u64()  # message start time
    c.u64()  # message end time
    size = c.u64()
    c.u32()  # CRC of the uncompressed records, 0 for none
    compression = c.string()
    length = c.u64()
    data = content[c.pos : c.pos + length]
    try:
        if compression == "":
            out = bytes(data)
        elif compression == "zstd":
            import zstandard

            out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        elif compression == "lz4":
            import lz4.frame

            out = lz4.frame.decompress(data)
        else:
            raise TornTail(f"the chunk at byte {pos} has unknown compression {compression!r}")
    except TornTail:
        raise
    except Exception as e:  # whatever the decompressor raises on a damaged chunk
        raise TornTail(f"the chunk at byte {pos} does not decompress ({type(e).__name__}: {e})")
    if len(out) != size:
        raise TornTail(f"the chunk at byte {pos} decompresses to {len(out)} bytes, not its {size}")
    return out


class Chunk(NamedTuple):
    """A chunk's records located: its channel records (in order) and the
    offsets of each channel's messages, in file order."""

    channels: List[Channel]
    messages: Dict[int, np.ndarray]


def locate(data: bytes, index: Dict[int, List[np.ndarray]]) -> Chunk:
    """The records of a decompressed chunk, from its message index when that
    tiles the chunk, else by walking it."""
    if index:
        located = _from_index(data, index)
        if located is not None:
            return located
    return _walk_all(data)


def _from_index(data: bytes, index: Dict[int, List[np.ndarray]]) -> Optional[Chunk]:
    buf = np.frombuffer(data, dtype=np.uint8)
    offsets = np.concatenate([part for parts in index.values() for part in parts])
    labels = np.concatenate(
        [np.full(part.size, channel_id) for channel_id, parts in index.items() for part in parts]
    )
    order = np.argsort(offsets, kind="stable")
    starts, labels = offsets[order], labels[order]
    if starts.size == 0 or starts[0] < 0 or starts[-1] + MESSAGE_DATA_AT > buf.size:
        return None
    heads = sliding_window_view(buf, MESSAGE_DATA_AT)[starts]
    ids = np.ascontiguousarray(heads[:, _RECORD_HEAD : _RECORD_HEAD + 2]).view("<u2")[:, 0]
    if not ((heads[:, 0] == OP_MESSAGE) & (ids == labels)).all():
        return None
    lengths = np.ascontiguousarray(heads[:, 1:_RECORD_HEAD]).view("<u8")[:, 0].astype(np.int64)
    ends = starts + _RECORD_HEAD + lengths
    # The records between the indexed messages (and before and after them)
    # must be records that are no messages, ending where the next begins.
    gap_starts = np.concatenate([[0], ends])
    gap_ends = np.concatenate([starts, [buf.size]])
    if (gap_ends < gap_starts).any():
        return None
    channels: List[Channel] = []
    between = gap_ends > gap_starts
    for start, end in zip(gap_starts[between].tolist(), gap_ends[between].tolist()):
        if not _walk_between(data, start, end, channels):
            return None
    messages = {channel_id: starts[labels == channel_id] for channel_id in index}
    return Chunk(channels, messages)


def _walk_between(data: bytes, start: int, end: int, channels: List[Channel]) -> bool:
    """Walks records other than messages from ``start`` to ``end``; False if
    it meets a message or does not land on ``end``."""
    pos = start
    while pos < end:
        if pos + _RECORD_HEAD > end:
            return False
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if op == OP_MESSAGE:
            return False
        if op == OP_CHANNEL:
            channels.append(channel(data[pos + _RECORD_HEAD : pos + _RECORD_HEAD + length]))
        pos += _RECORD_HEAD + length
    return pos == end


def _walk_all(data: bytes) -> Chunk:
    channels: List[Channel] = []
    offsets: Dict[int, List[int]] = {}
    pos = 0
    while pos < len(data):
        if pos + _RECORD_HEAD > len(data):
            raise TornTail(f"a chunk's records end inside a record's head at byte {pos}")
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if pos + _RECORD_HEAD + length > len(data):
            raise TornTail(f"a chunk's records end inside a record at byte {pos}")
        if op == OP_MESSAGE:
            (channel_id,) = struct.unpack_from("<H", data, pos + _RECORD_HEAD)
            offsets.setdefault(channel_id, []).append(pos)
        elif op == OP_CHANNEL:
            channels.append(channel(data[pos + _RECORD_HEAD : pos + _RECORD_HEAD + length]))
        pos += _RECORD_HEAD + length
    messages = {k: np.array(v, dtype=np.int64) for k, v in offsets.items()}
    return Chunk(channels, messages)


class Fixed(NamedTuple):
    """A channel's messages of one chunk whose data is a fixed header and
    ``size`` bytes."""

    #: (n, size) uint8: each message's data after the header.
    data: np.ndarray
    #: Each message's log time, ns.
    log_time_ns: np.ndarray
    #: The position (in the offsets given) of the first message whose
    #: record is not that (the arrays stop before it), or -1.
    first_bad: int


def fixed_messages(records: bytes, offsets: np.ndarray, header: bytes, size: int) -> Fixed:
    """The data and log times of the messages at ``offsets`` of ``records``,
    each data ``header`` and then ``size`` bytes."""
    buf = np.frombuffer(records, dtype=np.uint8)
    data_at = MESSAGE_DATA_AT + len(header)
    # Records that would run past the end are bad (their lengths are wrong).
    fits = offsets + data_at + size <= buf.size
    first_bad = -1 if fits.all() else int(np.argmin(fits))
    good = offsets if first_bad < 0 else offsets[:first_bad]

    def field(at: int, width: int) -> np.ndarray:
        # Each record's bytes at..at+width, gathered into an (n, width) array.
        if width == 0:
            return np.empty((good.size, 0), np.uint8)
        rows: np.ndarray = sliding_window_view(buf, width)[good + at]
        return rows

    lengths = field(1, 8).view("<u8")[:, 0]
    prefix = field(MESSAGE_DATA_AT, len(header))
    ok = (lengths == data_at + size - _RECORD_HEAD) & (
        prefix == np.frombuffer(header, np.uint8)
    ).all(axis=1)
    if not ok.all():
        first_bad = int(np.argmin(ok))
        good = good[:first_bad]
    return Fixed(field(data_at, size), field(_LOG_TIME_AT, 8).view("<u8")[:, 0], first_bad)


def message(records: bytes, offset: int) -> Tuple[int, bytes]:
    """One message's log time and data, at ``offset`` of ``records``."""
    (length,) = struct.unpack_from("<Q", records, offset + 1)
    (log_time,) = struct.unpack_from("<Q", records, offset + _LOG_TIME_AT)
    end = offset + _RECORD_HEAD + length
    return log_time, records[offset + MESSAGE_DATA_AT : end]


def lone_message(content: bytes) -> bytes:
    """A Message record outside any chunk, as the records of a chunk of one."""
    return bytes([OP_MESSAGE]) + struct.pack("<Q", len(content)) + content
