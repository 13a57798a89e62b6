"""Isopycnic sampling: validate a raw cloud, voxel down-sample it to a common density, estimate normals."""
from __future__ import annotations

import logging

import numpy as np
import open3d as o3d

from .features.base import Cloud
from .geometry import ArrayLike, as_points, finite_points, to_o3d

log = logging.getLogger(__name__)


def clean_points(cloud: ArrayLike, min_points: int = 10, name: str = "cloud") -> np.ndarray:
    """(N,3) float64 points without NaN/Inf/zero rows; ValueError when empty or fewer than min_points remain."""
    pts = as_points(cloud)
    if len(pts) == 0:
        raise ValueError(f"{name} is empty")
    valid = finite_points(pts)
    if len(valid) < len(pts):
        log.debug("%s: dropped %d invalid rows (NaN/Inf/zero)", name, len(pts) - len(valid))
    if len(valid) < min_points:
        raise ValueError(f"{name} has {len(valid)} valid points (of {len(pts)}); at least {min_points} are needed")
    return valid


def estimate_normals(points: np.ndarray, radius: float, max_nn: int) -> np.ndarray:
    """Unit normals by PCA over a hybrid radius/KNN neighbourhood (Open3D), oriented towards the origin."""
    pcd = to_o3d(points)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    normals = np.asarray(pcd.normals, dtype=np.float64)
    if len(normals) != len(points):  # Open3D leaves normals empty on degenerate input
        normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    # deterministic sign: towards the sensor origin of the cloud's frame
    flip = np.einsum("ij,ij->i", normals, points) > 0.0
    normals[flip] *= -1.0
    return normals


def voxel_downsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Voxel-grid centroids (Open3D); the points themselves when voxel_size <= 0."""
    if voxel_size <= 0.0:
        return points
    down = to_o3d(points).voxel_down_sample(voxel_size)
    return np.asarray(down.points, dtype=np.float64)


def isopycnic_sample(
    cloud: ArrayLike,
    voxel_size: float = 0.05,
    normal_radius_factor: float = 2.0,
    normal_max_nn: int = 30,
    min_points: int = 10,
    name: str = "cloud",
) -> Cloud:
    """Validate, voxel down-sample at voxel_size and attach normals: the K^ / L^ sets of the paper."""
    if not np.isfinite(voxel_size) or voxel_size < 0.0:
        raise ValueError(f"voxel_size must be a finite non-negative number, got {voxel_size}")
    pts = clean_points(cloud, min_points=min_points, name=name)
    down = voxel_downsample(pts, voxel_size)
    if len(down) < min_points:
        raise ValueError(f"{name} has {len(down)} points after {voxel_size} m voxel sampling; need {min_points}")
    radius = normal_radius_factor * (voxel_size if voxel_size > 0 else _spacing(down))
    normals = estimate_normals(down, radius, normal_max_nn)
    return Cloud(points=down, normals=normals)


def filter_source(cloud: Cloud, config: "RegistrationConfig") -> Cloud:  # noqa: F821
    """Cross-modality source filter: range cap (sensor at the origin) and statistical outlier removal, per config."""
    keep = np.ones(len(cloud.points), dtype=bool)
    if config.source_max_range_m > 0.0:
        keep &= np.linalg.norm(cloud.points, axis=1) <= config.source_max_range_m
    if config.source_outlier_filter and keep.sum() > config.outlier_nb_neighbors:
        idx = np.flatnonzero(keep)
        _, inl = to_o3d(cloud.points[idx]).remove_statistical_outlier(config.outlier_nb_neighbors, config.outlier_std_ratio)
        keep = np.zeros_like(keep)
        keep[idx[np.asarray(inl, dtype=np.int64)]] = True
    if keep.sum() < config.min_points:
        log.debug("source filter would leave %d points; keeping the unfiltered source", int(keep.sum()))
        return cloud
    return Cloud(points=cloud.points[keep], normals=cloud.normals[keep])


def coarser(cloud: Cloud, config: "RegistrationConfig") -> Cloud:  # noqa: F821
    """The cloud on the FF stage's grid (config.feature_voxel_m), with normals at that scale; itself when 0."""
    if config.feature_voxel_m <= config.voxel_size:
        return cloud
    return isopycnic_sample(cloud.points, config.feature_voxel_m, config.normal_radius_factor, config.normal_max_nn,
                            config.min_points, "feature grid")


def sample_for(cloud: ArrayLike | Cloud, config: "RegistrationConfig", name: str = "cloud") -> Cloud:  # noqa: F821
    """Isopycnic sampling with a RegistrationConfig; an already sampled Cloud passes through unchanged."""
    if isinstance(cloud, Cloud):
        return cloud
    return isopycnic_sample(
        cloud, config.voxel_size, config.normal_radius_factor, config.normal_max_nn, config.min_points, name
    )


def _spacing(points: np.ndarray) -> float:
    """Median nearest-neighbour distance (used when no voxel size is given)."""
    d = np.asarray(to_o3d(points).compute_nearest_neighbor_distance())
    return float(np.median(d)) if len(d) else 1.0
