"""The ctypes structs against the Rust layouts.

``layouts_path`` (conftest) is the JSON that ``cargo run -q -p rig-msgs
--example layouts`` prints: every message's size, alignment, iceoryx2 type
name and fields (name, offset, size, type) as the Rust compiler lays them
out, the topic table and the enum codes.
"""

import ctypes
import json
import math

import pytest

from rigstack import messages

_RUST_TYPES = {
    ctypes.c_uint8: "u8",
    ctypes.c_uint16: "u16",
    ctypes.c_uint32: "u32",
    ctypes.c_uint64: "u64",
    ctypes.c_double: "f64",
}


@pytest.fixture(scope="module")
def layouts(layouts_path):
    with open(layouts_path) as f:
        return json.load(f)


def rust_type(ctype) -> str:
    if issubclass(ctype, ctypes.Array):
        return f"[{rust_type(ctype._type_)}; {ctype._length_}]"
    return _RUST_TYPES[ctype]


def python_layout(cls):
    return [
        dict(
            name=name,
            offset=getattr(cls, name).offset,
            size=getattr(cls, name).size,
            type=rust_type(ctype),
        )
        for name, ctype in cls._fields_
    ]


def test_every_rust_message_has_a_struct_with_its_size_alignment_and_type_name(layouts):
    rust = {m["name"]: m for m in layouts["messages"]}
    python = {cls.__name__: cls for cls in messages.TOPICS.values()}
    assert sorted(python) == sorted(rust)
    for name, m in rust.items():
        cls = python[name]
        assert ctypes.sizeof(cls) == m["size"], name
        assert ctypes.alignment(cls) == m["align"], name
        assert cls.type_name() == m["type_name"], name


def test_every_field_has_the_rust_name_offset_size_and_type_in_order(layouts):
    for m in layouts["messages"]:
        cls = getattr(messages, m["name"])
        assert python_layout(cls) == m["fields"], m["name"]


def test_the_topic_table_names_each_topic_with_its_payload_in_table_order(layouts):
    rust = [(t["name"], t["type_name"]) for t in layouts["topics"]]
    python = [(name, cls.type_name()) for name, cls in messages.TOPICS.items()]
    assert python == rust
    assert messages.TOPIC_FIELDS == {t["field"]: t["name"] for t in layouts["topics"]}
    assert messages.topic_name("sensor") == "rigstack/sensor"
    with pytest.raises(KeyError, match="no topic 'sensors'"):
        messages.topic_name("sensors")


def test_the_enum_codes_are_the_rust_ones(layouts):
    codes = layouts["codes"]
    as_ints = lambda table: {int(k): v for k, v in table.items()}  # noqa: E731
    assert messages.Status.bits() == codes["status"]
    assert messages.PHASES == as_ints(codes["phase"])
    assert messages.VALVES == as_ints(codes["valves"])
    assert messages.CONTROLLERS == as_ints(codes["controller"])
    assert messages.TRIPS == as_ints(codes["trip"])
    assert messages.SAFE_STATE_CAUSES == as_ints(codes["safe_state_cause"])
    assert messages.SLOT_EVENTS == as_ints(codes["slot_event"])
    assert messages.ROLES == as_ints(codes["role"])
    assert messages.SLOT_NONE == codes["slot_none"]
    assert messages.IDLE_TICK_BASE == codes["idle_tick_base"]


def test_the_numpy_dtypes_have_the_struct_layouts(layouts):
    for m in layouts["messages"]:
        dtype = messages.numpy_dtype(getattr(messages, m["name"]))
        assert dtype.itemsize == m["size"], m["name"]
        assert [(f, dtype.fields[f][1]) for f in dtype.names] == [
            (f["name"], f["offset"]) for f in m["fields"]
        ]


def test_a_cdr_message_is_the_header_and_the_structs_bytes_and_round_trips():
    frame = messages.SensorFrame(tick=7, time_s=0.007, brake_pressure_bar=math.nan, status=8)
    data = messages.encode_cdr(frame)
    assert data[:4] == b"\x00\x01\x00\x00"
    assert len(data) == 84
    # tick, little-endian, right after the header
    assert data[4:12] == (7).to_bytes(8, "little")
    back = messages.decode_cdr("rigstack/sensor", data)
    assert back.tick == 7 and back.status == 8
    assert math.isnan(back.brake_pressure_bar)
    assert messages.decode_cdr("sensor", data) == back
    select = messages.BrakeSelect(sequence=3, from_tick=120, active_slot=1, standby_slot=0)
    assert messages.decode_cdr("brake_select", messages.encode_cdr(select)) == select


def test_a_payload_of_another_length_or_header_is_refused_naming_the_topic():
    data = messages.encode_cdr(messages.SafetyState(tick=1))
    with pytest.raises(messages.CdrError, match=r"rigstack/safety: CDR message of 59 bytes"):
        messages.decode_cdr("rigstack/safety", data[:-1])
    with pytest.raises(messages.CdrError, match="without the little-endian header"):
        messages.decode_cdr("rigstack/safety", b"\x01\x00\x00\x00" + data[4:])
    with pytest.raises(messages.CdrError, match="takes 60"):
        messages.decode_cdr("rigstack/safety", messages.encode_cdr(messages.SensorFrame()))
