"""Spinning multi-beam LiDAR model: beam rings, azimuth steps, range noise, dropouts and a maximum range."""
from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np

from ..geometry import transform_points
from .scenes import Scene

log = logging.getLogger(__name__)


@dataclass
class LidarConfig:
    """Spinning LiDAR parameters (defaults: a VLP-16-like scanner)."""

    beams: int = 16
    vfov_deg: tuple[float, float] = (-15.0, 15.0)
    azimuth_step_deg: float = 0.2
    min_range: float = 0.5
    max_range: float = 40.0
    range_noise: float = 0.015  # 1-sigma, metres
    dropout: float = 0.05  # share of returns lost at random
    # the beams' elevations (deg) when they are not evenly spread over vfov_deg (an HDL-64E's two laser blocks), in
    # any order: rings count from the lowest; it must have `beams` angles (so replace(cfg, beams=...) needs a new one)
    elevations_deg: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        """Check an explicit elevation table against beams and the vertical FOV."""
        if self.elevations_deg is not None:
            el = tuple(float(e) for e in self.elevations_deg)
            if len(el) != self.beams:
                raise ValueError(f"elevations_deg has {len(el)} angles for {self.beams} beams")
            if min(el) < self.vfov_deg[0] - 1e-6 or max(el) > self.vfov_deg[1] + 1e-6:
                raise ValueError(f"elevations_deg {min(el):.2f}..{max(el):.2f} lie outside vfov_deg {self.vfov_deg}")
            self.elevations_deg = el

    def elevations(self) -> np.ndarray:
        """Beam elevation angles in radians: the explicit table, else evenly spread over the vertical FOV."""
        return np.radians(np.asarray(_elevations_deg(self.beams, tuple(self.vfov_deg), self.elevations_deg)))

    def to_dict(self) -> dict:
        """Plain-dict form for JSON metadata."""
        return asdict(self)


MAPPING_LIDAR = LidarConfig(beams=32, vfov_deg=(-30.0, 30.0), azimuth_step_deg=0.2, max_range=60.0,
                            range_noise=0.01, dropout=0.02)


def ray_directions(cfg: LidarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions (sensor frame, x forward, z up) and each ray's ring index."""
    return _rays(cfg.beams, tuple(cfg.vfov_deg), cfg.azimuth_step_deg, cfg.elevations_deg)


def _elevations_deg(beams: int, vfov_deg: tuple[float, float], table: tuple[float, ...] | None) -> tuple[float, ...]:
    """The beams' elevations in degrees, lowest first: the table sorted, else evenly spread over vfov_deg."""
    return tuple(sorted(table)) if table is not None else tuple(np.linspace(vfov_deg[0], vfov_deg[1], beams))


@lru_cache(maxsize=16)
def _rays(beams: int, vfov_deg: tuple[float, float], azimuth_step_deg: float,
          table: tuple[float, ...] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Cached ray table of a beam layout."""
    az = np.radians(np.arange(0.0, 360.0, azimuth_step_deg))
    el = np.radians(np.asarray(_elevations_deg(beams, vfov_deg, table)))
    E, A = np.meshgrid(el, az, indexing="ij")
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    rings = np.repeat(np.arange(beams), len(az))
    dirs.setflags(write=False)
    rings.setflags(write=False)
    return dirs, rings


def scan(scene: Scene, T_map_sensor: np.ndarray, cfg: LidarConfig, rng: np.random.Generator,
         return_rings: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """One full revolution: (N,3) points in the sensor frame (optionally with their ring indices)."""
    dirs, rings = ray_directions(cfg)
    d_map = dirs @ T_map_sensor[:3, :3].T
    origins = np.broadcast_to(T_map_sensor[:3, 3], d_map.shape)
    t, _, _ = scene.cast(origins, d_map)
    keep = np.isfinite(t) & (t >= cfg.min_range) & (t <= cfg.max_range)
    keep &= rng.random(len(t)) >= cfg.dropout
    r = t[keep] + rng.normal(0.0, cfg.range_noise, keep.sum())
    pts = dirs[keep] * r[:, None]
    log.debug("lidar scan: %d of %d rays returned", len(pts), len(t))
    return (pts, rings[keep]) if return_rings else pts


def scan_map(scene: Scene, T_map_sensor: np.ndarray, cfg: LidarConfig, rng: np.random.Generator) -> np.ndarray:
    """One revolution with the points expressed in the map frame."""
    return transform_points(T_map_sensor, scan(scene, T_map_sensor, cfg, rng))
