"""How well the final choice among refined candidates does, against the truth and against other scores (a diagnosis).

For every pair of the bench sets (the bench's seeds), `register` runs as configured and each refined outcome is kept:
its errors against the ground truth and its scores on the source (structure, structure with the free-space term,
plain fitness, plain fitness with free space, the structure score with a 45 deg normal check). One JSON line per
pair. Then a table: per set, pairs recalled when each rule picks (pre-depth-bias errors), the actual final result,
and the oracle (any outcome right).

    python tools/refined_choice.py ../shared/data/real/kitti_sl_dev ../shared/data/real/3dmatch_demo out/bench_pairs \\
        --set coarse_distinct_polished=true --out out/refined_choice_dedup.jsonl
    python tools/refined_choice.py ANY_DATASET --out out/refined_choice_dedup.jsonl --report --ratios 0.5 0.6 0.7

A pair whose registration raises gets a row with its error and counts as a miss (the bench's rule).
"""
from __future__ import annotations

import argparse
import collections
import json
from multiprocessing import Pool

import numpy as np

import fflogo_core.pipeline as pipeline
from fflogo_core import RegistrationConfig, register
from fflogo_core.bench.data import load_pair
from fflogo_core.bench.metrics import pair_errors
from fflogo_core.verify import free_space_for, select_hypothesis

from bench_jobs import add_arguments, pair_jobs

_seen: dict = {}
_best_outcome = pipeline._best_outcome
RULES = ("structure", "structure_x_fitness", "structure_plus_fitness", "structure_normals", "fitness_free")


def _keep_outcomes(K, score_K, L, outcomes, cfg):
    """pipeline._best_outcome, keeping the clouds and the refined outcomes it chose among."""
    _seen.update(K=K, score_K=score_K, L=L, outcomes=outcomes)
    return _best_outcome(K, score_K, L, outcomes, cfg)


def _job(job: tuple) -> dict:
    """One pair: each refined outcome's errors and scores."""
    ref, thresholds, seed, overrides = job
    pipeline._best_outcome = _keep_outcomes
    row = {"pair": ref.name, "set": ref.set, "thresholds": [thresholds.re_deg, thresholds.te_m]}
    cfg = RegistrationConfig(voxel_size=ref.voxel, seed=seed, **overrides)
    _seen.clear()
    try:
        pair = load_pair(ref)
        result = register(pair.source, pair.target, cfg, source_viewpoint=pair.source_viewpoint)
    except Exception as exc:  # noqa: BLE001 - a failed pair is a miss, as in the bench
        return {**row, "error": repr(exc), "final": [180.0, float("inf")]}
    row.update(chosen=result.hypothesis, ratio=cfg.hypothesis_min_fitness_ratio,
               final=list(pair_errors(result.transformation, pair.T_source_to_target)))
    if "outcomes" in _seen:
        K, sK, L = _seen["K"], _seen["score_K"], _seen["L"]
        Ts = [o.transformation for o in _seen["outcomes"]]
        d = cfg.fitness_distance_factor * cfg.voxel_size
        free = free_space_for(K, L, cfg)
        row.update(structure_free=select_hypothesis(sK, L, Ts, d, cfg.hypothesis_normal_angle_deg, free)[1],
                   fitness=select_hypothesis(K, L, Ts, d)[1],
                   fitness_free=select_hypothesis(K, L, Ts, d, 0.0, free)[1],
                   structure_normals=select_hypothesis(sK, L, Ts, d, 45.0, free)[1],
                   errors=[list(pair_errors(T, pair.T_source_to_target)) for T in Ts])
    return row


def pick(row: dict, rule: str, ratio: float | None = None) -> int:
    """The outcome a rule chooses, among those with plain fitness >= ratio x the best (default: the run's
    hypothesis_min_fitness_ratio, the pipeline's floor)."""
    ratio = row.get("ratio", 0.5) if ratio is None else ratio
    fit, sf = np.asarray(row["fitness"]), np.asarray(row["structure_free"])
    score = {"structure": sf, "structure_x_fitness": sf * fit, "structure_plus_fitness": sf + fit,
             "structure_normals": np.asarray(row["structure_normals"]),
             "fitness_free": np.asarray(row["fitness_free"])}[rule].copy()
    score[fit < ratio * fit.max()] = -np.inf
    return int(np.argmax(score))


def report(rows: list[dict], ratios: list[float] | None = None) -> str:
    """Markdown table: per set, recalled pairs per rule (and the default rule at each of ratios), the final result
    and the oracle."""
    ok = lambda e, t: e[0] < t[0] and e[1] < t[1]  # noqa: E731
    by_set = collections.defaultdict(list)
    for r in rows:
        by_set[r["set"]].append(r)
    names = sorted(by_set)
    lines = ["| rule | " + " | ".join(f"{n} ({len(by_set[n])})" for n in names) + " |",
             "|---|" + "---:|" * len(names)]
    for rule in RULES:
        cells = [sum(ok(r["errors"][pick(r, rule)], r["thresholds"]) if "errors" in r else ok(r["final"], r["thresholds"])
                     for r in by_set[n]) for n in names]
        lines.append(f"| {rule} (pre-depth-bias) | " + " | ".join(map(str, cells)) + " |")
    for ratio in ratios or []:
        cells = [sum(ok(r["errors"][pick(r, "structure", ratio)], r["thresholds"]) if "errors" in r
                     else ok(r["final"], r["thresholds"]) for r in by_set[n]) for n in names]
        lines.append(f"| structure, fitness floor {ratio:g} (pre-depth-bias) | " + " | ".join(map(str, cells)) + " |")
    lines.append("| the run's own choice (pre-depth-bias) | " + " | ".join(
        str(sum(ok(r["errors"][r["chosen"]], r["thresholds"]) if "errors" in r else ok(r["final"], r["thresholds"])
                for r in by_set[n])) for n in names) + " |")
    lines.append("| final result | " + " | ".join(str(sum(ok(r["final"], r["thresholds"]) for r in by_set[n]))
                                            for n in names) + " |")
    lines.append("| oracle (any outcome right) | " + " | ".join(
        str(sum(any(ok(e, r["thresholds"]) for e in r.get("errors", [r["final"]])) for r in by_set[n])) for n in names) + " |")
    return "\n".join(lines)


def main() -> None:
    """Run the pairs (or only report an existing file) and print the table ("structure" is the choice's rule without
    hypothesis_times_fitness; "structure_x_fitness" the plain product)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap, "out/refined_choice.jsonl")
    ap.add_argument("--report", action="store_true", help="only print the table of an existing --out file")
    ap.add_argument("--ratios", type=float, nargs="*", default=[], help="also the default rule at these fitness floors")
    args = ap.parse_args()
    if not args.report:
        jobs = pair_jobs(args.dataset, args.set)
        with Pool(args.workers) as pool, open(args.out, "w") as fh:
            for row in pool.imap(_job, jobs):
                fh.write(json.dumps(row) + "\n")
                fh.flush()
    with open(args.out) as fh:
        print(report([json.loads(line) for line in fh], args.ratios))


if __name__ == "__main__":
    main()
