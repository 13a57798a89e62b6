"""Vectorised FPFH equal to Open3D's legacy `compute_fpfh_feature` (hybrid radius / max_nn search), and faster.

Open3D computes, per point, two FLANN hybrid searches and the pair features one neighbour at a time. Here the
neighbourhoods come from one Open3D core (nanoflann) hybrid search; points whose neighbourhood is capped at max_nn
are searched again by k-NN, because the hybrid search keeps any max_nn points within the radius while the legacy
feature keeps the nearest max_nn. The pair features and histograms follow Open3D's arithmetic step for step in
float64 over all (point, neighbour) pairs at once, so degenerate pairs (parallel normals, where the sign of a
1e-18 term picks bin 0 or bin 10) land in the same bins. Measured against Open3D 0.20 on simulated benchmark clouds
(0.05 and 0.1 m grids, radius 0.25 and 0.5 m): equal to 4e-13; test/test_nn_inference.py checks 1e-9. Exact
distance ties at the max_nn-th neighbour (points on a perfect grid) may be broken differently by the two searches.

One difference from a literal reading of Open3D's source: its normal swap test `acos(|a1|) > acos(|a2|)` is
evaluated as `|a1| < |a2|` (equal in exact arithmetic). Open3D 0.20's output matches the latter where acos
rounds two tiny angles to the same value.
"""
from __future__ import annotations

import numpy as np
import open3d as o3d
import scipy.sparse as sp


def _neighbours(points: np.ndarray, radius: float, max_nn: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N,max_nn) indices and squared distances, nearest first, and the count within radius (self included)."""
    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(points))
    nns.hybrid_index(radius)
    idx, d2, cnt = nns.hybrid_search(o3d.core.Tensor(points), radius, max_nn)
    idx, d2, cnt = idx.numpy().astype(np.int64), d2.numpy(), cnt.numpy().astype(np.int64)
    capped = np.flatnonzero(cnt >= max_nn)
    if len(capped):
        nns.knn_index()
        ki, kd = nns.knn_search(o3d.core.Tensor(points[capped]), max_nn)
        kd = kd.numpy()
        idx[capped], d2[capped] = ki.numpy().astype(np.int64), kd
        cnt[capped] = (kd <= radius * radius).sum(1)
    return idx, d2, cnt


def _dot(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> np.ndarray:
    """Row-wise a . b of column triples, summed as Eigen does: (x + y) + z."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    """Row-wise a x b of column triples (Eigen's formula)."""
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


_CHUNK = 1 << 15


def _pair_bins(dp: tuple[np.ndarray, ...], n_i: tuple[np.ndarray, ...], n_j: tuple[np.ndarray, ...]) -> list[np.ndarray]:
    """Histogram bins (0..32) of the three FPFH pair features (Open3D's ComputePairFeatures) of point pairs."""
    dist = np.sqrt(_dot(dp, dp))
    zero = dist == 0.0
    safe = np.where(zero, 1.0, dist)
    a1, a2 = _dot(n_i, dp) / safe, _dot(n_j, dp) / safe
    swap = np.abs(a1) < np.abs(a2)
    n1 = tuple(np.where(swap, y, x) for x, y in zip(n_i, n_j))
    n2 = tuple(np.where(swap, x, y) for x, y in zip(n_i, n_j))
    sign = np.where(swap, -1.0, 1.0)
    f2 = np.where(swap, -a2, a1)
    v = _cross(tuple(c * sign for c in dp), n1)
    vn = np.sqrt(_dot(v, v))
    zero |= vn == 0.0
    vn[vn == 0.0] = 1.0
    v = tuple(c / vn for c in v)
    f1 = _dot(v, n2)
    f0 = np.arctan2(_dot(_cross(n1, v), n2), _dot(n1, n2))
    for f in (f0, f1, f2):
        f[zero] = 0.0  # Open3D returns zero features for coincident points or parallel dp and normal
    raw = (11 * (f0 + np.pi) / (2.0 * np.pi), 11 * (f1 + 1.0) * 0.5, 11 * (f2 + 1.0) * 0.5)
    return [np.clip(np.floor(b), 0, 10).astype(np.int64) + off for off, b in zip((0, 11, 22), raw)]


def fpfh(points: np.ndarray, normals: np.ndarray, radius: float, max_nn: int) -> np.ndarray:
    """(N,33) float64 FPFH of points with normals, as Open3D's compute_fpfh_feature with KDTreeSearchParamHybrid."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    nrm = np.ascontiguousarray(normals, dtype=np.float64)
    n = len(pts)
    if n == 0:
        return np.zeros((0, 33))
    idx, d2, cnt = _neighbours(pts, radius, max_nn)
    valid = np.arange(idx.shape[1])[None, :] < cnt[:, None]
    valid[:, 0] = False  # Open3D skips the first (nearest) result: the point itself
    rows = np.repeat(np.arange(n), np.maximum(cnt - 1, 0))
    nb, pair_d2 = idx[valid], d2[valid]
    incr = np.zeros(n)
    has = cnt > 1
    incr[has] = 100.0 / (cnt[has] - 1)
    p = [np.ascontiguousarray(pts[:, c]) for c in range(3)]
    q = [np.ascontiguousarray(nrm[:, c]) for c in range(3)]
    flat = np.empty((3, len(rows)), dtype=np.int64)  # flat SPFH cell (point * 33 + bin) of every pair feature
    for lo in range(0, len(rows), _CHUNK):  # chunks of pairs stay in cache
        r, j = rows[lo : lo + _CHUNK], nb[lo : lo + _CHUNK]
        bins = _pair_bins(tuple(c[j] - c[r] for c in p), tuple(c[r] for c in q), tuple(c[j] for c in q))
        for f, b in enumerate(bins):
            np.add(b, r * 33, out=flat[f, lo : lo + _CHUNK])
    w = np.broadcast_to(incr[rows], flat.shape).ravel()
    spfh = np.bincount(flat.ravel(), weights=w, minlength=n * 33).reshape(n, 33)
    keep = pair_d2 != 0.0
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows[keep], minlength=n))])
    weight = sp.csr_matrix((1.0 / pair_d2[keep], nb[keep], indptr), shape=(n, n))
    out = np.asarray(weight @ spfh).reshape(n, 3, 11)
    s = out.sum(2)
    s = np.divide(100.0, s, out=np.zeros_like(s), where=s != 0.0)
    out = (out * s[:, :, None]).reshape(n, 33) + spfh
    out[~has] = 0.0
    return out
