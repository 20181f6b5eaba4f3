#!/usr/bin/env python3
"""Encodes and decodes CAN frames of a DBC file with cantools, independently
of rigstack's own codec, so the Rust tests can check it both ways.

    target/py/bin/python tools/cantools_frames.py DBC encode < cases.json
    target/py/bin/python tools/cantools_frames.py DBC decode < frames.json

encode reads  [{"message": NAME, "signals": {SIGNAL: value, ...}}, ...]
       prints [{"message": NAME, "id": int, "extended": bool, "data": HEX}, ...]
decode reads  [{"id": int, "extended": bool, "data": HEX}, ...]
       prints [{"message": NAME, "signals": {SIGNAL: value, ...}}, ...]

Values are physical (scaled); choices are not decoded, so every value is a
number. Needs cantools: shared/can/tests/can_codec_cantools.rs runs it with
the tests' venv (target/py, from tools/requirements-test.txt).
"""

import json
import sys

try:
    import cantools
except ImportError:
    sys.stderr.write("cantools is missing: pip install -r tools/requirements-test.txt\n")
    sys.exit(3)


def encode(db, cases):
    out = []
    for case in cases:
        msg = db.get_message_by_name(case["message"])
        data = msg.encode(case["signals"], scaling=True, padding=False, strict=True)
        out.append(
            {
                "message": msg.name,
                "id": msg.frame_id,
                "extended": msg.is_extended_frame,
                "data": data.hex(),
            }
        )
    return out


def decode(db, frames):
    out = []
    for frame in frames:
        msg = db.get_message_by_frame_id(frame["id"])
        values = msg.decode(
            bytes.fromhex(frame["data"]), decode_choices=False, scaling=True
        )
        out.append({"message": msg.name, "signals": {k: float(v) for k, v in values.items()}})
    return out


def main():
    if len(sys.argv) != 3 or sys.argv[2] not in ("encode", "decode"):
        sys.stderr.write(__doc__)
        return 2
    db = cantools.database.load_file(sys.argv[1], strict=True)
    cases = json.load(sys.stdin)
    result = encode(db, cases) if sys.argv[2] == "encode" else decode(db, cases)
    json.dump(result, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
