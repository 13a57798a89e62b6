"""Whole-map searches of every --step-th frame of each drive (no prior), per LocalizerConfig variant: search time,
accepted poses, wrong ones (> 0.3 m off the truth), how many were decisive (best rival below global_decisive_ratio
of the pose: no second search needed), the accepted rivals' share, and the verdicts that differ from the first
variant's. A check of the search's margins, not a timed benchmark (run it alone).

    python tools/global_search_margins.py bags/demo/demo out/drives/vga_kidnap/demo --step 4 \\
        --variant "all:global_decisive_clear_rivals=false" --variant "clear:"
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from fflogo_core.localization.bench import parse_variant, read_drive
from fflogo_core.localization.config import LocalizerConfig
from fflogo_core.localization.gating import pose_jump
from fflogo_core.localization.localizer import Localizer


def main() -> None:
    """Print one markdown row per variant, all drives pooled, and a line per drive."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bags", nargs="+")
    ap.add_argument("--step", type=int, default=4, help="search every step-th frame")
    ap.add_argument("--variant", action="append", default=None, metavar="NAME:KEY=VALUE,...")
    args = ap.parse_args()
    variants = [parse_variant(v) for v in (args.variant or ["default:"])]
    pooled = {name: [] for name, _ in variants}
    for bag in args.bags:
        drive = read_drive(bag)
        base = LocalizerConfig(T_base_sensor=drive.T_base_sensor)
        for name, over in variants:
            cfg = dataclasses.replace(base, **over)
            loc = Localizer(drive.map_points, cfg)
            rows = []
            for stamp, points in drive.frames[:: args.step]:
                sensor = loc._valid(points)
                frame, fine = loc._frame(sensor), loc._fine(sensor)
                t = time.perf_counter()
                best, _, _ = loc.global_localizer.search(fine, frame)
                dt = time.perf_counter() - t
                truth = drive.truth.get(round(stamp, 6))
                err = np.nan if best is None or truth is None else pose_jump(best.pose, truth)[0]
                ratio = cfg.global_decisive_ratio
                rows.append((dt, best is not None, err, best.runner_up if best is not None else np.nan,
                             best is not None and ratio is not None and best.runner_up < ratio))
            pooled[name].append(rows)
            acc = sum(r[1] for r in rows)
            print(f"{bag} {name}: {len(rows)} searches, {acc} accepted, {sum(r[2] > 0.3 for r in rows)} wrong, "
                  f"{sum(r[4] for r in rows)} decisive")
    first = variants[0][0]
    print("\n| variant | searches | search median / p90 (s) | accepted | wrong (> 0.3 m) | decisive | rival share of "
          "accepted: min / median / max | verdicts unlike " + first + " |")
    print("|---|---|---|---|---|---|---|---|")
    for name, _ in variants:
        rows = [r for drive_rows in pooled[name] for r in drive_rows]
        ref = [r for drive_rows in pooled[first] for r in drive_rows]
        t = np.array([r[0] for r in rows])
        shares = np.array([r[3] for r in rows if r[1]])
        spread = " / ".join(f"{v:.2f}" for v in np.percentile(shares, [0, 50, 100])) if len(shares) else "-"
        print(f"| {name} | {len(rows)} | {np.median(t):.3f} / {np.percentile(t, 90):.3f} | {sum(r[1] for r in rows)} | "
              f"{sum(r[2] > 0.3 for r in rows)} | {sum(r[4] for r in rows)} | {spread} | "
              f"{sum(a[1] != b[1] for a, b in zip(rows, ref))} |")


if __name__ == "__main__":
    main()
