"""Every fallback of lockstep runs of each drive on the default LocalizerConfig, and on the same frame the fallback of
each --variant too (the run follows the default's result): time, pose and fitness against the default's, error
against the truth. A check of the fallback's cost and result, not a timed benchmark (run it alone).

    python tools/fallback_variants.py bags/demo/demo out/drives/vga_ware/demo --base "fallback_polish_points=0" \\
        --variant "all_points:seed_rank_points=0" --variant "fine700:fallback_polish_points=700"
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


def fallbacks(bag: str, variants: list[tuple[str, dict]], base_over: dict) -> list[dict]:
    """Per fallback of the drive's lockstep run on the default config with base_over: {variant: (seconds, Alignment
    or None, error m or nan)}; each variant's fields are set on top of base_over."""
    drive = read_drive(bag)
    base = dataclasses.replace(LocalizerConfig(T_base_sensor=drive.T_base_sensor), **base_over)
    loc = Localizer(drive.map_points, base)
    default_fallback, rows, now = loc._fallback, [], [0.0]

    def compared(sensor, frame, prediction):
        """The default's fallback, each variant's recorded next to it."""
        row = {}
        for name, over in [("default", {})] + variants:
            loc.cfg = loc.global_localizer.cfg = dataclasses.replace(base, **over)
            t = time.perf_counter()
            al = default_fallback(sensor, frame, prediction)
            seconds = time.perf_counter() - t
            truth = drive.truth.get(round(now[0], 6))
            row[name] = (seconds, al, pose_jump(al.pose, truth)[0] if al is not None and truth is not None else np.nan)
        loc.cfg = loc.global_localizer.cfg = base
        rows.append(row)
        return row["default"][1]

    loc._fallback = compared
    for stamp, points in drive.frames:
        now[0] = stamp
        loc.process(points, stamp)
    return rows


def main() -> None:
    """Print one markdown row per variant, the drives pooled."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bags", nargs="+")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...")
    ap.add_argument("--base", default="", metavar="KEY=VALUE,...", help="fields of the run's own config (the 'default' "
                    "row), under every variant too")
    args = ap.parse_args()
    variants = [parse_variant(v) for v in args.variant]
    base_over = parse_variant("base:" + args.base)[1]
    rows = []
    for bag in args.bags:
        rows += fallbacks(bag, variants, base_over)
        print(f"{bag}: {len(rows)} fallbacks so far", flush=True)
    print(f"\n{len(rows)} fallbacks\n\n| variant | ms median / mean | pose unlike the default's (> 5 cm / 1 deg) | "
          "fitness minus the default's: min / median / max | error median / p95 (cm) | > 0.3 m off |\n"
          "|---|---|---|---|---|---|")
    for name in ["default"] + [n for n, _ in variants]:
        t = np.array([r[name][0] for r in rows])
        pairs = [(r[name][1], r["default"][1]) for r in rows if r[name][1] is not None and r["default"][1] is not None]
        unlike = sum(any(np.array(pose_jump(a.pose, b.pose)) > (0.05, 1.0)) for a, b in pairs)
        dfit = np.array([a.fitness - b.fitness for a, b in pairs] or [np.nan])
        err = np.array([r[name][2] for r in rows])
        err = err[np.isfinite(err)]
        print(f"| {name} | {np.median(t) * 1000:.0f} / {t.mean() * 1000:.0f} | {unlike} | {dfit.min():+.3f} / "
              f"{np.median(dfit):+.3f} / {dfit.max():+.3f} | {np.median(err) * 100:.2f} / "
              f"{np.percentile(err, 95) * 100:.1f} | {int((err > 0.3).sum())} |")


if __name__ == "__main__":
    main()
