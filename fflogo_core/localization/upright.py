"""Upright coarse poses for a wheeled robot: yaw and translation voted by pairs of FF matches (4 degrees of freedom).

A wheeled robot's base_link stays level with the map (z up in both), so a pose is a yaw and a translation. Two
matches (p_i -> q_i, p_j -> q_j) agree with one such pose only when the pair keeps its height difference and its
horizontal length; then the pair gives the yaw (the turn of p_j - p_i onto q_j - q_i) and the translation. Pairs
vote in (yaw, x, y, z) bins; the best bins' matches are refitted. Indoors most FPFH matches of a frame against a
10 m crop lie on walls and floors that look alike everywhere; they agree with one another in 6 degrees of freedom
(a wall slid along itself) far more often than under an upright pose, where a false pair must also keep its
height difference.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import make_transform, transform_points
from .gating import pose_jump


def yaw_matrix(yaw: float) -> np.ndarray:
    """Rotation about z by yaw (radians)."""
    return Rotation.from_rotvec([0.0, 0.0, yaw]).as_matrix()


def fit_upright(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares yaw + translation taking src (N,3) onto dst (N,3), N >= 2."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    a, b = src[:, :2] - cs[:2], dst[:, :2] - cd[:2]
    yaw = np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    R = yaw_matrix(yaw)
    return make_transform(R, cd - R @ cs)


def upright_hypotheses(src: np.ndarray, dst: np.ndarray, inlier_distance: float, limit: int,
                       yaw_bin_deg: float = 6.0, min_baseline: float | None = None,
                       distinct_translation: float | None = None, distinct_yaw_deg: float = 10.0) -> list[np.ndarray]:
    """Distinct upright poses T (dst ~ T src) from matches src[i] -> dst[i], most inliers first, at most limit.

    Pairs of matches whose height difference and horizontal length agree within inlier_distance, and whose
    horizontal length is at least min_baseline (default 2 x inlier_distance: a shorter one turns the yaw too much
    per error), vote in bins of yaw_bin_deg x inlier_distance^3; each of the best bins is refitted on the matches
    within inlier_distance under its pose (twice), and kept unless a pose kept before is within distinct_translation
    (default 4 x inlier_distance) and distinct_yaw_deg of it."""
    n = min(len(src), len(dst))
    if n < 2 or limit <= 0:
        return []
    src, dst = np.asarray(src[:n], dtype=np.float64), np.asarray(dst[:n], dtype=np.float64)
    base = 2.0 * inlier_distance if min_baseline is None else min_baseline
    apart = 4.0 * inlier_distance if distinct_translation is None else distinct_translation
    i, j = np.triu_indices(n, 1)
    ds, dd = src[j] - src[i], dst[j] - dst[i]
    ls, ld = np.hypot(ds[:, 0], ds[:, 1]), np.hypot(dd[:, 0], dd[:, 1])
    ok = (np.abs(ls - ld) < inlier_distance) & (np.abs(ds[:, 2] - dd[:, 2]) < inlier_distance) & (ls > base)
    if not ok.any():
        return []
    i, ds, dd = i[ok], ds[ok], dd[ok]
    yaw = np.arctan2(dd[:, 1], dd[:, 0]) - np.arctan2(ds[:, 1], ds[:, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    p = src[i]
    t = dst[i] - np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2]], axis=1)
    yaw_bin = np.radians(yaw_bin_deg)
    keys = np.column_stack([np.floor(np.mod(yaw, 2.0 * np.pi) / yaw_bin), np.floor(t / inlier_distance)]).astype(np.int64)
    _, inverse, votes = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    kept: list[tuple[int, np.ndarray]] = []
    for cell in np.argsort(-votes, kind="stable")[: 8 * limit]:
        if votes[cell] < 2 and kept:
            break
        members = inverse == cell
        ang = np.arctan2(np.sin(yaw[members]).mean(), np.cos(yaw[members]).mean())
        T = make_transform(yaw_matrix(ang), np.median(t[members], axis=0))
        for _ in range(2):
            inliers = np.linalg.norm(transform_points(T, src) - dst, axis=1) < inlier_distance
            if inliers.sum() < 2:
                break
            T = fit_upright(src[inliers], dst[inliers])
        count = int(inliers.sum())
        if any(d < apart and r < distinct_yaw_deg for d, r in (pose_jump(T, K) for _, K in kept)):  # upright: |dt|, |dyaw|
            continue
        kept.append((count, T))
    kept.sort(key=lambda item: -item[0])
    return [T for _, T in kept[:limit]]

