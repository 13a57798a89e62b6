"""Frame-to-map alignment: weighted point-to-plane ICP against the map's KD-tree, and one scoring pass.

The map's nearest-neighbour index (`LocalizationMap.nearest`) is queried within `max_distance` around each predicted
frame point, i.e. the map is cropped to the predicted footprint dilated by max_distance (no per-frame tree build).
Each residual is weighted by the stereo depth-noise model sigma(z) = sigma0 + k z^2 (z: range from the camera) and
by a Tukey kernel; Gauss-Newton steps perturb the pose about its own position (see covariance.py for the Jacobian).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import transform_points
from .covariance import point_to_plane_covariance, point_to_plane_jacobian
from .map import LocalizationMap


@dataclass
class Alignment:
    """A scored pose T_map_base: fitness = inlier share of frame points, RMSE over inliers, covariance 6x6."""

    pose: np.ndarray
    fitness: float
    inlier_rmse: float
    covariance: np.ndarray
    num_inliers: int
    condition_ratio: float
    free_space: float = 0.0  # map points put in front of what the camera saw, per frame point (global search only)
    runner_up: float = 1.0  # the best distinct rival's fitness over this one's (global_decisive_ratio; accepted global poses)
    floor_fitness: float | None = None  # the inlier share the fitness floors judge (score's floor_weight_power); None: fitness

    @property
    def floor(self) -> float:
        """What the fitness floors (min_fitness, global_min_fitness) judge: floor_fitness, else fitness."""
        return self.fitness if self.floor_fitness is None else self.floor_fitness


@dataclass
class FramePoints:
    """Frame points in base_link with their per-point noise weights (1 / sigma^2, normalised to mean 1)."""

    points: np.ndarray  # (N,3)
    weights: np.ndarray  # (N,)


def frame_points(points_base: np.ndarray, ranges: np.ndarray, sigma0: float, k_range2: float) -> FramePoints:
    """Attach stereo-noise weights 1/(sigma0 + k z^2)^2 to base-frame points with camera ranges z."""
    w = 1.0 / (sigma0 + k_range2 * ranges**2) ** 2
    return FramePoints(points_base, w / max(float(w.mean()), 1e-12))


def icp_point_to_plane(lmap: LocalizationMap, frame: FramePoints, init: np.ndarray, *settings: float | None) -> np.ndarray:
    """Weighted point-to-plane ICP of one frame onto the map from init (settings as icp_point_to_plane_batch)."""
    return icp_point_to_plane_batch(lmap, [frame], init, *settings)[0]


def icp_point_to_plane_batch(
    lmap: LocalizationMap,
    patches: list[FramePoints],
    init: np.ndarray,
    max_distance: float,
    max_iterations: int,
    kernel_scale: float | None = None,
    min_step: float = 1e-4,
    damping: float = 1e-6,
) -> list[np.ndarray]:
    """Weighted point-to-plane ICP of each patch onto the map from init (one (4,4) shared by all, or (K,4,4), one per
    patch), side by side: one KD-tree query and one batched 6x6 Gauss-Newton solve per iteration for the patches still
    moving. A patch stops when a step moves < min_step, or where it is when fewer than 10 of its points match within
    max_distance (LOGO's key regions)."""
    K = len(patches)
    if K == 0:
        return []
    init = np.asarray(init, dtype=np.float64)
    T = np.repeat(init[None], K, axis=0) if init.ndim == 2 else init.copy()
    if T.shape != (K, 4, 4):
        raise ValueError(f"init must be (4,4) or ({K},4,4), got {init.shape}")
    P = np.concatenate([p.points for p in patches])
    W = np.concatenate([p.weights for p in patches])
    group = np.repeat(np.arange(K), [len(p.points) for p in patches])
    active = np.ones(K, dtype=bool)
    for _ in range(max_iterations):
        sel = np.flatnonzero(active[group])
        if not len(sel):
            break
        g = group[sel]
        q = np.einsum("nij,nj->ni", T[g, :3, :3], P[sel]) + T[g, :3, 3]
        dist, idx = lmap.nearest(q, max_distance)
        ok = np.isfinite(dist)
        g, q, idx = g[ok], q[ok], idx[ok]
        n = lmap.normals[idx]
        r = np.einsum("ij,ij->i", q - lmap.points[idx], n)
        w = W[sel[ok]]
        if kernel_scale:
            w = w * np.where(np.abs(r) < kernel_scale, (1.0 - (r / kernel_scale) ** 2) ** 2, 0.0)
        moving = active & (np.bincount(g, minlength=K) >= 10) & (np.bincount(g, weights=w > 0, minlength=K) >= 10)
        active &= moving  # too few matches: that patch stops where it is, as icp_point_to_plane breaks
        if not moving.any():
            break
        keep = moving[g]
        g, q, n, r, w = g[keep], q[keep], n[keep], r[keep], w[keep]
        J = point_to_plane_jacobian(q, n, T[g, :3, 3])
        Jw = J * w[:, None]
        ks, starts = np.unique(g, return_index=True)  # g is sorted: patches are contiguous
        ends = np.append(starts[1:], len(g))
        H = np.stack([Jw[a:b].T @ J[a:b] for a, b in zip(starts, ends)])  # one 6x6 product per patch
        grad = np.add.reduceat(Jw * r[:, None], starts, axis=0)
        trace = np.maximum(np.trace(H, axis1=1, axis2=2) / 6.0, 1e-12)
        H[:, np.arange(6), np.arange(6)] += damping * trace[:, None]
        delta = -np.linalg.solve(H, grad[:, :, None])[:, :, 0]
        R = Rotation.from_rotvec(delta[:, 3:]).as_matrix()
        c = T[ks, :3, 3]
        step = np.repeat(np.eye(4)[None], len(ks), axis=0)
        step[:, :3, :3] = R
        step[:, :3, 3] = c - np.einsum("kij,kj->ki", R, c) + delta[:, :3]
        T[ks] = step @ T[ks]
        done = (np.linalg.norm(delta[:, :3], axis=1) < min_step) & (np.linalg.norm(delta[:, 3:], axis=1) < min_step)
        active[ks[done]] = False
    return list(T)


def footprint(pose: np.ndarray, points: np.ndarray, margin: float, max_radius: float) -> tuple[np.ndarray, float]:
    """Centre and radius (+ margin, capped) of the frame's points placed in the map by pose."""
    moved = transform_points(pose, points)
    center = moved.mean(axis=0)
    return center, min(max_radius, float(np.linalg.norm(moved - center, axis=1).max()) + margin)


def score(lmap: LocalizationMap, frame: FramePoints, pose: np.ndarray, eval_distance: float,
          floor_weight_power: float = 0.0) -> Alignment:
    """Fitness, inlier RMSE and weighted point-to-plane covariance of pose against the map (one KD-tree query); with
    floor_weight_power p > 0 also the floors' fitness: the inlier share with each point counted by its stereo weight^p
    (p = 0.5: its precision 1/sigma)."""
    pts = transform_points(pose, frame.points)
    dist, idx = lmap.nearest(pts, eval_distance)
    inl = np.isfinite(dist)
    n_in = int(inl.sum())
    fitness = n_in / max(len(pts), 1)
    floor = None
    if floor_weight_power > 0.0 and len(pts):
        w = frame.weights ** floor_weight_power
        floor = float(w[inl].sum() / max(float(w.sum()), 1e-12))
    rmse = float(np.sqrt(np.mean(dist[inl] ** 2))) if n_in else float("inf")
    cov = point_to_plane_covariance(pts[inl], lmap.points[idx[inl]], lmap.normals[idx[inl]], pose[:3, 3], frame.weights[inl])
    return Alignment(pose=pose, fitness=fitness, inlier_rmse=rmse, covariance=cov.covariance, num_inliers=n_in,
                     condition_ratio=cov.condition_ratio, floor_fitness=floor)
