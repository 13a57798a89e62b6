"""Global registration backends: FF-LOGO (`fflogo_core.register`) and a coarse FPFH+RANSAC used to rank map crops."""
from __future__ import annotations

import logging
from typing import Callable

import numpy as np
import open3d as o3d

from ..config import RegistrationConfig
from ..features.base import Cloud
from ..features.fpfh import compute_fpfh
from ..geometry import to_o3d

log = logging.getLogger(__name__)
_reg = o3d.pipelines.registration

# (source points, target points) -> 4x4 transform mapping source onto target
RegisterFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def ff_logo_register_fn(config: RegistrationConfig,
                        viewpoints: tuple[np.ndarray, np.ndarray] | None = None) -> RegisterFn:
    """FF-LOGO from fflogo_core.pipeline with config, normals towards the (source, target) viewpoints when given;
    ImportError when the pipeline is not available."""
    from ..pipeline import register  # noqa: PLC0415 - optional until the pipeline lands

    vs, vt = viewpoints if viewpoints is not None else (None, None)

    def run(source: np.ndarray, target: np.ndarray) -> np.ndarray:
        """T source -> target by FF-LOGO."""
        res = register(source, target, config, source_viewpoint=vs, target_viewpoint=vt)
        return np.asarray(res.transformation, dtype=np.float64)

    return run


def fpfh_ransac_register_fn(config: RegistrationConfig) -> RegisterFn:
    """Open3D FPFH + RANSAC at config.voxel_size: the stand-in when the FF-LOGO pipeline is missing."""

    def run(source: np.ndarray, target: np.ndarray) -> np.ndarray:
        """T source -> target by FPFH feature matching and RANSAC."""
        src = describe(source, config.voxel_size)
        tgt = describe(target, config.voxel_size)
        return ransac_on_features(src, tgt, config.coarse_inlier_factor * config.voxel_size, seed=config.seed)

    return run


def default_register_fn(config: RegistrationConfig,
                        viewpoints: tuple[np.ndarray, np.ndarray] | None = None) -> RegisterFn:
    """FF-LOGO (normals towards viewpoints) when importable, else FPFH + RANSAC (logged once)."""
    try:
        return ff_logo_register_fn(config, viewpoints)
    except ImportError as exc:
        log.warning("fflogo_core.pipeline unavailable (%s); global localization uses FPFH+RANSAC", exc)
        return fpfh_ransac_register_fn(config)


class DescribedCloud:
    """Points, normals and FPFH descriptors at one voxel size (Open3D objects cached for RANSAC)."""

    def __init__(self, points: np.ndarray, normals: np.ndarray, fpfh: np.ndarray) -> None:
        """Keep the arrays; build the Open3D cloud and feature lazily per subset."""
        self.points, self.normals, self.fpfh = points, normals, fpfh

    def subset(self, idx: np.ndarray) -> "DescribedCloud":
        """The described points at idx."""
        return DescribedCloud(self.points[idx], self.normals[idx], self.fpfh[idx])

    def o3d(self) -> tuple[o3d.geometry.PointCloud, _reg.Feature]:
        """Open3D cloud and Feature of this set."""
        feat = _reg.Feature()
        feat.data = np.ascontiguousarray(self.fpfh.T)
        return to_o3d(self.points, self.normals), feat


def describe(points: np.ndarray, voxel: float, normals: np.ndarray | None = None) -> DescribedCloud:
    """Voxelise (unless normals are given for already-sampled points), estimate normals and FPFH at voxel."""
    if normals is None:
        pcd = to_o3d(points).voxel_down_sample(voxel)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel, max_nn=30))
        points, normals = np.asarray(pcd.points).copy(), np.asarray(pcd.normals).copy()
    fpfh = compute_fpfh(Cloud(points, normals), radius=5.0 * voxel, max_nn=100)
    return DescribedCloud(points, normals, fpfh)


def ransac_on_features(
    source: DescribedCloud, target: DescribedCloud, distance: float, max_iterations: int = 50_000, seed: int = 0
) -> np.ndarray:
    """Open3D feature-matching RANSAC (3-point, edge-length and distance checkers) source -> target."""
    if len(source.points) < 3 or len(target.points) < 3:
        return np.eye(4)
    o3d.utility.random.seed(int(seed))
    src_pcd, src_feat = source.o3d()
    tgt_pcd, tgt_feat = target.o3d()
    res = _reg.registration_ransac_based_on_feature_matching(
        src_pcd, tgt_pcd, src_feat, tgt_feat, False, distance,
        _reg.TransformationEstimationPointToPoint(False), 3,
        [_reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), _reg.CorrespondenceCheckerBasedOnDistance(distance)],
        _reg.RANSACConvergenceCriteria(max_iterations, 0.999),
    )
    return np.asarray(res.transformation, dtype=np.float64).copy()
