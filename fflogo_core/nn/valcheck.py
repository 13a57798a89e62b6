"""Validation metrics of weights files on the cached validation pairs, exactly as `fflogo train` measures each epoch.

    python -m fflogo_core.nn.valcheck fflogo_core/weights/ff_geotr.pt runs/ff_geotr2/best.pt \
        [--cache out/train_cache/sim --num-val 20 --threads 1]

Uses `train.validate` (loss, mutual top-1 inlier ratio, RANSAC registration recall) on the cached pairs of seeds
90000.. (the ones `fflogo train --num-val N` validates on; pairs marked .skip are left out as there). --fpfh adds
the same inlier ratio and recall for the pairs' raw FPFH (the network's FPFH input) as a baseline.

--skip-scales S.. re-measures each file with the fine descriptor's learned-part scale s ([unit FPFH, s x unit
learned]) set to each S; --export PATH writes the first file's weights with the best s (validation recall, then
inlier ratio) as a shippable weights file (its metrics record the calibration).
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch

from .cli import VAL_SEED_BASE
from .data import load_example
from .evaluate import match_metrics
from .train import TrainConfig, validate
from .weights import load_model, read_checkpoint, save_weights


def main(argv: list[str] | None = None) -> list[dict]:
    """Print one JSON line per weights file."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("weights", nargs="+")
    p.add_argument("--cache", default="out/train_cache/sim", help="cache folder of one data source")
    p.add_argument("--num-val", type=int, default=20)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--fpfh", action="store_true", help="also the raw-FPFH baseline")
    p.add_argument("--skip-scales", type=float, nargs="+", default=[], help="learned-part scales s > 0 to try")
    p.add_argument("--holdout-family", default="warehouse", help="family reported apart (as `fflogo train`)")
    p.add_argument("--export", help="write the first weights file with its best skip scale here")
    args = p.parse_args(argv)
    if any(x <= 0 for x in args.skip_scales):
        p.error("--skip-scales must be > 0")
    torch.set_num_threads(args.threads)
    paths = [Path(args.cache) / f"pair_{s:06d}.npz" for s in range(VAL_SEED_BASE, VAL_SEED_BASE + args.num_val)]
    paths = [q for q in paths if q.exists()]
    if not paths:
        raise FileNotFoundError(f"no cached validation pairs in {args.cache} (run `fflogo train --cache-only`)")
    val = [load_example(q) for q in paths]
    rows = []
    for w in args.weights:
        net = load_model(w)
        ckpt_epoch = torch.load(w, map_location="cpu", weights_only=True).get("epoch")
        cfg = TrainConfig(threads=args.threads, model=net.cfg, prepare=net.prep)  # the file's own grid and sizes
        res = validate(net, val, cfg, args.holdout_family or None)
        trained = float(net.skip_log_scale.detach().exp()) if net.skip_log_scale is not None else None
        rows.append({"weights": w, "epoch": ckpt_epoch, "val_pairs": len(val), "skip_scale": trained, **res})
        print(json.dumps(rows[-1]), flush=True)
        for scale in args.skip_scales if net.skip_log_scale is not None else []:
            with torch.no_grad():
                net.skip_log_scale.fill_(math.log(scale))
            res = validate(net, val, cfg, args.holdout_family or None)
            rows.append({"weights": w, "epoch": ckpt_epoch, "val_pairs": len(val), "skip_scale": scale, **res})
            print(json.dumps(rows[-1]), flush=True)
    if args.export:
        _export_best(args.weights[0], [r for r in rows if r["weights"] == args.weights[0]], Path(args.export))
    if args.fpfh:
        cfg = TrainConfig(prepare=net.prep)
        m = [match_metrics(ex.src.points, ex.src.fpfh[:, :33], ex.tgt.points, ex.tgt.fpfh[:, :33], ex.T,
                           cfg.prepare.voxel_size) for ex in val]  # the FPFH backend's block of the input
        rows.append({"weights": "raw FPFH", "val_pairs": len(val),
                     "val_ir": float(np.mean([x.inlier_ratio for x in m])),
                     "val_rr": float(np.mean([x.registered for x in m]))})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def _export_best(path: str, rows: list[dict], dest: Path) -> None:
    """Save path's network with the skip scale of its best row (val recall, then inlier ratio) to dest."""
    best = max(rows, key=lambda r: (r["val_rr"], r["val_ir"]))
    net = load_model(path)
    if best["skip_scale"] is not None:
        with torch.no_grad():
            net.skip_log_scale.fill_(math.log(best["skip_scale"]))
    ckpt = read_checkpoint(path)
    metrics = dict(ckpt.get("metrics", {})) | {f"calibrated_{k}": v for k, v in best.items() if k != "weights"}
    save_weights(dest, net, epoch=ckpt.get("epoch"), metrics=metrics)
    print(json.dumps({"exported": str(dest), "skip_scale": best["skip_scale"], "val_rr": best["val_rr"]}), flush=True)


if __name__ == "__main__":
    main()
