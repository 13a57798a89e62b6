"""Benchmark registration methods on a pair dataset: `fflogo bench DATASET --out DIR`."""
from __future__ import annotations

import argparse
import importlib.metadata
import json
import logging
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .data import LAYOUTS, PairRef
from .methods import all_methods, resolve
from .metrics import Thresholds
from .report import write_report
from .runner import RunConfig, run_benchmark
from .sets import detect, set_refs, unique_names

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of `fflogo bench`."""
    parser.add_argument("dataset", type=Path, nargs="+",
                        help="dataset roots (or the pair folder for real-npy); each is reported on its own")
    parser.add_argument("--layout", choices=("auto",) + LAYOUTS, default="auto",
                        help="dataset layout (default auto: KITTI-SL and real-npy detected, else 3dcsr)")
    parser.add_argument("--motions", type=int, default=4,
                        help="random rigid source motions per KITTI-SL scene (17 scenes x 4 = 68 pairs)")
    parser.add_argument("--methods", nargs="+", default=None,
                        help="method names or groups (default, all, peers, ours); comma-separated also accepted")
    parser.add_argument("--runs", type=int, default=1, help="seeds per randomised method (paper: 10)")
    parser.add_argument("--limit", type=int, default=None, help="N pairs per set, evenly spaced over its sorted list")
    parser.add_argument("--workers", type=int, default=1, help="process-pool workers, one pair per task")
    parser.add_argument("--voxel", type=float, default=0.05,
                        help="voxel size passed to every method (m); KITTI-SL sets use the outdoor 0.3 m")
    parser.add_argument("--seed", type=int, default=0, help="base seed")
    parser.add_argument("--timeout", type=float, default=0.0, help="seconds per method call, 0 = none")
    parser.add_argument("--method-timeout", action="append", default=[], metavar="NAME=SECONDS",
                        help="timeout of one method instead of --timeout (repeatable), e.g. gmmreg=15")
    parser.add_argument("--variant", action="append", default=[], metavar="NAME:FIELD=VALUE,...",
                        help="extra FF-LOGO row 'v-NAME' with RegistrationConfig overrides (repeatable), e.g. "
                             "c1000:num_correspondences=1000 or ff-ransac:refine=none,coarse_method=ransac")
    parser.add_argument("--weights", default=None, help="learned-backend weights (.pt); enables the *-learned methods")
    parser.add_argument("--resume", action="store_true", help="append to an existing results.csv, skipping done rows")
    parser.add_argument("--report-only", action="store_true", help="rewrite results.md/png from results.csv")
    parser.add_argument("--list-methods", action="store_true", help="print the available methods and exit")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--out", type=Path, required=False, default=None, help="output folder")


def _versions() -> dict[str, str]:
    """Installed versions of the libraries the methods come from."""
    out = {"python": platform.python_version()}
    for dist in ("open3d", "probreg", "small_gicp", "numpy", "scipy"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "missing"
    return out


def _machine() -> dict[str, object]:
    """CPU model and core count."""
    model = ""
    try:
        model = next(ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                     if ln.startswith("model name"))
    except (OSError, StopIteration):
        model = platform.processor()
    return {"cpu": model, "cores": os.cpu_count(), "platform": platform.platform(),
            "loadavg_1_5_15": [round(v, 2) for v in os.getloadavg()]}


def _git_commit() -> str:
    """HEAD commit of the working tree (empty outside git)."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).resolve().parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def _method_timeouts(items: list[str]) -> dict[str, float]:
    """{method: seconds} from NAME=SECONDS items; a malformed item raises ValueError naming it."""
    out = {}
    for item in items:
        name, _, value = item.partition("=")
        try:
            seconds = float(value)
        except ValueError:
            seconds = float("nan")
        if not name.strip() or not seconds >= 0:
            raise ValueError(f"--method-timeout expects NAME=SECONDS, got {item!r}")
        out[name.strip()] = seconds
    return out


def _limited(refs: list[PairRef], limit: int | None) -> list[PairRef]:
    """At most limit refs, evenly spaced over the list (all when limit is None)."""
    if limit is None or limit >= len(refs):
        return refs
    return [refs[i] for i in np.linspace(0, len(refs) - 1, limit).round().astype(int)]


def _set_thresholds(out: Path) -> dict[str, list[Thresholds]]:
    """{set: thresholds} from a run's run.json (empty when absent: every set at the paper's thresholds)."""
    path = out / "run.json"
    if not path.is_file():
        return {}
    sets = json.loads(path.read_text()).get("sets", [])
    return {s["name"]: [Thresholds(float(a), float(b)) for a, b in s["thresholds"]] for s in sets}


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and write results.csv, results.md, results.png and run.json under --out."""
    names = [n for item in (args.methods or []) for n in item.split(",") if n] or None
    if args.list_methods:
        for m in all_methods(args.weights, tuple(args.variant)).values():
            print(f"{m.name:16s} {'randomised' if m.randomised else 'deterministic':13s} "
                  f"{'(optional) ' if m.optional else ''}{m.label}")
        return 0
    if args.out is None:
        raise ValueError("--out DIR is required")
    variants = tuple(args.variant)
    methods = resolve(names, args.weights, variants)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "results.csv"
    labels = {m.name: m.label for m in all_methods(args.weights, variants).values()}
    command = "fflogo " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    header = f"Command: `{command}`"
    if not args.report_only:
        sets = unique_names([detect(d, args.layout, args.voxel, args.motions) for d in args.dataset])
        refs = [r for s in sets for r in _limited(set_refs(s), args.limit)]
        limits = _method_timeouts(args.method_timeout)
        unknown = sorted(set(limits) - {m.name for m in methods})
        if unknown:
            raise ValueError(f"--method-timeout names methods not in this run: {unknown}")
        cfg = RunConfig(voxel=args.voxel, runs=args.runs, seed=args.seed, workers=args.workers,
                        timeout_s=args.timeout, method_timeouts=limits,
                        progress=not args.no_progress, weights_path=args.weights,
                        set_thresholds={s.name: s.thresholds[0] for s in sets}, variants=variants)
        info = {"command": command, "datasets": [str(d) for d in args.dataset], "sets": [s.to_dict() for s in sets],
                "layout": args.layout, "pairs": len(refs),
                "methods": [m.name for m in methods], "config": {k: v for k, v in vars(cfg).items()
                                                                 if k != "thresholds"},
                "versions": _versions(), "machine": _machine(), "git_commit": _git_commit(),
                "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
        (out / "run.json").write_text(json.dumps(info, indent=2, default=str))
        log.info("bench: %d pairs x %d methods (runs=%d) -> %s", len(refs), len(methods), args.runs, out)
        t0 = time.perf_counter()
        run_benchmark(refs, methods, cfg, csv_path, resume=args.resume)
        info["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        info["wall_s"] = round(time.perf_counter() - t0, 1)
        info["loadavg_end_1_5_15"] = [round(v, 2) for v in os.getloadavg()]
        (out / "run.json").write_text(json.dumps(info, indent=2, default=str))
    elif not csv_path.is_file():
        raise FileNotFoundError(f"no results.csv in {out}")
    elif (out / "run.json").is_file():  # the table names the command that produced the rows
        header = f"Command: `{json.loads((out / 'run.json').read_text()).get('command', command)}`"
    md, png, _ = write_report(csv_path, out, [m.name for m in methods], labels, header, _set_thresholds(out))
    print(md.read_text())
    print(f"wrote {csv_path}, {md}, {png}")
    return 0
