"""Hypothesis verification: score candidate poses by the overlap of the source's structure with the target.

Plain fitness (share of source points near the target) cannot tell a right pose from a wrong one that keeps the
ground aligned: on street scenes the road is a third to three quarters of a stereo cloud, and a pose flipped by
180 deg about the vertical or slid along the street scores as well as the truth. The structure score counts only
the source points off its dominant plane (cars, facades, poles, vegetation; furniture and walls indoors).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from .features.base import Cloud
from .geometry import KnnIndex, invert, to_o3d, transform_points

log = logging.getLogger(__name__)


def off_plane_mask(points: np.ndarray, distance: float, min_share: float = 0.1, min_points: int = 30,
                   seed: int = 0) -> np.ndarray:
    """Points farther than distance from the dominant plane (Open3D RANSAC plane fit); all True when the plane
    holds less than min_share of the points or fewer than min_points would remain."""
    keep = np.ones(len(points), dtype=bool)
    if len(points) < max(3, min_points):
        return keep
    o3d.utility.random.seed(int(seed))
    _, idx = to_o3d(points).segment_plane(float(distance), 3, 200)
    idx = np.asarray(idx, dtype=np.int64)
    if len(idx) < min_share * len(points) or len(points) - len(idx) < min_points:
        return keep
    keep[idx] = False
    return keep


def structure_cloud(cloud: Cloud, distance: float, seed: int = 0) -> Cloud:
    """The cloud without its dominant plane (see off_plane_mask)."""
    keep = off_plane_mask(cloud.points, distance, seed=seed)
    log.debug("structure: %d of %d points off the dominant plane", int(keep.sum()), len(keep))
    return cloud.subset(keep)


def scoring_source(cloud: Cloud, config: "RegistrationConfig", kind: str | None = None) -> Cloud:  # noqa: F821
    """The source points hypotheses are scored on: all ('fitness') or its structure ('structure'); kind defaults
    to config.hypothesis_score (refined candidates; the coarse stage passes config.coarse_score)."""
    kind = kind or config.hypothesis_score
    if kind == "fitness":
        return cloud
    if kind == "structure":
        return structure_cloud(cloud, config.plane_distance_factor * config.voxel_size, config.seed)
    raise ValueError(f"unknown hypothesis score {kind!r}; use 'fitness' or 'structure'")


def select_hypothesis(source: Cloud, target: Cloud, candidates: list[np.ndarray], distance: float,
                      max_normal_angle_deg: float = 0.0, free_space: "FreeSpace | None" = None
                      ) -> tuple[int, list[float]]:
    """Index of the candidate with the highest global fitness of source against target (first on ties), and all scores.

    With max_normal_angle_deg > 0 an inlier also needs its rotated normal within that angle of its nearest target
    point's normal, signs included (both clouds' normals face their own sensors): a pose that lays a facade onto
    the back of another, or a car's side onto the road's edge, no longer scores them. With free_space, each
    candidate loses its weighted count of target points in the source's free space (FreeSpace), per source point."""
    if not candidates:
        raise ValueError("hypothesis selection needs at least one candidate")
    if len(target.points) == 0 or len(source.points) == 0:
        return 0, [0.0] * len(candidates)
    index = KnnIndex(target.points)  # one tree for every candidate (evaluate_registration would rebuild it per call)
    min_dot = np.cos(np.radians(max_normal_angle_deg)) if max_normal_angle_deg > 0.0 else None
    scores = []
    for T in candidates:
        idx, dist = index.query(transform_points(T, source.points), 1)
        inlier = dist[:, 0] < distance  # strict, as evaluate_registration's radius search
        if min_dot is not None:
            inlier &= np.einsum("ij,ij->i", source.normals @ T[:3, :3].T, target.normals[idx[:, 0]]) >= min_dot
        penalty = free_space.penalty(T, len(source.points)) if free_space is not None else 0.0
        scores.append(float(inlier.mean()) - penalty)
    return int(np.argmax(scores)), scores


def _view_frame(rays: np.ndarray) -> np.ndarray:
    """Rows: two axes across the view and its mean viewing direction (the source's rays from its sensor)."""
    forward = rays.mean(axis=0) if len(rays) else np.array([0.0, 0.0, 1.0])
    forward /= max(float(np.linalg.norm(forward)), 1e-12)
    side = np.cross(forward, [1.0, 0.0, 0.0] if abs(forward[0]) < 0.9 else [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    return np.stack([side, np.cross(forward, side), forward])


def _view_bins(rays: np.ndarray, frame: np.ndarray, bin_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(bin column, bin row, in-view mask) of rays in the view frame: angular bins of bin_rad, front half-space."""
    local = rays @ frame.T
    ahead = local[:, 2] > 1e-6
    z = np.where(ahead, local[:, 2], 1.0)
    return (np.floor(np.arctan2(local[:, 0], z) / bin_rad).astype(np.int64),
            np.floor(np.arctan2(local[:, 1], z) / bin_rad).astype(np.int64), ahead)


class FreeSpaceView:
    """The source's view from its sensor as angular bins, each holding the nearest source range seen in it.

    Stereo saw along each bin up to that range: target points (moved into the source frame by a candidate pose)
    clearly in front of it, in a bin whose 3 x 3 neighbourhood the source covers, contradict the pose."""

    def __init__(self, source: Cloud, bin_deg: float = 1.0) -> None:
        if not bin_deg > 0.0:
            raise ValueError(f"free-space bins must be > 0 deg, got {bin_deg!r}")
        self.viewpoint = source.sensor()
        rays = source.points - self.viewpoint
        self.bin_rad = np.radians(bin_deg)
        self.half = int(np.ceil(0.5 * np.pi / self.bin_rad)) + 2  # rows of the front half-space, neighbours included
        self.frame = _view_frame(rays)
        col, row, ahead = _view_bins(rays, self.frame, self.bin_rad)
        keys = self._key(col[ahead], row[ahead])
        r = np.linalg.norm(rays[ahead], axis=1)
        order = np.lexsort((r, keys))
        keys, r = keys[order], r[order]
        first = np.ones(len(keys), dtype=bool)
        first[1:] = keys[1:] != keys[:-1]
        self.keys, self.nearest = keys[first], r[first]  # sorted keys, nearest range per key

    def _key(self, col: np.ndarray, row: np.ndarray) -> np.ndarray:
        """One int64 key per (column, row) bin."""
        return col * (2 * self.half + 1) + row + self.half

    def _lookup(self, keys: np.ndarray) -> np.ndarray:
        """Nearest source range of each key's bin (inf where the source has no point)."""
        if len(self.keys) == 0:
            return np.full(len(keys), np.inf)
        pos = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        return np.where(self.keys[pos] == keys, self.nearest[pos], np.inf)

    def violations(self, target_points: np.ndarray, T: np.ndarray, margin: float, margin_ratio: float) -> int:
        """Target points that T^-1 puts in the source's view nearer than r_near (1 - margin_ratio) - margin, where
        r_near is the nearest source range over the point's bin and its 8 neighbours (the bin itself covered)."""
        rays = transform_points(invert(T), target_points) - self.viewpoint
        col, row, ahead = _view_bins(rays, self.frame, self.bin_rad)
        col, row, rays = col[ahead], row[ahead], rays[ahead]
        centre = self._lookup(self._key(col, row))
        covered = np.isfinite(centre)
        col, row, rays, near = col[covered], row[covered], rays[covered], centre[covered]
        for dc in (-1, 0, 1):
            for dr in (-1, 0, 1):
                if dc or dr:
                    near = np.minimum(near, self._lookup(self._key(col + dc, row + dr)))
        r = np.linalg.norm(rays, axis=1)
        return int(np.count_nonzero((r < near * (1.0 - margin_ratio) - margin) & (r > margin)))


@dataclass
class FreeSpace:
    """The free-space term of select_hypothesis: the source's view, the target's points, margins and weight."""

    view: FreeSpaceView
    target_points: np.ndarray
    margin: float  # m: a target point must be this much (plus margin_ratio of the range) in front of the surface
    margin_ratio: float
    weight: float  # one violation costs weight inliers

    def penalty(self, T: np.ndarray, num_source: int) -> float:
        """weight x violations of T, per source point (the unit of the inlier share)."""
        return self.weight * self.view.violations(self.target_points, T, self.margin, self.margin_ratio) / max(
            num_source, 1)


def free_space_for(source: Cloud, target: Cloud, config: "RegistrationConfig") -> FreeSpace | None:  # noqa: F821
    """The FreeSpace check of source's view against target at config's scale; None when free_space_weight is 0."""
    if config.free_space_weight <= 0.0 or len(source.points) == 0:
        return None
    return FreeSpace(FreeSpaceView(source, config.free_space_bin_deg), target.points,
                     config.free_space_margin_factor * config.voxel_size, config.free_space_margin_ratio,
                     config.free_space_weight)
