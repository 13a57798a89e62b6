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


def estimate_normals(points: np.ndarray, radius: float, max_nn: int, viewpoint: np.ndarray | None = None) -> np.ndarray:
    """Unit normals by PCA over a hybrid radius/KNN neighbourhood (Open3D), oriented towards viewpoint (the sensor;
    default the frame's origin), as PCL's NormalEstimation does with its view point."""
    pcd = to_o3d(points)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    normals = np.asarray(pcd.normals, dtype=np.float64)
    if len(normals) != len(points):  # Open3D leaves normals empty on degenerate input
        normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    # deterministic sign: towards the sensor. FPFH depends on it, so a cloud moved away from its sensor's frame
    # needs its viewpoint, else its normals disagree with the other cloud's (BENCHMARKS.md, "Normals towards the sensor")
    view = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64).reshape(3)
    flip = np.einsum("ij,ij->i", normals, points - view) > 0.0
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
    viewpoint: np.ndarray | None = None,
) -> Cloud:
    """Validate, voxel down-sample at voxel_size and attach normals: the K^ / L^ sets of the paper."""
    if not np.isfinite(voxel_size) or voxel_size < 0.0:
        raise ValueError(f"voxel_size must be a finite non-negative number, got {voxel_size}")
    viewpoint = _viewpoint(viewpoint, name)
    pts = clean_points(cloud, min_points=min_points, name=name)
    down = voxel_downsample(pts, voxel_size)
    if len(down) < min_points:
        raise ValueError(f"{name} has {len(down)} points after {voxel_size} m voxel sampling; need {min_points}")
    radius = normal_radius_factor * (voxel_size if voxel_size > 0 else _spacing(down))
    normals = estimate_normals(down, radius, normal_max_nn, viewpoint)
    return Cloud(points=down, normals=normals, viewpoint=viewpoint)


def filter_source(cloud: Cloud, config: "RegistrationConfig") -> Cloud:  # noqa: F821
    """Cross-modality source filter: range cap (from the cloud's viewpoint) and statistical outlier removal."""
    keep = np.ones(len(cloud.points), dtype=bool)
    if config.source_max_range_m > 0.0:
        keep &= np.linalg.norm(cloud.points - cloud.sensor(), axis=1) <= config.source_max_range_m
    if config.source_outlier_filter and keep.sum() > config.outlier_nb_neighbors:
        idx = np.flatnonzero(keep)
        _, inl = to_o3d(cloud.points[idx]).remove_statistical_outlier(config.outlier_nb_neighbors, config.outlier_std_ratio)
        keep = np.zeros_like(keep)
        keep[idx[np.asarray(inl, dtype=np.int64)]] = True
    if keep.sum() < config.min_points:
        log.debug("source filter would leave %d points; keeping the unfiltered source", int(keep.sum()))
        return cloud
    return cloud.subset(keep)


def coarser(cloud: Cloud, config: "RegistrationConfig") -> Cloud:  # noqa: F821
    """The cloud on the FF stage's grid (config.feature_voxel_m), with normals at that scale; itself when 0."""
    if config.feature_voxel_m <= config.voxel_size:
        return cloud
    return isopycnic_sample(cloud.points, config.feature_voxel_m, config.normal_radius_factor, config.normal_max_nn,
                            config.min_points, "feature grid", cloud.viewpoint)


def sample_for(cloud: ArrayLike | Cloud, config: "RegistrationConfig", name: str = "cloud",  # noqa: F821
               viewpoint: np.ndarray | None = None) -> Cloud:
    """Isopycnic sampling with a RegistrationConfig, normals towards viewpoint (default the frame's origin); an
    already sampled Cloud passes through unchanged."""
    if isinstance(cloud, Cloud):
        return cloud
    return isopycnic_sample(
        cloud, config.voxel_size, config.normal_radius_factor, config.normal_max_nn, config.min_points, name, viewpoint
    )


def _viewpoint(viewpoint: np.ndarray | None, name: str) -> np.ndarray | None:
    """viewpoint as a finite (3,) float64 array (None stays None); ValueError otherwise."""
    if viewpoint is None:
        return None
    v = np.asarray(viewpoint, dtype=np.float64)
    if v.size != 3 or not np.isfinite(v).all():
        raise ValueError(f"{name} viewpoint must be 3 finite numbers, got {viewpoint!r}")
    return v.reshape(3)


def _spacing(points: np.ndarray) -> float:
    """Median nearest-neighbour distance (used when no voxel size is given)."""
    d = np.asarray(to_o3d(points).compute_nearest_neighbor_distance())
    return float(np.median(d)) if len(d) else 1.0
