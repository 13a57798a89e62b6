"""Where the right coarse candidate ranks on KITTI-SL under several coarse scores (a diagnosis, not a benchmark).

For every pair (17 scenes x 4 bench motions) the default FF stage's distinct candidates are scored by: plain fitness
(the default), the structure score (source off its dominant plane), each with the free-space term (fs) or with a
45 deg normal check (n45). A candidate is right at RE < 5 deg / TE < 2 m. Prints how many pairs have a right
candidate at rank 1, within the 3 refined, within 5, anywhere.

    python tools/coarse_ranks.py ../shared/data/real/kitti_sl_dev --out out/coarse_ranks.jsonl
"""
from __future__ import annotations

import argparse
import json
from dataclasses import replace
from multiprocessing import Pool

import numpy as np

from fflogo_core import RegistrationConfig
from fflogo_core.bench.data import list_pairs, load_pair
from fflogo_core.coarse import coarse_candidates, polish_candidates
from fflogo_core.features import backend_kinds, make_backend
from fflogo_core.geometry import rotation_error_deg
from fflogo_core.pipeline import _matches, _sample_pair
from fflogo_core.sampling import coarser, filter_source
from fflogo_core.verify import FreeSpace, FreeSpaceView, scoring_source, select_hypothesis

SCORES = ("fit", "struct", "fit+fs", "struct+fs", "fit+n45", "struct+n45")


def ranks(ref) -> dict:
    """Best rank (0-based, -1 = none) of a right candidate of one pair under each of SCORES."""
    cfg = RegistrationConfig.preset("outdoor")
    p = load_pair(ref)
    K, L = _sample_pair(p.source, p.target, cfg, {}, p.source_viewpoint, None)
    K = filter_source(K, cfg)
    f = cfg.at_feature_grid()
    Kf, Lf = coarser(K, cfg), coarser(L, cfg)
    fs, ft = make_backend(replace(f, features=backend_kinds(cfg)[0])).describe_pair(Kf, Lf)
    s, d = _matches(fs, ft, cfg, np.random.default_rng(cfg.seed))
    cands = coarse_candidates(s, d, f.coarse_inlier_factor * f.voxel_size, f)
    Tg = p.T_source_to_target
    good = [i for i, T in enumerate(cands)
            if rotation_error_deg(T[:3, :3], Tg[:3, :3]) < 5 and np.linalg.norm(T[:3, 3] - Tg[:3, 3]) < 2]
    free = FreeSpace(FreeSpaceView(Kf, f.free_space_bin_deg), Lf.points, f.free_space_margin_factor * f.voxel_size,
                     f.free_space_margin_ratio, 1.0)
    out = {"pair": ref.name, "candidates": len(cands), "right": good}
    for label in SCORES:
        src = scoring_source(Kf, f, "structure" if label.startswith("struct") else "fitness")
        polished = polish_candidates(cands, src, Lf, f)
        _, sc = select_hypothesis(src, Lf, polished, f.hypothesis_distance_factor * f.voxel_size,
                                  45.0 if label.endswith("n45") else 0.0, free if label.endswith("fs") else None)
        order = list(np.argsort(-np.asarray(sc), kind="stable"))
        out[label] = min((order.index(g) for g in good), default=-1)
    return out


def main() -> None:
    """Score every pair (2 processes), write one JSON line per pair, print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root")
    ap.add_argument("--out", default="out/coarse_ranks.jsonl")
    args = ap.parse_args()
    rows = []
    with Pool(2) as pool, open(args.out, "w") as fh:
        for row in pool.imap(ranks, list_pairs(args.root, "kitti-sl", 4)):
            rows.append(row)
            fh.write(json.dumps(row) + "\n")
    print(f"{len(rows)} pairs | rank 1 | top 3 | top 5 | any")
    for label in SCORES:
        r = [row[label] for row in rows]
        print(f"{label:10s} | {sum(0 <= x < 1 for x in r)} | {sum(0 <= x < 3 for x in r)} | "
              f"{sum(0 <= x < 5 for x in r)} | {sum(x >= 0 for x in r)}")


if __name__ == "__main__":
    main()
