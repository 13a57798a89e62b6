"""The catch-up after a global pose, frame by frame: one frame of a drive placed by a whole-map search (accepted at
once), then `Localizer.catch_up` through the next frames, the translation error of each (a check of the catch-up's
drift from a search's pose, not a benchmark).

The shipped LocalizerConfig with the drive's extrinsic and global_confirm_frames 1; each --set adds a row with those
fields (parsed as `localization.bench --variant`). BENCHMARKS.md, "The catch-up after a global pose":

    python tools/catch_up_slide.py out/drives_b/vga_rooms_m/demo --first 84 --frames 14 --set catch_up_full_frames=0
"""
from __future__ import annotations

import argparse
from dataclasses import replace

from fflogo_core.localization.bench import parse_variant, read_drive
from fflogo_core.localization.config import LocalizerConfig
from fflogo_core.localization.gating import pose_jump
from fflogo_core.localization.localizer import Localizer


def main() -> None:
    """Print, per setting, the search frame's error and each caught-up frame's error (m); '-' where it stopped."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag", help="a drive's bag folder (map.pcd and <bag>.json beside it)")
    ap.add_argument("--first", type=int, required=True, help="the frame the search places")
    ap.add_argument("--frames", type=int, default=14, help="frames caught up after it")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE[,FIELD=VALUE]")
    args = ap.parse_args()
    drive = read_drive(args.bag)
    for name, fields in [("default", {})] + [(spec, parse_variant(f"row:{spec}")[1]) for spec in args.set]:
        loc = Localizer(drive.map_points, replace(LocalizerConfig(), T_base_sensor=drive.T_base_sensor,
                                                  global_confirm_frames=1, **fields))
        stamp, points = drive.frames[args.first]
        first = loc.process(points, stamp)
        if not first.accepted:
            print(f"{name}: frame {args.first} not placed ({first.reason})")
            continue
        later = drive.frames[args.first + 1:args.first + 1 + args.frames]
        out = loc.catch_up([(p, s, None) for s, p in later])
        errors = [pose_jump(e.pose, drive.truth[round(e.stamp, 6)])[0] for e in [first] + out]
        cells = [f"{x:.3f}" for x in errors] + ["-"] * (len(later) - len(out))
        print(f"{name}: frame {args.first} and the next {len(later)}, TE (m): {' '.join(cells)}; max {max(errors):.3f}")


if __name__ == "__main__":
    main()
