"""Whole-map global searches on every --step-th frame of drives: verdict, error of the best pose, time (a timing and a
check of the search's verdicts, not a benchmark).

No initial pose; the shipped LocalizerConfig with each drive's extrinsic. Each --set adds a row per frame with those
LocalizerConfig fields (parsed as `localization.bench --variant`), searched right after the default on the same
frame, so that verdicts and times compare frame for frame; a summary per setting closes. To compare two versions of
the code, run it on each (a `git worktree` and `PYTHONPATH`).

    python tools/global_search_cost.py out/drives/vga_kidnap/demo out/drives/vga_rooms/demo bags/demo/demo \
        [--set search_fine_points=1000]
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from fflogo_core.localization.bench import parse_variant, read_drive
from fflogo_core.localization.config import LocalizerConfig
from fflogo_core.localization.gating import pose_jump
from fflogo_core.localization.localizer import Localizer

CORRECT_M = 0.3  # a best pose within this of the truth counts as right


def main() -> None:
    """Print one line per searched frame and setting, then per setting: time, verdicts, and agreement with the default."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bags", nargs="+", help="drives' bag folders (map.pcd and <bag>.json beside each)")
    ap.add_argument("--step", type=int, default=25)
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE[,FIELD=VALUE]")
    args = ap.parse_args()
    settings = [("default", {})]
    for spec in args.set:
        fields = parse_variant(f"row:{spec}")[1]
        if "prior" in fields:
            raise SystemExit("--set: 'prior' is a bench variant key; a search has no motion prior")
        settings.append((spec, fields))
    rows: dict[str, list[tuple[float, str, float]]] = {name: [] for name, _ in settings}
    for bag in args.bags:
        drive = read_drive(bag)
        locs = [(name, Localizer(drive.map_points, replace(LocalizerConfig(), T_base_sensor=drive.T_base_sensor, **fields)))
                for name, fields in settings]
        for _, loc in locs:
            loc.global_localizer.prepare()
        for i in range(0, len(drive.frames), args.step):
            stamp, points = drive.frames[i]
            truth = drive.truth[round(stamp, 6)]
            for name, loc in locs:
                sensor = loc._valid(points)
                frame = loc._frame(sensor)
                t = time.perf_counter()
                best, top, account = loc.global_localizer.search(loc._fine(sensor), frame, None, loc._search_ff(frame))
                dt = time.perf_counter() - t
                off = float("inf") if top is None else pose_jump(top.pose, truth)[0]
                verdict = "rejected" if best is None else ("accepted" if off <= CORRECT_M else "ACCEPTED WRONG")
                rows[name].append((dt, verdict, off))
                placed = "none" if top is None else f"{off:.3f} m off, fitness {top.fitness:.4f}"
                print(f"{bag} frame {i} [{name}]: {verdict}; best {placed}; {dt:.2f} s; {account}")
    base = rows["default"]
    for name, got in rows.items():
        times = [r[0] for r in got]
        accepted = sum(r[1] == "accepted" for r in got)
        wrong = sum(r[1] == "ACCEPTED WRONG" for r in got)
        same = sum(a[1] == b[1] for a, b in zip(got, base))
        print(f"[{name}] {len(got)} searches: mean {np.mean(times):.2f} s, median {np.median(times):.2f} s; "
              f"accepted right {accepted}, wrong {wrong}; verdict as the default's on {same}")


if __name__ == "__main__":
    main()
