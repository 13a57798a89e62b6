"""Free-space violations per source point at the true pose and at wrong ones, on 3DCSR-layout pairs (real KITTI).

The node's global search vetoes a pose with more than `global_max_free_space` violations per frame point; this
measures where true and wrong poses fall on real stereo against real LiDAR, with the node's margins and bins
(RegistrationConfig's free_space_margin_factor x voxel, free_space_margin_ratio, free_space_bin_deg), target points
within `--range` of the camera.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from fflogo_core.config import RegistrationConfig
from fflogo_core.datasets.threedcsr import load_pairs
from fflogo_core.features.base import Cloud
from fflogo_core.localization.config import LocalizerConfig
from fflogo_core.sampling import voxel_downsample
from fflogo_core.verify import FreeSpaceView

# Wrong poses: moves in the camera frame (x right, y down, z forward), as (name, translation, yaw about y in deg).
WRONG = (("2 m right", (2.0, 0.0, 0.0), 0.0), ("3 m ahead", (0.0, 0.0, 3.0), 0.0), ("90 deg yaw", (0.0, 0.0, 0.0), 90.0))


@dataclass
class PairRates:
    """Violations per source point of one pair: at the true pose and at each WRONG pose."""

    name: str
    num_source: int
    true: float
    wrong: list[float]


def moved(T: np.ndarray, translation: tuple[float, float, float], yaw_deg: float) -> np.ndarray:
    """T followed by a move in the source (camera) frame."""
    D = np.eye(4)
    D[:3, :3] = Rotation.from_euler("y", yaw_deg, degrees=True).as_matrix()
    D[:3, 3] = translation
    return T @ D


def rate(view: FreeSpaceView, num_source: int, target: np.ndarray, T: np.ndarray, voxel: float, max_range: float,
         reg: RegistrationConfig | None = None) -> float:
    """Violations per source point of source->target pose T, target points within max_range of the camera."""
    reg = reg or RegistrationConfig()
    near = target[np.linalg.norm(target - T[:3, 3], axis=1) <= max_range]
    return view.violations(near, T, reg.free_space_margin_factor * voxel, reg.free_space_margin_ratio) / max(num_source, 1)


def measure(root: str, voxel: float, max_range: float, reg: RegistrationConfig | None = None) -> list[PairRates]:
    """PairRates of every pair under root, both clouds downsampled to voxel."""
    reg = reg or RegistrationConfig()
    out = []
    for p in load_pairs(root):
        src, tgt = voxel_downsample(p.source, voxel), voxel_downsample(p.target, voxel)
        view = FreeSpaceView(Cloud(src, np.zeros_like(src)), reg.free_space_bin_deg)
        T = p.T_source_to_target
        out.append(PairRates(p.name, len(src), rate(view, len(src), tgt, T, voxel, max_range, reg),
                             [rate(view, len(src), tgt, moved(T, t, yaw), voxel, max_range, reg) for _, t, yaw in WRONG]))
    return out


def main(argv: list[str] | None = None) -> int:
    """Print one table per voxel size."""
    ap = argparse.ArgumentParser(prog="python -m fflogo_core.bench.free_space", description=__doc__.splitlines()[0])
    ap.add_argument("root", help="3DCSR-layout folder, e.g. ../shared/data/real/kitti_sl_dev")
    ap.add_argument("--voxel", type=float, nargs="+", default=[0.3, 0.1], help="voxel sizes (m)")
    ap.add_argument("--range", type=float, default=40.0, help="target points within this of the camera (m)")
    ap.add_argument("--limit", type=float, default=LocalizerConfig().global_max_free_space,
                    help="the veto's limit to count against (default: global_max_free_space's)")
    args = ap.parse_args(argv)
    reg = RegistrationConfig()
    for voxel in args.voxel:
        try:
            rows = measure(args.root, voxel, args.range, reg)
        except (FileNotFoundError, ValueError) as e:
            ap.exit(2, f"{ap.prog}: error: {e}\n")
        if not rows:
            ap.exit(2, f"{ap.prog}: error: no pairs under {args.root}\n")
        print(f"\nvoxel {voxel} m, margin {reg.free_space_margin_factor * voxel:.2f} m + {reg.free_space_margin_ratio:.0%}"
              f", target within {args.range} m of the camera\n")
        print("| pair | source points | true pose | " + " | ".join(n for n, _, _ in WRONG) + " |")
        print("|---" * (3 + len(WRONG)) + "|")
        for r in rows:
            print(f"| {r.name} | {r.num_source} | {r.true:.4f} | " + " | ".join(f"{w:.4f}" for w in r.wrong) + " |")
        true = np.array([r.true for r in rows])
        wrong = np.array([r.wrong for r in rows])
        print(f"\ntrue pose: median {np.median(true):.4f}, max {true.max():.4f}, over {args.limit}: "
              f"{int((true > args.limit).sum())} of {len(true)}; wrong poses over it: {int((wrong > args.limit).sum())} "
              f"of {wrong.size}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
