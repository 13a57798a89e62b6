"""Map-side FF descriptors: the map on the FF grid with normals and FPFH, computed once and cached on disk.

The node registers every frame against a crop of the same map, so the map half of the FF stage (sampling,
normals, FPFH) is done once at start-up. The result is stored next to the map (`<map>.ffdesc.npz`) with a key
made of the map's points and every setting the descriptors depend on; a cache whose key differs (another map, an
edited map, another voxel or radius) is rebuilt and overwritten. FPFH describes each cloud on its own, so map
descriptors can be precomputed; the learned backend's descriptors depend on the pair (cross-attention) and cannot.
"""
from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from ..config import RegistrationConfig
from ..features.base import Cloud
from ..features.fpfh import FPFHBackend
from ..geometry import finite_points
from ..sampling import isopycnic_sample
from .map import TileIndex

log = logging.getLogger(__name__)

CacheStatus = Literal["hit", "built", "rebuilt", "off"]
FORMAT_VERSION = 1


@dataclass
class Described:
    """Points with normals and per-point descriptors (float32)."""

    points: np.ndarray  # (N,3)
    normals: np.ndarray  # (N,3)
    descriptors: np.ndarray  # (N,D)

    def __len__(self) -> int:
        """Number of described points."""
        return len(self.points)

    def subset(self, idx: np.ndarray) -> "Described":
        """The described points at idx."""
        return Described(self.points[idx], self.normals[idx], self.descriptors[idx])


def describe_points(points: np.ndarray, reg: RegistrationConfig, name: str = "cloud",
                    viewpoint: np.ndarray | None = None, max_points: int = 0, seed: int = 0) -> Described:
    """Sample points on the FF grid of reg, with normals towards viewpoint and FPFH at that grid (same for map and
    frame); max_points > 0 keeps at most that many (fixed-seed draw), and only those are described."""
    ff = reg.at_feature_grid()
    cloud = isopycnic_sample(points, ff.voxel_size, ff.normal_radius_factor, ff.normal_max_nn, ff.min_points, name,
                             viewpoint)
    keep = None
    if 0 < max_points < len(cloud.points):
        keep = np.sort(np.random.default_rng(seed).choice(len(cloud.points), max_points, replace=False))
    return describe_cloud(cloud, reg, keep)


def describe_cloud(cloud: Cloud, reg: RegistrationConfig, indices: np.ndarray | None = None) -> Described:
    """FPFH (reg's radius and extra radii at the FF grid) of an already sampled cloud, of the points at indices only
    when given (their neighbourhoods still span the whole cloud)."""
    feats = FPFHBackend.from_config(reg.at_feature_grid()).describe(cloud, indices)
    sel = slice(None) if indices is None else indices
    return Described(cloud.points[sel], cloud.normals[sel], feats.descriptors.astype(np.float32))


def map_viewpoint(map_points: np.ndarray, sensor_height: float) -> np.ndarray:
    """Where the map's normals face: its XY centre, sensor_height above its floor (the 1st percentile of z).

    A map has no single sensor, and its frame's origin usually lies on the floor, where the floor's normals would
    get a random sign. From here floors face up and ceilings down, as a robot's camera sees them."""
    pts = finite_points(map_points)
    if len(pts) == 0:
        return np.array([0.0, 0.0, sensor_height])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, float(np.percentile(pts[:, 2], 1.0)) + sensor_height])


def descriptor_settings(reg: RegistrationConfig, viewpoint: np.ndarray | None = None) -> dict:
    """Every setting the map descriptors depend on (part of the cache key)."""
    ff = reg.at_feature_grid()
    view = None if viewpoint is None else [round(float(v), 6) for v in np.asarray(viewpoint).ravel()]
    return {"format": FORMAT_VERSION, "features": "fpfh", "voxel": ff.voxel_size, "viewpoint": view,
            "normal_radius_factor": ff.normal_radius_factor, "normal_max_nn": ff.normal_max_nn,
            "fpfh_radius_factor": ff.fpfh_radius_factor, "fpfh_max_nn": ff.fpfh_max_nn,
            "fpfh_extra_radius_factors": list(ff.fpfh_extra_radius_factors), "min_points": ff.min_points}


def descriptor_key(map_points: np.ndarray, reg: RegistrationConfig, viewpoint: np.ndarray | None = None) -> str:
    """Hex key of (map points, descriptor settings)."""
    h = hashlib.blake2b(digest_size=16)
    pts = np.ascontiguousarray(map_points, dtype=np.float64)
    h.update(str(pts.shape).encode())
    h.update(memoryview(pts).cast("B"))
    h.update(json.dumps(descriptor_settings(reg, viewpoint), sort_keys=True).encode())
    return h.hexdigest()


def cache_path_for(map_path: str | Path) -> Path:
    """Where the descriptors of a map file are cached: beside it, `<map>.ffdesc.npz`."""
    p = Path(map_path)
    return p.with_name(p.name + ".ffdesc.npz")


class MapDescriptors:
    """The map's FF descriptors with an XY tile index for crops around a pose."""

    def __init__(self, described: Described, tile: float = 2.0) -> None:
        """Index the described map points by XY tile."""
        self.described = described
        self.tiles = TileIndex(described.points, tile)

    def __len__(self) -> int:
        """Number of described map points."""
        return len(self.described)

    def crop(self, center: np.ndarray, radius: float) -> Described:
        """Described map points within radius (3D) of center."""
        center = np.asarray(center, dtype=np.float64)
        idx = self.tiles.candidates(center, radius)
        d2 = ((self.described.points[idx] - center) ** 2).sum(axis=1)
        return self.described.subset(idx[d2 <= radius * radius])


def _read_cache(path: Path, key: str) -> Described | None:
    """The cached descriptors when path holds this key, else None (missing, stale or unreadable)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                log.info("map descriptors: %s is stale (other map or settings); rebuilding", path)
                return None
            return Described(z["points"], z["normals"], z["descriptors"])
    except FileNotFoundError:
        return None
    except (OSError, KeyError, ValueError) as exc:
        log.warning("map descriptors: cannot read %s (%s); rebuilding", path, exc)
        return None


def load_or_build(map_points: np.ndarray, reg: RegistrationConfig, cache: Path | None = None,
                  tile: float = 2.0, viewpoint: np.ndarray | None = None) -> tuple[MapDescriptors, CacheStatus, float]:
    """Map descriptors (normals towards viewpoint) from the cache file when its key matches, else computed (and
    written when cache is set); returns (descriptors, cache status, seconds)."""
    t = time.perf_counter()
    key = descriptor_key(map_points, reg, viewpoint)
    status: CacheStatus = "off"
    described = None
    if cache is not None:
        existed = cache.is_file()
        described = _read_cache(cache, key)
        status = "hit" if described is not None else ("rebuilt" if existed else "built")
    if described is None:
        described = describe_points(map_points, reg, "map", viewpoint)
        if cache is not None:
            try:
                tmp = cache.with_name(cache.name + ".tmp.npz")
                np.savez(tmp, key=np.array(key), points=described.points, normals=described.normals,
                         descriptors=described.descriptors)
                tmp.replace(cache)
            except OSError as exc:
                log.warning("map descriptors: cannot write %s (%s); keeping them in memory only", cache, exc)
    seconds = time.perf_counter() - t
    log.info("map descriptors: %d points (%s) in %.2f s", len(described), status, seconds)
    return MapDescriptors(described, tile), status, seconds
