"""How simulated drives turn: per scene family, the fastest yaw rate of each drive, its speed and its turns in place.

Plans the drives of `fflogo simulate bag` (no rendering) for a range of seeds and prints, per family: the largest
frame-to-frame yaw rate of each drive (deg/s; a wheeled base turns at most ~60-110 deg/s, a heading flip between two
frames reads ~1800), how many drives exceed 90 deg/s, the mean speed, and the frames spent standing (< 5 cm/s).

    python tools/drive_turns.py [--seeds 3100000 3100010] [--duration 20]
"""
from __future__ import annotations

import argparse

import numpy as np

from fflogo_core.sim.bag import BagConfig, plan_drive
from fflogo_core.sim.scenes import FAMILIES


def turns(frames: list) -> tuple[float, float, int, int]:
    """(largest yaw rate deg/s, mean speed m/s, frame steps standing, frame steps) of one drive's (stamp, T_map_base)
    frames."""
    t = np.array([s for s, _ in frames])
    yaw = np.unwrap([np.arctan2(T[1, 0], T[0, 0]) for _, T in frames])
    xy = np.array([T[:2, 3] for _, T in frames])
    dt = np.diff(t)
    speed = np.linalg.norm(np.diff(xy, axis=0), axis=1) / dt
    return float(np.degrees(np.abs(np.diff(yaw)) / dt).max()), float(speed.mean()), int((speed < 0.05).sum()), len(dt)


def main() -> None:
    """Print one line per family."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs=2, default=[3_100_000, 3_100_010], metavar=("FIRST", "STOP"))
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    for family in FAMILIES:
        rows = [turns(plan_drive(seed, BagConfig(family=family, duration=args.duration))[1])
                for seed in range(*args.seeds)]
        rates = np.array([r[0] for r in rows])
        print(f"{family}: max yaw rate per drive {np.round(rates).astype(int).tolist()} deg/s; "
              f"{int((rates > 90).sum())} of {len(rows)} above 90 deg/s; mean speed {np.mean([r[1] for r in rows]):.2f} "
              f"m/s; standing {sum(r[2] for r in rows)} of {sum(r[3] for r in rows)} frame steps")


if __name__ == "__main__":
    main()
