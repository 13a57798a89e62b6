"""Whole-map global searches on every --step-th frame of drives: verdict, error of the best pose, time (a timing and a
check of the search's verdicts, not a benchmark).

No initial pose; the shipped LocalizerConfig with each drive's extrinsic. Run it on two versions of the code (a
`git worktree` and `PYTHONPATH`) to compare verdicts and times frame for frame.

    python tools/global_search_cost.py out/drives/vga_kidnap/demo out/drives/vga_rooms/demo bags/demo/demo
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from fflogo_core.localization.bench import read_drive
from fflogo_core.localization.config import LocalizerConfig
from fflogo_core.localization.gating import pose_jump
from fflogo_core.localization.localizer import Localizer


def main() -> None:
    """Print one line per searched frame, then the mean and median search time."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bags", nargs="+", help="drives' bag folders (map.pcd and <bag>.json beside each)")
    ap.add_argument("--step", type=int, default=25)
    args = ap.parse_args()
    times = []
    for bag in args.bags:
        drive = read_drive(bag)
        loc = Localizer(drive.map_points, replace(LocalizerConfig(), T_base_sensor=drive.T_base_sensor))
        for i in range(0, len(drive.frames), args.step):
            stamp, points = drive.frames[i]
            truth = drive.truth[round(stamp, 6)]
            sensor = loc._valid(points)
            frame = loc._frame(sensor)
            t = time.perf_counter()
            best, top, account = loc.global_localizer.search(loc._fine(sensor), frame, None, loc._search_ff(frame))
            times.append(time.perf_counter() - t)
            placed = "none" if top is None else f"{pose_jump(top.pose, truth)[0]:.3f} m off, fitness {top.fitness:.4f}"
            print(f"{bag} frame {i}: {'accepted' if best is not None else 'rejected'}; best {placed}; "
                  f"{times[-1]:.2f} s; {account}")
    print(f"{len(times)} searches: mean {np.mean(times):.2f} s, median {np.median(times):.2f} s")


if __name__ == "__main__":
    main()
