"""Benchmark sets: each dataset of a run with its layout, voxel, success thresholds and pair references.

`fflogo bench` takes several datasets and reports each on its own. A set's kind is detected from its folder:
- KITTI-SL (`kinect_lidar/kitti/...`): real stereo vs real LiDAR at outdoor scale; the outdoor voxel (0.3 m), R random
  rigid motions of the source per scene, scored at KITTI's RE < 5 deg / TE < 2 m and at the paper's thresholds.
- real-npy (`source.npy`, `target.npy`, `T_gt.npy`, e.g. the 3DMatch demo pair): the run's voxel, the paper's
  thresholds and the strict RE < 5 deg / TE < 0.1 m.
- anything else: the run's --layout and voxel, the paper's thresholds (the simulated 3DCSR pairs).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

from ..config import PRESETS
from .data import PairRef, list_pairs
from .metrics import Thresholds

log = logging.getLogger(__name__)

KITTI = Thresholds(5.0, 2.0)  # KITTI registration: RE < 5 deg, TE < 2 m
PAPER = Thresholds()  # RE < 15 deg, TE < 0.3 m
STRICT = Thresholds(5.0, 0.1)


@dataclass(frozen=True)
class BenchSet:
    """One dataset of a run: where, how to read it, at which voxel, and its thresholds (the first is primary)."""

    name: str
    root: str
    layout: str
    voxel: float
    thresholds: tuple[Thresholds, ...]
    motions: int = 0

    def to_dict(self) -> dict[str, object]:
        """JSON view (run.json)."""
        return {"name": self.name, "root": self.root, "layout": self.layout, "voxel": self.voxel,
                "motions": self.motions, "thresholds": [[t.re_deg, t.te_m] for t in self.thresholds]}


def is_kitti_sl(root: Path) -> bool:
    """True for a KITTI-SL folder (3DCSR layout with a `kitti` scene group)."""
    return (root / "kinect_lidar" / "kitti").is_dir() or (root.name == "kitti" and root.parent.name == "kinect_lidar")


def detect(root: str | Path, layout: str = "auto", voxel: float = 0.05, motions: int = 4) -> BenchSet:
    """The BenchSet of a dataset folder (layout 'auto' detects KITTI-SL and real-npy; others are taken as given)."""
    path = Path(root)
    if not path.exists():
        raise FileNotFoundError(f"dataset not found: {path}")
    name = path.name
    if layout in ("auto", "kitti-sl") and is_kitti_sl(path):
        return BenchSet(name, str(path), "kitti-sl", PRESETS["outdoor"], (KITTI, PAPER), motions)
    if layout in ("auto", "real-npy") and (path / "source.npy").is_file():
        return BenchSet(name, str(path), "real-npy", voxel, (PAPER, STRICT))
    return BenchSet(name, str(path), "3dcsr" if layout == "auto" else layout, voxel, (PAPER,))


def set_refs(bench_set: BenchSet) -> list[PairRef]:
    """The set's pair references, named `<set>/<pair>` and carrying the set's name and voxel."""
    refs = list_pairs(bench_set.root, bench_set.layout, motions=max(1, bench_set.motions))
    return [replace(r, name=f"{bench_set.name}/{r.name}", set=bench_set.name, voxel=bench_set.voxel) for r in refs]


def unique_names(sets: list[BenchSet]) -> list[BenchSet]:
    """Sets with distinct names (a repeated folder name gets a numeric suffix)."""
    seen: dict[str, int] = {}
    out = []
    for s in sets:
        k = seen.get(s.name, 0)
        seen[s.name] = k + 1
        out.append(s if k == 0 else replace(s, name=f"{s.name}_{k}"))
    return out
