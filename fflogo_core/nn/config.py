"""Configurations of the learned FF network: preprocessing, model and training (dataclasses)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class PrepareConfig:
    """Rotation-invariant preprocessing: fine neighbourhoods, superpoint spacing, angle neighbours."""

    voxel_size: float = 0.1  # the pipeline's FF grid (RegistrationConfig.feature_voxel_size)
    knn: int = 16  # fine neighbours per point (masked beyond radius)
    radius_factor: float = 5.0  # neighbourhood radius = radius_factor * voxel_size
    superpoint_spacing_factor: float = 6.0  # FPS stops when every point is within spacing of a superpoint
    max_superpoints: int = 256
    angle_k: int = 3  # k nearest superpoints of the triplet-angle embedding
    fpfh: bool = True  # FPFH (radius fpfh_radius_factor * voxel) as an extra local input
    fpfh_radius_factor: float = 5.0  # the FPFH backend's radius: the first 33 input channels
    fpfh_extra_radius_factors: tuple[float, ...] = (3.0, 8.0)  # more FPFH radii appended (multi-scale input)
    fpfh_max_nn: int = 100
    frontend: bool = True  # training clouds pass the pipeline's front end (range cap, outlier filter, FF grid)
    max_points: int = 6000  # training crop per cloud (CPU budget); inference takes whole clouds

    @property
    def radius(self) -> float:
        """Fine neighbourhood radius in metres."""
        return self.radius_factor * self.voxel_size

    @property
    def fpfh_radius_factors(self) -> tuple[float, ...]:
        """Every FPFH radius of the input, as factors of voxel_size, in channel order."""
        return (self.fpfh_radius_factor, *self.fpfh_extra_radius_factors)

    @property
    def superpoint_spacing(self) -> float:
        """Superpoint spacing in metres."""
        return self.superpoint_spacing_factor * self.voxel_size


@dataclass
class ModelConfig:
    """Network sizes and the geometric structure embedding's scales (GeoTransformer's, scaled down)."""

    local_dim: int = 64
    fpfh_dim: int = 99  # 33 per FPFH radius of PrepareConfig.fpfh_radius_factors; 0: point-pair features only
    fpfh_skip: bool = True  # fine descriptor = [unit FPFH, s * unit learned feature], s learned (FPFH-like at s -> 0)
    skip_scale_init: float = 0.3
    hidden: int = 64
    embed_dim: int = 32  # d_t of the sinusoidal distance/angle embeddings
    out_dim: int = 64
    heads: int = 4
    blocks: int = 3  # each block = geometric self-attention + cross-attention
    sigma_d: float = 0.2  # metres
    sigma_a_deg: float = 15.0


@dataclass
class LossConfig:
    """Overlap-aware circle loss on superpoints plus a circle loss on fine points (GeoTransformer's margins)."""

    positive_overlap: float = 0.1
    positive_margin: float = 0.1
    negative_margin: float = 1.4
    positive_optimal: float = 0.1
    negative_optimal: float = 1.4
    log_scale: float = 24.0
    fine_positive_factor: float = 2.0  # x voxel: fine positives closer than this under the ground truth
    fine_negative_factor: float = 4.0  # x voxel: fine negatives farther than this
    fine_anchors: int = 512
    fine_weight: float = 1.0
    overlap_radius_factor: float = 2.0  # x voxel: point-to-point overlap radius of superpoint patches
