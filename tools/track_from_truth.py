"""How close tracking's ICP gets on a drive: point-to-plane ICP of every k-th frame from near its ground truth.

Where the tracking objective leads for the stereo of a drive, apart from the tracker's dynamics (prediction, gate,
fallback): each frame is prepared as tracking prepares it (`tracking_frame`) and aligned to the map with the
tracking ICP settings, from its ground-truth pose moved by a seeded random offset (--perturb metres and degrees,
each axis uniform in +-; 0 0 starts at the truth itself, which rewards an ICP that barely moves). Prints, per
setting, the translation error median / p95 (cm), the rotation error median (deg) and the median error in
base_link (x forward, y left, z up; cm).

    python tools/track_from_truth.py out/drives_b/vga_ware/demo [--every 5] [--perturb 0.05 1.0] \
        [--set max_track_points=8000] [--set icp_kernel_scale=0.05] ...

Each --set is one more row, LocalizerConfig fields over the defaults (parsed as `localization.bench --variant`; the
first row is the default); every row starts from the same offsets, and a row that changes the map's settings gets
its own map.
"""
from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from fflogo_core.geometry import registration_errors
from fflogo_core.localization.alignment import icp_point_to_plane
from fflogo_core.localization.bench import parse_variant, read_drive
from fflogo_core.localization.config import LocalizerConfig
from fflogo_core.localization.localizer import tracking_frame, valid_points
from fflogo_core.localization.map import LocalizationMap


def offset(rng: np.random.Generator, metres: float, degrees: float) -> np.ndarray:
    """A random rigid offset: each translation axis uniform in +-metres, each rotation axis in +-degrees."""
    D = np.eye(4)
    D[:3, :3] = Rotation.from_euler("xyz", rng.uniform(-degrees, degrees, 3), degrees=True).as_matrix()
    D[:3, 3] = rng.uniform(-metres, metres, 3)
    return D


def errors(drive, lmap: LocalizationMap, cfg: LocalizerConfig, every: int, perturb: tuple[float, float]) -> np.ndarray:
    """(N, 5): translation error (m), rotation error (deg), error in base_link (m) of ICP per frame, started at the
    truth moved by a seeded offset (the same offsets for every config)."""
    rng = np.random.default_rng(0)
    rows = []
    for stamp, points in drive.frames[::every]:
        truth = drive.truth.get(round(stamp, 6))
        D = offset(rng, *perturb)
        frame = tracking_frame(valid_points(points, cfg), cfg)
        if truth is None or len(frame.points) < cfg.min_frame_points:
            continue
        T = icp_point_to_plane(lmap, frame, truth @ D, cfg.icp_max_distance, cfg.icp_max_iterations, cfg.icp_kernel_scale,
                               cfg.icp_min_step)
        re, te = registration_errors(T, truth)
        rows.append([te, re, *(truth[:3, :3].T @ (T[:3, 3] - truth[:3, 3]))])
    return np.asarray(rows)


def main() -> None:
    """Print one line per setting."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag", help="drive bag folder (its parent holds map.pcd), as for localization.bench")
    ap.add_argument("--every", type=int, default=5, help="every k-th frame")
    ap.add_argument("--perturb", type=float, nargs=2, default=[0.05, 1.0], metavar=("METRES", "DEGREES"))
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE[,FIELD=VALUE]")
    args = ap.parse_args()
    drive = read_drive(args.bag)
    base = LocalizerConfig(T_base_sensor=drive.T_base_sensor)
    maps: dict[tuple, LocalizationMap] = {}
    for spec in [""] + args.set:
        fields = parse_variant(f"row:{spec}")[1]
        if "prior" in fields:
            raise SystemExit("--set: 'prior' is a bench variant key; this tool has no motion prior")
        cfg = replace(base, **fields)
        key = (cfg.map_voxel, cfg.map_normal_radius, cfg.map_normal_max_nn, cfg.map_tile)
        if key not in maps:
            maps[key] = LocalizationMap(drive.map_points, *key)
        e = errors(drive, maps[key], cfg, max(args.every, 1), tuple(args.perturb))
        if not len(e):
            print(f"{spec or 'default':40s} no frame with a ground truth and enough points")
            continue
        te = 100.0 * e[:, 0]
        print(f"{spec or 'default':40s} frames {len(e):3d}  TE median {np.median(te):.2f} / p95 {np.percentile(te, 95):.2f} cm  "
              f"RE median {np.median(e[:, 1]):.3f} deg  base_link median {np.round(100.0 * np.median(e[:, 2:], axis=0), 2)} cm")


if __name__ == "__main__":
    main()
