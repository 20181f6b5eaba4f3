"""A live reader of one topic of a running set, for ``tests/python.rs``.

Subscribes with ``rigstack.subscribe``, reads until the topic's publishers
are gone (the run is over), and prints a JSON report on stdout: how many
messages, the first and last tick, whether the ticks only increased, how
many were skipped between first and last, and whether the last was the
run's closing RUN_COMPLETE frame.

    python live_subscriber.py --prefix P --root R [--topic sensor]
"""

import argparse
import json
import sys

import rigstack
from rigstack.messages import Status


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--prefix", required=True)
    parser.add_argument("--root", required=True)
    parser.add_argument("--config")
    parser.add_argument("--topic", default="sensor")
    parser.add_argument("--wait-s", type=float, default=120.0)
    args = parser.parse_args()
    ticks = []
    last = None
    with rigstack.subscribe(
        args.topic, args.prefix, args.root, config=args.config, wait_s=args.wait_s
    ) as messages:
        print("subscribed", file=sys.stderr, flush=True)
        for message in messages:
            ticks.append(message.tick)
            last = message
        received = messages.received
    increasing = all(b > a for a, b in zip(ticks, ticks[1:]))
    report = dict(
        topic=args.topic,
        received=received,
        first_tick=ticks[0] if ticks else None,
        last_tick=ticks[-1] if ticks else None,
        increasing=increasing,
        skipped=(ticks[-1] - ticks[0] + 1 - len(ticks)) if ticks else None,
        last_run_complete=bool(
            last is not None and hasattr(last, "status") and last.status & Status.RUN_COMPLETE
        ),
    )
    json.dump(report, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
