"""LOGO refinement for tracking, run on the localizer's prebuilt map (KD-tree and normals built once at start-up).

The paper's LOGO from the motion prediction: FPS key regions of the frame (patches within 1.5 x d(p,S)_max), one
weighted point-to-plane ICP per patch against the map, each key point moved by its own transform, one Kabsch fit.
The same checks as the registration pipeline's LOGO guard the paper's open cases: patches with few points, patches
whose point-to-plane normal matrix is degenerate (a single plane), patches whose ICP moves far from the prediction.
With fewer than 3 usable patches the whole frame is aligned at once (GO).
"""
from __future__ import annotations

import logging

import numpy as np

from ..config import RegistrationConfig
from ..fusion import fuse_local_transforms
from ..keyregions import key_regions
from ..refine import delta_from, point_to_plane_eig_ratio
from ..geometry import transform_points
from .alignment import FramePoints, icp_point_to_plane, icp_point_to_plane_batch
from .map import LocalizationMap

log = logging.getLogger(__name__)


def _patch_check(lmap: LocalizationMap, patch: FramePoints, T: np.ndarray, max_distance: float) -> tuple[float, float]:
    """(inlier share, eigen ratio of the point-to-plane normal matrix) of a patch aligned by T."""
    q = transform_points(T, patch.points)
    dist, idx = lmap.nearest(q, max_distance)
    ok = np.isfinite(dist)
    if ok.sum() < 6:
        return float(ok.mean()), 0.0
    return float(ok.mean()), point_to_plane_eig_ratio(q[ok], lmap.normals[idx[ok]])


def logo_track(
    lmap: LocalizationMap,
    frame: FramePoints,
    init: np.ndarray,
    reg: RegistrationConfig,
    max_distance: float,
    max_iterations: int,
    kernel_scale: float | None,
    min_step: float,
    patch_points: int = 0,
) -> tuple[np.ndarray, str]:
    """LOGO from init against the map; returns (T_map_base, method) with method 'logo' or 'logo->go'. patch_points > 0
    caps each patch's ICP to that many of its points (fixed-seed draw; the weights still count the whole patch)."""
    regions = key_regions(frame.points, reg.num_keypoints, reg.patch_radius_factor)
    keypoints, transforms, weights = [], [], []
    rng = np.random.default_rng(0)
    usable, patches = [], []
    for k, full in zip(regions.keypoint_idx, regions.patches):
        if reg.min_patch_check and len(full) < reg.min_patch_points:
            continue
        idx = np.sort(rng.choice(full, patch_points, replace=False)) if 0 < patch_points < len(full) else full
        usable.append((k, full))
        patches.append(FramePoints(frame.points[idx], frame.weights[idx]))
    solved = icp_point_to_plane_batch(lmap, patches, init, max_distance, max_iterations, kernel_scale, min_step)
    for (k, full), patch, T in zip(usable, patches, solved):
        fitness, ratio = _patch_check(lmap, patch, T, max_distance)
        # fitness weighting counts inliers here: a 30-point rim patch must not outvote the 1500-point centre patch
        weight = fitness * len(full) if reg.patch_weighting == "fitness" else 1.0
        if reg.degeneracy_check and ratio < reg.degeneracy_eig_ratio:
            weight = 0.0 if reg.degeneracy_action == "drop" else weight * ratio / reg.degeneracy_eig_ratio
        if reg.divergence_check and weight > 0.0:
            rot, disp = delta_from(T, init, frame.points[k])
            if rot > reg.divergence_max_rotation_deg or disp > reg.divergence_max_translation_m:
                weight = 0.0
        if weight > 0.0:
            keypoints.append(frame.points[k])
            transforms.append(T)
            weights.append(weight)
    if len(keypoints) >= 3:
        T = fuse_local_transforms(np.array(keypoints), np.array(transforms), np.array(weights))
        if reg.logo_polish:  # as the pipeline's LOGO: the fused pose, polished on the whole frame
            return icp_point_to_plane(lmap, frame, T, max_distance, max_iterations, kernel_scale, min_step), "logo"
        return T, "logo"
    log.debug("LOGO tracking: %d usable patches; aligning the whole frame", len(keypoints))
    return icp_point_to_plane(lmap, frame, init, max_distance, max_iterations, kernel_scale, min_step), "logo->go"
