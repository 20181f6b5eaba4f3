"""The rig's topics from another machine, over zenoh (``eclipse-zenoh``).

The rig PC's gateway (``rig-gateway``; the book's docs/src/recordings.md, "Over zenoh: the
gateway") publishes every iceoryx2 topic ``rigstack/<topic>`` on zenoh as
``rigstack/<rig_id>/<topic>``, each message in the recordings' encoding
(CDR: the 4-byte ``CDR_LE`` header, then the payload's own bytes), so the
decoding is the recordings' one, :func:`rigstack.messages.decode_cdr`.

    from rigstack.remote import subscribe_zenoh
    for frame in subscribe_zenoh("sensor", rig_id="rig-1",
                                 connect=["tcp/rig-pc.lab:7447"]):
        print(frame.tick, frame.drum_speed_m_per_s)

From a shell (one JSON line per message, or a summary with ``--report``):

    python -m rigstack.remote sensor --rig-id rig-1 --connect tcp/rig-pc.lab:7447

Only reading: the gateway declares nothing that takes a command, and
commands from other machines are out of scope.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time
from pathlib import Path
from typing import Any, Callable, Generator, Sequence

import zenoh

__all__ = [
    "ALL",
    "DEFAULT_RIG_ID",
    "topic_key",
    "zenoh_config",
    "subscribe_zenoh",
    "topic_schema",
    "gateway_status",
]

#: ``gateway.rig_id`` of the shipped config/rig.toml.
DEFAULT_RIG_ID = "rig-1"
_ROOT = "rigstack"


#: The topic argument that stands for every topic of the rig.
ALL = "*"


def topic_key(topic: str, rig_id: str = DEFAULT_RIG_ID) -> str:
    """The zenoh key of ``topic`` (``"sensor"`` or ``"rigstack/sensor"``) of
    rig ``rig_id``: ``rigstack/<rig_id>/sensor``; ``"*"``: every topic,
    ``rigstack/<rig_id>/*``."""
    short = topic[len(_ROOT) + 1 :] if topic.startswith(_ROOT + "/") else topic
    if not short or "/" in short or ("*" in short and short != ALL):
        raise ValueError(f"not a rigstack topic: {topic!r}")
    return f"{_ROOT}/{rig_id}/{short}"


def _topic_of_key(key: str) -> str:
    """``rigstack/<rig_id>/sensor`` -> ``rigstack/sensor``."""
    return f"{_ROOT}/{key.rsplit('/', 1)[-1]}"


def _full_topic(topic: str) -> str:
    return topic if topic.startswith(_ROOT + "/") else f"{_ROOT}/{topic}"


def zenoh_config(
    config: "str | Path | zenoh.Config | None" = None,
    *,
    connect: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    mode: str | None = None,
) -> zenoh.Config:
    """A zenoh configuration: ``config`` (a JSON5 file such as the rig's
    ``config/zenoh.json5``, or a ``zenoh.Config``), else zenoh's defaults
    with multicast scouting off (name the rig's endpoint in ``connect``);
    ``connect``, ``listen`` (endpoints such as ``"tcp/10.0.0.1:7447"``) and
    ``mode`` (``"peer"``, ``"client"``) replace the file's."""
    if isinstance(config, zenoh.Config):
        conf = config
    elif config is not None:
        path = Path(config)
        if not path.is_file():
            raise FileNotFoundError(f"zenoh configuration {path}: no such file")
        conf = zenoh.Config.from_file(str(path))
    else:
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
    if mode is not None:
        conf.insert_json5("mode", json.dumps(mode))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


def _decoder() -> Callable[[str, bytes, Any], Any]:
    """``decode(topic, payload, sample)``: the package's decoding, after a
    check that the sample's type name (its encoding's schema) is the one
    this package's struct has, once per topic."""
    # Imported when first needed: the structs are the package's, shared with
    # the iceoryx2 and recording readers.
    from rigstack.messages import decode_cdr, message_type

    checked: set[str] = set()

    def decode(topic: str, payload: bytes, sample: Any) -> Any:
        if topic not in checked:
            sent = _encoding_type_name(sample)
            known = message_type(topic).type_name()
            if sent is not None and sent != known:
                raise ValueError(
                    f"{topic}: the gateway sends {sent}, this rigstack package reads {known}: "
                    "install the package of the rig's own version"
                )
            checked.add(topic)
        return decode_cdr(topic, payload)

    return decode


def _encoding_type_name(sample: Any) -> str | None:
    """The iceoryx2 type name a sample's encoding carries
    (``application/cdr;rigstack::SensorFrame/1``), if any."""
    text = str(sample.encoding)
    _, sep, schema = text.partition(";")
    return schema if sep else None


def subscribe_zenoh(
    topic: str,
    rig_id: str = DEFAULT_RIG_ID,
    config: "str | Path | zenoh.Config | None" = None,
    *,
    connect: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    timeout_s: float | None = None,
    raw: bool = False,
    with_time: bool = False,
    on_ready: Any = None,
) -> Generator[Any, None, None]:
    """Yields every message of ``topic`` (``"sensor"``, ``"rigstack/safety"``,
    ...) that rig ``rig_id``'s gateway publishes from now on, in order,
    decoded by :func:`rigstack.messages.decode_cdr` (``raw=True``: the CDR
    bytes); a sample whose type name (its encoding,
    ``application/cdr;rigstack::SensorFrame/1``) is not this package's
    raises ``ValueError``. ``with_time=True`` yields ``(receive_time_ns, message)``, the
    time from ``time.time_ns()`` when zenoh handed the sample over.
    ``topic="*"`` (:data:`ALL`): every topic, each message as ``(topic,
    message)`` (``(topic, receive_time_ns, message)`` with ``with_time``).

    The session is opened with :func:`zenoh_config` (``config``, ``connect``,
    ``listen``) and closed when the iterator is. ``timeout_s``: the iterator
    ends once no message has come for that long (None: waits for ever).
    ``on_ready()`` is called once the subscription is declared.

    Samples are queued as they arrive (zenoh's thread is never held up by a
    slow consumer), so nothing is lost on this side; what the gateway or the
    network dropped shows as a gap in the messages' ticks.
    """
    every = topic == ALL
    full = topic if every else _full_topic(topic)
    key = topic_key(full, rig_id)
    decode = None if raw else _decoder()
    arrived: "queue.SimpleQueue[tuple[int, Any]]" = queue.SimpleQueue()

    def on_sample(sample: Any) -> None:
        arrived.put((time.time_ns(), sample))

    session = zenoh.open(zenoh_config(config, connect=connect, listen=listen))
    try:
        subscriber = session.declare_subscriber(key, on_sample)
        try:
            if on_ready is not None:
                on_ready()
            while True:
                try:
                    at_ns, sample = arrived.get(timeout=timeout_s)
                except queue.Empty:
                    return
                payload = sample.payload.to_bytes()
                of = _topic_of_key(str(sample.key_expr)) if every else full
                message = payload if decode is None else decode(of, payload, sample)
                if every:
                    yield (of, at_ns, message) if with_time else (of, message)
                else:
                    yield (at_ns, message) if with_time else message
        finally:
            subscriber.undeclare()
    finally:
        session.close()


def _query_json(
    key: str,
    config: "str | Path | zenoh.Config | None",
    connect: Sequence[str] | None,
    timeout_s: float,
) -> list[dict[str, Any]]:
    session = zenoh.open(zenoh_config(config, connect=connect))
    try:
        answers = []
        for reply in session.get(key, timeout=timeout_s):
            if reply.ok is not None:
                answers.append(json.loads(reply.ok.payload.to_bytes()))
        return answers
    finally:
        session.close()


def topic_schema(
    topic: str,
    rig_id: str = DEFAULT_RIG_ID,
    config: "str | Path | zenoh.Config | None" = None,
    *,
    connect: Sequence[str] | None = None,
    timeout_s: float = 5.0,
) -> dict[str, Any]:
    """What the gateway's queryable ``rigstack/<rig_id>/<topic>/schema``
    answers: ``topic``, ``key``, ``type_name`` (``rigstack::SensorFrame/1``),
    ``schema_name``, ``schema_encoding`` (``ros2msg``), ``schema`` (the
    definition), ``message_encoding`` (``cdr``) and ``decimation``. Raises
    ``LookupError`` when no gateway answered within ``timeout_s``."""
    key = topic_key(_full_topic(topic), rig_id) + "/schema"
    answers = _query_json(key, config, connect, timeout_s)
    if not answers:
        raise LookupError(f"no gateway answered {key} within {timeout_s} s")
    return answers[0]


def gateway_status(
    rig_id: str = DEFAULT_RIG_ID,
    config: "str | Path | zenoh.Config | None" = None,
    *,
    connect: Sequence[str] | None = None,
    timeout_s: float = 5.0,
) -> dict[str, Any]:
    """The gateway's counts (``rigstack/<rig_id>/gateway/status``): per
    topic ``received``, ``published`` and ``lost`` (samples its own queue
    dropped), the newest ``last_tick`` and the run's ``wall_start_unix_ns``."""
    key = f"{_ROOT}/{rig_id}/gateway/status"
    answers = _query_json(key, config, connect, timeout_s)
    if not answers:
        raise LookupError(f"no gateway answered {key} within {timeout_s} s")
    return answers[0]


def _fields(message: Any) -> dict[str, Any]:
    """A ctypes struct's fields as a dict (arrays as lists)."""
    out = {}
    for name, *_ in getattr(message, "_fields_", []):
        value = getattr(message, name)
        if hasattr(value, "__len__") and not isinstance(value, (bytes, str)):
            value = list(value)
        out[name] = value
    return out


_RUN_COMPLETE = 1 << 3  # rig_msgs::status::RUN_COMPLETE


def _main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m rigstack.remote",
        description="Subscribe to a rig's topic on zenoh (its gateway) and print each message.",
    )
    parser.add_argument(
        "topic", help="sensor, actuator, safety, ... (or rigstack/sensor); '*': every topic"
    )
    parser.add_argument("--rig-id", default=DEFAULT_RIG_ID)
    parser.add_argument("--config", help="zenoh configuration file (JSON5)")
    parser.add_argument("--connect", action="append", help="endpoint to connect to (repeatable)")
    parser.add_argument("--listen", action="append", help="endpoint to listen on (repeatable)")
    parser.add_argument("--count", type=int, help="stop after this many messages")
    parser.add_argument("--timeout-s", type=float, help="stop after this long without a message")
    parser.add_argument(
        "--until-run-complete",
        action="store_true",
        help="sensor: stop after the run's last frame (status RUN_COMPLETE)",
    )
    parser.add_argument(
        "--report",
        action="store_true",
        help="print one JSON summary at the end (count, ticks, order, gaps of the topic, or with "
        "'*' of the sensor frames; messages per topic) instead of each message",
    )
    parser.add_argument(
        "--times",
        type=Path,
        help="write 'tick receive_time_ns' per message to this file (for latency)",
    )
    parser.add_argument(
        "--ready-file", type=Path, help="create this file once the subscription is declared"
    )
    parser.add_argument("--schema", action="store_true", help="print the topic's schema and exit")
    args = parser.parse_args(argv)

    if args.schema:
        schema = topic_schema(args.topic, args.rig_id, args.config, connect=args.connect)
        print(json.dumps(schema, indent=2))
        return 0

    def ready() -> None:
        if args.ready_file is not None:
            args.ready_file.write_text("ready\n")
        print("subscribed", file=sys.stderr, flush=True)

    ticks: list[int] = []
    times: list[tuple[int, int]] = []
    complete = False
    started = time.monotonic()
    messages = subscribe_zenoh(
        args.topic,
        args.rig_id,
        args.config,
        connect=args.connect,
        listen=args.listen,
        timeout_s=args.timeout_s,
        with_time=True,
        on_ready=ready,
    )
    every = args.topic == ALL
    # With "*": the sensor frames are the ones counted, ordered and timed.
    counted = "rigstack/sensor" if every else _full_topic(args.topic)
    per_topic: dict[str, int] = {}
    try:
        for item in messages:
            of, at_ns, message = item if every else (counted, *item)
            per_topic[of] = per_topic.get(of, 0) + 1
            if not args.report:
                print(json.dumps({"topic": of, **_fields(message)}), flush=True)
            if of != counted:
                continue
            tick = getattr(message, "tick", None)
            if tick is not None:
                ticks.append(int(tick))
                if args.times is not None:
                    times.append((int(tick), int(at_ns)))
            if args.until_run_complete and int(getattr(message, "status", 0)) & _RUN_COMPLETE:
                complete = True
                break
            if args.count is not None and len(ticks) >= args.count:
                break
    except KeyboardInterrupt:
        pass
    finally:
        messages.close()
    if args.times is not None:
        args.times.write_text("".join(f"{t} {ns}\n" for t, ns in times))
    if args.report:
        steps = [b - a for a, b in zip(ticks, ticks[1:])]
        report = {
            "topic": counted,
            "key": topic_key(args.topic, args.rig_id),
            "per_topic": per_topic,
            "messages": len(ticks),
            "first_tick": ticks[0] if ticks else None,
            "last_tick": ticks[-1] if ticks else None,
            "in_order": all(s > 0 for s in steps),
            "missing": sum(s - 1 for s in steps if s > 1),
            "out_of_order": sum(1 for s in steps if s <= 0),
            "run_complete": complete,
            "wall_s": time.monotonic() - started,
        }
        print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_main())
