"""Training loop: Adam + exponential decay, step-exact resumable checkpoints, CSV log, PNG curves, validation."""
from __future__ import annotations

import logging
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .config import LossConfig, ModelConfig, PrepareConfig
from .data import Example, load_example
from .evaluate import match_metrics
from .loss import pair_loss
from .model import FFNet
from .resume import (CSV_FIELDS, LoopState, ResumeMode, preserved_rng, read_log, resume_or_start, save_last,
                     start_log, write_row)
from .weights import load_model, save_weights

log = logging.getLogger(__name__)

VAL_FIELDS = ("val_loss", "val_ir", "val_rr", "heldout_ir", "heldout_rr")


@dataclass
class TrainConfig:
    """Optimiser schedule, run length and bookkeeping (paper: Adam, lr 1e-4, decay 0.05/epoch, wd 1e-6)."""

    out_dir: str = "runs/ff_geotr"
    epochs: int = 40
    lr: float = 1e-4
    lr_gamma: float = 0.95
    weight_decay: float = 1e-6
    grad_clip: float = 10.0
    seed: int = 0
    device: str = "cpu"
    threads: int = 2
    hours: float | None = None  # wall-clock budget of this run: stop after the step that passes it
    max_steps: int | None = None  # optimiser steps of this run, all epochs together
    checkpoint_every: int = 50  # also write last.pt every N global steps (0: only at epoch ends and stops)
    max_iters_per_epoch: int | None = None
    val_ransac: bool = True
    init_weights: str | None = None  # a new run starts from these weights (the model and prepare configs must match)
    fixed_skip_scale: bool = False  # keep the skip scale s as initialised (not trained)
    model: ModelConfig = field(default_factory=ModelConfig)
    prepare: PrepareConfig = field(default_factory=PrepareConfig)
    loss: LossConfig = field(default_factory=LossConfig)


def seed_everything(seed: int) -> None:
    """Fix python, numpy and torch seeds."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def validate(net: FFNet, examples: list[Example], cfg: TrainConfig, heldout: str | None) -> dict[str, float]:
    """Mean loss, inlier ratio and RANSAC registration recall, in-family and on the held-out family."""
    net.eval()
    rows: dict[str, list[tuple[float, float, float]]] = {"in": [], "out": []}
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for ex in examples:
            s, t, T, ov = ex.tensors(cfg.device)
            out = net(s, t)
            sp, fine = pair_loss(out, s["points"], t["points"], T, ov, cfg.prepare.voxel_size, cfg.loss, gen)
            m = match_metrics(ex.src.points, out.fine_src.cpu().numpy(), ex.tgt.points, out.fine_tgt.cpu().numpy(),
                              ex.T, cfg.prepare.voxel_size) if cfg.val_ransac else None
            row = (float(sp + cfg.loss.fine_weight * fine), m.inlier_ratio if m else float("nan"),
                   float(m.registered) if m else float("nan"))
            rows["out" if heldout and ex.family == heldout else "in"].append(row)
    res = {}
    for key, prefix in (("in", "val"), ("out", "heldout")):
        arr = np.array(rows[key]) if rows[key] else np.full((1, 3), np.nan)
        if key == "in":
            res["val_loss"] = float(arr[:, 0].mean())
        res[f"{prefix}_ir"], res[f"{prefix}_rr"] = float(arr[:, 1].mean()), float(arr[:, 2].mean())
    return res


def plot_curves(csv_path: Path, png_path: Path) -> None:
    """Loss and validation recall/inlier-ratio curves from the CSV log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_log(csv_path)
    if not rows:
        return
    ep = [int(r["epoch"]) for r in rows]
    col = {k: [float(r[k]) for r in rows] for k in CSV_FIELDS[4:-1]}
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for k in ("train_loss", "train_sp", "train_fine", "val_loss"):
        a.plot(ep, col[k], label=k)
    a.set_xlabel("epoch"), a.set_title("loss"), a.legend()
    for k in ("val_rr", "val_ir", "heldout_rr", "heldout_ir"):
        b.plot(ep, col[k], marker="o", label=k)
    b.set_xlabel("epoch"), b.set_title("validation"), b.set_ylim(0, 1), b.legend()
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)


def epoch_order(cfg: TrainConfig, epoch: int, n_train: int) -> list[int]:
    """The epoch's permutation of the training pairs (seeded by cfg.seed + epoch), cut to max_iters_per_epoch."""
    order = np.random.default_rng(cfg.seed + epoch).permutation(n_train)
    return [int(i) for i in order[: cfg.max_iters_per_epoch or None]]


def train_step(net: FFNet, opt: torch.optim.Optimizer, ex: Example, cfg: TrainConfig,
               gen: torch.Generator) -> tuple[float, float, float]:
    """One optimiser step on one pair; (loss, superpoint loss, fine loss)."""
    s, t, T, ov = ex.tensors(cfg.device)
    sp, fine = pair_loss(net(s, t), s["points"], t["points"], T, ov, cfg.prepare.voxel_size, cfg.loss, gen)
    loss = sp + cfg.loss.fine_weight * fine
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
    opt.step()
    return loss.item(), sp.item(), fine.item()


def stop_reason(cfg: TrainConfig, steps: int, elapsed_s: float) -> str | None:
    """Why this run stops after its current step (max_steps or the hours budget), None to go on."""
    if cfg.max_steps is not None and steps >= cfg.max_steps:
        return f"{steps} steps (--max-steps)"
    if cfg.hours is not None and elapsed_s > 3600.0 * cfg.hours:
        return f"time budget of {cfg.hours:g} h"
    return None


def periodic(cfg: TrainConfig, state: LoopState) -> bool:
    """Whether the step just done is due a --checkpoint-every save."""
    return bool(cfg.checkpoint_every) and state.global_step % cfg.checkpoint_every == 0


def epoch_stats(state: LoopState, lr: float, val: dict[str, float], wall_s: float) -> dict[str, float]:
    """The log row of the epoch in progress (or just completed)."""
    n = max(state.pos, 1)
    return {"epoch": state.epoch, "iters": state.pos, "global_step": state.global_step, "lr": float(lr),
            "train_loss": state.sums[0] / n, "train_sp": state.sums[1] / n, "train_fine": state.sums[2] / n,
            **{k: float(v) for k, v in val.items()}, "wall_s": float(wall_s)}


def update_best(out: Path, net: FFNet, state: LoopState, stats: dict[str, float]) -> None:
    """Write best.pt (weights only) when validation improved: higher val recall, then lower val loss."""
    score = (float(np.nan_to_num(stats["val_rr"], nan=-1.0)), stats["val_loss"])
    if score[0] > state.best[0] or (score[0] == state.best[0] and score[1] < state.best[1]):
        state.best = score
        save_weights(out / "best.pt", net, epoch=state.epoch, global_step=state.global_step, metrics=stats)


@dataclass
class Session:
    """One call of train(): what it trains and checkpoints, and its own step count and start time."""

    cfg: TrainConfig
    net: FFNet
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LRScheduler
    state: LoopState
    train_paths: list[Path]
    val: list[Example]
    heldout: str | None
    stats: dict[str, float]  # the latest log row
    steps: int = 0
    t0: float = field(default_factory=time.time)

    @property
    def out(self) -> Path:
        """The run folder."""
        return Path(self.cfg.out_dir)

    def save(self) -> None:
        """last.pt of the current state."""
        save_last(self.out / "last.pt", self.net, self.opt, self.sched, self.state, self.state.wall_s + self.elapsed(),
                  [p.name for p in self.train_paths], self.stats)

    def elapsed(self) -> float:
        """Seconds since this run started."""
        return time.time() - self.t0

    def train_epoch(self, progress: bool) -> str | None:
        """Steps of the epoch in progress until it ends or this run must stop; the reason to stop, if any."""
        cfg, st = self.cfg, self.state
        st.order = st.order or epoch_order(cfg, st.epoch, len(self.train_paths))
        self.net.train()
        bar = tqdm(total=len(st.order), initial=st.pos, desc=f"epoch {st.epoch}", disable=not progress, mininterval=5.0)
        stop = None  # checked after each step: every run makes at least one
        while st.pos < len(st.order) and stop is None:
            ex = load_example(self.train_paths[st.order[st.pos]])
            st.advance(train_step(self.net, self.opt, ex, cfg, st.generator))
            self.steps += 1
            bar.update(1)
            bar.set_postfix(loss=f"{st.sums[0] / st.pos:.3f}")
            stop = stop_reason(cfg, self.steps, self.elapsed())
            if stop is None and st.pos < len(st.order) and periodic(cfg, st):
                self.save()
        bar.close()
        return stop

    def end_epoch(self) -> None:
        """After a completed or stopped epoch: scheduler (completed only), validation, log row, best.pt, last.pt."""
        st = self.state
        complete = st.pos == len(st.order)
        lr = self.opt.param_groups[0]["lr"]
        if complete:
            self.sched.step()
        v = dict.fromkeys(VAL_FIELDS, float("nan"))
        if self.val:
            with preserved_rng():  # validating, or not, never changes the training's random draws
                v = validate(self.net, self.val, self.cfg, self.heldout)
        self.stats = epoch_stats(st, lr, v, st.wall_s + self.elapsed())
        write_row(self.out / "log.csv", self.stats)
        update_best(self.out, self.net, st, self.stats)
        if complete:
            st.next_epoch()
        self.save()
        plot_curves(self.out / "log.csv", self.out / "curves.png")
        log.info("epoch %d%s: %s", self.stats["epoch"], "" if complete else " (partial)",
                 {k: round(float(x), 4) for k, x in self.stats.items()})


def open_session(cfg: TrainConfig, train_paths: list[Path], val_paths: list[Path], heldout: str | None,
                 resume: ResumeMode) -> Session:
    """Seeded fresh network, optimiser and scheduler, then last.pt's state when resuming; log.csv trimmed or started."""
    torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    net = FFNet(cfg.model, cfg.prepare).to(cfg.device)
    if cfg.init_weights:  # a resumed run overwrites them with last.pt's below
        start = load_model(cfg.init_weights, cfg.device)
        if asdict(start.cfg) != asdict(cfg.model) or asdict(start.prep) != asdict(cfg.prepare):
            raise ValueError(f"{cfg.init_weights}: its model or prepare config differs from this run's")
        net.load_state_dict(start.state_dict())
    if cfg.fixed_skip_scale and net.skip_log_scale is not None:
        net.skip_log_scale.requires_grad_(False)
    opt = torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=cfg.lr_gamma)
    restored = resume_or_start(out / "last.pt", resume, net, opt, sched, [p.name for p in train_paths])
    state, stats = restored or (LoopState(generator=torch.Generator().manual_seed(cfg.seed)), {})
    start_log(out / "log.csv", state.global_step if restored else None)
    (out / "config.txt").write_text(repr(asdict(cfg)) + "\n")
    return Session(cfg, net, opt, sched, state, train_paths, [load_example(p) for p in val_paths], heldout, stats)


def train(cfg: TrainConfig, train_paths: list[Path], val_paths: list[Path], heldout: str | None = None,
          resume: ResumeMode = "auto", progress: bool = True) -> dict[str, float]:
    """Train up to cfg.epochs, resumable at step granularity (resume.py: last.pt and the log.csv rule); last row."""
    sess = open_session(cfg, train_paths, val_paths, heldout, resume)
    while sess.state.epoch < cfg.epochs:
        stop = sess.train_epoch(progress)
        sess.end_epoch()
        if stop:
            log.info("stopping after global step %d: %s", sess.state.global_step, stop)
            break
    return sess.stats
