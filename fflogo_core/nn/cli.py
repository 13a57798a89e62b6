"""Train the learned FF network (geometric transformer) on simulated cross-modality pairs or 3DMatch."""
from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from ..sim.seeds import TRAINING_SEEDS
from .config import LossConfig, ModelConfig, PrepareConfig
from .data import FACTORIES, PairFactory, build_cache, load_example, threedmatch_factory
from .resume import ResumeMode, will_resume
from .train import TrainConfig, train

log = logging.getLogger(__name__)

VAL_SEED_BASE = 90_000  # validation pairs: training-range seeds disjoint from the training pairs


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of `fflogo train`."""
    p.add_argument("--data", nargs="+", choices=["sim", "street", "synthetic", "3dmatch"], default=["sim"],
                   help="pair sources, each with its own cache and the same seeds (sim: indoor families, matcher "
                        "stereo; street: the KITTI rig on street scenes, at the outdoor preset's scale)")
    p.add_argument("--threedmatch-root", help="3DMatch root (fragments + gt.log) for --data 3dmatch")
    p.add_argument("--num-train", type=int, default=400, help="training pairs (seeds 0..N-1)")
    p.add_argument("--num-val", type=int, default=24, help="validation pairs (seeds 90000..)")
    p.add_argument("--holdout-family", default="warehouse", help="scene family excluded from training ('' for none)")
    p.add_argument("--cache", default="out/train_cache", help="cache folder of preprocessed pairs")
    p.add_argument("--out", default="runs/ff_geotr", help="checkpoints, log.csv, curves.png")
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--lr-gamma", type=float, default=0.95, help="exponential decay per epoch")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--hours", type=float, default=None,
                   help="wall-clock budget of this run: stop after the current step, validate and log the partial "
                        "epoch, save last.pt")
    p.add_argument("--max-steps", type=int, default=None, help="stop after N optimiser steps in this run (all epochs)")
    p.add_argument("--checkpoint-every", type=int, default=50,
                   help="also write last.pt every N steps (0: only at epoch ends and stops)")
    p.add_argument("--max-iters-per-epoch", type=int, default=None)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true",
                   help="resume from OUT/last.pt, an error if there is none (without either flag a run resumes "
                        "whenever last.pt exists)")
    g.add_argument("--no-resume", action="store_true", help="start over even if last.pt exists")
    p.add_argument("--cache-only", action="store_true", help="build the cache and stop")
    p.add_argument("--init", help="start a new run from these weights (e.g. fflogo_core/weights/ff_geotr.pt)")
    p.add_argument("--fixed-skip-scale", action="store_true", help="keep the skip scale s of the start weights")
    p.add_argument("--export", help="after training copy best.pt's weights to this path (e.g. fflogo_core/weights/ff_geotr.pt)")
    p.add_argument("--no-progress", action="store_true")


def _factory(name: str, args: argparse.Namespace) -> PairFactory:
    """Pair factory of one --data source."""
    if name == "3dmatch":
        if not args.threedmatch_root:
            raise ValueError("--data 3dmatch needs --threedmatch-root")
        return threedmatch_factory(args.threedmatch_root)
    return FACTORIES[name]


def resume_mode(args: argparse.Namespace) -> ResumeMode:
    """--resume: must resume; --no-resume: start over; neither: resume when last.pt exists."""
    return "require" if args.resume else "never" if args.no_resume else "auto"


def run(args: argparse.Namespace) -> int:
    """Build/refresh the cache, split off the held-out family, train, optionally export the best weights."""
    if args.num_train > VAL_SEED_BASE or VAL_SEED_BASE + args.num_val > TRAINING_SEEDS.stop:
        raise ValueError("training and validation seeds must stay inside the training range 0..99_999")
    will_resume(Path(args.out) / "last.pt", resume_mode(args))  # a missing last.pt fails before the cache is built
    prep, loss = PrepareConfig(), LossConfig()
    progress = not args.no_progress
    train_paths, val_paths, caches = [], [], []
    for name in dict.fromkeys(args.data):
        factory = _factory(name, args)
        source = "sim-matcher" if name == "sim" else name  # simulated pairs: the matcher stereo model
        cache = Path(args.cache) / (f"{source}_v{prep.voxel_size:g}" + ("_fe" if prep.frontend else ""))
        train_paths += build_cache(cache, list(range(args.num_train)), factory, prep, loss, progress)
        val_paths += build_cache(cache, list(range(VAL_SEED_BASE, VAL_SEED_BASE + args.num_val)), factory, prep, loss,
                                 progress)
        caches.append(str(cache))
    heldout = args.holdout_family or None
    if heldout:
        fams = {p: load_example(p).family for p in train_paths}
        dropped = [p for p in train_paths if fams[p] == heldout]
        train_paths = [p for p in train_paths if fams[p] != heldout]
        log.info("held out family %r: %d training pairs dropped", heldout, len(dropped))
    print(json.dumps({"train_pairs": len(train_paths), "val_pairs": len(val_paths), "caches": caches}))
    if args.cache_only:
        return 0
    if not train_paths:
        raise ValueError("no training pairs")
    cfg = TrainConfig(out_dir=args.out, epochs=args.epochs, lr=args.lr, lr_gamma=args.lr_gamma, seed=args.seed,
                      device=args.device, threads=args.threads, hours=args.hours, max_steps=args.max_steps,
                      checkpoint_every=args.checkpoint_every, max_iters_per_epoch=args.max_iters_per_epoch,
                      model=ModelConfig(), prepare=prep, loss=loss, init_weights=args.init,
                      fixed_skip_scale=args.fixed_skip_scale)
    stats = train(cfg, train_paths, val_paths, heldout, resume_mode(args), progress=progress)
    print(json.dumps({k: float(v) for k, v in stats.items()}))
    if args.export:
        from .weights import export_weights

        export_weights(Path(args.out) / "best.pt", Path(args.export))
        print(f"exported {Path(args.out) / 'best.pt'} -> {args.export}")
    return 0
