"""How far off the motion prediction can tracking be? A sweep of prediction errors on the synthetic test room.

    python -m fflogo_core.localization.reach [--variant NAME:key=value,...]

The localizer tracks 6 frames of a drive through the room (seed 2_000_100, as the unit tests), then gets one frame
0.5 s later whose true pose is the constant-velocity prediction moved sideways by d metres and turned by a degrees.
Each cell says what came out: OK (accepted, < 5 cm off), BAD (accepted, farther off) or rej (rejected). Every
variant starts each cell from the same tracked state.
"""
from __future__ import annotations

import argparse
import copy
import logging

import numpy as np

from ..geometry import registration_errors, xyz_rpy_to_matrix
from .bench import parse_variant
from .config import LocalizerConfig
from .localizer import Localizer
from .synthetic import T_BASE_CAMERA, make_scene

GAP_S = 0.5
OFFSETS_M = (0.3, 0.5, 0.8, 1.2)
YAWS_DEG = (0.0, 10.0, 20.0)
STATE = ("motion", "_initial_pose", "_localized_once", "_lost", "_last_pose", "_last_stamp", "_rejections",
         "_recent_fitness", "_last_covariance")  # the tracked state a cell starts from
DEFAULT_VARIANTS = ("ff_logo:", "ff_logo-0.1:ff_voxel=0.1", "logo:tracking_refiner=logo,fallback=none",
                    "icp:tracking_refiner=icp,fallback=none")


def sweep(loc: Localizer, scene, seed: int = 11) -> dict[tuple[float, float], str]:
    """Outcome per (offset m, yaw deg) after tracking a short straight drive."""
    step = xyz_rpy_to_matrix((0.04, 0.0, 0.0), (0.0, 0.0, 0.01))
    T = xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3))
    rng = np.random.default_rng(5)
    for i in range(6):
        loc.process(scene.frame(T, rng), 0.1 * i)
        T = T @ step
    state = copy.deepcopy({k: loc.__dict__[k] for k in STATE})
    out = {}
    for d in OFFSETS_M:
        for yaw in YAWS_DEG:
            loc.__dict__.update(copy.deepcopy(state))
            stamp = 0.5 + GAP_S  # the last tracked frame is at 0.5 s
            truth = loc.motion.predict(stamp) @ xyz_rpy_to_matrix((0.0, d, 0.0), (0.0, 0.0, np.radians(yaw)))
            e = loc.process(scene.frame(truth, np.random.default_rng(seed)), stamp)
            te = registration_errors(e.pose, truth)[1]
            out[(d, yaw)] = ("OK" if te < 0.05 else "BAD") if e.accepted else "rej"
    return out


def main(argv: list[str] | None = None) -> int:
    """CLI: print the reach table, one row per variant."""
    ap = argparse.ArgumentParser(prog="python -m fflogo_core.localization.reach", description=__doc__.splitlines()[0])
    ap.add_argument("--variant", action="append", default=None, metavar="NAME:KEY=VALUE,...",
                    help="LocalizerConfig variant, repeatable; default: " + " ".join(DEFAULT_VARIANTS))
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    scene = make_scene(seed=2_000_100)
    map_points = scene.map_points(np.random.default_rng(1), spacing=0.06)
    cells = [(d, y) for d in OFFSETS_M for y in YAWS_DEG]
    print("| variant | " + " | ".join(f"{d} m / {y:.0f} deg" for d, y in cells) + " |")
    print("|---|" + "---|" * len(cells))
    for name, over in (parse_variant(v) for v in (args.variant or DEFAULT_VARIANTS)):
        loc = Localizer(map_points, LocalizerConfig(T_base_sensor=T_BASE_CAMERA, **over))
        res = sweep(loc, scene)
        print(f"| {name} | " + " | ".join(res[c] for c in cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
