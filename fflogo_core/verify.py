"""Hypothesis verification: score candidate poses by the overlap of the source's structure with the target.

Plain fitness (share of source points near the target) cannot tell a right pose from a wrong one that keeps the
ground aligned: on street scenes the road is a third to three quarters of a stereo cloud, and a pose flipped by
180 deg about the vertical or slid along the street scores as well as the truth. The structure score counts only
the source points off its dominant plane (cars, facades, poles, vegetation; furniture and walls indoors).
"""
from __future__ import annotations

import logging

import numpy as np
import open3d as o3d

from .features.base import Cloud
from .geometry import KnnIndex, to_o3d, transform_points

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
                      max_normal_angle_deg: float = 0.0) -> tuple[int, list[float]]:
    """Index of the candidate with the highest global fitness of source against target (first on ties), and all scores.

    With max_normal_angle_deg > 0 an inlier also needs its rotated normal within that angle of its nearest target
    point's normal, signs included (both clouds' normals face their own sensors): a pose that lays a facade onto
    the back of another, or a car's side onto the road's edge, no longer scores them."""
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
        scores.append(float(inlier.mean()))
    return int(np.argmax(scores)), scores
