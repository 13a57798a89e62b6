"""Where a stereo source disagrees with its LiDAR target, per range: at the ground truth and at the registered pose.

For each pair of a KITTI-SL folder (or the pairs named), the source (K^, the outdoor voxel) is placed by the ground
truth and by `register` (default config), and per range bin from the source's viewpoint it prints: the share of
points with a target point within the ICP distance, and the median signed distance those points must travel along
their camera rays to reach the target's surface (> 0: they read too near, < 0: too far; refine.range_bias). Then the
fitness of both poses at the registration's reported distance. A registered pose that fits better than the truth,
with a range-growing bias at the truth, means the stereo itself is off (a diagnosis, not a benchmark).

    python tools/range_residuals.py ../shared/data/real/kitti_sl_dev --pairs 000117/m0 000095/m1 [--set go_depth_bias=off]
"""
from __future__ import annotations

import argparse

import numpy as np

from fflogo_core import RegistrationConfig, register
from fflogo_core.bench.data import list_pairs, load_pair
from fflogo_core.config import parse_overrides
from fflogo_core.bench.metrics import pair_errors
from fflogo_core.features.base import Cloud
from fflogo_core.geometry import knn_search, transform_points
from fflogo_core.pipeline import _sample_pair
from fflogo_core.refine import fitness_of, range_bias

BINS_M = (0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0, 80.0)


def per_range(K: Cloud, L: Cloud, T: np.ndarray, max_distance: float) -> list[tuple[int, float, float]]:
    """(points, share matched within max_distance, median along-ray bias in m) per range bin of K placed by T."""
    ranges = np.linalg.norm(K.points - K.sensor(), axis=1)
    dist = knn_search(L.points, transform_points(T, K.points), 1)[1][:, 0]
    rows = []
    for lo, hi in zip(BINS_M[:-1], BINS_M[1:]):
        sel = (ranges >= lo) & (ranges < hi)
        n = int(sel.sum())
        share = float((dist[sel] < max_distance).mean()) if n else float("nan")
        bias = range_bias(K.points[sel], K.sensor(), L, T, max_distance) if n else float("nan")
        rows.append((n, share, bias))
    return rows


def main() -> None:
    """Print the per-range table of each pair at the truth and at the registered pose."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", help="a KITTI-SL folder (../shared/data/real/kitti_sl_dev)")
    ap.add_argument("--pairs", nargs="*", default=[], help="name fragments (000117/m0); default every pair")
    ap.add_argument("--motions", type=int, default=4)
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="RegistrationConfig overrides")
    args = ap.parse_args()
    cfg = RegistrationConfig.preset("outdoor", **parse_overrides(args.set))
    distance = cfg.icp_max_distance_factor * cfg.voxel_size
    refs = [r for r in list_pairs(args.root, "kitti-sl", args.motions) if not args.pairs or any(p in r.name for p in args.pairs)]
    for ref in refs:
        pair = load_pair(ref)
        K, L = _sample_pair(pair.source, pair.target, cfg, {}, pair.source_viewpoint, None)
        result = register(K, L, cfg)
        re, te = pair_errors(result.transformation, pair.T_source_to_target)
        print(f"\n{ref.name}: registered RE {re:.2f} deg / TE {te:.3f} m ({result.refine_method})")
        print("range (m) | points | truth: matched / bias (m) | registered: matched / bias (m)")
        truth = per_range(K, L, pair.T_source_to_target, distance)
        est = per_range(K, L, result.transformation, distance)
        for lo, hi, (n, s0, b0), (_, s1, b1) in zip(BINS_M[:-1], BINS_M[1:], truth, est):
            print(f"{lo:4.0f}-{hi:<4.0f} | {n:6d} | {s0:5.2f} / {b0:+.3f} | {s1:5.2f} / {b1:+.3f}")
        d = cfg.fitness_distance_factor * cfg.voxel_size
        print(f"fitness at {d:.2f} m: truth {fitness_of(K, L, pair.T_source_to_target, d)[0]:.4f}, "
              f"registered {fitness_of(K, L, result.transformation, d)[0]:.4f}")


if __name__ == "__main__":
    main()
