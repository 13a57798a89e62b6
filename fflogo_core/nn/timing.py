"""Time the learned FF features (and FPFH beside them) on benchmark pairs.

    python -m fflogo_core.nn.timing --pairs out/bench_pairs --num 8 --repeat 3 [--save descs.npz]

Two inputs per pair: "5k", both clouds sampled at 0.05 m and cut to their 5000 points nearest the centroid (as
`fflogo_core.nn.compare.features_seconds`), and "grid", the clouds the pipeline gives the FF stage
(`pipeline.prepare`, then `sampling.coarser` onto the FF grid of the default RegistrationConfig). On each,
`LearnedBackend.describe_pair` and the FPFH backend's `describe_pair` are timed (best of --repeat per pair, median over
pairs). --save writes the learned descriptors, for comparing two versions of the code.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from fflogo_core.config import RegistrationConfig
from fflogo_core.datasets.threedcsr import load_pair, pair_dirs
from fflogo_core.features.fpfh import FPFHBackend
from fflogo_core.features.learned import LearnedBackend
from fflogo_core.nn.data import limit_points
from fflogo_core.pipeline import prepare
from fflogo_core.sampling import coarser, isopycnic_sample


def _best(fn, repeat: int) -> tuple[float, object]:
    """Best wall time of repeat calls and the last result."""
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main(argv: list[str] | None = None) -> dict:
    """Print and return per-pair and median seconds of both backends."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", default="out/bench_pairs", help="3DCSR-layout folder")
    p.add_argument("--num", type=int, default=8, help="first N pairs")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--save", default="", help="npz of the learned descriptors")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = RegistrationConfig()
    ff_cfg = cfg.at_feature_grid()
    learned = LearnedBackend()
    fpfh = {"5k": FPFHBackend(), "grid": FPFHBackend.from_config(ff_cfg)}
    rows, saved = [], {}
    for i, d in enumerate(pair_dirs(args.pairs)[: args.num]):
        pair = load_pair(d)
        five = [isopycnic_sample(c, 0.05) for c in (pair.source, pair.target)]
        inputs = {"5k": [limit_points(c, 5000, c.points.mean(0)) for c in five],
                  "grid": [coarser(prepare(c, cfg), cfg) for c in (pair.source, pair.target)]}
        row = {"pair": f"{pair.scene}/{pair.name}"}
        for name, (s, t) in inputs.items():
            t_l, (fs, ft) = _best(lambda: learned.describe_pair(s, t), args.repeat)
            t_f, _ = _best(lambda: fpfh[name].describe_pair(s, t), args.repeat)
            row |= {f"{name}_points": len(s.points) + len(t.points), f"{name}_learned_s": round(t_l, 4),
                    f"{name}_fpfh_s": round(t_f, 4)}
            saved[f"{i}_{name}_src"], saved[f"{i}_{name}_tgt"] = fs.descriptors, ft.descriptors
        rows.append(row)
        print(json.dumps(row), flush=True)
    res = {"pairs": len(rows), "threads": args.threads, "repeat": args.repeat}
    for key in rows[0]:
        if key != "pair":
            res[f"median_{key}"] = float(np.median([r[key] for r in rows]))
    print(json.dumps(res))
    if args.save:
        np.savez(args.save, **saved)
    return res


if __name__ == "__main__":
    main()
