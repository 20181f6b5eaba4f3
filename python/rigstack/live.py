"""Live topics of a running set over iceoryx2 (the PyPI ``iceoryx2`` 0.10.0).

:func:`subscribe` opens one topic of the set on an iceoryx2 prefix and root
(those of ``rig test --ipc-prefix/--ipc-root``, or of a run's
``config/iceoryx2.toml``) and iterates over its messages, each a copy of the
payload struct (:mod:`rigstack.messages`).

What it costs the set: one subscriber slot and one node (``rig_msgs::topics``
says how many are left for tools). The rig's publishers never wait for a
reader (iceoryx2's safe overflow), so a slow Python reader loses its own
oldest samples and nothing else; with the default buffer of 4096 samples it
may fall ~4 s behind a 1 kHz topic before it does. The reader polls (no
event listener: every listener would cost each of the set's publishes a
datagram), sleeping ``poll_s`` between empty polls.
"""

from __future__ import annotations

import time
from typing import Any, Iterator, Optional, Type

from . import messages

__all__ = ["Subscription", "subscribe", "DEFAULT_PREFIX", "DEFAULT_ROOT"]

#: The default set's iceoryx2 prefix and root (`rig test`, `rig up`).
DEFAULT_PREFIX = "rigstack_"
DEFAULT_ROOT = "/tmp/rigstack/"

_NODE_NAME = "rigstack-py"


def _iox2() -> Any:
    import iceoryx2

    # iceoryx2 warns on stderr that no config file was loaded: ours is built
    # here. IOX2_LOG_LEVEL still wins.
    iceoryx2.set_log_level_from_env_or(iceoryx2.LogLevel.Error)
    return iceoryx2


def _config(iox2: Any, prefix: Optional[str], root: Optional[str], config: Optional[str]) -> Any:
    """iceoryx2's config: from ``config`` (a file) or the defaults, then
    ``prefix`` and ``root`` over it."""
    if config is not None:
        cfg = iox2.config.from_file(iox2.FilePath.new(str(config)))
    else:
        cfg = iox2.config.default()
        prefix = DEFAULT_PREFIX if prefix is None else prefix
        root = DEFAULT_ROOT if root is None else root
    if prefix is not None:
        cfg.global_cfg.prefix = iox2.FileName.new(prefix)
    if root is not None:
        # As the set's nodes have it (rig_node::ipc::IpcSettings::config).
        cfg.global_cfg.root_path = iox2.Path.new(root if root.endswith("/") else root + "/")
    return cfg


class Subscription:
    """A subscriber on one topic of a running set; iterate it for messages.

    Iteration ends once the topic's publishers are gone and its buffer is
    drained (the tick owner exits at the end of a ``rig test``), or never
    if ``until_unpublished`` is false. Use it as a context manager, or call
    :meth:`close`, to give the slot back at once.
    """

    def __init__(
        self,
        topic: str,
        *,
        prefix: Optional[str] = None,
        root: Optional[str] = None,
        config: Optional[str] = None,
        buffer: int = 4096,
        wait_s: float = 10.0,
        poll_s: float = 0.005,
        until_unpublished: bool = True,
        idle: bool = False,
    ):
        iox2 = _iox2()
        self.topic = messages.topic_name(topic)
        self.message_type: Type[messages.Message] = messages.TOPICS[self.topic]
        self.poll_s = poll_s
        self.until_unpublished = until_unpublished
        self.idle = idle
        #: Messages this subscription has yielded.
        self.received = 0
        cfg = _config(iox2, prefix, root, config)
        self._where = (
            f"prefix {cfg.global_cfg.prefix}, root {cfg.global_cfg.root_path}"
            if config is None
            else f"config {config}"
        )
        self._node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(_NODE_NAME))
            .config(cfg)
            # Ctrl-C stays Python's KeyboardInterrupt.
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        name = iox2.ServiceName.new(self.topic)
        deadline = time.monotonic() + wait_s
        while not iox2.Service.does_exist(
            name, cfg, iox2.MessagingPattern.PublishSubscribe, iox2.ServiceType.Ipc
        ):
            if time.monotonic() >= deadline:
                raise TimeoutError(
                    f"no service {self.topic} on iceoryx2 {self._where} within {wait_s} s: "
                    "is the set running, on that prefix and root?"
                )
            time.sleep(0.01)
        try:
            self._service = (
                self._node.service_builder(name).publish_subscribe(self.message_type).open()
            )
        except Exception as e:
            raise RuntimeError(
                f"opening {self.topic} ({self.message_type.type_name()}) on iceoryx2 "
                f"{self._where}: {e!r} (IncompatibleTypes: the set runs another "
                "layout version than this package)"
            ) from e
        self._subscriber = (
            self._service.subscriber_builder()
            .buffer_size(max(1, min(buffer, self._max_buffer())))
            .create()
        )
        self._published = False

    def _max_buffer(self) -> int:
        try:
            return int(self._service.static_config.subscriber_max_buffer_size)
        except Exception:  # an older binding without it: the rig's depth
            return 4096

    def publishers(self) -> int:
        """How many publishers the topic has now."""
        return int(self._service.dynamic_config.number_of_publishers)

    def try_receive(self) -> Optional[messages.Message]:
        """The next buffered message, or None (a session's idle-tick
        messages skipped unless the subscription takes ``idle``)."""
        while True:
            sample = self._subscriber.receive()
            if sample is None:
                return None
            # A copy: a subscriber may hold only a couple of samples at once.
            message = self.message_type.from_buffer_copy(sample.payload().contents)
            sample.delete()
            if not self.idle and messages.is_idle_tick(getattr(message, "tick", 0)):
                continue
            self.received += 1
            return message

    def __iter__(self) -> Iterator[messages.Message]:
        while True:
            message = self.try_receive()
            if message is not None:
                self._published = True
                yield message
                continue
            if self.until_unpublished:
                if self.publishers() > 0:
                    self._published = True
                elif self._published:
                    # A sample sent just before its publisher left.
                    message = self.try_receive()
                    if message is None:
                        return
                    yield message
                    continue
            time.sleep(self.poll_s)

    def close(self) -> None:
        """Gives the subscriber slot and the node back."""
        for attr in ("_subscriber", "_service", "_node"):
            port = getattr(self, attr, None)
            if port is not None and hasattr(port, "delete"):
                port.delete()
            setattr(self, attr, None)

    def __enter__(self) -> "Subscription":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def subscribe(
    topic: str,
    prefix: Optional[str] = None,
    root: Optional[str] = None,
    *,
    config: Optional[str] = None,
    buffer: int = 4096,
    wait_s: float = 10.0,
    poll_s: float = 0.005,
    until_unpublished: bool = True,
    idle: bool = False,
) -> Subscription:
    """Subscribes to ``topic`` (``rigstack/sensor`` or ``sensor``) of a running set.

    - ``prefix``, ``root``: the set's iceoryx2 prefix and root (default
      ``rigstack_`` and ``/tmp/rigstack/``, the default set's), or
    - ``config``: a run's ``config/iceoryx2.toml`` (``rig ctl
      iox2-config``), with ``prefix``/``root`` over it if given too.
    - ``buffer``: samples kept for this reader (at most the topic's 4096).
    - ``wait_s``: how long to wait for the topic to exist (a set starting).
    - ``idle``: yield a session's idle-tick messages too (the set ticking
      between runs, ``messages.is_idle_tick``; a ``rig test`` is a session
      of one run, so they come before and after it). By default only a
      run's messages are yielded, as the logger records only those.

    Returns a :class:`Subscription`: iterate it for messages (copies of
    the payload struct), which ends once the publishers are gone::

        with rigstack.subscribe("sensor", prefix="rigstack_") as frames:
            for frame in frames:
                print(frame.tick, frame.drum_speed_m_per_s)
    """
    return Subscription(
        topic,
        prefix=prefix,
        root=root,
        config=config,
        buffer=buffer,
        wait_s=wait_s,
        poll_s=poll_s,
        until_unpublished=until_unpublished,
        idle=idle,
    )
