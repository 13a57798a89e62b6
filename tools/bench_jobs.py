"""The pairs of bench sets as diagnosis jobs: the same sets in the same order give the seeds of `fflogo bench`."""
from __future__ import annotations

import argparse

from fflogo_core.config import parse_overrides
from fflogo_core.bench.sets import detect, set_refs


def add_arguments(ap: argparse.ArgumentParser, out: str) -> None:
    """The dataset, --set, --workers and --out arguments every diagnosis takes."""
    ap.add_argument("dataset", nargs="+")
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="RegistrationConfig overrides")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=out)


def pair_jobs(datasets: list[str], overrides: list[str], seed: int = 0, limit: int | None = None,
              thresholds: int = 0) -> list[tuple]:
    """(ref, thresholds, seed + i, overrides) for pair i of the sets, limit pairs per set evenly spaced (None: all),
    at each set's thresholds[thresholds] (its last when it has fewer)."""
    values = parse_overrides(overrides)
    jobs: list[tuple] = []
    for root in datasets:
        bench_set = detect(root)
        refs = set_refs(bench_set)
        if limit:
            refs = [refs[int(i * len(refs) / limit)] for i in range(min(limit, len(refs)))]
        chosen = bench_set.thresholds[min(thresholds, len(bench_set.thresholds) - 1)]
        jobs += [(r, chosen, seed + len(jobs) + i, values) for i, r in enumerate(refs)]
    return jobs
