#!/usr/bin/env python3
"""Check a rigstack recording with the official Python MCAP reader.

Opens the file, decodes every message with a JSON decoder and prints, as JSON
on stdout, per topic: the message count, the schema name, the schema encoding
and the message encoding; and the file's metadata records.

    pip install mcap
    python3 tools/check_mcap.py run.mcap
    python3 tools/check_mcap.py --allow-torn killed.mcap

Without --allow-torn the file must be complete (summary and footer). With
--allow-torn it is read linearly (NonSeekingReader, as a file left by a
killed logger has no footer) and reading stops quietly at the torn tail;
"torn" in the output says whether it had one.

Exit status: 0 when every message decoded, 2 on a decode failure (or a
message encoding without a decoder), 1 when the file cannot be read.
"""

import argparse
import json
import sys
from collections import OrderedDict

from mcap.decoder import DecoderFactory
from mcap.exceptions import DecoderNotFoundError
from mcap.reader import NonSeekingReader, make_reader


class DecodeFailure(Exception):
    """A message that is not valid JSON (or not a JSON object)."""


def _decode_json(data: bytes):
    try:
        value = json.loads(data)
    except (ValueError, UnicodeDecodeError) as e:
        raise DecodeFailure(f"not JSON: {e}") from e
    if not isinstance(value, dict):
        raise DecodeFailure(f"not a JSON object: {value!r:.80}")
    return value


class JsonDecoderFactory(DecoderFactory):
    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json":
            return _decode_json
        return None


def _count(messages, topics):
    for schema, channel, message, _decoded in messages:
        entry = topics.get(channel.topic)
        if entry is None:
            entry = topics[channel.topic] = OrderedDict(
                messages=0,
                schema=schema.name if schema else None,
                schema_encoding=schema.encoding if schema else None,
                message_encoding=channel.message_encoding,
            )
        entry["messages"] += 1


def check(path: str, allow_torn: bool) -> dict:
    topics: "OrderedDict[str, dict]" = OrderedDict()
    metadata = {}
    torn = False
    tail_error = None
    with open(path, "rb") as f:
        if allow_torn:
            reader = NonSeekingReader(f, decoder_factories=[JsonDecoderFactory()])
            try:
                _count(reader.iter_decoded_messages(log_time_order=False), topics)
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
            reader = make_reader(f, decoder_factories=[JsonDecoderFactory()])
            _count(reader.iter_decoded_messages(log_time_order=False), topics)
            for record in reader.iter_metadata():
                metadata[record.name] = dict(record.metadata)
    return OrderedDict(
        file=path,
        torn=torn,
        tail_error=tail_error,
        total_messages=sum(t["messages"] for t in topics.values()),
        topics=topics,
        metadata=metadata,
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
