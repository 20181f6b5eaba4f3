"""Redraws the paper's Fig. 10 (ABS braking without load transfer) from a recording.

Wang et al., DETC2015-47691, Fig. 10: the dyno (drum) and wheel speeds,
showing that the ABS stopped the vehicle without locking the wheel; the
load cell, held near its static value since no load transfer is emulated;
and the actuator position, with which the emulation held that load. A
panel of brake pressure and one of slip show what the ABS did.

    python examples/fig10.py out/abs-stop/recording.mcap -o fig10.png

Needs the package with matplotlib: ``pip install './python[plot]'``.
"""

import argparse
import sys

import matplotlib

matplotlib.use("Agg")  # a file, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import rigstack  # noqa: E402
from rigstack.messages import PHASES  # noqa: E402

KMH_PER_M_PER_S = 3.6


def braking_span(ticks):
    """Times of the first and last tick with the brake in its apply or braking phase."""
    phase_names = np.array([PHASES.get(int(p), "?") for p in ticks["phase"]])
    on = np.flatnonzero(np.isin(phase_names, ["apply", "braking"]))
    if on.size == 0:
        return None
    return ticks["time_s"][on[0]], ticks["time_s"][on[-1]]


def draw(rec, out_path):
    ticks = rec.ticks()
    if ticks.size == 0:
        raise SystemExit(f"{rec.path}: no complete tick to draw")
    radius = rec.rig_value("wheel.rolling_radius_m")
    t = ticks["time_s"]
    stop = rec.stop()
    fig, axes = plt.subplots(5, 1, sharex=True, figsize=(9, 11), constrained_layout=True)
    span = braking_span(ticks)
    for ax in axes:
        if span is not None:
            ax.axvspan(*span, color="orange", alpha=0.12, lw=0)
        ax.grid(True, alpha=0.3)

    speed, load, position, pressure, slip_ax = axes
    speed.plot(t, ticks["drum_speed_m_per_s"] * KMH_PER_M_PER_S, "k", label="dyno (drum)")
    speed.plot(
        t,
        ticks["wheel_speed_rad_per_s"] * radius * KMH_PER_M_PER_S,
        "tab:red",
        label="wheel (\u03c9 R)",
    )
    speed.set_ylabel("speed, km/h")
    speed.legend(loc="upper right")

    load.plot(t, ticks["load_cell_force_n"], "tab:blue", label="load cell")
    load.set_ylabel("load, N")
    load.legend(loc="upper right")

    z0 = ticks["actuator_position_m"][0]
    position.plot(t, (ticks["actuator_position_m"] - z0) * 1e3, "tab:green", label="actuator")
    position.plot(
        t,
        (ticks["emulator_position_m"] - ticks["emulator_position_m"][0]) * 1e3,
        "k--",
        lw=0.8,
        label="emulated sprung mass Z*",
    )
    position.set_ylabel("position, mm (rel. t = 0)")
    position.legend(loc="center right")

    pressure.plot(t, ticks["supply_pressure_bar"], "0.5", ls="--", label="supply")
    pressure.plot(t, ticks["brake_pressure_bar"], "tab:red", label="wheel cylinder")
    pressure.set_ylabel("brake pressure, bar")
    pressure.legend(loc="center left")

    slip_ax.plot(t, rec.slip(ticks), "tab:purple", label="slip 1 - \u03c9R/v")
    slip_ax.set_ylabel("slip")
    slip_ax.set_ylim(-0.05, 1.05)
    slip_ax.set_xlabel("time, s")
    slip_ax.legend(loc="upper right")

    scenario = rec.metadata.get("rigstack.run", {}).get("scenario", "?")
    title = f"Fig. 10: ABS braking without load transfer ({scenario})"
    if stop["stopping_distance_m"] is not None:
        title += f"\nstop {stop['stopping_distance_m']:.2f} m in {stop['stop_time_s']:.3f} s"
    if rec.torn:
        title += " (torn recording: up to its cut)"
    fig.suptitle(title)
    fig.savefig(out_path, dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", help="a recording.mcap (of config/scenarios/abs-stop.toml)")
    parser.add_argument(
        "-o", "--out", default="fig10.png", help="the PNG to write (default fig10.png)"
    )
    args = parser.parse_args(argv)
    try:
        rec = rigstack.recording.read(args.recording)
    except (OSError, rigstack.recording.RecordingError) as e:
        print(f"fig10: {e}", file=sys.stderr)
        return 1
    draw(rec, args.out)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
