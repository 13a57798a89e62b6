"""FPFH feature backend (Open3D): 33-bin fast point feature histograms on the isopycnic points."""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from ..geometry import to_o3d
from .base import Cloud, Features

log = logging.getLogger(__name__)


def compute_fpfh(cloud: Cloud, radius: float, max_nn: int, indices: np.ndarray | None = None) -> np.ndarray:
    """(N,33) float64 FPFH descriptors of a cloud with normals; with indices, (len(indices),33) of those points only
    (their neighbourhoods still span the whole cloud)."""
    pcd = to_o3d(cloud.points, cloud.normals)
    search = o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn)
    if indices is None:
        feat = o3d.pipelines.registration.compute_fpfh_feature(pcd, search)
    else:
        subset = np.asarray(indices, dtype=np.int64).tolist()
        feat = o3d.pipelines.registration.compute_fpfh_feature(pcd, search, subset)
    return np.asarray(feat.data, dtype=np.float64).T.copy()


@dataclass
class FPFHBackend:
    """Describes each cloud independently with FPFH at radius = radius_factor * voxel_size; with extra_factors,
    multi-scale: one unit-length 33-bin block per radius, concatenated."""

    voxel_size: float = 0.05
    radius_factor: float = 5.0
    max_nn: int = 100
    extra_factors: tuple[float, ...] = ()
    name: str = "fpfh"

    @classmethod
    def from_config(cls, config: "RegistrationConfig") -> "FPFHBackend":  # noqa: F821
        """Backend with the FPFH settings of a RegistrationConfig."""
        return cls(voxel_size=config.voxel_size, radius_factor=config.fpfh_radius_factor, max_nn=config.fpfh_max_nn,
                   extra_factors=tuple(config.fpfh_extra_radius_factors))

    def describe(self, cloud: Cloud, indices: np.ndarray | None = None) -> Features:
        """Per-point FPFH features of one cloud (of the points at indices only, when given)."""
        points = cloud.points if indices is None else cloud.points[indices]
        if not self.extra_factors:
            return Features(points=points, descriptors=compute_fpfh(cloud, self.radius_factor * self.voxel_size,
                                                                    self.max_nn, indices))
        blocks = [compute_fpfh(cloud, f * self.voxel_size, self.max_nn, indices)
                  for f in (self.radius_factor, *self.extra_factors)]
        unit = [b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12) for b in blocks]
        return Features(points=points, descriptors=np.hstack(unit))

    def describe_pair(self, source: Cloud, target: Cloud) -> tuple[Features, Features]:
        """Return (source features, target features); FPFH needs no cross-cloud context."""
        return self.describe(source), self.describe(target)
