"""GO with the stereo's depth bias: the rigid pose and a range-proportional depth error, fitted together.

A stereo camera whose disparities are all off by delta pixels (sub-pixel bias of the matcher, a calibration that
drifted) reads a point at true range r at r_s = r / (1 - delta * r / (f * b)): the error grows with r^2 and a
rigid fit answers it by sliding along the optical axis (real KITTI stereo: delta ~ 0.45 px, BENCHMARKS.md). The
model, one parameter kappa (1/m; kappa = delta / (f * b) for depth along the ray from the sensor):

    p(kappa) = v + (p - v) / (1 + kappa * |p - v|)      (v: the sensor's position; kappa > 0: reads too far)

is fitted with the pose by Gauss-Newton on robust (Tukey, annealed) point-to-plane residuals against the target.
The fit is used only where the scene tells kappa apart from a translation (points at several ranges) and where the
error it finds is plausible and worth the extra degree of freedom (fit_depth_bias's gates).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .features.base import Cloud
from .geometry import KnnIndex, transform_points

log = logging.getLogger(__name__)


@dataclass
class DepthBiasFit:
    """Outcome of fit_depth_bias: the pose (of the corrected source), kappa (1/m), and why it was or was not used."""

    transformation: np.ndarray
    kappa: float  # 0 when the fit was not used
    used: bool
    reason: str  # used, unobservable, implausible, small, few_matches
    observability: float = 0.0  # kappa_observability at the start pose (0 when it was not reached)


def corrected(points: np.ndarray, viewpoint: np.ndarray, kappa: float) -> np.ndarray:
    """Source points with the depth bias kappa removed: each moved along its ray to r / (1 + kappa * r)."""
    rays = points - viewpoint
    r = np.linalg.norm(rays, axis=1)
    return viewpoint + rays / (1.0 + kappa * r)[:, None]


def kappa_observability(J: np.ndarray, w: np.ndarray) -> float:
    """Share of kappa's information left once the pose is free (Schur complement / H_kk of the weighted 7x7 system):
    ~0 when every point is at one range (kappa is then a translation along the view), 1 when independent."""
    H = (J * w[:, None]).T @ J
    Hrr, Hrk, Hkk = H[:6, :6], H[:6, 6], H[6, 6]
    if Hkk <= 0.0:
        return 0.0
    schur = Hkk - Hrk @ np.linalg.lstsq(Hrr + 1e-12 * np.eye(6), Hrk, rcond=None)[0]
    return float(max(schur, 0.0) / Hkk)


def range_noise_weight(rays: np.ndarray, normals: np.ndarray, r: np.ndarray, noise_range: float) -> np.ndarray:
    """Inverse-variance weight of point-to-plane residuals of stereo points at range r: depth noise sigma_z ~ r^2
    (one voxel-sized sigma at noise_range), seen along the target normal (|cos| of ray and normal)."""
    cos = np.abs(np.einsum("ij,ij->i", rays, normals)) / np.maximum(np.linalg.norm(rays, axis=1), 1e-12)
    return 1.0 / (1.0 + (cos * (r / noise_range) ** 2) ** 2)


def fit_depth_bias(
    source: Cloud, target: Cloud, T_init: np.ndarray, max_distance: float, kernel_scale: float,
    iterations: int = 15, anneal_stages: int = 3, min_observability: float = 0.02, max_relative_error: float = 0.1,
    min_shift: float = 0.0, min_matches: int = 30, noise_range: float = 0.0,
) -> DepthBiasFit:
    """Fit the pose and kappa from T_init (Gauss-Newton, point-to-plane, Tukey weights whose scale shrinks from
    max_distance to kernel_scale); kept when kappa is observable (>= min_observability), plausible (|kappa| x the
    farthest range <= max_relative_error) and moves the 90th-percentile-range point by >= min_shift (m)."""
    T0 = np.asarray(T_init, dtype=np.float64)
    T = T0.copy()
    view = source.sensor()
    r = np.linalg.norm(source.points - view, axis=1)
    index = KnnIndex(target.points)
    scales = np.geomspace(max(max_distance, kernel_scale), kernel_scale, max(1, anneal_stages))
    kappa, observability = 0.0, 0.0

    def rigid(reason: str) -> DepthBiasFit:
        return DepthBiasFit(T0.copy(), 0.0, False, reason, observability)

    for it in range(max(1, iterations)):
        scale = scales[min(len(scales) - 1, it * len(scales) // max(1, iterations))]
        p = corrected(source.points, view, kappa)
        q = transform_points(T, p)
        idx, dist = (a[:, 0] for a in index.query(q, 1))
        ok = dist < max_distance
        if ok.sum() < min_matches:
            return rigid("few_matches")
        n, qo = target.normals[idx[ok]], q[ok]
        e = np.einsum("ij,ij->i", n, qo - target.points[idx[ok]])
        w = np.where(np.abs(e) < scale, (1.0 - (e / scale) ** 2) ** 2, 0.0)
        if noise_range > 0.0:
            w = w * range_noise_weight(qo - transform_points(T, view[None])[0], n, r[ok], noise_range)
        dp = -(p[ok] - view) * (r[ok] / (1.0 + kappa * r[ok]))[:, None]  # d p / d kappa
        J = np.c_[np.cross(qo, n), n, np.einsum("ij,ij->i", n, dp @ T[:3, :3].T)]
        if it == 0:
            observability = kappa_observability(J, w)
            if observability < min_observability:
                return rigid("unobservable")
        H = (J * w[:, None]).T @ J + 1e-9 * np.eye(7)
        x = -np.linalg.solve(H, (J * w[:, None]).T @ e)
        D = np.eye(4)
        D[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
        D[:3, 3] = x[3:6]
        T = D @ T
        kappa += float(x[6])
    far, r90 = float(r.max()), float(np.percentile(r, 90))  # ok.sum() >= min_matches above: r is not empty
    if abs(kappa) * far > max_relative_error:
        log.debug("depth bias %.5f /m implausible (%.0f %% at %.1f m); rigid pose kept", kappa, 100 * abs(kappa) * far, far)
        return rigid("implausible")
    if abs(kappa) * r90**2 < min_shift:
        log.debug("depth bias %.5f /m moves the far points %.3f m (< %.3f); rigid pose kept", kappa, kappa * r90**2, min_shift)
        return rigid("small")
    log.debug("depth bias %.5f /m (observability %.3f): %.3f m at %.1f m", kappa, observability, kappa * r90**2, r90)
    return DepthBiasFit(T, kappa, True, "used", observability)
