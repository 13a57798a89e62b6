"""Rigid-motion-invariant preprocessing for the network: neighbourhoods, local shape, superpoints (numpy/Open3D)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..geometry import knn_search
from .config import PrepareConfig


@dataclass
class PreparedCloud:
    """A cloud with its fine neighbourhoods and superpoints, everything the network consumes."""

    points: np.ndarray  # (N,3) float64
    normals: np.ndarray  # (N,3) float64
    knn: np.ndarray  # (N,k) int64 neighbour indices (self excluded)
    knn_mask: np.ndarray  # (N,k) bool, neighbour within radius
    shape: np.ndarray  # (N,3) float64 linearity / planarity / scattering
    sp_index: np.ndarray  # (M,) int64 superpoints as indices into points
    assign: np.ndarray  # (N,) int64 nearest superpoint of every point
    sp_knn: np.ndarray  # (M,a) int64 nearest other superpoints (angle embedding)
    fpfh: np.ndarray  # (N,33 x radii) float64 FPFH / 100, or (N,0) when disabled

    @property
    def superpoints(self) -> np.ndarray:
        """(M,3) superpoint coordinates."""
        return self.points[self.sp_index]

    def to_dict(self) -> dict[str, np.ndarray]:
        """Arrays by name (for npz caching)."""
        return {f: getattr(self, f) for f in self.__dataclass_fields__}

    def tensors(self, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32) -> dict[str, torch.Tensor]:
        """Torch view of the arrays on a device; floats in dtype."""
        out: dict[str, torch.Tensor] = {}
        for name, arr in self.to_dict().items():
            t = torch.from_numpy(np.ascontiguousarray(arr))
            out[name] = t.to(device=device, dtype=dtype) if t.is_floating_point() else t.to(device)
        return out


def farthest_point_sampling(points: np.ndarray, spacing: float, max_count: int) -> np.ndarray:
    """FPS started from the point nearest the centroid (so rigid-motion invariant); stops at spacing or max_count."""
    points = np.asarray(points, dtype=np.float64)
    start = int(np.argmin(np.linalg.norm(points - points.mean(0), axis=1)))
    cols = [np.ascontiguousarray(points[:, i]) for i in range(points.shape[1])]
    buf, sq = np.empty(len(points)), np.empty(len(points))

    def dist_to(i: int) -> np.ndarray:
        """||points - points[i]|| in buf, summed over x, y, z in np.linalg.norm's order (bit-identical)."""
        for c, col in enumerate(cols):
            out = buf if c == 0 else sq
            np.subtract(col, col[i], out=out)
            np.multiply(out, out, out=out)
            if c:
                np.add(buf, sq, out=buf)
        return np.sqrt(buf, out=buf)

    chosen = [start]
    dist = dist_to(start).copy()
    while len(chosen) < max_count:
        nxt = int(np.argmax(dist))
        if dist[nxt] < spacing:
            break
        chosen.append(nxt)
        np.minimum(dist, dist_to(nxt), out=dist)
    return np.asarray(chosen, dtype=np.int64)


def local_shape(points: np.ndarray, knn: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Covariance eigen-features (linearity, planarity, scattering) over each point and its masked neighbours."""
    nb = np.concatenate([points[:, None, :], points[knn]], axis=1)
    w = np.concatenate([np.ones((len(points), 1)), mask.astype(np.float64)], axis=1)
    mu = (nb * w[..., None]).sum(1) / w.sum(1, keepdims=True)
    c = (nb - mu[:, None]) * np.sqrt(w)[..., None]
    cov = np.matmul(c.transpose(0, 2, 1), c) / w.sum(1)[:, None, None]
    ev = np.linalg.eigvalsh(cov)  # ascending
    l1, l2, l3 = ev[:, 0], ev[:, 1], np.maximum(ev[:, 2], 1e-12)
    return np.stack([(l3 - l2) / l3, (l2 - l1) / l3, np.maximum(l1, 0.0) / l3], axis=1)


def prepare_cloud(points: np.ndarray, normals: np.ndarray, cfg: PrepareConfig | None = None) -> PreparedCloud:
    """Neighbourhoods, local shape and superpoints of a voxelised cloud with normals."""
    cfg = cfg or PrepareConfig()
    points = np.ascontiguousarray(points, dtype=np.float64)
    normals = np.ascontiguousarray(normals, dtype=np.float64)
    if len(points) < 2 or points.shape != normals.shape:
        raise ValueError(f"need >= 2 points with one normal each, got {points.shape} and {normals.shape}")
    idx, dist = knn_search(points, points, cfg.knn + 1)
    knn, dist = idx[:, 1:], dist[:, 1:]
    if knn.shape[1] < cfg.knn:  # tiny clouds: pad with self, masked out
        pad = cfg.knn - knn.shape[1]
        knn = np.concatenate([knn, np.repeat(np.arange(len(points))[:, None], pad, 1)], 1)
        dist = np.concatenate([dist, np.full((len(points), pad), np.inf)], 1)
    mask = dist <= cfg.radius
    sp_index = farthest_point_sampling(points, cfg.superpoint_spacing, cfg.max_superpoints)
    sp = points[sp_index]
    assign = knn_search(sp, points, 1)[0][:, 0]
    a = min(cfg.angle_k + 1, len(sp))
    sp_knn = knn_search(sp, sp, a)[0][:, 1:] if a > 1 else np.zeros((len(sp), 0), dtype=np.int64)
    fpfh = point_fpfh(points, normals, cfg) if cfg.fpfh else np.zeros((len(points), 0))
    return PreparedCloud(points, normals, knn, mask, local_shape(points, knn, mask), sp_index, assign, sp_knn, fpfh)


def point_fpfh(points: np.ndarray, normals: np.ndarray, cfg: PrepareConfig,
               factors: tuple[float, ...] | None = None) -> np.ndarray:
    """(N,33 per radius) FPFH at each radius factor (default cfg.fpfh_radius_factors), scaled by 1/100.

    The first block is the FPFH backend's descriptor (same radius / max_nn). Computed by `features.fast_fpfh.fpfh`,
    equal to Open3D's compute_fpfh_feature to float64 rounding and faster on the pipeline's sparse clouds."""
    from ..features.fast_fpfh import fpfh

    factors = cfg.fpfh_radius_factors if factors is None else factors
    blocks = [fpfh(points, normals, f * cfg.voxel_size, cfg.fpfh_max_nn) / 100.0 for f in factors]
    return np.hstack(blocks) if blocks else np.zeros((len(points), 0))


def prepared_from_dict(data: dict[str, np.ndarray], prefix: str = "") -> PreparedCloud:
    """Rebuild a PreparedCloud from arrays saved by to_dict (optionally under a key prefix)."""
    fields = {f: np.asarray(data[prefix + f]) for f in PreparedCloud.__dataclass_fields__ if prefix + f in data}
    fields.setdefault("fpfh", np.zeros((len(fields["points"]), 0)))
    return PreparedCloud(**fields)
