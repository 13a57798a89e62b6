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


def _threshold_label(t: Thresholds) -> str:
    """Column label of a recall threshold pair."""
    return f"Recall % (RE<{t.re_deg:g}, TE<{t.te_m:g})"


def markdown_table(sums: list[Summary], labels: dict[str, str] | None = None,
                   extra: list[tuple[Thresholds, list[Summary]]] | None = None) -> str:
    """The paper's Table I format plus median wall and CPU seconds per pair, rows and failures; `extra` adds a
    recall column per further threshold pair (its summaries in the same method order)."""
    labels = labels or {}
    extra = extra or []
    more = "".join(f" {_threshold_label(t)} |" for t, _ in extra)
    lines = [f"| Method | Recall % |{more} TE (m) | RE (deg) | median s/pair | median CPU s | rows | failures |",
             "|---|---:|" + "---:|" * len(extra) + "---:|---:|---:|---:|---:|---:|"]
    for i, s in enumerate(sums):
        name = f"{labels[s.method]} `{s.method}`" if s.method in labels else f"`{s.method}`"
        cells = "".join(f" {_fmt(e[i].recall_pct, 2)} |" for _, e in extra)
        lines.append(f"| {name} | {_fmt(s.recall_pct, 2)} |{cells} {_fmt(s.te_m, 3)} | {_fmt(s.re_deg, 2)} | "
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


def plot(sums_by_set: dict[str, list[Summary]], path: str | Path, labels: dict[str, str] | None = None) -> Path:
    """Recall and median time per method, one pair of bar-chart panels per set (matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    n_methods = max(len(v) for v in sums_by_set.values())
    fig, axes = plt.subplots(2, len(sums_by_set), figsize=(6 * len(sums_by_set), 2 * max(3.0, 0.45 * n_methods + 1.5)),
                             squeeze=False)
    for col, (name, sums) in enumerate(sums_by_set.items()):
        a, b = axes[0, col], axes[1, col]
        names = [s.method for s in sums]
        y = np.arange(len(names))
        colors = ["tab:red" if n.startswith(("ff-", "ffgo-", "fflogo-")) else "tab:blue" for n in names]
        a.barh(y, [0 if not math.isfinite(s.recall_pct) else s.recall_pct for s in sums], color=colors)
        a.set_yticks(y, names)
        a.invert_yaxis()
        a.set_xlabel("recall % (primary thresholds)")
        a.set_xlim(0, 100)
        a.set_title(name or "pairs")
        b.barh(y, [s.median_time_s if math.isfinite(s.median_time_s) and s.median_time_s > 0 else 1e-3 for s in sums],
               color=colors)
        b.set_yticks(y, names)
        b.invert_yaxis()
        b.set_xscale("log")
        b.set_xlabel("median s / pair")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def set_section(rows: list[dict[str, str]], order: list[str], labels: dict[str, str] | None,
                thresholds: list[Thresholds]) -> tuple[list[str], list[Summary]]:
    """Markdown parts of one set's rows (recall at each threshold pair, stages, overlap, family, failures)."""
    primary, *others = thresholds or [Thresholds()]
    sums = summaries(rows, order, primary)
    extra = [(t, summaries(rows, order, t)) for t in others]
    pairs = len({r["pair"] for r in rows})
    parts = [f"Pairs: {pairs}; rows: {len(rows)} (a row is one pair x one run). Recall % (first column): "
             f"RE < {primary.re_deg:g} deg and TE < {primary.te_m:g} m; TE/RE: mean over rows recalled at those "
             "thresholds; a failed row counts as not recalled.", "", markdown_table(sums, labels, extra)]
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
    return parts, sums


def write_report(csv_path: str | Path, out_dir: str | Path, order: Iterable[str] | None = None,
                 labels: dict[str, str] | None = None, header: str = "",
                 set_thresholds: dict[str, list[Thresholds]] | None = None) -> tuple[Path, Path, list[Summary]]:
    """Write results.md (tables, one section per set) and results.png from the CSV's rows; return their paths and
    the summaries (of the first set)."""
    out_dir = Path(out_dir)
    rows = read_rows(csv_path)
    order = list(order or [])
    set_thresholds = set_thresholds or {}
    by_set: dict[str, list[dict[str, str]]] = {}
    for r in rows:
        by_set.setdefault(r.get("set") or "", []).append(r)
    parts = [header.strip()]
    sums_by_set: dict[str, list[Summary]] = {}
    for name, mine in by_set.items():
        if len(by_set) > 1 or name:
            parts += ["", f"### Set `{name}`", ""]
        section, sums_by_set[name] = set_section(mine, order, labels, set_thresholds.get(name, []))
        parts += section
    md = out_dir / "results.md"
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text("\n".join(p for p in parts if p is not None).strip() + "\n")
    png = plot(sums_by_set, out_dir / "results.png", labels)
    log.info("report: %s, %s", md, png)
    return md, png, next(iter(sums_by_set.values()), [])
