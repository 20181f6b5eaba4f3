"""``rigstack-watch`` (``python -m rigstack.watch``): a terminal live view of a running set.

Shows, a few times a second, the newest sensor frame's tick and time, drum
speed, wheel speed (as a surface speed, omega R), slip, brake pressure and
load-cell force, the frame's state bits, and how many frames this view lost.
On a terminal it redraws in place; otherwise (a pipe, a log) it prints one
line per refresh. It ends by itself when the run completes (the tick
owner's ``RUN_COMPLETE`` frame, exit 0) or the set goes away (exit 0), and
cleanly on Ctrl-C (exit 130).

    rigstack-watch                                   # the default set
    rigstack-watch --prefix lab_ --root /tmp/lab/
    rigstack-watch --config out/abs-stop/config/iceoryx2.toml

It takes one subscriber slot on the sensor topic and never slows the set.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import tomllib
from typing import List, Optional, Sequence, TextIO, Tuple, cast

from . import live, messages
from .messages import SAFE_STATE_CAUSES, Status

_KMH_PER_M_PER_S = 3.6
#: Below this drum speed slip is not shown (the viewer's cut).
SLIP_MIN_SPEED_M_PER_S = 1.0


def _radius_from_config(path: str) -> Optional[float]:
    try:
        with open(path, "rb") as f:
            return float(tomllib.load(f)["wheel"]["rolling_radius_m"])
    except (OSError, KeyError, ValueError, TypeError, tomllib.TOMLDecodeError):
        return None


class View:
    """The newest frame and the counts, drawn as text."""

    def __init__(self, out: TextIO, terminal: bool, wheel_radius_m: Optional[float]):
        self.out = out
        self.terminal = terminal
        self.wheel_radius_m = wheel_radius_m
        self.frame: Optional[messages.SensorFrame] = None
        self.frames = 0
        self.lost = 0
        self.drawn_rows = 0

    def add(self, frame: messages.SensorFrame) -> None:
        if self.frame is not None and frame.tick > self.frame.tick + 1:
            self.lost += frame.tick - self.frame.tick - 1
        self.frame = frame
        self.frames += 1

    def rows(self) -> List[Tuple[str, str]]:
        f = self.frame
        if f is None:
            return [("state", "waiting for the first frame")]
        tick = (
            f"idle+{f.tick - messages.IDLE_TICK_BASE}"
            if messages.is_idle_tick(f.tick)
            else str(f.tick)
        )
        slip = "-"
        wheel = "-"
        if self.wheel_radius_m is not None:
            surface = f.wheel_speed_rad_per_s * self.wheel_radius_m
            wheel = f"{surface * _KMH_PER_M_PER_S:7.1f} km/h"
            if f.drum_speed_m_per_s >= SLIP_MIN_SPEED_M_PER_S:
                slip = f"{100.0 * (1.0 - surface / f.drum_speed_m_per_s):7.1f} %"
        else:
            wheel = f"{f.wheel_speed_rad_per_s:7.1f} rad/s"
        state = " ".join(n.lower() for n in Status.names(f.status) if n != "SIMULATED") or "running"
        if f.status & Status.SAFE_STATE:
            state += f" ({SAFE_STATE_CAUSES.get(f.safe_state_cause, 'unknown')})"
        return [
            ("tick", f"{tick}  ({f.time_s:.3f} s)"),
            ("drum speed", f"{f.drum_speed_m_per_s * _KMH_PER_M_PER_S:7.1f} km/h"),
            ("wheel speed", wheel),
            ("slip", slip),
            ("brake pressure", f"{f.brake_pressure_bar:7.1f} bar"),
            ("load-cell force", f"{f.load_cell_force_n:7.1f} N"),
            ("drum distance", f"{f.drum_distance_m:7.2f} m"),
            ("state", state),
            ("frames", f"{self.frames} received, {self.lost} lost"),
        ]

    def draw(self) -> None:
        rows = self.rows()
        if self.terminal:
            # Back to the top of the block drawn before, then over it.
            text = f"\x1b[{self.drawn_rows}F" if self.drawn_rows else ""
            text += "".join(f"\x1b[2K{k:>16}  {v}\n" for k, v in rows)
            self.drawn_rows = len(rows)
        else:
            text = "  ".join(f"{k}: {v.strip()}" for k, v in rows) + "\n"
        self.out.write(text)
        self.out.flush()


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        prog="rigstack-watch", description=(__doc__ or "").splitlines()[0]
    )
    parser.add_argument(
        "--prefix", help=f"the set's iceoryx2 prefix (default {live.DEFAULT_PREFIX})"
    )
    parser.add_argument("--root", help=f"the set's iceoryx2 root (default {live.DEFAULT_ROOT})")
    parser.add_argument(
        "--config",
        help="a run's config/iceoryx2.toml (rig ctl iox2-config) instead of --prefix/--root",
    )
    parser.add_argument(
        "--rig-config",
        default="config/rig.toml",
        help="the rig's configuration, for the wheel's rolling radius (default config/rig.toml)",
    )
    parser.add_argument(
        "--wheel-radius-m",
        type=float,
        help="the wheel's rolling radius, m (instead of --rig-config)",
    )
    parser.add_argument(
        "--rate-hz", type=float, default=10.0, help="refreshes per second (default 10)"
    )
    parser.add_argument(
        "--wait-s", type=float, default=30.0, help="how long to wait for the set (default 30)"
    )
    args = parser.parse_args(argv)
    radius = (
        args.wheel_radius_m
        if args.wheel_radius_m is not None
        else _radius_from_config(args.rig_config)
    )
    period_s = 1.0 / args.rate_hz if args.rate_hz > 0 else math.inf
    view = View(sys.stdout, sys.stdout.isatty() and os.environ.get("TERM") != "dumb", radius)
    subscription = None
    try:
        # The idle ticks too: the view shows a set idling between runs.
        subscription = live.subscribe(
            "sensor", args.prefix, args.root, config=args.config, wait_s=args.wait_s, idle=True
        )
        drawn_at = 0.0
        drawn = True
        end = "the set stopped publishing"
        for frame in subscription:
            view.add(cast(messages.SensorFrame, frame))
            drawn = False
            if frame.status & Status.RUN_COMPLETE:
                end = f"run complete at tick {frame.tick}"
                break
            now = time.monotonic()
            if now - drawn_at >= period_s:
                view.draw()
                drawn, drawn_at = True, now
        if not drawn:
            view.draw()
        print(f"rigstack.watch: {end}; {view.frames} frames, {view.lost} lost", file=sys.stderr)
        return 0
    except KeyboardInterrupt:
        print(
            f"\nrigstack.watch: interrupted; {view.frames} frames, {view.lost} lost",
            file=sys.stderr,
        )
        return 130
    except (TimeoutError, RuntimeError) as e:
        print(f"rigstack.watch: {e}", file=sys.stderr)
        return 1
    finally:
        if subscription is not None:
            subscription.close()


if __name__ == "__main__":
    sys.exit(main())
