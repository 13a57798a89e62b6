"""Step-exact training state: RNG states, data position and counters in last.pt, and the log.csv that spans runs.

last.pt = the weights file's entries (format, configs, state_dict) + "epoch" and "metrics" of the latest log row
+ "optimizer", "scheduler" and "train_state" (LoopState.to_dict: data position, step counters, running epoch sums,
best score, cumulative wall time, the loop's loss generator, the global RNG states and the training set's file
names). Every entry loads with torch.load(weights_only=True).

log.csv has at most one row per epoch, in epoch order. A row is written when an epoch completes or when a run
stops inside it, and replaces any earlier row of the same (or a later) epoch, so a partial epoch's row is
superseded once the epoch completes. On resume, rows past last.pt's global_step (from a run that died after its
last checkpoint) are dropped.
"""
from __future__ import annotations

import contextlib
import csv
import logging
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Literal

import numpy as np
import torch
from torch.optim.lr_scheduler import LRScheduler

from .model import FFNet
from .weights import read_checkpoint, save_weights

log = logging.getLogger(__name__)

ResumeMode = Literal["auto", "require", "never"]  # auto: resume when last.pt exists; require: error without one
STATE_VERSION = 1
CSV_FIELDS = ["epoch", "iters", "global_step", "lr", "train_loss", "train_sp", "train_fine", "val_loss", "val_ir",
              "val_rr", "heldout_ir", "heldout_rr", "wall_s"]


def rng_state() -> dict[str, Any]:
    """Global RNG states (python, numpy, torch CPU, and CUDA once initialised), in weights_only-loadable types."""
    _, key, pos, has_gauss, gauss = np.random.get_state()
    return {
        "python": random.getstate(),
        "numpy": {"key": torch.from_numpy(key.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss),
                  "gauss": float(gauss)},
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else [],
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore the global RNG states of rng_state()."""
    random.setstate(state["python"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    torch.set_rng_state(state["torch"].cpu())
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])


@contextlib.contextmanager
def preserved_rng() -> Iterator[None]:
    """Run a block (validation) without moving the global RNG states that training continues from."""
    saved = rng_state()
    try:
        yield
    finally:
        set_rng_state(saved)


@dataclass
class LoopState:
    """Where training stands: epoch, its order and position, step counters, running sums, best score, generator."""

    epoch: int = 0
    order: list[int] = field(default_factory=list)  # this epoch's permutation of the training pairs ([]: not drawn)
    pos: int = 0  # steps done in this epoch = next index into order
    global_step: int = 0  # optimiser steps of all runs together
    sums: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # this epoch's loss, sp and fine sums
    best: tuple[float, float] = (-1.0, float("inf"))  # (val recall, -1 when unmeasured; val loss) of best.pt
    wall_s: float = 0.0  # training wall time of the runs before this one
    generator: torch.Generator = field(default_factory=torch.Generator)  # the per-step randomness (fine anchors)

    def advance(self, losses: tuple[float, float, float]) -> None:
        """Account one optimiser step."""
        self.sums = [s + x for s, x in zip(self.sums, losses)]
        self.pos += 1
        self.global_step += 1

    def next_epoch(self) -> None:
        """Move to the start of the next epoch."""
        self.epoch, self.order, self.pos, self.sums = self.epoch + 1, [], 0, [0.0, 0.0, 0.0]

    def to_dict(self, wall_s: float, train_set: list[str]) -> dict[str, Any]:
        """Checkpoint entry "train_state", with the cumulative wall time and the training set's file names."""
        return {"version": STATE_VERSION, "epoch": self.epoch, "order": list(self.order), "pos": self.pos,
                "global_step": self.global_step, "sums": list(self.sums), "best": list(self.best), "wall_s": wall_s,
                "generator": self.generator.get_state(), "rng": rng_state(), "train_set": train_set}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LoopState:
        """Inverse of to_dict (the global RNG states are restored separately)."""
        gen = torch.Generator()
        gen.set_state(d["generator"].cpu())
        return cls(d["epoch"], list(d["order"]), d["pos"], d["global_step"], list(d["sums"]), tuple(d["best"]),
                   d["wall_s"], gen)


def save_last(path: Path, net: FFNet, opt: torch.optim.Optimizer, sched: LRScheduler, state: LoopState, wall_s: float,
              train_set: list[str], metrics: dict[str, float] | None) -> None:
    """Write last.pt atomically."""
    extra = {"epoch": metrics["epoch"], "metrics": metrics} if metrics else {}
    save_weights(path, net, optimizer=opt.state_dict(), scheduler=sched.state_dict(),
                 train_state=state.to_dict(wall_s, train_set), **extra)


def load_last(path: Path, net: FFNet, opt: torch.optim.Optimizer, sched: LRScheduler,
              train_set: list[str]) -> tuple[LoopState, dict[str, float]]:
    """Restore model, optimiser, scheduler and global RNGs from last.pt; (loop state, metrics of its last row)."""
    ckpt = read_checkpoint(path)
    ts = ckpt.get("train_state")
    if not isinstance(ts, dict) or ts.get("version") != STATE_VERSION:
        raise ValueError(f"{path} holds no step-exact training state (written by an older trainer); "
                         "pass --no-resume or another --out")
    if ts["train_set"] != train_set:
        raise ValueError(f"{path} was trained on other pairs ({len(ts['train_set'])} files, now {len(train_set)}); "
                         "resuming needs the same training set (or pass --no-resume)")
    trained = sum(len(g["params"]) for g in ckpt["optimizer"]["param_groups"])
    trains = sum(len(g["params"]) for g in opt.param_groups)
    if trained != trains:
        raise ValueError(f"{path} trained {trained} parameter tensors, this run trains {trains}: resume with the "
                         "checkpoint's --fixed-skip-scale setting (or pass --no-resume)")
    net.load_state_dict(ckpt["state_dict"])
    opt.load_state_dict(ckpt["optimizer"])
    sched.load_state_dict(ckpt["scheduler"])
    set_rng_state(ts["rng"])
    return LoopState.from_dict(ts), ckpt.get("metrics", {})


def will_resume(path: Path, mode: ResumeMode) -> bool:
    """Whether a run resumes from last.pt at path; FileNotFoundError when mode requires it and there is none."""
    if mode == "require" and not path.is_file():
        raise FileNotFoundError(f"--resume: no checkpoint {path} to resume from")
    return mode != "never" and path.is_file()


def resume_or_start(path: Path, mode: ResumeMode, net: FFNet, opt: torch.optim.Optimizer, sched: LRScheduler,
                    train_set: list[str]) -> tuple[LoopState, dict[str, float]] | None:
    """The restored state when resuming (mode and last.pt decide), None when starting over."""
    if not will_resume(path, mode):
        return None
    state, metrics = load_last(path, net, opt, sched, train_set)
    log.info("resumed from %s: epoch %d, step %d of it (global step %d)", path, state.epoch, state.pos,
             state.global_step)
    return state, metrics


def read_log(csv_path: Path) -> list[dict[str, str]]:
    """Rows of log.csv ([] when missing)."""
    if not csv_path.is_file():
        return []
    with open(csv_path, newline="") as fh:
        return list(csv.DictReader(fh))


def _write_rows(csv_path: Path, rows: list[dict[str, Any]]) -> None:
    """Rewrite log.csv atomically."""
    tmp = csv_path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, CSV_FIELDS, restval="", extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    tmp.replace(csv_path)


def start_log(csv_path: Path, global_step: int | None) -> None:
    """A fresh log (global_step None), or the resumed run's log without rows past global_step."""
    rows = [] if global_step is None else read_log(csv_path)
    _write_rows(csv_path, [r for r in rows if r.get("global_step") and int(r["global_step"]) <= global_step])


def write_row(csv_path: Path, stats: dict[str, float]) -> None:
    """Append the row of stats["epoch"], superseding earlier rows of that epoch (and any later one)."""
    rows = [r for r in read_log(csv_path) if int(r["epoch"]) < stats["epoch"]]
    _write_rows(csv_path, rows + [{k: f"{v:.6g}" if isinstance(v, float) else v for k, v in stats.items()}])
