"""The rig's messages as ctypes structs, the topic table, and their CDR encoding.

Every payload on the rig's iceoryx2 topics is a flat ``#[repr(C)]`` struct of
little-endian integers and IEEE 754 doubles with explicit padding
(``shared/msgs/src/lib.rs``). The structs here declare the same fields at the
same offsets and the same iceoryx2 type names (``type_name()``, e.g.
``rigstack::SensorFrame/1``), so the PyPI ``iceoryx2`` package opens the
rig's services with them. ``python/tests/test_messages.py`` checks every
size, alignment, offset and type name against the layouts the Rust compiler
gives (``cargo run -q -p rig-msgs --example layouts``).

Recordings (and the zenoh gateway) carry each message as CDR: the 4-byte
little-endian encapsulation header ``00 01 00 00`` followed by the struct's
own bytes (``shared/cdr/src/lib.rs``). :func:`decode_cdr` and
:func:`encode_cdr` convert between the two.

Nothing here needs iceoryx2, numpy or a running rig.
"""

from __future__ import annotations

import ctypes
from typing import TYPE_CHECKING, Any, Dict, List, Type

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "CDR_LE_HEADER",
    "CdrError",
    "Message",
    "SensorFrame",
    "ActuatorCommand",
    "EmulatorState",
    "BrakeCommand",
    "SequenceState",
    "SafetyState",
    "Heartbeat",
    "RunControl",
    "BrakeSelect",
    "TOPICS",
    "TOPIC_FIELDS",
    "topic_name",
    "message_type",
    "decode_cdr",
    "encode_cdr",
    "numpy_dtype",
    "Status",
    "PHASES",
    "VALVES",
    "CONTROLLERS",
    "TRIPS",
    "SAFE_STATE_CAUSES",
    "SLOT_EVENTS",
    "ROLES",
    "SLOT_NONE",
    "IDLE_TICK_BASE",
    "is_idle_tick",
]

#: The CDR encapsulation header of plain little-endian CDR (``CDR_LE``).
CDR_LE_HEADER = b"\x00\x01\x00\x00"

_u8 = ctypes.c_uint8
_u16 = ctypes.c_uint16
_u32 = ctypes.c_uint32
_u64 = ctypes.c_uint64
_f64 = ctypes.c_double


class CdrError(ValueError):
    """A CDR message that is not the encoding of its topic's struct."""


class Message(ctypes.Structure):
    """Base of the rig's payloads: the iceoryx2 type name and a dict view."""

    #: The iceoryx2 type name with its layout version (set by each payload).
    _type_name_ = ""

    @classmethod
    def type_name(cls) -> str:
        """The iceoryx2 type name, e.g. ``rigstack::SensorFrame/1``.

        The ``iceoryx2`` package calls this to name the payload type; a
        service opened with another name is refused (``IncompatibleTypes``).
        """
        return cls._type_name_

    def to_dict(self) -> Dict[str, object]:
        """The fields by name; fixed arrays (padding) as lists."""
        out: Dict[str, object] = {}
        for name, ctype, *_ in self._fields_:
            value = getattr(self, name)
            if isinstance(value, ctypes.Array):
                value = list(value)
            out[name] = value
        return out

    def __repr__(self) -> str:
        fields = ", ".join(
            f"{k}={v!r}" for k, v in self.to_dict().items() if not k.startswith("padding")
        )
        return f"{type(self).__name__}({fields})"

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other) and bytes(self) == bytes(other)

    def __hash__(self) -> int:
        return hash((type(self), bytes(self)))


class SensorFrame(Message):
    """From the I/O process or the plant, once per tick. 80 bytes."""

    _type_name_ = "rigstack::SensorFrame/1"
    _fields_ = [
        ("tick", _u64),
        ("time_s", _f64),
        ("load_cell_force_n", _f64),  # compression +
        ("actuator_position_m", _f64),
        ("actuator_velocity_m_per_s", _f64),
        ("drum_speed_m_per_s", _f64),
        ("drum_distance_m", _f64),
        ("wheel_speed_rad_per_s", _f64),
        ("brake_pressure_bar", _f64),
        ("status", _u32),  # bits in Status
        ("safe_state_cause", _u32),  # SAFE_STATE_CAUSES, while SAFE_STATE is set
    ]


class ActuatorCommand(Message):
    """From the emulator only. 32 bytes; mode 0 velocity (m/s), 1 position (m)."""

    _type_name_ = "rigstack::ActuatorCommand/1"
    _fields_ = [
        ("tick", _u64),
        ("time_s", _f64),
        ("value", _f64),
        ("mode", _u8),
        ("padding", _u8 * 7),
    ]


class EmulatorState(Message):
    """The emulated sprung mass (Z*, Z*', W_T). 48 bytes."""

    _type_name_ = "rigstack::EmulatorState/1"
    _fields_ = [
        ("tick", _u64),
        ("time_s", _f64),
        ("position_m", _f64),
        ("velocity_m_per_s", _f64),
        ("load_transfer_n", _f64),
        ("drum_decel_m_per_s2", _f64),
    ]


class BrakeCommand(Message):
    """From each braking controller, on its own slot. 40 bytes.

    ``pressure_demand_bar`` is NaN for none; ``controller``, ``valves`` and
    ``phase`` are codes (CONTROLLERS, VALVES, PHASES); which slot applies is
    ``SafetyState.brake_slot``.
    """

    _type_name_ = "rigstack::BrakeCommand/1"
    _fields_ = [
        ("tick", _u64),
        ("time_s", _f64),
        ("supply_pressure_bar", _f64),
        ("pressure_demand_bar", _f64),
        ("controller", _u8),
        ("valves", _u8),
        ("phase", _u8),
        ("slot", _u8),
        ("padding", _u32),
    ]


class SequenceState(Message):
    """The test sequence, from each braking-controller process. 40 bytes."""

    _type_name_ = "rigstack::SequenceState/2"
    _fields_ = [
        ("tick", _u64),
        ("time_s", _f64),
        ("supply_pressure_bar", _f64),
        ("phase_start_s", _f64),
        ("phase", _u8),
        ("slot", _u8),
        ("padding", _u8 * 6),
    ]


class SafetyState(Message):
    """From the watchdog, once per tick: the latched trip and the brake-slot decision. 56 bytes."""

    _type_name_ = "rigstack::SafetyState/3"
    _fields_ = [
        ("tick", _u64),
        ("time_s", _f64),
        ("trip_tick", _u64),
        ("trip_value", _f64),
        ("select_sequence", _u64),
        ("trip_reason", _u32),  # TRIPS
        ("tripped", _u8),
        ("brake_slot", _u8),  # the slot applied at this tick; SLOT_NONE: released
        ("active_slot", _u8),
        ("standby_slot", _u8),
        ("slot_event", _u8),  # SLOT_EVENTS
        ("padding", _u8 * 7),
    ]


class Heartbeat(Message):
    """From every process, every tick it handles (and while idle). 56 bytes."""

    _type_name_ = "rigstack::Heartbeat/3"
    _fields_ = [
        ("tick", _u64),
        ("time_s", _f64),
        ("counter", _u64),
        ("lost_samples", _u64),
        ("deadline_misses", _u64),
        ("pid", _u32),
        ("role", _u8),  # ROLES
        ("state", _u8),
        ("run", _u16),
        ("log_drops", _u64),
    ]


class RunControl(Message):
    """Supervisor to the set: prepare, start or stop a run, safe stop, reset; in lockstep
    also hold, shadow and release the ticks for a swap (``slot``, ``tick``). 24 bytes."""

    _type_name_ = "rigstack::RunControl/3"
    _fields_ = [
        ("sequence", _u64),
        ("command", _u8),
        ("slot", _u8),
        ("run", _u16),
        ("padding", _u8 * 4),
        ("tick", _u64),
    ]


class BrakeSelect(Message):
    """Supervisor to watchdog and tick owner: the active controller slot from a tick on. 24 bytes."""

    _type_name_ = "rigstack::BrakeSelect/1"
    _fields_ = [
        ("sequence", _u64),
        ("from_tick", _u64),
        ("active_slot", _u8),
        ("standby_slot", _u8),
        ("padding", _u8 * 6),
    ]


#: The topic table (``rig_msgs::topics``), in its order: service name -> payload.
TOPICS: Dict[str, Type[Message]] = {
    "rigstack/sensor": SensorFrame,
    "rigstack/actuator": ActuatorCommand,
    "rigstack/emulator": EmulatorState,
    "rigstack/brake": BrakeCommand,
    "rigstack/sequence": SequenceState,
    "rigstack/safety": SafetyState,
    "rigstack/heartbeat": Heartbeat,
    "rigstack/run_control": RunControl,
    "rigstack/brake_select": BrakeSelect,
}

#: The table's short names (its entries' field names): ``sensor`` -> ``rigstack/sensor``.
TOPIC_FIELDS: Dict[str, str] = {name.split("/", 1)[1]: name for name in TOPICS}


def topic_name(topic: str) -> str:
    """The service name of a topic given by it or by its short name (``sensor``)."""
    if topic in TOPICS:
        return topic
    if topic in TOPIC_FIELDS:
        return TOPIC_FIELDS[topic]
    known = ", ".join(TOPIC_FIELDS)
    raise KeyError(f"no topic {topic!r} in the rig's table (topics: {known})")


def message_type(topic: str) -> Type[Message]:
    """The payload struct of a topic (service name or short name)."""
    return TOPICS[topic_name(topic)]


def decode_cdr(topic: str, payload: bytes) -> Message:
    """One recorded (or gateway) message of ``topic``: the CDR header, then the struct's bytes.

    Raises :class:`CdrError` when the payload is not that: another header
    (a big-endian or XCDR2 encoding), or a length that is not the struct's.
    """
    cls = message_type(topic)
    data = bytes(payload)
    size = ctypes.sizeof(cls)
    if data[:4] != CDR_LE_HEADER:
        raise CdrError(
            f"{topic}: CDR message of {len(data)} bytes without the little-endian "
            f"header 00 01 00 00 (starts {data[:4].hex(' ')})"
        )
    if len(data) != 4 + size:
        raise CdrError(
            f"{topic}: CDR message of {len(data)} bytes; {cls.type_name()} takes "
            f"{4 + size} (the header and {size})"
        )
    return cls.from_buffer_copy(data, 4)


def encode_cdr(message: Message) -> bytes:
    """A message as CDR: the little-endian header, then the struct's bytes."""
    return CDR_LE_HEADER + bytes(message)


def numpy_dtype(cls: Type[Message]) -> "np.dtype[np.void]":
    """The numpy structured dtype of a payload struct (same offsets and size)."""
    import numpy as np

    names: List[str] = []
    formats: List[Any] = []
    offsets: List[int] = []
    for name, ctype, *_ in cls._fields_:
        names.append(name)
        offsets.append(getattr(cls, name).offset)
        if issubclass(ctype, ctypes.Array):
            array: Any = ctype
            formats.append((np.dtype(_numpy_scalar(array._type_)), (array._length_,)))
        else:
            formats.append(np.dtype(_numpy_scalar(ctype)))
    return np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": ctypes.sizeof(cls)}
    )


def _numpy_scalar(ctype: Any) -> str:
    kind = "f" if ctype in (ctypes.c_double, ctypes.c_float) else "u"
    return f"<{kind}{ctypes.sizeof(ctype)}"


class Status:
    """``SensorFrame.status`` bits."""

    END_STOP = 1 << 0
    FORCE_SATURATED = 1 << 1
    SAFE_STATE = 1 << 2
    RUN_COMPLETE = 1 << 3
    DEGRADED = 1 << 4
    SIMULATED = 1 << 5
    IDLE = 1 << 6
    DRIVE_FAULT = 1 << 7

    @classmethod
    def bits(cls) -> Dict[str, int]:
        return {k: v for k, v in vars(cls).items() if k.isupper()}

    @classmethod
    def names(cls, status: int) -> List[str]:
        """The names of the bits set in ``status``."""
        return [k for k, v in cls.bits().items() if status & v]


#: ``BrakeCommand.phase`` / ``SequenceState.phase`` codes.
PHASES: Dict[int, str] = {
    0: "hold_speed",
    1: "apply",
    2: "braking",
    3: "stopped",
    4: "release",
    5: "done",
}
#: ``BrakeCommand.valves`` codes.
VALVES: Dict[int, str] = {0: "build", 1: "hold", 2: "dump"}
#: ``BrakeCommand.controller`` codes.
CONTROLLERS: Dict[int, str] = {
    0: "none",
    1: "locked_wheel",
    2: "rule_based",
    3: "slip_regulator",
    4: "external",
}
#: ``SafetyState.trip_reason`` codes.
TRIPS: Dict[int, str] = {
    0: "none",
    1: "stale_heartbeat",
    2: "stale_actuator_command",
    3: "stale_brake_command",
    4: "stroke_limit",
    5: "actuator_velocity",
    6: "load_cell_force",
    7: "brake_pressure",
    8: "non_finite",
    9: "emulation_diverged",
    10: "stale_sensor_frame",
    11: "drive_fault",
}
#: ``SensorFrame.safe_state_cause`` codes.
SAFE_STATE_CAUSES: Dict[int, str] = {
    0: "none",
    1: "watchdog_trip",
    2: "safety_timeout",
    3: "stale_actuator_command",
    4: "watchdog_lost",
    5: "safe_stop",
    6: "backend",
    7: "stopped",
}
#: ``SafetyState.slot_event`` codes.
SLOT_EVENTS: Dict[int, str] = {0: "none", 1: "switched", 2: "fell_back", 3: "stale"}
#: ``Heartbeat.role`` codes.
ROLES: Dict[int, str] = {
    0: "plant",
    1: "io",
    2: "emulator",
    3: "brake",
    4: "watchdog",
    5: "logger",
    6: "viewer",
}
#: No braking-controller slot: the brake is released.
SLOT_NONE = 0xFF
#: Where a session's idle ticks start (between runs, realtime only).
IDLE_TICK_BASE = 1 << 62


def is_idle_tick(tick: int) -> bool:
    """Whether ``tick`` is a session's idle tick, not a run's."""
    return tick >= IDLE_TICK_BASE
