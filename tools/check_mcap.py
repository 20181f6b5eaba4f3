#!/usr/bin/env python3
"""Check a rigstack recording with the official Python MCAP reader.

Opens the file, decodes every message as ROS 2 CDR with its ros2msg schema
(mcap-ros2-support, the ROS 2 decoder of the MCAP project) and prints, as
JSON on stdout, per topic: the message count, the schema name, the schema encoding
and the message encoding; the file's metadata records; its gap records; the
controller swaps; and the tick continuity of each tick topic.

    pip install -r tools/requirements-test.txt   # mcap, mcap-ros2-support
    python3 tools/check_mcap.py run.mcap
    python3 tools/check_mcap.py --allow-torn killed.mcap

Without --allow-torn the file must be complete (summary and footer). With
--allow-torn it is read linearly (NonSeekingReader, as a file left by a
killed logger has no footer) and reading stops quietly at the torn tail;
"torn" in the output says whether it had one.

No silent loss: on each tick topic (sensor, actuator, emulator, brake,
sequence, safety; the brake and sequence topics count a tick once any
controller slot published it), every tick from 0 to the topic's last that
has no message must be covered by a gap record of that topic
(rigstack/recording_gap: {topic, first_missing_tick, last_missing_tick,
missing_ticks, reason}). This tool checks the ticks itself and lists the
uncovered runs under "continuity" -> topic -> "unrecorded".

"swaps" lists each change of the applied brake slot with the controllers of
both slots there, read from the watchdog's decision as the Rust reader
(rig_recording) reads it: SafetyState.brake_slot is the slot applied at its
tick (255 = none, brake released), a tick without a safety state has no
decision (it is no swap and no slot is assumed), and "selected" is true when
the decision's slot_event is SWITCHED (a supervisor's selection took effect;
otherwise a fallback). A safety state without brake_slot or slot_event, or a
brake command without slot, is a decode failure, as it is for the Rust
reader.

Exit status: 0 when every message decoded and every missing tick has its gap
record, 3 when some missing ticks have none (the report is printed all the
same), 2 on a decode failure (or a channel that is not cdr with a ros2msg
schema), 1 when the file cannot be read.

A NaN or infinite double is what it was in the run (CDR keeps a double's 8
bytes); the report prints it as NaN or Infinity, which Python's json reads.
"""

import argparse
import bisect
import json
import sys
from collections import OrderedDict

from mcap.decoder import DecoderFactory
from mcap.exceptions import DecoderNotFoundError
from mcap.reader import NonSeekingReader, make_reader
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

GAP_TOPIC = "rigstack/recording_gap"
TICK_TOPICS = (
    "rigstack/sensor",
    "rigstack/actuator",
    "rigstack/emulator",
    "rigstack/brake",
    "rigstack/sequence",
    "rigstack/safety",
)
SAFETY_TOPIC = "rigstack/safety"
BRAKE_TOPIC = "rigstack/brake"
SLOT_NONE = 0xFF
# rig_msgs::slot_event::SWITCHED
SLOT_EVENT_SWITCHED = 1
# rig_msgs::ControllerKind codes and as_str() names.
CONTROLLERS = {0: "none", 1: "locked_wheel", 2: "rule_based", 3: "slip_regulator"}
EXIT_UNRECORDED_GAP = 3


class DecodeFailure(Exception):
    """A message (or a schema) that does not decode as ROS 2 CDR."""


def _as_dict(message) -> dict:
    """A decoded ROS 2 message as a dict of its fields (nested ones too)."""
    out = {}
    for field in getattr(message, "__slots__", ()):
        value = getattr(message, field, None)
        if hasattr(value, "__slots__") and hasattr(value, "_type"):
            value = _as_dict(value)
        elif isinstance(value, (bytes, bytearray)):
            value = list(value)
        elif hasattr(value, "tolist"):  # an array of a fixed-size field
            value = value.tolist()
        out[field] = value
    return out


def _required_int(decoded: dict, field: str, topic: str, schema) -> int:
    """A field every message of `topic` has (the Rust reader refuses one without)."""
    value = decoded.get(field)
    if not isinstance(value, int) or isinstance(value, bool):
        schema_name = schema.name if schema else "no schema"
        raise DecodeFailure(
            f"{topic} ({schema_name}): message at tick {decoded.get('tick')} "
            f"without integer `{field}`"
        )
    return value


class CdrDecoderFactory(DecoderFactory):
    """mcap-ros2-support's decoder, with its failures as DecodeFailure and
    its messages as dicts."""

    def __init__(self):
        self._ros2 = Ros2DecoderFactory()

    def decoder_for(self, message_encoding, schema):
        try:
            decode = self._ros2.decoder_for(message_encoding, schema)
        except Exception as e:  # a schema its parser refuses
            name = schema.name if schema else "no schema"
            raise DecodeFailure(f"schema {name}: {type(e).__name__}: {e}") from e
        if decode is None:
            name = f"{schema.name} ({schema.encoding})" if schema else "no schema"
            raise DecodeFailure(
                f"message encoding {message_encoding!r} with {name}: "
                "only cdr with a ros2msg schema is read"
            )

        def decode_dict(data: bytes) -> dict:
            try:
                return _as_dict(decode(data))
            except Exception as e:  # short or malformed CDR
                raise DecodeFailure(
                    f"{schema.name}: not a CDR message of its schema "
                    f"({len(data)} bytes): {type(e).__name__}: {e}"
                ) from e

        return decode_dict


class TickHoles:
    """The ticks of one topic that have not been seen, from 0 to the newest.

    Streams: memory grows with the number of holes, not of ticks. Ticks may
    come in any order (two controller slots, overlapping parts).
    """

    def __init__(self):
        self.next = 0  # the tick after the newest seen
        self.seen_any = False
        self.messages = 0
        self.holes = []  # [first, last] inclusive, ascending, disjoint

    def add(self, tick: int):
        self.messages += 1
        self.seen_any = True
        if tick >= self.next:
            if tick > self.next:
                self.holes.append([self.next, tick - 1])
            self.next = tick + 1
            return
        i = bisect.bisect_right(self.holes, tick, key=lambda h: h[0]) - 1
        if i < 0:
            return
        first, last = self.holes[i]
        if not first <= tick <= last:
            return
        rest = []
        if first < tick:
            rest.append([first, tick - 1])
        if tick < last:
            rest.append([tick + 1, last])
        self.holes[i : i + 1] = rest


def _subtract(holes, covered):
    """The parts of `holes` (ranges) not in `covered` (ranges)."""
    covered = sorted(covered)
    out = []
    for first, last in holes:
        start = first
        for c_first, c_last in covered:
            if c_last < start or c_first > last:
                continue
            if c_first > start:
                out.append([start, c_first - 1])
            start = max(start, c_last + 1)
            if start > last:
                break
        if start <= last:
            out.append([start, last])
    return out


class Collector:
    def __init__(self):
        self.topics: "OrderedDict[str, dict]" = OrderedDict()
        self.ticks = {topic: TickHoles() for topic in TICK_TOPICS}
        self.gaps = []
        # tick -> the watchdog's decision (brake_slot, slot_event, time_s),
        # and (slot, tick) -> controller code
        self.decisions = {}
        self.controllers = {}
        self.selects = []

    def add(self, schema, channel, decoded):
        entry = self.topics.get(channel.topic)
        if entry is None:
            entry = self.topics[channel.topic] = OrderedDict(
                messages=0,
                schema=schema.name if schema else None,
                schema_encoding=schema.encoding if schema else None,
                message_encoding=channel.message_encoding,
            )
        entry["messages"] += 1
        topic = channel.topic
        if topic in self.ticks and isinstance(decoded.get("tick"), int):
            tick = decoded["tick"]
            self.ticks[topic].add(tick)
            if topic == SAFETY_TOPIC:
                self.decisions[tick] = (
                    _required_int(decoded, "brake_slot", topic, schema),
                    _required_int(decoded, "slot_event", topic, schema),
                    decoded.get("time_s"),
                )
            elif topic == BRAKE_TOPIC:
                slot = _required_int(decoded, "slot", topic, schema)
                self.controllers[(slot, tick)] = decoded.get("controller")
        elif topic == GAP_TOPIC:
            self.gaps.append(decoded)
        elif topic == "rigstack/brake_select":
            self.selects.append(decoded)

    def continuity(self):
        out = OrderedDict()
        for topic, holes in self.ticks.items():
            if not holes.seen_any:
                continue
            recorded = [
                [g["first_missing_tick"], g["last_missing_tick"]]
                for g in self.gaps
                if g.get("topic") == topic and g.get("missing_ticks", 0) > 0
            ]
            unrecorded = _subtract(holes.holes, recorded)
            out[topic] = OrderedDict(
                last_tick=holes.next - 1,
                messages=holes.messages,
                missing_ticks=sum(b - a + 1 for a, b in holes.holes),
                unrecorded=unrecorded,
                unrecorded_ticks=sum(b - a + 1 for a, b in unrecorded),
            )
        return out

    def _controller_at(self, slot, tick):
        if slot == SLOT_NONE:
            return "released"
        # Its command there, else its latest before, else its first after.
        code = self.controllers.get((slot, tick))
        if code is None:
            before = [t for (s, t) in self.controllers if s == slot and t <= tick]
            after = [t for (s, t) in self.controllers if s == slot and t > tick]
            if before:
                code = self.controllers[(slot, max(before))]
            elif after:
                code = self.controllers[(slot, min(after))]
            else:
                return "unknown"
        return CONTROLLERS.get(code, "unknown")

    def swaps(self):
        """Each change of the applied slot between ticks with a decision."""
        out = []
        previous = None
        for tick in sorted(self.decisions):
            slot, slot_event, time_s = self.decisions[tick]
            if previous is not None and slot != previous:
                out.append(
                    OrderedDict(
                        tick=tick,
                        time_s=time_s,
                        from_slot=previous,
                        to_slot=slot,
                        from_controller=self._controller_at(previous, tick),
                        to_controller=self._controller_at(slot, tick),
                        selected=slot_event == SLOT_EVENT_SWITCHED,
                    )
                )
            previous = slot
        return out


def check(path: str, allow_torn: bool) -> dict:
    collector = Collector()
    metadata = {}
    torn = False
    tail_error = None
    with open(path, "rb") as f:
        if allow_torn:
            reader = NonSeekingReader(f, decoder_factories=[CdrDecoderFactory()])
            try:
                for schema, channel, _message, decoded in reader.iter_decoded_messages(
                    log_time_order=False
                ):
                    collector.add(schema, channel, decoded)
            except (DecodeFailure, DecoderNotFoundError):
                raise
            except Exception as e:  # the torn tail: whatever the reader raises there
                torn, tail_error = True, f"{type(e).__name__}: {e}"
            f.seek(0)
            try:
                for record in NonSeekingReader(f).iter_metadata():
                    metadata[record.name] = dict(record.metadata)
            except Exception:
                pass
            if not torn:
                # A linear read that ends cleanly has still lost its footer if
                # the file does not end with the magic.
                f.seek(-8, 2)
                torn = f.read(8) != b"\x89MCAP0\r\n"
        else:
            reader = make_reader(f, decoder_factories=[CdrDecoderFactory()])
            for schema, channel, _message, decoded in reader.iter_decoded_messages(
                log_time_order=False
            ):
                collector.add(schema, channel, decoded)
            for record in reader.iter_metadata():
                metadata[record.name] = dict(record.metadata)
    continuity = collector.continuity()
    return OrderedDict(
        file=path,
        torn=torn,
        tail_error=tail_error,
        total_messages=sum(t["messages"] for t in collector.topics.values()),
        topics=collector.topics,
        metadata=metadata,
        gaps=collector.gaps,
        swaps=collector.swaps(),
        continuity=continuity,
        unrecorded_gap_ticks=sum(c["unrecorded_ticks"] for c in continuity.values()),
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("file", help="the recording (.mcap)")
    parser.add_argument(
        "--allow-torn",
        action="store_true",
        help="read linearly and stop at a torn tail (a logger killed mid-run)",
    )
    args = parser.parse_args()
    try:
        report = check(args.file, args.allow_torn)
    except (DecodeFailure, DecoderNotFoundError) as e:
        print(f"check_mcap: decode failure: {e}", file=sys.stderr)
        return 2
    except Exception as e:
        print(f"check_mcap: cannot read {args.file}: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    json.dump(report, sys.stdout, indent=2)
    print()
    if report["unrecorded_gap_ticks"] > 0:
        for topic, c in report["continuity"].items():
            if c["unrecorded"]:
                print(
                    f"check_mcap: {topic}: ticks missing without a gap record: "
                    + ", ".join(f"{a}..{b}" for a, b in c["unrecorded"][:10]),
                    file=sys.stderr,
                )
        return EXIT_UNRECORDED_GAP
    return 0


if __name__ == "__main__":
    sys.exit(main())
