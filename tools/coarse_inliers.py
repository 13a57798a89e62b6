"""How many of each pair's FF matches are true, and whether any consistency group finds the pose (a diagnosis).

For every pair of a bench set (seeds as tools/failure_stages.py: pair i gets seed i), the default FF stage's matches
are taken from `register` (refine none), and the pair gets: its matches, the true ones (within the coarse inlier
distance under the ground truth), how many of the 32 distinct coarse candidates are right, how many consistency
groups (lgr_hypotheses) are right with the default seeds and with every match a seed, the loss rank of the best
right group then, and whether a Kabsch fit on the true matches alone is right (the oracle). With
`--set coarse_fitness_candidates=N`, also the quick fitness (coarse.quick_fitness of the source's structure) of the
best right loss-ranked candidate, of the best extra and of the best right extra. One JSON line per pair.

    python tools/coarse_inliers.py out/bench_pairs [--set features=fpfh] --out out/coarse_inliers.jsonl
"""
from __future__ import annotations

import argparse
import json
from multiprocessing import Pool

import numpy as np

import fflogo_core.pipeline as pipeline
from fflogo_core import RegistrationConfig, register
from fflogo_core.bench.data import load_pair
from fflogo_core.bench.metrics import is_recalled, pair_errors
from fflogo_core.coarse import batched_kabsch, candidates_and_extras, lgr_hypotheses, quick_fitness
from fflogo_core.verify import scoring_source

from bench_jobs import add_arguments, pair_jobs

_seen: dict = {}
_estimate_coarse = pipeline.estimate_coarse


def _keep_matches(src, dst, config, score_source=None, score_target=None, *args, **kwargs):
    """pipeline.estimate_coarse, keeping the matches, the FF config and the score clouds it was given."""
    _seen.update(src=src, dst=dst, cfg=config, source=score_source, target=score_target)
    return _estimate_coarse(src, dst, config, score_source, score_target, *args, **kwargs)


def _quick(src, dst, threshold: float, cfg, right) -> dict:
    """Quick fitness of the best right loss-ranked candidate, the best extra and the best right extra (None: none)."""
    quick = (scoring_source(_seen["source"], cfg, "structure"), _seen["target"])
    out = {}
    for name, cands in zip(("ranked", "extra"), candidates_and_extras(src, dst, threshold, cfg, quick=quick)):
        fit = quick_fitness(np.array(cands), quick[0].points, quick[1], cfg.hypothesis_distance_factor * cfg.voxel_size,
                            cfg.coarse_fitness_points) if cands else np.zeros(0)
        ok = np.array([right(T) for T in cands], dtype=bool)
        out[f"quick_{name}_right"] = round(float(fit[ok].max()), 3) if ok.any() else None
        out[f"quick_{name}_best"] = round(float(fit.max()), 3) if len(fit) else None
    return out


def diagnose(job: tuple) -> dict:
    """The figures of one pair (see the module docstring)."""
    ref, thresholds, seed, overrides = job
    pair = load_pair(ref)
    config = RegistrationConfig(voxel_size=ref.voxel, seed=seed, **{"refine": "none", **overrides})
    res = register(pair.source, pair.target, config, source_viewpoint=pair.source_viewpoint)
    right = lambda T: is_recalled(*pair_errors(T, pair.T_source_to_target), thresholds)  # noqa: E731
    src, dst, cfg = _seen["src"], _seen["dst"], _seen["cfg"]
    threshold = cfg.coarse_inlier_factor * cfg.voxel_size
    T_gt = pair.T_source_to_target
    true = np.linalg.norm(src @ T_gt[:3, :3].T + T_gt[:3, 3] - dst, axis=1) < threshold
    seeded = [right(T) for T in lgr_hypotheses(src, dst, threshold, cfg.lgr_num_seeds, cfg.lgr_group_size)[0]]
    every, loss = lgr_hypotheses(src, dst, threshold, len(src), cfg.lgr_group_size)
    every_right = np.array([right(T) for T in every])
    rank = np.argsort(np.argsort(loss, kind="stable"), kind="stable")
    oracle = bool(true.sum() >= 3 and right(batched_kabsch(src[true][None], dst[true][None])[0]))
    row = {"pair": ref.name, "matches": len(src), "true": int(true.sum()),
           "right_candidates": sum(right(T) for T in res.coarse_hypotheses), "right_groups": int(sum(seeded)),
           "right_groups_every_seed": int(every_right.sum()),
           "best_right_loss_rank": int(rank[every_right].min()) if every_right.any() else -1, "oracle": oracle}
    return {**row, **_quick(src, dst, threshold, cfg, right)} if cfg.coarse_fitness_candidates else row


def main() -> None:
    """Diagnose every pair of the sets (2 processes), write JSON lines, print a summary of the pairs with no right
    candidate."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap, "out/coarse_inliers.jsonl")
    args = ap.parse_args()
    jobs = pair_jobs(args.dataset, args.set)
    pipeline.estimate_coarse = _keep_matches
    rows = []
    with Pool(args.workers) as pool, open(args.out, "w") as fh:
        for row in pool.imap(diagnose, jobs):
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            rows.append(row)
    miss = [r for r in rows if not r["right_candidates"]]
    print(f"{len(miss)} of {len(rows)} pairs without a right coarse candidate; of those:")
    for label, keep in (("< 4 true matches", lambda r: r["true"] < 4), (">= 4 true matches", lambda r: r["true"] >= 4),
                        ("a right group (default seeds)", lambda r: r["right_groups"] > 0),
                        ("a right group (every match a seed)", lambda r: r["right_groups_every_seed"] > 0),
                        ("the true matches alone give the pose", lambda r: r["oracle"])):
        print(f"  {label}: {sum(1 for r in miss if keep(r))}")


if __name__ == "__main__":
    main()
