"""At which stage each missed pair of a bench set is lost (a diagnosis, not a benchmark).

For every pair, `register` with the default config at the set's voxel (the bench's own sets, motions and seeds:
the same sets in the same order give the seeds of `fflogo bench`'s rows), then the
pair is put in the first class that fits, at the set's primary thresholds (`--thresholds 1`: its second):
    coarse   no coarse candidate is right
    rank     a right candidate exists but was not among those refined
    refine   a right candidate was refined, but no refined pose is right
    choice   a refined pose is right but another one was chosen
    final    the chosen refined pose is right, the returned one (after the depth-bias stage) is not
    ok       recalled
and the rank of the best right coarse candidate. One JSON line per pair; a table of the classes at the end.

    python tools/failure_stages.py out/bench_pairs [--limit 40] [--set refine=go] --out out/stages.jsonl
"""
from __future__ import annotations

import argparse
import json
from collections import Counter
from multiprocessing import Pool

from fflogo_core import RegistrationConfig, register
from fflogo_core.bench.data import load_pair
from fflogo_core.bench.metrics import is_recalled, pair_errors

from bench_jobs import add_arguments, pair_jobs

CLASSES = ("ok", "final", "choice", "refine", "rank", "coarse")


def stage(job: tuple) -> dict:
    """The class of one pair (see the module docstring) and its figures."""
    ref, thresholds, seed, overrides = job
    pair = load_pair(ref)
    cfg = RegistrationConfig(voxel_size=ref.voxel, seed=seed, **overrides)
    res = register(pair.source, pair.target, cfg, source_viewpoint=pair.source_viewpoint)
    right = lambda T: is_recalled(*pair_errors(T, pair.T_source_to_target), thresholds)  # noqa: E731
    coarse = [i for i, T in enumerate(res.coarse_hypotheses) if right(T)]
    fed = [right(T) for T in res.refined_from]
    refined = [right(T) for T in res.refined_hypotheses]
    re, te = pair_errors(res.transformation, pair.T_source_to_target)
    if right(res.transformation):
        label = "ok"
    elif refined and refined[res.hypothesis]:
        label = "final"
    elif any(refined):
        label = "choice"
    elif any(fed):
        label = "refine"
    elif coarse:
        label = "rank"
    else:
        label = "coarse"
    return {"pair": ref.name, "class": label, "re": re, "te": te, "right_coarse_rank": coarse[0] if coarse else -1,
            "candidates": len(res.coarse_hypotheses), "refined_right": refined, "fed_right": fed,
            "chosen": res.hypothesis, "method": res.refine_method}


def main() -> None:
    """Classify every pair of the sets (2 processes), write JSON lines, print the class counts per set."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap, "out/failure_stages.jsonl")
    ap.add_argument("--limit", type=int, default=None, help="N pairs per set, evenly spaced")
    ap.add_argument("--thresholds", type=int, default=0, help="which of the set's thresholds (0 = primary; KITTI 1 = paper's)")
    ap.add_argument("--seed", type=int, default=0, help="base seed: pair i of the run gets seed + i, as in fflogo bench")
    args = ap.parse_args()
    jobs = pair_jobs(args.dataset, args.set, args.seed, args.limit, args.thresholds)
    counts: dict[str, Counter] = {}
    with Pool(args.workers) as pool, open(args.out, "w") as fh:
        for row in pool.imap(stage, jobs):
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            counts.setdefault(row["pair"].split("/")[0], Counter())[row["class"]] += 1
    print("set | " + " | ".join(CLASSES))
    for name, c in counts.items():
        print(f"{name} | " + " | ".join(str(c[k]) for k in CLASSES))


if __name__ == "__main__":
    main()
