"""Run every method on every pair (randomised methods over several seeds), one CSV row per pair/method/run."""
from __future__ import annotations

import csv
import ctypes
import json
import logging
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from .data import PairRef, load_pair
from .methods import Method, all_methods
from .metrics import Thresholds, is_recalled, pair_errors

log = logging.getLogger(__name__)

FIELDS = ["set", "pair", "method", "run", "seed", "ok", "recalled", "re_deg", "te_m", "time_s", "cpu_s", "load_s", "n_source",
          "n_target", "error", "timings", "extra", "meta", "T_est"]


@dataclass
class RunConfig:
    """Benchmark run settings."""

    voxel: float = 0.05
    runs: int = 1  # seeds per randomised method (the paper uses 10)
    seed: int = 0  # base seed; run r on pair i uses seed + r * 100_000 + i
    workers: int = 1  # >1: a process pool, one pair per task
    timeout_s: float = 0.0  # per method call; 0 disables
    method_timeouts: dict[str, float] = field(default_factory=dict)  # per-method overrides of timeout_s
    progress: bool = True
    weights_path: str | None = None  # learned-backend weights (None: the package default, if present)
    thresholds: Thresholds = field(default_factory=Thresholds)
    set_thresholds: dict[str, Thresholds] = field(default_factory=dict)  # primary thresholds per set (recalled column)
    variants: tuple[str, ...] = ()  # --variant specs (methods.variant_methods), rebuilt in each pool worker


@dataclass
class Row:
    """One pair x method x run result."""

    pair: str
    method: str
    run: int
    seed: int
    ok: bool
    recalled: bool
    re_deg: float
    te_m: float
    time_s: float
    load_s: float
    n_source: int
    n_target: int
    error: str = ""
    timings: str = "{}"
    extra: str = "{}"
    meta: str = "{}"
    T_est: str = ""
    cpu_s: float = float("nan")  # process CPU seconds of the call (all threads of this process)
    set: str = ""  # benchmark set (sets.py)

    def as_csv(self) -> dict[str, object]:
        """Row as a CSV dict."""
        return asdict(self)


def run_seed(cfg: RunConfig, pair_index: int, run: int) -> int:
    """Seed of run `run` on pair `pair_index`."""
    return cfg.seed + run * 100_000 + pair_index


@contextmanager
def _time_limit(seconds: float) -> Iterator[None]:
    """Raise TimeoutError after `seconds` (main thread only; Python code must resume to notice)."""
    if seconds <= 0 or threading.current_thread() is not threading.main_thread():
        yield
        return

    def _raise(signum: int, frame: object) -> None:
        raise TimeoutError(f"method exceeded {seconds:.0f} s")

    old = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _json(d: dict) -> str:
    """Compact JSON of a dict of plain values."""
    return json.dumps({k: (float(v) if isinstance(v, (np.floating, np.integer)) else v) for k, v in d.items()},
                      sort_keys=True)


def run_method(method: Method, source: np.ndarray, target: np.ndarray, T_gt: np.ndarray, seed: int,
               cfg: RunConfig, voxel: float = 0.0, source_viewpoint: np.ndarray | None = None
               ) -> tuple[bool, float, float, float, str, dict, dict, np.ndarray | None, float]:
    """Run one method once at voxel (0: the run's); never raises: a failure comes back as ok=False with the error.
    A method that takes the source's viewpoint (the sensor position, where a motion moved it) gets it."""
    t0, c0 = time.perf_counter(), time.process_time()
    kwargs = {"source_viewpoint": source_viewpoint} if getattr(method.run, "takes_viewpoint", False) else {}
    try:
        with _time_limit(cfg.method_timeouts.get(method.name, cfg.timeout_s)):
            out = method.run(source, target, seed, voxel or cfg.voxel, **kwargs)
        dt = time.perf_counter() - t0
        if out.extra.get("base_cached"):  # a "+ICP" row reused its peer's run: charge the peer's seconds too
            dt += float(out.timings.get("base_s", 0.0))
        T = np.asarray(out.transformation, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"method returned a non-finite or non-4x4 transform of shape {T.shape}")
        re, te = pair_errors(T, T_gt)
        return True, dt, re, te, "", out.timings, out.extra, T, time.process_time() - c0
    except Exception as exc:  # noqa: BLE001 - any failure of a method is a result, not a crash
        dt = time.perf_counter() - t0
        log.debug("%s failed: %s", method.name, traceback.format_exc())
        return (False, dt, float("nan"), float("nan"), f"{type(exc).__name__}: {exc}"[:500], {}, {}, None,
                time.process_time() - c0)


def run_pair(ref: PairRef, index: int, method_names: list[str], cfg: RunConfig,
             done: frozenset[tuple[str, int]] = frozenset(), methods: dict[str, Method] | None = None) -> list[Row]:
    """Every method (and run) on one pair; a pair that cannot be read yields a failure row per method/run."""
    methods = methods or all_methods(cfg.weights_path, cfg.variants)
    t0 = time.perf_counter()
    try:
        pair = load_pair(ref)
        load_err = ""
    except Exception as exc:  # noqa: BLE001
        pair, load_err = None, f"load: {type(exc).__name__}: {exc}"[:500]
    load_s = time.perf_counter() - t0
    meta = _json(dict(ref.meta) if pair is None else pair.meta)
    thresholds = cfg.set_thresholds.get(ref.set, cfg.thresholds)
    rows = []
    for name in method_names:
        method = methods[name]
        for run in range(cfg.runs if method.randomised else 1):
            if (name, run) in done:
                continue
            seed = run_seed(cfg, index, run)
            if pair is None:
                rows.append(Row(ref.name, name, run, seed, False, False, float("nan"), float("nan"), float("nan"),
                                load_s, 0, 0, load_err, meta=meta, set=ref.set))
                continue
            ok, dt, re, te, err, timings, extra, T, cpu = run_method(method, pair.source, pair.target,
                                                                pair.T_source_to_target, seed, cfg, ref.voxel,
                                                                pair.source_viewpoint)
            rows.append(Row(ref.name, name, run, seed, ok, ok and is_recalled(re, te, thresholds), re, te, dt,
                            load_s, len(pair.source), len(pair.target), err, _json(timings), _json(extra), meta,
                            " ".join(f"{v:.9g}" for v in T.ravel()) if T is not None else "", cpu, ref.set))
    return rows


def _pool_task(args: tuple[PairRef, int, list[str], RunConfig, frozenset]) -> list[Row]:
    """Process-pool entry: one pair."""
    ref, index, names, cfg, done = args
    return run_pair(ref, index, names, cfg, done)


def read_done(csv_path: Path) -> dict[str, set[tuple[str, int]]]:
    """(method, run) keys already in a results CSV, per pair (for --resume)."""
    done: dict[str, set[tuple[str, int]]] = {}
    if csv_path.is_file():
        with csv_path.open() as fh:
            for row in csv.DictReader(fh):
                done.setdefault(row["pair"], set()).add((row["method"], int(row["run"])))
    return done


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent_pid: int | None = None) -> bool:
    """Ask Linux to SIGTERM this worker when the bench process dies (a killed run leaves no orphans); False elsewhere.

    With parent_pid, a worker whose parent already died before the request exits at once."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        ok = libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)
    return ok


def run_benchmark(refs: list[PairRef], methods: list[Method], cfg: RunConfig, csv_path: Path,
                  resume: bool = False) -> list[Row]:
    """Run all methods on all pairs, appending rows to csv_path as pairs finish; return the new rows."""
    from tqdm import tqdm

    csv_path.parent.mkdir(parents=True, exist_ok=True)
    names = [m.name for m in methods]
    done = read_done(csv_path) if resume else {}
    write_header = not (resume and csv_path.is_file())
    tasks = [(ref, i, names, cfg, frozenset(done.get(ref.name, set()))) for i, ref in enumerate(refs)]
    rows: list[Row] = []
    with csv_path.open("a" if not write_header else "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=FIELDS)
        if write_header:
            writer.writeheader()
        bar = tqdm(total=len(tasks), desc="bench", unit="pair", disable=not cfg.progress)

        def emit(new: list[Row]) -> None:
            rows.extend(new)
            writer.writerows(r.as_csv() for r in new)
            fh.flush()
            hits = sum(r.recalled for r in rows)
            bar.set_postfix_str(f"recalled {hits}/{len(rows)} rows")
            bar.update(1)

        if cfg.workers > 1:
            with ProcessPoolExecutor(cfg.workers, mp_context=mp.get_context("spawn"), initializer=die_with_parent,
                                     initargs=(os.getpid(),)) as pool:
                futures = {pool.submit(_pool_task, t): t[0] for t in tasks}
                for fut in as_completed(futures):
                    try:
                        emit(fut.result())
                    except Exception as exc:  # noqa: BLE001 - a crashed worker loses its pair, not the run
                        ref = futures[fut]
                        log.error("pair %s crashed its worker: %s", ref.name, exc)
                        emit([Row(ref.name, n, 0, 0, False, False, float("nan"), float("nan"), float("nan"),
                                  float("nan"), 0, 0, f"worker: {type(exc).__name__}: {exc}"[:500], set=ref.set)
                              for n in names])
        else:
            registry = {m.name: m for m in methods}
            for t in tasks:
                emit(run_pair(t[0], t[1], t[2], t[3], t[4], registry))
        bar.close()
    log.info("benchmark: %d rows written to %s", len(rows), csv_path)
    return rows
