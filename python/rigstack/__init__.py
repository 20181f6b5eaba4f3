"""Python client of the rigstack braking test rig.

- :mod:`rigstack.messages`: the rig's messages as ctypes structs (the same
  layouts and iceoryx2 type names as ``shared/msgs``), the topic table, and
  their CDR encoding (:func:`~rigstack.messages.decode_cdr`).
- :func:`subscribe`: a running set's live topics over iceoryx2
  (:mod:`rigstack.live`).
- :mod:`rigstack.recording`: recordings as numpy arrays or pandas frames.
- ``rigstack-watch`` (or ``python -m rigstack.watch``): a terminal live view of a run.
"""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version
from typing import TYPE_CHECKING, Any, Optional

from . import messages
from .messages import TOPICS, decode_cdr, encode_cdr

if TYPE_CHECKING:
    from . import recording
    from .live import Subscription

#: The installed package's version: the Cargo workspace's. The source tree on
#: ``sys.path`` without an install has no metadata to read it from.
try:
    __version__ = _version("rigstack")
except PackageNotFoundError:
    __version__ = "0+uninstalled"

__all__ = ["messages", "recording", "subscribe", "TOPICS", "decode_cdr", "encode_cdr"]


def subscribe(
    topic: str, prefix: Optional[str] = None, root: Optional[str] = None, **kwargs: Any
) -> "Subscription":
    """Subscribes to a topic of a running set: :func:`rigstack.live.subscribe`."""
    from .live import subscribe as live_subscribe

    return live_subscribe(topic, prefix, root, **kwargs)


def __getattr__(name: str) -> Any:
    # numpy and mcap only when recordings are read.
    if name == "recording":
        import importlib

        return importlib.import_module(".recording", __name__)
    raise AttributeError(f"module 'rigstack' has no attribute {name!r}")
