"""Benchmark report: the paper's table (markdown), per-stage costs of ours, and a PNG chart, from the results CSV."""
from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path
from typing import Iterable

import numpy as np

from .metrics import Summary, Thresholds, summarize

log = logging.getLogger(__name__)


def read_rows(csv_path: str | Path) -> list[dict[str, str]]:
    """Rows of a results CSV."""
    with Path(csv_path).open() as fh:
        return list(csv.DictReader(fh))


def _f(v: object) -> float:
    """Float of a CSV cell ('' and 'nan' -> NaN)."""
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return float("nan")


def _truthy(v: object) -> bool:
    """Bool of a CSV cell."""
    return str(v).strip().lower() in ("true", "1", "yes")


def method_order(rows: list[dict[str, str]], order: Iterable[str] | None = None) -> list[str]:
    """Methods in the requested order, then any others in order of appearance."""
    seen = list(dict.fromkeys(r["method"] for r in rows))
    first = [m for m in (order or []) if m in seen]
    return first + [m for m in seen if m not in first]


def summaries(rows: list[dict[str, str]], order: Iterable[str] | None = None,
              thresholds: Thresholds = Thresholds()) -> list[Summary]:
    """One Summary per method (recall over all rows; a failed row counts as a miss)."""
    out = []
    for m in method_order(rows, order):
        mine = [r for r in rows if r["method"] == m]
        out.append(summarize(m, np.array([_f(r["re_deg"]) for r in mine]), np.array([_f(r["te_m"]) for r in mine]),
                             np.array([_f(r["time_s"]) for r in mine]),
                             np.array([not _truthy(r["ok"]) for r in mine]), thresholds,
                             np.array([_f(r.get("cpu_s")) for r in mine])))
    return out


def _fmt(v: float, digits: int) -> str:
    """Fixed-point or '-' for NaN."""
    return "-" if not math.isfinite(v) else f"{v:.{digits}f}"


def markdown_table(sums: list[Summary], labels: dict[str, str] | None = None) -> str:
    """The paper's Table I format plus median wall and CPU seconds per pair, rows and failures."""
    labels = labels or {}
    lines = ["| Method | Recall % | TE (m) | RE (deg) | median s/pair | median CPU s | rows | failures |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for s in sums:
        name = f"{labels[s.method]} `{s.method}`" if s.method in labels else f"`{s.method}`"
        lines.append(f"| {name} | {_fmt(s.recall_pct, 2)} | {_fmt(s.te_m, 3)} | {_fmt(s.re_deg, 2)} | "
                     f"{_fmt(s.median_time_s, 3)} | {_fmt(s.median_cpu_s, 3)} | {s.rows} | {s.failures} |")
    return "\n".join(lines)


def stage_table(rows: list[dict[str, str]], order: Iterable[str] | None = None) -> str:
    """Median seconds per stage (RegistrationResult.timings) for the methods that report stages."""
    per: dict[str, dict[str, list[float]]] = {}
    for r in rows:
        t = json.loads(r.get("timings") or "{}")
        if t:
            d = per.setdefault(r["method"], {})
            for k, v in t.items():
                d.setdefault(k, []).append(float(v))
    if not per:
        return ""
    stages = list(dict.fromkeys(k for d in per.values() for k in d))
    lines = ["| Method | " + " | ".join(stages) + " |", "|---|" + "---:|" * len(stages)]
    for m in method_order([{"method": k} for k in per], order):
        d = per[m]
        cells = [_fmt(float(np.median(d[s])), 3) if s in d else "-" for s in stages]
        lines.append(f"| `{m}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


OVERLAP_BINS: tuple[float, ...] = (0.0, 0.3, 0.5, 0.7, 1.01)


def _meta(rows: list[dict[str, str]], key: str) -> dict[str, str]:
    """{pair: meta[key]} over rows whose simulator meta has the key."""
    out = {}
    for r in rows:
        v = json.loads(r.get("meta") or "{}").get(key)
        if v not in (None, ""):
            out[r["pair"]] = v
    return out


def _recall_by_group(rows: list[dict[str, str]], order: Iterable[str] | None, group: dict[str, str],
                     columns: list[str]) -> str:
    """Markdown table: recall % per method (rows) and per pair group (columns, with their pair counts)."""
    counts = {c: sum(g == c for g in group.values()) for c in columns}
    lines = ["| Method | " + " | ".join(f"{c} (n={counts[c]})" for c in columns) + " |", "|---|" + "---:|" * len(columns)]
    for m in method_order(rows, order):
        cells = []
        for c in columns:
            mine = [r for r in rows if r["method"] == m and group.get(r["pair"]) == c]
            cells.append(_fmt(100.0 * sum(_truthy(r["recalled"]) for r in mine) / len(mine), 1) if mine else "-")
        lines.append(f"| `{m}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def overlap_table(rows: list[dict[str, str]], order: Iterable[str] | None = None,
                  bins: tuple[float, ...] = OVERLAP_BINS) -> str:
    """Recall % per method and per bin of the pair's source overlap (from the simulator's pairs.csv `overlap`)."""
    ov = {p: _f(v) for p, v in _meta(rows, "overlap").items() if math.isfinite(_f(v))}
    if not ov:
        return ""
    names = [f"{lo:.1f}-{min(hi, 1.0):.1f}" for lo, hi in zip(bins[:-1], bins[1:])]
    group = {p: next((n for n, lo, hi in zip(names, bins[:-1], bins[1:]) if lo <= v < hi), "") for p, v in ov.items()}
    return _recall_by_group(rows, order, group, names)


def family_table(rows: list[dict[str, str]], order: Iterable[str] | None = None) -> str:
    """Recall % per method and per simulated scene family (pairs.csv `family`), e.g. for a family held out of training."""
    group = _meta(rows, "family")
    return _recall_by_group(rows, order, group, sorted(set(group.values()))) if group else ""


def failure_table(rows: list[dict[str, str]]) -> str:
    """Counts of distinct error messages per method (first 80 characters)."""
    counts: dict[tuple[str, str], int] = {}
    for r in rows:
        if not _truthy(r["ok"]):
            key = (r["method"], (r.get("error") or "")[:80])
            counts[key] = counts.get(key, 0) + 1
    if not counts:
        return ""
    lines = ["| Method | count | error |", "|---|---:|---|"]
    for (m, e), c in sorted(counts.items(), key=lambda kv: (kv[0][0], -kv[1])):
        lines.append(f"| `{m}` | {c} | {e.replace('|', '/')} |")
    return "\n".join(lines)


def plot(sums: list[Summary], path: str | Path, labels: dict[str, str] | None = None) -> Path:
    """Recall and median time per method as a two-panel bar chart (matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    names = [s.method for s in sums]
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, max(3.0, 0.45 * len(names) + 1.5)), sharey=True)
    y = np.arange(len(names))
    colors = ["tab:red" if n.startswith(("ff-", "ffgo-", "fflogo-")) else "tab:blue" for n in names]
    a.barh(y, [0 if not math.isfinite(s.recall_pct) else s.recall_pct for s in sums], color=colors)
    a.set_yticks(y, names)
    a.invert_yaxis()
    a.set_xlabel("recall % (RE < 15 deg, TE < 0.3 m)")
    a.set_xlim(0, 100)
    b.barh(y, [s.median_time_s if math.isfinite(s.median_time_s) and s.median_time_s > 0 else 1e-3 for s in sums],
           color=colors)
    b.set_xscale("log")
    b.set_xlabel("median s / pair")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_report(csv_path: str | Path, out_dir: str | Path, order: Iterable[str] | None = None,
                 labels: dict[str, str] | None = None, header: str = "") -> tuple[Path, Path, list[Summary]]:
    """Write results.md (tables) and results.png next to the CSV's rows; return their paths and the summaries."""
    out_dir = Path(out_dir)
    rows = read_rows(csv_path)
    order = list(order or [])
    sums = summaries(rows, order)
    pairs = len({r["pair"] for r in rows})
    parts = [header.strip(), f"Pairs: {pairs}; rows: {len(rows)} (a row is one pair x one run). Recall: RE < 15 deg "
             "and TE < 0.3 m; TE/RE: mean over recalled rows; a failed row counts as not recalled.", "",
             markdown_table(sums, labels)]
    st = stage_table(rows, order)
    if st:
        parts += ["", "Median seconds per stage (RegistrationResult.timings):", "", st]
    ot = overlap_table(rows, order)
    if ot:
        parts += ["", "Recall % by source overlap (share of stereo points within 0.1 m of the LiDAR side):", "", ot]
    fam = family_table(rows, order)
    if fam:
        parts += ["", "Recall % by scene family:", "", fam]
    ft = failure_table(rows)
    if ft:
        parts += ["", "Failures:", "", ft]
    md = out_dir / "results.md"
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text("\n".join(p for p in parts if p is not None).strip() + "\n")
    png = plot(sums, out_dir / "results.png", labels)
    log.info("report: %s, %s", md, png)
    return md, png, sums
