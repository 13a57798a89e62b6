"""Every frame of a drive in lockstep, one JSON line each (a diagnosis, not a benchmark): mode, status, fitness,
translation error, the estimate's largest translational std, the ground truth's fitness and the reason of a refusal.

    python tools/frame_trace.py out/drives13/vga_s3100043/demo [FIELD=VALUE ...] > trace.jsonl
    python tools/frame_trace.py --compare before_dir after_dir   # per drive: accepted, > 0.3 m off, TE, frames that differ
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import yaml

from fflogo_core.geometry import registration_errors
from fflogo_core.localization.alignment import score
from fflogo_core.localization.bench import process_frames, read_drive
from fflogo_core.localization.config import LocalizerConfig
from fflogo_core.localization.localizer import Localizer, tracking_frame, valid_points


def trace(bag: str, overrides: dict) -> list[dict]:
    """One row per frame of the drive, on LocalizerConfig with overrides (YAML values)."""
    drive = read_drive(bag)
    cfg = LocalizerConfig(T_base_sensor=drive.T_base_sensor, **overrides)
    loc = Localizer(drive.map_points, cfg)
    rows = []
    for i, ((stamp, pts), e) in enumerate(zip(drive.frames, process_frames(loc, drive, False))):
        gt = drive.truth.get(round(stamp, 6))
        te = registration_errors(e.pose, gt)[1] if e.pose is not None and gt is not None else float("nan")
        std = float(np.sqrt(max(np.linalg.eigvalsh(e.covariance[:3, :3]).max(), 0.0)))
        truth = score(loc.map, tracking_frame(valid_points(pts, cfg), cfg), gt, cfg.eval_distance).fitness if gt is not None else float("nan")
        rows.append(dict(i=i, mode=e.mode, status=e.status, fit=round(e.fitness, 3), te=round(te, 3), std=round(std, 4),
                         truth_fit=round(truth, 3), reason=e.reason[:80]))
    return rows


def compare(before: Path, after: Path) -> None:
    """A markdown row per drive traced in both folders (*.jsonl of the same name)."""
    print("| drive | accepted after the first pose, before / after | > 0.3 m off | TE median / p95 / max (cm), before | after | frames that differ |")
    print("|---|---|---|---|---|---|")
    for f in sorted(before.glob("*.jsonl")):
        g = after / f.name
        if not g.exists():
            continue
        A, B = ([json.loads(line) for line in open(p)] for p in (f, g))

        def stats(R: list[dict]) -> tuple:
            first = next((i for i, r in enumerate(R) if r["status"] == "tracking"), None)
            if first is None:  # never placed (or an empty trace)
                return 0, len(R), 0, "- / - / -"
            te = np.array([r["te"] for r in R[first:] if r["status"] == "tracking"])
            return len(te), len(R) - first, int((te > 0.3).sum()), "%.2f / %.2f / %.2f" % tuple(
                100 * np.array([np.median(te), np.percentile(te, 95), te.max()]))
        a, b = stats(A), stats(B)
        diff = sum((x["status"], x["te"]) != (y["status"], y["te"]) for x, y in zip(A, B))
        print(f"| {f.stem} | {a[0]} / {b[0]} of {a[1]} | {a[2]} / {b[2]} | {a[3]} | {b[3]} | {diff} |")


def main() -> None:
    """Trace one drive to stdout, or compare two folders of traces."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag", nargs="?")
    ap.add_argument("overrides", nargs="*", metavar="FIELD=VALUE")
    ap.add_argument("--compare", nargs=2, metavar="DIR")
    args = ap.parse_args()
    if args.compare:
        compare(Path(args.compare[0]), Path(args.compare[1]))
        return
    for row in trace(args.bag, {k: yaml.safe_load(v) for k, v in (o.split("=", 1) for o in args.overrides)}):
        print(json.dumps(row))


if __name__ == "__main__":
    main()
