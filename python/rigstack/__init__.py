"""Python client of the rigstack braking test rig.

- :mod:`rigstack.messages`: the rig's messages as ctypes structs (the same
  layouts and iceoryx2 type names as ``shared/msgs``), the topic table, and
  their CDR encoding (:func:`~rigstack.messages.decode_cdr`).
- :func:`subscribe`: a running set's live topics over iceoryx2
  (:mod:`rigstack.live`).
- :mod:`rigstack.recording`: recordings as numpy arrays or pandas frames.
- ``python -m rigstack.watch``: a terminal live view of a run.
"""

from . import messages
from .messages import TOPICS, decode_cdr, encode_cdr

__version__ = "0.1.0"

__all__ = ["messages", "recording", "subscribe", "TOPICS", "decode_cdr", "encode_cdr"]


def subscribe(topic, prefix=None, root=None, **kwargs):
    """Subscribes to a topic of a running set: :func:`rigstack.live.subscribe`."""
    from .live import subscribe as live_subscribe

    return live_subscribe(topic, prefix, root, **kwargs)


def __getattr__(name):
    # numpy and mcap only when recordings are read.
    if name == "recording":
        import importlib

        return importlib.import_module(".recording", __name__)
    raise AttributeError(f"module 'rigstack' has no attribute {name!r}")
