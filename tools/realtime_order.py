"""A real-time run's frame order, replayed in lockstep: the frames the node processed live (a run's `frames.csv` from
`fflogo replay --rate 1`) go through `Localizer.process`, the frames between two of them through `Localizer.catch_up`
as the node offers them (all of them after a global pose, accepted or waiting for confirmation; after an accepted
tracked frame catch_up_tracking_frames of the newest catch_up_frames, spread between the last pose and the next frame
as the node's catch_up_tracking_spread does; none after a rejected one), so that what the node met in
real time can be studied frame by frame without the clock (a check of a run, not a benchmark: each frame's latency
is no longer the node's). Rows published but without diagnostics (their message was lost) cannot be told live or
caught up; they are treated as dropped, and listed.

The shipped LocalizerConfig with the drive's extrinsic; --set FIELD=VALUE[,...] changes fields (parsed as
`localization.bench --variant`). BENCHMARKS.md, "vga_ware in real time":

    python tools/realtime_order.py out/drives_b/vga_ware/demo out/rt_d/vga_ware_final_1 --show 94 140
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from fflogo_core.geometry import registration_errors
from fflogo_core.localization.bench import parse_variant, read_drive
from fflogo_core.localization.config import LocalizerConfig
from fflogo_core.localization.localizer import Localizer, catch_up_subset
from fflogo_ros.params import NODE_PARAMS

LIVE_MODES = ("tracking", "fallback", "global")
_DEFAULTS = {p.name: p.default for p in NODE_PARAMS}
CATCH_UP_FRAMES = int(_DEFAULTS["catch_up_frames"])  # the node's backlog: the newest this many dropped frames
CATCH_UP_TRACKING_FRAMES = int(_DEFAULTS["catch_up_tracking_frames"])


def live_frames(run: Path) -> tuple[list[int], list[int]]:
    """(indices of the frames the run's node processed live: a mode other than catch-up and an alignment time;
    indices of the frames published without diagnostics)."""
    with open(run / "frames.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    live = [int(r["index"]) for r in rows if r["mode"] in LIVE_MODES and r["alignment_ms"] != "nan"]
    unknown = [int(r["index"]) for r in rows if r["status"] == "unanswered" and r["published"] == "1"]
    return live, unknown


def main() -> None:
    """Print each shown frame (index, live / cu, status, mode, fitness, TE m, the covariance's largest translation std
    m, reason), then the totals."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag", help="a drive's bag folder (map.pcd and <bag>.json beside it)")
    ap.add_argument("run", type=Path, help="the output folder of `fflogo replay --rate 1` on that drive")
    ap.add_argument("--show", type=int, nargs=2, default=(0, -1), metavar=("FIRST", "LAST"), help="frames to print")
    ap.add_argument("--set", default="", metavar="FIELD=VALUE[,FIELD=VALUE]")
    ap.add_argument("--newest", dest="spread", action="store_false",
                    help="catch up the newest dropped frames (the node's catch_up_tracking_spread false)")
    args = ap.parse_args()
    drive = read_drive(args.bag)
    loc = Localizer(drive.map_points, LocalizerConfig(T_base_sensor=drive.T_base_sensor, **parse_variant(f"run:{args.set}")[1]))
    first, last = args.show[0], args.show[1] if args.show[1] >= 0 else len(drive.frames)
    index = {round(stamp, 6): i for i, (stamp, _) in enumerate(drive.frames)}
    accepted = off = 0

    def frame(i: int) -> tuple[np.ndarray, float, None]:
        return drive.frames[i][1], drive.frames[i][0], None

    def report(est, how: str) -> None:
        nonlocal accepted, off
        i = index[round(est.stamp, 6)]
        truth = drive.truth.get(round(est.stamp, 6))
        te = registration_errors(est.pose, truth)[1] if est.pose is not None and truth is not None else float("nan")
        accepted += est.accepted
        off += bool(est.accepted and te > 0.3)
        if first <= i <= last:
            print(f"{i} {how} {est.status} {est.mode} {est.fitness:.3f} {te:.3f} std {np.sqrt(np.linalg.eigvalsh(est.covariance[:3, :3]).max()):.3f} {est.reason[:100]}")

    live, unknown = live_frames(args.run)
    if unknown:
        print(f"published without diagnostics (taken as dropped): {unknown}")
    previous, prior = None, None
    for i in live:
        dropped = [frame(j) for j in range(previous + 1, i)][-CATCH_UP_FRAMES:] if previous is not None else []
        if dropped and prior.mode == "global" and (prior.accepted or loc.confirming):
            offered = dropped  # the node catches up every frame dropped during a search
        elif dropped and prior.accepted and loc.state == "tracking":
            offered = [dropped[k] for k in catch_up_subset(len(dropped), CATCH_UP_TRACKING_FRAMES, args.spread)]
        else:
            offered = []
        for est in loc.catch_up(offered) if offered else []:
            report(est, "cu")
        prior = loc.process(*frame(i))
        report(prior, "live")
        previous = i
    print(f"accepted {accepted} of {len(drive.frames)}; accepted > 0.3 m off {off}")


if __name__ == "__main__":
    main()
