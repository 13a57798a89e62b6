"""The 3DMatch demo pair under 8 seeded random rigid motions of its source, one line per motion and backend.

    python tools/threedmatch_motions.py ../shared/data/real/3dmatch_demo auto fpfh
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from fflogo_core import RegistrationConfig, register
from fflogo_core.bench.data import motion_transform
from fflogo_core.geometry import invert, registration_errors, transform_points


def main() -> None:
    """Register the moved source with each backend named on the command line; print RE / TE and the recall."""
    folder, backends = Path(sys.argv[1]), sys.argv[2:] or ["auto"]
    src, tgt, T = (np.load(folder / f) for f in ("source.npy", "target.npy", "T_gt.npy"))
    for feats in backends:
        errors = []
        for k in range(8):
            M = motion_transform("3dmatch_demo", k)
            t0 = time.perf_counter()
            res = register(transform_points(M, src), tgt, RegistrationConfig(features=feats), source_viewpoint=M[:3, 3])
            errors.append(registration_errors(res.transformation, T @ invert(M)))
            print(f"{feats} motion {k}: RE {errors[-1][0]:.2f} deg TE {errors[-1][1]:.3f} m "
                  f"{time.perf_counter() - t0:.1f} s")
        ok = sum(re < 15 and te < 0.3 for re, te in errors)
        print(f"{feats}: {ok}/8 at RE < 15 deg / TE < 0.3 m, mean RE {np.mean([e[0] for e in errors]):.2f} deg")


if __name__ == "__main__":
    main()
