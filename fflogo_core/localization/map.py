"""The localization map: voxelised once, normals once, KD-tree and XY tiles for per-frame crops and global candidates."""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from ..geometry import KnnIndex, as_points, finite_points, to_o3d, transform_points

log = logging.getLogger(__name__)


@dataclass
class MapCrop:
    """A piece of the map (points with their start-up normals) ready for point-to-plane ICP."""

    points: np.ndarray  # (M,3)
    normals: np.ndarray  # (M,3)
    pcd: o3d.geometry.PointCloud

    def __len__(self) -> int:
        """Number of points in the crop."""
        return len(self.points)


class TileIndex:
    """Points bucketed into square XY tiles, so a disc crop touches only the tiles it overlaps."""

    def __init__(self, points: np.ndarray, tile: float) -> None:
        """Sort point indices by tile; keep each occupied tile's slice."""
        self.tile = tile
        self.origin = points[:, :2].min(0)
        ij = np.floor((points[:, :2] - self.origin) / tile).astype(np.int64)
        self.shape = ij.max(0) + 1
        key = ij[:, 0] * self.shape[1] + ij[:, 1]
        self.order = np.argsort(key, kind="stable")
        keys_sorted = key[self.order]
        self.starts = np.searchsorted(keys_sorted, np.arange(self.shape[0] * self.shape[1]), side="left")
        self.ends = np.searchsorted(keys_sorted, np.arange(self.shape[0] * self.shape[1]), side="right")

    def candidates(self, center: np.ndarray, radius: float) -> np.ndarray:
        """Indices of the points in tiles overlapping the XY disc (a superset of the disc)."""
        lo = np.floor((center[:2] - radius - self.origin) / self.tile).astype(np.int64)
        hi = np.floor((center[:2] + radius - self.origin) / self.tile).astype(np.int64)
        lo, hi = np.maximum(lo, 0), np.minimum(hi, self.shape - 1)
        if np.any(hi < lo):
            return np.zeros(0, dtype=np.int64)
        ii, jj = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
        keys = (ii * self.shape[1] + jj).ravel()
        s, e = self.starts[keys], self.ends[keys]
        keep = e > s
        if not keep.any():
            return np.zeros(0, dtype=np.int64)
        s, e = s[keep], e[keep]
        lens = e - s
        offs = np.repeat(s - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens)
        return self.order[np.arange(lens.sum()) + offs]


class LocalizationMap:
    """Voxelised map with precomputed normals, a nearest-neighbour index over its points and XY tiles for crops."""

    def __init__(self, points: np.ndarray, voxel: float = 0.1, normal_radius: float = 0.3, normal_max_nn: int = 30,
                 tile: float = 2.0, fine_voxel: float | None = None) -> None:
        """Voxelise the map, estimate normals once, build the KD-tree and tile index (and a finer copy for FF-LOGO)."""
        pts = finite_points(as_points(points))
        if len(pts) < 10:
            raise ValueError(f"the map has {len(pts)} valid points; at least 10 are needed")
        pcd = to_o3d(pts)
        if voxel > 0:
            pcd = pcd.voxel_down_sample(voxel)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius, max_nn=normal_max_nn))
        self.points = np.asarray(pcd.points).copy()
        self.normals = np.asarray(pcd.normals).copy()
        self._index = KnnIndex(self.points)
        self.tiles = TileIndex(self.points, tile)
        self.bounds = np.stack([self.points.min(0), self.points.max(0)])
        self.voxel = voxel
        if fine_voxel is not None and fine_voxel < voxel:
            self.fine_points = np.asarray(to_o3d(pts).voxel_down_sample(fine_voxel).points).copy()
        else:
            self.fine_points = self.points
        self.fine_tiles = TileIndex(self.fine_points, tile) if self.fine_points is not self.points else self.tiles
        log.info("map: %d points after %.3f m voxel, bounds %s", len(self.points), voxel, self.bounds.round(2).tolist())

    def __len__(self) -> int:
        """Number of map points."""
        return len(self.points)

    def nearest(self, points: np.ndarray, max_distance: float) -> tuple[np.ndarray, np.ndarray]:
        """(distance, index) of each point's nearest map point (Open3D KNN, about twice scipy's cKDTree here); inf
        and len(self) where it is farther than max_distance, as cKDTree.query's distance_upper_bound."""
        q = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if not len(q):
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        idx, dist = (a[:, 0] for a in self._index.query(q, 1))
        far = ~(dist <= max_distance)
        dist[far], idx[far] = np.inf, len(self.points)
        return dist, idx

    def fitness(self, points: np.ndarray, pose: np.ndarray, distance: float) -> float:
        """Share of points (base frame) with a map point within distance once placed by pose."""
        dist, _ = self.nearest(transform_points(pose, points), distance)
        return float(np.isfinite(dist).mean()) if len(points) else 0.0

    def crop_indices(self, center: np.ndarray, radius: float) -> np.ndarray:
        """Indices of map points within radius (3D) of center."""
        center = np.asarray(center, dtype=np.float64)
        idx = self.tiles.candidates(center, radius)
        d2 = ((self.points[idx] - center) ** 2).sum(axis=1)
        return idx[d2 <= radius * radius]

    def crop(self, center: np.ndarray, radius: float) -> MapCrop:
        """Map points within radius of center, with their normals and an Open3D cloud."""
        idx = self.crop_indices(center, radius)
        pts, nrm = self.points[idx], self.normals[idx]
        return MapCrop(points=pts, normals=nrm, pcd=to_o3d(pts, nrm))

    def crop_fine(self, center: np.ndarray, radius: float) -> np.ndarray:
        """Points of the fine copy (registration voxel) within radius of center, for FF-LOGO."""
        center = np.asarray(center, dtype=np.float64)
        idx = self.fine_tiles.candidates(center, radius)
        pts = self.fine_points[idx]
        return pts[((pts - center) ** 2).sum(axis=1) <= radius * radius]

    def grid_centers(self, stride: float, radius: float, min_points: int) -> np.ndarray:
        """XY grid positions (z = the map's median height there) whose crop holds at least min_points points."""
        lo, hi = self.bounds
        axes = [np.arange(lo[k] + stride / 2, hi[k] + 1e-9, stride) if hi[k] - lo[k] > stride else np.array([(lo[k] + hi[k]) / 2])
                for k in (0, 1)]
        centers = []
        for x in axes[0]:
            for y in axes[1]:
                idx = self.tiles.candidates(np.array([x, y]), radius)
                idx = idx[np.hypot(self.points[idx, 0] - x, self.points[idx, 1] - y) <= radius]
                if len(idx) >= min_points:
                    centers.append((x, y, float(np.median(self.points[idx, 2])), len(idx)))
        if not centers:
            return self.points.mean(0)[None, :]
        arr = np.asarray(centers)
        return arr[np.argsort(-arr[:, 3]), :3]  # richest crops first
