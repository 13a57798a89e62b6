"""Cost of each stage of the node's FF-LOGO tracking on one frame of a drive (a timing, not a benchmark).

The frame's ground-truth pose is the prediction; each stage runs `--calls` times and its mean is printed.

    python tools/tracking_stage_cost.py out/drives/vga_short/demo --frame 10
"""
from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import replace

from fflogo_core.localization.alignment import icp_point_to_plane, score
from fflogo_core.localization.bench import read_drive
from fflogo_core.localization.config import LocalizerConfig
from fflogo_core.localization.localizer import Localizer, tracking_frame, valid_points
from fflogo_core.localization.logo_tracking import logo_track


def mean_ms(fn: Callable[[], object], calls: int) -> float:
    """Mean wall milliseconds of fn over calls."""
    t = time.perf_counter()
    for _ in range(calls):
        fn()
    return 1e3 * (time.perf_counter() - t) / calls


def main() -> None:
    """Print the mean milliseconds of FF, LOGO, ICP, the score and one global search on one frame."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag", help="a drive's bag folder (map.pcd and <bag>.json beside it)")
    ap.add_argument("--frame", type=int, default=10)
    ap.add_argument("--calls", type=int, default=20)
    args = ap.parse_args()
    drive = read_drive(args.bag, max_frames=args.frame + 1)
    if len(drive.frames) <= args.frame:
        raise SystemExit(f"{args.bag}: {len(drive.frames)} frames, no frame {args.frame}")
    c = replace(LocalizerConfig(), T_base_sensor=drive.T_base_sensor)
    loc = Localizer(drive.map_points, c)
    stamp, points = drive.frames[args.frame]
    truth = drive.truth[round(stamp, 6)]
    frame = tracking_frame(valid_points(points, c), c)
    icp = (c.icp_max_distance, c.icp_max_iterations, c.icp_kernel_scale, c.icp_min_step)
    described = loc.engine.describe_frame(frame.points, loc._camera)

    def ff_start() -> object:
        loc._ff_memo = (None, None)  # describe the frame again on every call
        return loc._ff_start(frame, truth)

    rows = [
        ("FF: frame FPFH on the FF grid", lambda: loc.engine.describe_frame(frame.points, loc._camera)),
        ("FF: matches near the prediction + coarse hypotheses",
         lambda: loc.engine.tracking_hypotheses(described, truth, c.ff_hypotheses)),
        ("FF start (the two above + ranking)", ff_start),
        ("LOGO (patch ICPs, fusion, polish)", lambda: logo_track(loc.map, frame, truth, c.registration, *icp,
                                                                  c.logo_patch_points)),
        (f"one ICP of the whole frame ({c.icp_max_iterations} iterations)",
         lambda: icp_point_to_plane(loc.map, frame, truth, *icp)),
        ("score of one pose", lambda: score(loc.map, frame, truth, c.eval_distance)),
    ]
    print(f"frame {args.frame}: {len(frame.points)} tracking points, {len(loc.map)} map points")
    for name, fn in rows:
        print(f"{name:55s} {mean_ms(fn, args.calls):8.1f} ms")
    t = time.perf_counter()
    loc.process(points, stamp)  # no pose yet: a global search
    print(f"{'one global search (no initial pose)':55s} {1e3 * (time.perf_counter() - t):8.1f} ms")


if __name__ == "__main__":
    main()
