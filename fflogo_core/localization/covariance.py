"""Pose covariance from the point-to-plane normal equations at the converged pose.

Residual of correspondence i (source point p_i already in the map frame, map point q_i with normal n_i):
    r_i = n_i . (p_i - q_i)
Perturb the pose about the robot's position c: p' = p + dtheta x (p - c) + dt, with (dt, dtheta) in map axes.
Then dr_i/d(dt, dtheta) = J_i = [n_i, (p_i - c) x n_i], and the Gauss-Newton information is H = J^T J.
With per-point weights w_i (the stereo noise model, mean 1; all ones when not given) H = J^T W J and the
weighted residual variance s^2 = sum w_i r_i^2 / (N - 6), the covariance is  C = s^2 H^-1, ordered
(x, y, z, roll, pitch, yaw) as in ROS PoseWithCovariance (rotations about the map's fixed x, y, z axes).
Directions the geometry does not constrain (a corridor's axis, a single plane's in-plane motion) have tiny
eigenvalues of H, so C is large there; eigenvalues are floored at `eig_floor * max eigenvalue` so C stays finite.
C treats every residual as independent noise, so it leaves out what all of them share (a stereo's systematic error):
`with_floor` adds that as a floor before the covariance is published.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass
class CovarianceResult:
    """6x6 covariance, the information matrix, residual variance and a degeneracy ratio (min/max eigenvalue)."""

    covariance: np.ndarray
    information: np.ndarray
    residual_variance: float
    condition_ratio: float


def point_to_plane_jacobian(points: np.ndarray, normals: np.ndarray, center: np.ndarray) -> np.ndarray:
    """(N,6) rows [n, (p - c) x n] of the point-to-plane residual w.r.t. (translation, rotation) in map axes."""
    return np.hstack([normals, np.cross(points - center, normals)])


def point_to_plane_covariance(
    points: np.ndarray,
    targets: np.ndarray,
    normals: np.ndarray,
    center: np.ndarray,
    weights: np.ndarray | None = None,
    eig_floor: float = 1e-9,
    min_sigma: float = 1e-3,
) -> CovarianceResult:
    """Covariance s^2 (J^T W J)^-1 of the pose from matched points (map frame), targets and target normals."""
    n = len(points)
    if n < 7:
        big = np.eye(6) * 1e6
        return CovarianceResult(big, np.zeros((6, 6)), float("inf"), 0.0)
    J = point_to_plane_jacobian(points, normals, np.asarray(center, dtype=np.float64))
    r = np.einsum("ij,ij->i", points - targets, normals)
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    H = (J * w[:, None]).T @ J
    s2 = max(float(w @ (r * r)) / (n - 6), min_sigma**2)
    ev, V = np.linalg.eigh(H)
    ev_max = max(float(ev.max()), 1e-12)
    cov = s2 * (V / np.maximum(ev, eig_floor * ev_max)) @ V.T
    cov = 0.5 * (cov + cov.T)
    return CovarianceResult(cov, H, s2, float(max(ev.min(), 0.0) / ev_max))


def profile_inflated(covariance: np.ndarray, pose: np.ndarray, fitness_at: Callable[[np.ndarray], float],
                     shifts: tuple[float, ...], ratio: float) -> np.ndarray:
    """covariance with its translation raised along base x and y where the fit cannot tell shifted poses apart: along
    each axis, s = the largest shift (m, either sign) whose pose fits at least ratio x the pose's own fitness
    (fitness_at(T) -> inlier share); the variance along that axis becomes at least s^2. Repeated structure (racks
    along an aisle) gives each look-alike a sharp optimum, which the Hessian alone reports as centimetres."""
    f0 = fitness_at(pose)
    out = np.array(covariance, dtype=np.float64, copy=True)
    if f0 <= 0.0:
        return out
    for axis in (0, 1):
        step = np.eye(4)
        flat = 0.0
        for s in shifts:
            for sign in (1.0, -1.0):
                step[axis, 3] = sign * s
                if fitness_at(pose @ step) >= ratio * f0:
                    flat = max(flat, s)
        if flat > 0.0:
            u = pose[:3, axis]  # the base axis in map coordinates
            deficit = flat**2 - float(u @ out[:3, :3] @ u)
            if deficit > 0.0:
                out[:3, :3] += deficit * np.outer(u, u)
    return out


def with_floor(covariance: np.ndarray, translation_std: float, rotation_std_rad: float) -> np.ndarray:
    """covariance plus translation_std^2 on the x, y, z variances and rotation_std_rad^2 on roll, pitch, yaw."""
    floor = np.r_[np.full(3, float(translation_std) ** 2), np.full(3, float(rotation_std_rad) ** 2)]
    return np.asarray(covariance, dtype=np.float64) + np.diag(floor)
