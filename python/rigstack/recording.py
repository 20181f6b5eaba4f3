"""Recordings (``recording.mcap``) as numpy arrays, or pandas frames, per topic.

A recording has one MCAP channel per topic of the table, each message CDR:
the 4-byte header and the payload struct's bytes
(``shared/recording/src/format.rs``). :func:`read` reads the file linearly,
as the Rust reader does, so a file whose logger was killed (no summary, no
footer, maybe cut inside a chunk) reads up to its last complete chunk:
``torn`` is then true and ``tail_error`` says where it stopped. A channel
whose layout version (``rigstack.type_name``) is not this package's is
refused (:class:`RecordingError`): CDR carries no field names, so it could
only be misread.

Every payload has a fixed size, so a topic's messages of one chunk decode
as one numpy gather from the chunk's message index (``rigstack._mcap``),
not message by message: a 10-minute lockstep recording (3.6 million
messages) reads in about a second, its arrays in memory only once
(``python/benchmarks/read_recording.py``).

    rec = rigstack.recording.read("out/abs-stop/recording.mcap")
    frames = rec["sensor"]            # numpy structured array, one row a message
    frames["drum_speed_m_per_s"]
    rec.frame("sensor")               # the same as a pandas DataFrame
    ticks = rec.ticks()               # one row per tick: frame, emulator, actuator, applied brake
    rec.stop()["stopping_distance_m"]
"""

from __future__ import annotations

import ctypes
import os
import struct
import tomllib
from typing import TYPE_CHECKING, Any, Dict, List, Optional, Tuple, Union

import numpy as np

from . import _mcap, messages
from .messages import PHASES, SLOT_NONE, Status

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["Recording", "RecordingError", "read", "GAP_TOPIC", "decode_gap"]

#: The channel of gap records: ticks the recording does not have, and why.
GAP_TOPIC = "rigstack/recording_gap"
_GAP_TYPE_NAME = "rigstack/msg/RecordingGap"
_TYPE_NAME_KEY = "rigstack.type_name"
_LOGGER_METADATA = "rigstack.logger"
_RUN_METADATA = "rigstack.run"

_PHASE = {name: code for code, name in PHASES.items()}
_SIZES = {topic: ctypes.sizeof(cls) for topic, cls in messages.TOPICS.items()}


class RecordingError(Exception):
    """A file that is no rigstack recording this package can read."""


class Recording:
    """A recording read back: an array of messages per topic, gaps and metadata."""

    def __init__(self, path: str):
        self.path = path
        #: Messages per topic (service name), numpy structured arrays in file order.
        self.arrays: Dict[str, np.ndarray] = {}
        #: Each message's ``log_time``, ns since the Unix epoch, per topic.
        self.log_time_ns: Dict[str, np.ndarray] = {}
        #: Gap records: dicts of topic, first/last_missing_tick, missing_ticks, reason.
        self.gaps: List[Dict[str, Any]] = []
        #: The logger's closing record (totals of a merged recording), if any.
        self.logger: Optional[Dict[str, str]] = None
        #: Other metadata records by name (``rigstack.run``: the run's arguments,
        #: configuration and scenario).
        self.metadata: Dict[str, Dict[str, str]] = {}
        #: No footer and end magic: what was read is everything up to the cut.
        self.torn = False
        #: The error reading stopped at, if it stopped at one.
        self.tail_error: Optional[str] = None
        #: Messages on topics this package does not know.
        self.unknown_messages = 0

    @property
    def topics(self) -> List[str]:
        """The table's topics, in its order (each has an array, maybe empty)."""
        return list(self.arrays)

    def __getitem__(self, topic: str) -> np.ndarray:
        """The messages of a topic (``rigstack/sensor`` or ``sensor``)."""
        return self.arrays[messages.topic_name(topic)]

    def frame(self, topic: str) -> "pd.DataFrame":
        """The messages of a topic as a pandas DataFrame (padding left out),
        with their ``log_time_ns``."""
        import pandas as pd

        name = messages.topic_name(topic)
        array = self.arrays[name]
        columns = {
            field: array[field] for field in _names(array) if not field.startswith("padding")
        }
        columns["log_time_ns"] = self.log_time_ns[name]
        return pd.DataFrame(columns)

    def ticks(self) -> np.ndarray:
        """One row per tick of the run, as the Rust reader joins them
        (``Recording::tick_records``): the sensor frame with that tick's
        emulator state, actuator command and the brake command of the slot
        the watchdog applied (``SafetyState.brake_slot``; a released brake
        for none). The closing ``RUN_COMPLETE`` frame and ticks lacking one
        of the four are left out.

        Columns: every sensor-frame field; ``emulator_position_m``,
        ``emulator_velocity_m_per_s``, ``load_transfer_n``,
        ``drum_decel_m_per_s2``; ``actuator_value``, ``actuator_mode``;
        ``brake_slot``, ``controller``, ``valves``, ``phase``,
        ``supply_pressure_bar``, ``pressure_demand_bar``.
        """
        frames = self["sensor"]
        frames = frames[(frames["status"] & Status.RUN_COMPLETE) == 0]
        # Overlapping parts repeat frames: a tick is its first.
        _, first = np.unique(frames["tick"], return_index=True)
        frames = frames[np.sort(first)]
        ticks = frames["tick"]
        emulator, has_emulator = _by_tick(self["emulator"], ticks)
        actuator, has_actuator = _by_tick(self["actuator"], ticks)
        safety, has_safety = _by_tick(self["safety"], ticks)
        slots = np.where(has_safety, safety["brake_slot"], SLOT_NONE).astype(np.uint8)
        brake, has_brake = _applied_brake(self["brake"], ticks, slots)
        released = has_safety & (slots == SLOT_NONE)
        complete = has_emulator & has_actuator & has_safety & (has_brake | released)
        columns = {name: frames[name] for name in _names(frames)}
        columns.update(
            emulator_position_m=emulator["position_m"],
            emulator_velocity_m_per_s=emulator["velocity_m_per_s"],
            load_transfer_n=emulator["load_transfer_n"],
            drum_decel_m_per_s2=emulator["drum_decel_m_per_s2"],
            actuator_value=actuator["value"],
            actuator_mode=actuator["mode"],
            brake_slot=slots,
            # BrakeCommand::released: no controller, build, hold_speed, 0 bar, no demand.
            controller=np.where(released, 0, brake["controller"]).astype(np.uint8),
            valves=np.where(released, 0, brake["valves"]).astype(np.uint8),
            phase=np.where(released, 0, brake["phase"]).astype(np.uint8),
            supply_pressure_bar=np.where(released, 0.0, brake["supply_pressure_bar"]),
            pressure_demand_bar=np.where(released, np.nan, brake["pressure_demand_bar"]),
        )
        out = np.empty(
            int(complete.sum()),
            dtype=[(name, col.dtype) for name, col in columns.items()],
        )
        for name, col in columns.items():
            out[name] = col[complete]
        return out

    def ticks_frame(self) -> "pd.DataFrame":
        """:meth:`ticks` as a pandas DataFrame."""
        import pandas as pd

        ticks = self.ticks()
        return pd.DataFrame({name: ticks[name] for name in _names(ticks)})

    def stop(self) -> Dict[str, Any]:
        """The stop as the run's summary measures it (``rig_analysis::summary``):
        from the first tick whose applied phase is past ``hold_speed`` to the
        first after it that is ``stopped``, ``release`` or ``done``.

        Returns ``apply_tick``, ``stop_tick``, ``stopping_distance_m`` (the
        drum distance between them) and ``stop_time_s``; None for what the
        run did not reach.
        """
        ticks = self.ticks()
        phase = ticks["phase"]
        out: Dict[str, Any] = dict(
            apply_tick=None, stop_tick=None, stopping_distance_m=None, stop_time_s=None
        )
        applied = np.flatnonzero(phase != _PHASE["hold_speed"])
        if applied.size == 0:
            return out
        a = int(applied[0])
        out["apply_tick"] = int(ticks["tick"][a])
        ended = np.isin(phase[a:], [_PHASE["stopped"], _PHASE["release"], _PHASE["done"]])
        stopped = np.flatnonzero(ended)
        if stopped.size == 0:
            return out
        s = a + int(stopped[0])
        out["stop_tick"] = int(ticks["tick"][s])
        out["stopping_distance_m"] = float(
            ticks["drum_distance_m"][s] - ticks["drum_distance_m"][a]
        )
        out["stop_time_s"] = float(ticks["time_s"][s] - ticks["time_s"][a])
        return out

    def rig_value(self, key: str) -> Any:
        """A configuration value of the run (``wheel.rolling_radius_m``): the
        recorded ``config/rig.toml``, then the scenario's ``[rig]`` table,
        then the run's ``--set KEY=VALUE``, as the run applied them. None
        if the recording does not say."""
        run = self.metadata.get(_RUN_METADATA, {})
        value: Any = None
        if "config_toml" in run:
            table: Any = tomllib.loads(run["config_toml"])
            for part in key.split("."):
                table = table.get(part) if isinstance(table, dict) else None
            value = table
        if "scenario_toml" in run:
            value = tomllib.loads(run["scenario_toml"]).get("rig", {}).get(key, value)
        args = run.get("args", "").split()
        for flag, setting in zip(args, args[1:]):
            if flag == "--set" and setting.startswith(key + "="):
                text = setting[len(key) + 1 :]
                try:
                    value = tomllib.loads(f"v = {text}")["v"]
                except tomllib.TOMLDecodeError:
                    value = text
        return value

    def slip(
        self, ticks: Optional[np.ndarray] = None, min_speed_m_per_s: float = 1.0
    ) -> np.ndarray:
        """Slip ``1 - omega R / v`` per tick of ``ticks`` (default :meth:`ticks`),
        from the measured speeds and the run's rolling radius; NaN below
        ``min_speed_m_per_s`` of drum speed (the viewer's cut)."""
        ticks = self.ticks() if ticks is None else ticks
        radius = self.rig_value("wheel.rolling_radius_m")
        if radius is None:
            raise RecordingError(f"{self.path}: no wheel.rolling_radius_m in the run's metadata")
        return slip(
            ticks["wheel_speed_rad_per_s"], ticks["drum_speed_m_per_s"], radius, min_speed_m_per_s
        )


def slip(
    wheel_speed_rad_per_s: "np.typing.ArrayLike",
    drum_speed_m_per_s: "np.typing.ArrayLike",
    rolling_radius_m: float,
    min_speed_m_per_s: float = 1.0,
) -> np.ndarray:
    """Slip ``1 - omega R / v``; NaN where the drum is slower than ``min_speed_m_per_s``."""
    omega = np.asarray(wheel_speed_rad_per_s, dtype=float)
    v = np.asarray(drum_speed_m_per_s, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = 1.0 - omega * rolling_radius_m / v
    return np.where(v >= min_speed_m_per_s, s, np.nan)


def _names(array: np.ndarray) -> List[str]:
    """The field names of a structured array."""
    return list(array.dtype.names or ())


def _by_tick(array: np.ndarray, ticks: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """The message of each of ``ticks`` (the last one with that tick, as the
    Rust reader's map keeps), and whether there is one."""
    if array.size == 0:
        return np.zeros(ticks.size, dtype=array.dtype), np.zeros(ticks.size, dtype=bool)
    # The last of equal ticks: unique on the reversed array.
    reversed_ticks = array["tick"][::-1]
    unique, last_reversed = np.unique(reversed_ticks, return_index=True)
    last = array.size - 1 - last_reversed
    pos = np.searchsorted(unique, ticks)
    pos_clipped = np.minimum(pos, unique.size - 1)
    found = unique[pos_clipped] == ticks
    return array[last[pos_clipped]], found


def _applied_brake(
    brake: np.ndarray, ticks: np.ndarray, slots: np.ndarray
) -> Tuple[np.ndarray, np.ndarray]:
    """Each tick's brake command of its applied slot, and whether there is one."""
    out = np.zeros(ticks.size, dtype=brake.dtype)
    found = np.zeros(ticks.size, dtype=bool)
    for slot in np.unique(slots):
        if slot == SLOT_NONE:
            continue
        of_slot = brake[brake["slot"] == slot]
        rows = slots == slot
        commands, has = _by_tick(of_slot, ticks[rows])
        out[rows] = commands
        found[rows] = has
    return out, found


def decode_gap(payload: bytes) -> Dict[str, Any]:
    """A gap record (``rigstack/msg/RecordingGap``: string topic, u64
    first_missing_tick, last_missing_tick, missing_ticks, string reason)
    from its CDR message."""
    data = bytes(payload)
    if data[:4] != messages.CDR_LE_HEADER:
        raise messages.CdrError(f"{GAP_TOPIC}: no little-endian CDR header")
    body = memoryview(data)[4:]
    pos = 0

    def align(n: int) -> None:
        nonlocal pos
        pos += (-pos) % n

    def string() -> str:
        nonlocal pos
        align(4)
        (length,) = struct.unpack_from("<I", body, pos)
        pos += 4
        # The length counts the terminating NUL.
        text = bytes(body[pos : pos + length - 1]).decode("utf-8")
        pos += length
        return text

    def u64() -> int:
        nonlocal pos
        align(8)
        value: int = struct.unpack_from("<Q", body, pos)[0]
        pos += 8
        return value

    try:
        return dict(
            topic=string(),
            first_missing_tick=u64(),
            last_missing_tick=u64(),
            missing_ticks=u64(),
            reason=string(),
        )
    except (struct.error, UnicodeDecodeError) as e:
        raise messages.CdrError(f"{GAP_TOPIC}: not a gap record ({len(data)} bytes): {e}") from e


def read(path: Union[str, "os.PathLike[str]"]) -> Recording:
    """Reads a recording, tolerating a torn tail (see the module's doc)."""
    out = Recording(str(path))
    reader = _Reader(out)
    seen_header = seen_footer = False
    with open(path, "rb") as f:
        try:
            for op, pos, content in _mcap.records(f):
                try:
                    _record(out, reader, op, pos, content, seen_header)
                except (struct.error, UnicodeDecodeError) as e:
                    name = _mcap.NAMES.get(op, f"0x{op:02x}")
                    raise _mcap.TornTail(f"the {name} record at byte {pos} is damaged ({e})")
                seen_header = True
                if op == _mcap.OP_FOOTER:
                    seen_footer = True
                    break
        except _mcap.FormatError as e:
            raise RecordingError(f"{path}: not an MCAP file ({e})") from e
        except _mcap.TornTail as e:
            out.tail_error = str(e)
        try:
            # The last chunk read, whether its index followed or not.
            reader.flush()
        except (_mcap.TornTail, struct.error, UnicodeDecodeError) as e:
            out.tail_error = str(e)
        f.seek(0, 2)
        size = f.tell()
        f.seek(max(0, size - len(_mcap.MAGIC)))
        ends_with_magic = f.read() == _mcap.MAGIC
    out.torn = out.tail_error is not None or not seen_footer or not ends_with_magic
    reader.finish()
    return out


def _record(
    out: Recording, reader: "_Reader", op: int, pos: int, content: bytes, seen_header: bool
) -> None:
    """Takes one top-level record (the summary's repeat the data's)."""
    if not seen_header:
        if op != _mcap.OP_HEADER:
            raise RecordingError(
                f"{out.path}: not an MCAP file (record 0x{op:02x} where its header belongs)"
            )
    elif op == _mcap.OP_MESSAGE_INDEX:
        reader.index(*_mcap.message_index(content))
    elif op == _mcap.OP_MESSAGE:
        reader.loose_message(content)
    else:
        reader.flush()
        if op == _mcap.OP_CHUNK:
            reader.chunk(_mcap.chunk_records(content, pos))
        elif op == _mcap.OP_CHANNEL:
            reader.channel(_mcap.channel(content))
        elif op == _mcap.OP_METADATA:
            name, values = _mcap.metadata(content)
            if name == _LOGGER_METADATA:
                out.logger = values
            else:
                out.metadata[name] = values


class _Reader:
    """The arrays of a recording, filled chunk by chunk: each topic's
    payloads and log times appended to a growing buffer (no list of parts to
    join at the end, so the peak is the arrays themselves).

    A chunk is decoded once the records after it show that its message
    index is complete (:meth:`flush`); messages outside chunks are gathered
    into chunks of their own."""

    #: Messages outside chunks are decoded this many bytes of them at a time.
    LOOSE_BYTES = 1 << 20

    def __init__(self, out: Recording):
        self.out = out
        self.topics: Dict[int, str] = {}
        self.payloads: Dict[str, bytearray] = {name: bytearray() for name in messages.TOPICS}
        self.times: Dict[str, bytearray] = {name: bytearray() for name in messages.TOPICS}
        self.counts: Dict[str, int] = {name: 0 for name in messages.TOPICS}
        self.pending: Optional[bytes] = None
        self.pending_index: Dict[int, List[np.ndarray]] = {}
        self.loose = bytearray()

    def channel(self, channel: _mcap.Channel) -> None:
        _check_channel(self.out.path, channel)
        self.topics[channel.id] = channel.topic

    def chunk(self, records: bytes) -> None:
        self.pending = records

    def index(self, channel_id: int, offsets: np.ndarray) -> None:
        self.pending_index.setdefault(channel_id, []).append(offsets)

    def loose_message(self, content: bytes) -> None:
        if self.pending is not None:
            self.flush()
        self.loose += _mcap.lone_message(content)
        if len(self.loose) >= self.LOOSE_BYTES:
            self.flush()

    def flush(self) -> None:
        """Decodes the chunk read last (or the messages outside chunks)."""
        if self.pending is not None:
            records, index = self.pending, self.pending_index
            self.pending, self.pending_index = None, {}
            self._decode(records, index)
        if self.loose:
            records, self.loose = bytes(self.loose), bytearray()
            self._decode(records, {})

    def _decode(self, records: bytes, index: Dict[int, List[np.ndarray]]) -> None:
        located = _mcap.locate(records, index)
        for channel in located.channels:
            self.channel(channel)
        for channel_id, offsets in located.messages.items():
            if offsets.size == 0:
                continue
            topic = self.topics.get(channel_id)
            if topic is None:
                raise RecordingError(
                    f"{self.out.path}: a message on channel {channel_id}, which the file never opened"
                )
            if topic in self.payloads:
                self._fixed(topic, records, offsets)
            elif topic == GAP_TOPIC:
                for offset in offsets.tolist():
                    self.out.gaps.append(decode_gap(_mcap.message(records, offset)[1]))
            else:
                self.out.unknown_messages += len(offsets)

    def _fixed(self, topic: str, records: bytes, offsets: np.ndarray) -> None:
        got = _mcap.fixed_messages(records, offsets, messages.CDR_LE_HEADER, _SIZES[topic])
        if got.first_bad >= 0:
            index = self.counts[topic] + got.first_bad
            _body(topic, _mcap.message(records, int(offsets[got.first_bad]))[1], index)
            raise messages.CdrError(f"{topic} message {index}: not a message of its topic")
        self.payloads[topic] += got.data.data
        self.times[topic] += got.log_time_ns.data
        self.counts[topic] += len(got.data)

    def finish(self) -> None:
        for topic, cls in messages.TOPICS.items():
            self.out.arrays[topic] = np.frombuffer(
                self.payloads[topic], dtype=messages.numpy_dtype(cls)
            )
            self.out.log_time_ns[topic] = np.frombuffer(self.times[topic], dtype=np.uint64)


def _check_channel(path: str, channel: _mcap.Channel) -> None:
    if channel.message_encoding != "cdr":
        raise RecordingError(
            f"{path}: channel {channel.topic} is {channel.message_encoding!r}, not cdr "
            "(a recording from before the CDR format)"
        )
    expected = (
        messages.TOPICS[channel.topic].type_name()
        if channel.topic in messages.TOPICS
        else _GAP_TYPE_NAME if channel.topic == GAP_TOPIC else None
    )
    found = channel.metadata.get(_TYPE_NAME_KEY)
    if expected is not None and found != expected:
        raise RecordingError(
            f"{path}: channel {channel.topic} has layout {found or 'no type name'}, "
            f"this package reads {expected}"
        )


def _body(topic: str, data: bytes, index: int) -> bytes:
    """The struct's bytes of one CDR message, checked."""
    size = _SIZES[topic]
    if len(data) != 4 + size or data[:4] != messages.CDR_LE_HEADER:
        raise messages.CdrError(
            f"{topic} message {index}: {len(data)} bytes starting {bytes(data[:4]).hex(' ')}, "
            f"not the CDR header and {size} bytes"
        )
    return data[4:]
