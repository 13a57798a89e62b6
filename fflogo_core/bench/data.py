"""Benchmark pair sources: 3DCSR layout, KITTI-SL (3DCSR + random source motions), 3DMatch layout and a real-npy
folder, all read lazily per pair."""
from __future__ import annotations

import csv
import importlib
import logging
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..geometry import invert, random_rigid, transform_points
from ..io import read_cloud

log = logging.getLogger(__name__)

LAYOUTS = ("3dcsr", "kitti-sl", "3dmatch", "real-npy")
# KITTI-SL stores both clouds in their sensors' frames (T_gt is near a fixed axis swap), so every pair is registered
# under R random rigid motions of the source: rotation about a uniform axis by up to 180 deg, translation up to 5 m
MOTION_MAX_ROTATION_DEG = 180.0
MOTION_MAX_TRANSLATION_M = 5.0


@dataclass
class BenchPair:
    """A loaded pair: register(source, target) should return T_source_to_target."""

    name: str
    source: np.ndarray
    target: np.ndarray
    T_source_to_target: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    # the source sensor's position in the source frame: the origin as stored, moved with the source by a motion
    source_viewpoint: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class PairRef:
    """A pair on disk (picklable, so pool workers load their own pairs)."""

    layout: str
    name: str
    location: str  # 3dcsr: pair folder; 3dmatch: dataset root + index; real-npy: folder
    index: int = 0
    meta: tuple[tuple[str, str], ...] = ()
    motion: int = -1  # >= 0: index of the random rigid motion applied to the source (seeded by name and index)
    set: str = ""  # the benchmark set (sets.py) the pair belongs to
    voxel: float = 0.0  # the set's voxel; 0 = the run's


def _csr_pair_dirs(root: Path) -> list[Path]:
    """Folders holding T_gt.txt with kinect/lidar (or sfm) clouds, sorted."""
    dirs = sorted(p.parent for p in root.rglob("T_gt.txt"))
    return [d for d in dirs if any((d / f"{s}{ext}").exists() for s in ("lidar", "sfm") for ext in (".ply", ".pcd", ".npy"))]


def _csr_meta(root: Path) -> dict[str, dict[str, str]]:
    """Per-pair columns of a simulator `pairs.csv`, keyed `<scene>/<pair>`, if present (here or one level up)."""
    path = next((p for p in (root / "pairs.csv", root.parent / "pairs.csv") if p.is_file()), None)
    if path is None:
        return {}
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    if not rows or not {"scene", "pair"} <= set(rows[0]):
        return {}
    return {f"{row['scene']}/{row['pair']}": row for row in rows}


def motion_transform(name: str, index: int) -> np.ndarray:
    """The index-th random rigid motion of pair `name` (fixed seed from the name, so every run and method agree)."""
    rng = np.random.default_rng(np.random.SeedSequence([zlib.crc32(name.encode()), int(index), 7]))
    return random_rigid(rng, MOTION_MAX_ROTATION_DEG, MOTION_MAX_TRANSLATION_M)


def motion_key(ref: PairRef) -> str:
    """The name a pair's motions are seeded by: `<scene>/<pair>` of its folder (independent of the set's name)."""
    folder = Path(ref.location)
    return f"{folder.parent.name}/{folder.name}"


def list_pairs(root: str | Path, layout: str = "3dcsr", motions: int = 4) -> list[PairRef]:
    """Pair references of a dataset in one of LAYOUTS (kitti-sl: `motions` moved copies of each pair)."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"dataset not found: {root}")
    if layout == "kitti-sl":
        if motions < 1:
            raise ValueError(f"kitti-sl needs at least one motion per pair, got {motions}")
        base = list_pairs(root, "3dcsr")
        return [PairRef("3dcsr", f"{r.name}/m{k}", r.location, meta=r.meta, motion=k) for r in base
                for k in range(motions)]
    if layout == "3dcsr":
        dirs = _csr_pair_dirs(root)
        if not dirs:
            raise FileNotFoundError(f"no 3DCSR pairs (folders with T_gt.txt) under {root}")
        meta = _csr_meta(root)
        refs = []
        for d in dirs:
            name = d.relative_to(root).as_posix()
            m = meta.get(f"{d.parent.name}/{d.name}", {})
            refs.append(PairRef(layout, name, str(d), meta=tuple(sorted((k, str(v)) for k, v in m.items()))))
        return refs
    if layout == "3dmatch":
        from ..datasets import threedmatch

        return [PairRef(layout, r.name, str(root), i) for i, r in enumerate(threedmatch.list_pairs(root))]
    if layout == "real-npy":
        for f in ("source.npy", "target.npy", "T_gt.npy"):
            if not (root / f).is_file():
                raise FileNotFoundError(f"real-npy layout needs {f} in {root}")
        return [PairRef(layout, root.name, str(root))]
    raise ValueError(f"unknown layout {layout!r}; use one of {LAYOUTS}")


def _read_first(folder: Path, stems: tuple[str, ...]) -> np.ndarray:
    """Read the first existing `<stem>.{ply,pcd,npy}` in folder."""
    for stem in stems:
        for ext in (".ply", ".pcd", ".npy"):
            if (folder / f"{stem}{ext}").is_file():
                return read_cloud(folder / f"{stem}{ext}")
    raise FileNotFoundError(f"none of {stems} (.ply/.pcd/.npy) in {folder}")


def _load_csr(ref: PairRef) -> BenchPair:
    """One 3DCSR pair; the project reader when it offers a per-pair loader, else the documented layout."""
    folder = Path(ref.location)
    try:
        mod = importlib.import_module("fflogo_core.datasets.threedcsr")
    except ModuleNotFoundError:
        mod = None
    loader = getattr(mod, "load_pair", None) if mod else None
    target_file = next((f for f in ("lidar.ply", "sfm.ply") if (folder / f).is_file()), None)
    if loader is not None and (folder / "kinect.ply").is_file() and target_file:
        p = loader(folder, target_file=target_file)
        return BenchPair(ref.name, p.source, p.target, np.asarray(p.T_source_to_target), dict(ref.meta))
    # 3DCSR's T_gt maps the lidar (or sfm) cloud onto the kinect cloud: register(kinect, lidar) wants inv(T_gt).
    T_gt = np.loadtxt(folder / "T_gt.txt").reshape(4, 4)
    return BenchPair(ref.name, _read_first(folder, ("kinect",)), _read_first(folder, ("lidar", "sfm")), invert(T_gt),
                     dict(ref.meta))


def load_pair(ref: PairRef) -> BenchPair:
    """Read the clouds and ground truth of one pair (and apply its source motion, if any)."""
    pair = _load(ref)
    if ref.motion < 0:
        return pair
    M = motion_transform(motion_key(ref), ref.motion)
    pair.meta["motion"] = ref.motion
    return BenchPair(pair.name, transform_points(M, pair.source), pair.target, pair.T_source_to_target @ invert(M),
                     pair.meta, transform_points(M, pair.source_viewpoint[None])[0])


def _load(ref: PairRef) -> BenchPair:
    """Read the clouds and ground truth of one pair as stored."""
    if ref.layout == "3dcsr":
        return _load_csr(ref)
    if ref.layout == "3dmatch":
        from ..datasets import threedmatch

        p = threedmatch.load_pair(threedmatch.list_pairs(ref.location)[ref.index])
        return BenchPair(ref.name, p.source, p.target, p.T_source_to_target, dict(ref.meta))
    if ref.layout == "real-npy":
        folder = Path(ref.location)
        T = np.load(folder / "T_gt.npy").astype(np.float64).reshape(4, 4)
        return BenchPair(ref.name, read_cloud(folder / "source.npy"), read_cloud(folder / "target.npy"), T,
                         dict(ref.meta))
    raise ValueError(f"unknown layout {ref.layout!r}; use one of {LAYOUTS}")
