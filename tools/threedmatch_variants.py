"""The 3DMatch demo pair made harder: its source under 8 seeded random rigid motions, or cut to 12 seeded half-spaces
(49-71 % of it kept, so less overlap); one line per variant and backend, then the recall.

    python tools/threedmatch_variants.py ../shared/data/real/3dmatch_demo motions auto fpfh
    python tools/threedmatch_variants.py ../shared/data/real/3dmatch_demo crops auto fpfh
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from fflogo_core import RegistrationConfig, register
from fflogo_core.bench.data import motion_transform
from fflogo_core.geometry import invert, registration_errors, transform_points


def variants(kind: str, src: np.ndarray, T: np.ndarray) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(label, source, its ground truth, its viewpoint) per variant of kind 'motions' or 'crops'."""
    if kind == "motions":
        moves = [motion_transform("3dmatch_demo", k) for k in range(8)]
        return [(f"motion {k}", transform_points(M, src), T @ invert(M), M[:3, 3]) for k, M in enumerate(moves)]
    if kind == "crops":
        dirs = np.random.default_rng(5).normal(size=(12, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        keep = [(src - src.mean(axis=0)) @ u > -0.2 for u in dirs]
        return [(f"crop {k} ({m.mean():.0%} kept)", src[m], T, np.zeros(3)) for k, m in enumerate(keep)]
    raise SystemExit(f"unknown variant kind {kind!r}; use motions or crops")


def main() -> None:
    """Register every variant with each backend named on the command line; print RE / TE and the recall."""
    if len(sys.argv) < 3:
        raise SystemExit("usage: threedmatch_variants.py PAIR_FOLDER motions|crops [BACKEND ...]")
    folder, kind, backends = Path(sys.argv[1]), sys.argv[2], sys.argv[3:] or ["auto"]
    missing = [f for f in ("source.npy", "target.npy", "T_gt.npy") if not (folder / f).is_file()]
    if missing:
        raise SystemExit(f"{folder}: missing {', '.join(missing)}")
    src, tgt, T = (np.load(folder / f) for f in ("source.npy", "target.npy", "T_gt.npy"))
    cases = variants(kind, src, T)
    for feats in backends:
        errors = []
        for label, source, T_gt, viewpoint in cases:
            res = register(source, tgt, RegistrationConfig(features=feats), source_viewpoint=viewpoint)
            errors.append(registration_errors(res.transformation, T_gt))
            print(f"{feats} {label}: RE {errors[-1][0]:.2f} deg TE {errors[-1][1]:.3f} m")
        ok = sum(re < 15 and te < 0.3 for re, te in errors)
        print(f"{feats}: {ok}/{len(cases)} at RE < 15 deg / TE < 0.3 m")


if __name__ == "__main__":
    main()
