"""Refinement from T_c: LOGO (per-patch point-to-plane ICP against L~, then global fusion) and GO (one global ICP)."""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from .depth_bias import fit_depth_bias
from .features.base import Cloud
from .fusion import fuse_local_transforms
from .geometry import invert, knn_search, rotation_error_deg, to_o3d, transform_points
from .keyregions import KeyRegions, key_regions
from .verify import select_hypothesis

log = logging.getLogger(__name__)


@dataclass
class IcpResult:
    """One point-to-plane ICP run: transform, Open3D fitness / inlier RMSE and the correspondences (src, tgt)."""

    transformation: np.ndarray
    fitness: float
    inlier_rmse: float
    correspondences: np.ndarray  # (K,2) int


@dataclass
class PatchResult:
    """LOGO outcome for one key region; status is ok, few_points, low_overlap, degenerate or diverged."""

    keypoint: np.ndarray
    num_points: int
    num_matches: int
    fitness: float
    inlier_rmse: float
    eig_ratio: float
    transformation: np.ndarray
    status: str
    weight: float


@dataclass
class RefineResult:
    """Refined transform with how it was obtained (logo, go, coarse, or a fallback chain like logo->go)."""

    transformation: np.ndarray
    method: str
    patches: list[PatchResult] = field(default_factory=list)
    depth_bias: float = 0.0  # the fitted depth bias kappa (1/m; refine_depth_bias), 0 when none was used


def icp_point_to_plane(
    source_points: np.ndarray,
    target: o3d.geometry.PointCloud,
    T_init: np.ndarray,
    max_distance: float,
    max_iterations: int = 30,
    relative_fitness: float = 1e-6,
    relative_rmse: float = 1e-6,
    kernel: str = "none",
    kernel_scale: float = 0.05,
    anneal_stages: int = 1,
) -> IcpResult:
    """Open3D point-to-plane ICP of source points against a target PointCloud with normals, from T_init.

    With a robust kernel and anneal_stages > 1 the kernel scale shrinks geometrically from max_distance to
    kernel_scale over the stages (iterations split between them), so a start a few cm off still converges.
    """
    src = to_o3d(source_points)
    T = np.asarray(T_init, dtype=np.float64)
    stages = max(1, int(anneal_stages)) if kernel != "none" else 1
    scales = np.geomspace(max(max_distance, kernel_scale), kernel_scale, stages) if stages > 1 else [kernel_scale]
    iters = max(5, int(np.ceil(max_iterations / stages)))
    for scale in scales:
        criteria = o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness, relative_rmse, iters)
        res = o3d.pipelines.registration.registration_icp(
            src, target, max_distance, T,
            o3d.pipelines.registration.TransformationEstimationPointToPlane(_robust_kernel(kernel, float(scale))),
            criteria,
        )
        T = np.asarray(res.transformation, dtype=np.float64)
    corr = np.asarray(res.correspondence_set, dtype=np.int64).reshape(-1, 2)
    return IcpResult(np.asarray(res.transformation, dtype=np.float64).copy(), float(res.fitness), float(res.inlier_rmse), corr)


def _robust_kernel(kernel: str, scale: float) -> o3d.pipelines.registration.RobustKernel:
    """Open3D robust loss for ICP residuals: none (L2), tukey, huber or cauchy with the given scale (m)."""
    reg = o3d.pipelines.registration
    kinds = {"none": lambda: reg.L2Loss(), "tukey": lambda: reg.TukeyLoss(k=scale),
             "huber": lambda: reg.HuberLoss(k=scale), "cauchy": lambda: reg.CauchyLoss(k=scale)}
    if kernel not in kinds:
        raise ValueError(f"unknown ICP kernel {kernel!r}; use one of {sorted(kinds)}")
    return kinds[kernel]()


def point_to_plane_eig_ratio(points: np.ndarray, normals: np.ndarray) -> float:
    """lambda_min / lambda_max of the 6x6 point-to-plane normal matrix (points centred, scaled to unit extent).

    A patch on a single plane leaves in-plane translation and rotation about the normal unconstrained: ratio ~ 0.
    """
    if len(points) < 6:
        return 0.0
    c = points - points.mean(axis=0)
    scale = max(float(np.sqrt((c**2).sum(axis=1).mean())), 1e-9)
    J = np.hstack([np.cross(c / scale, normals), normals])
    eig = np.linalg.eigvalsh(J.T @ J)
    return float(max(eig[0], 0.0) / max(eig[-1], 1e-12))


def delta_from(T: np.ndarray, T_ref: np.ndarray, pivot: np.ndarray) -> tuple[float, float]:
    """(rotation deg, displacement m of pivot) of T relative to T_ref."""
    D = T @ invert(T_ref)
    moved = transform_points(T, pivot[None])[0] - transform_points(T_ref, pivot[None])[0]
    return rotation_error_deg(D[:3, :3], np.eye(3)), float(np.linalg.norm(moved))


def _icp_args(config: "RegistrationConfig") -> dict:  # noqa: F821
    """ICP keyword arguments from a RegistrationConfig."""
    return dict(
        max_distance=config.icp_max_distance_factor * config.voxel_size,
        max_iterations=config.icp_max_iterations,
        relative_fitness=config.icp_relative_fitness,
        relative_rmse=config.icp_relative_rmse,
        kernel=config.icp_kernel,
        kernel_scale=config.icp_kernel_factor * config.voxel_size,
        anneal_stages=config.icp_anneal_stages,
    )


def refine_go(source: Cloud, target: Cloud, T_init: np.ndarray, config: "RegistrationConfig") -> RefineResult:  # noqa: F821
    """GO: one global point-to-plane ICP of all of K^ against L~ from T_init; with config.depth_bias_mode "near", a
    second pass on the near points (go_near_pass). ("disparity" runs after refinement, on all of L^: refine_depth_bias.)"""
    tgt = to_o3d(target.points, target.normals)
    full = icp_point_to_plane(source.points, tgt, T_init, **_icp_args(config))
    if config.depth_bias_mode == "near":
        return RefineResult(go_near_pass(source, target, tgt, full, config), "go")
    return RefineResult(full.transformation, "go")


def refine_depth_bias(source: Cloud, target: Cloud, refined: RefineResult, config: "RegistrationConfig") -> RefineResult:  # noqa: F821
    """The refined pose refitted with the source's range-proportional depth error (depth_bias.py) against all of the
    target, when config.depth_bias_mode is "disparity" and refinement ran; else refined unchanged."""
    if config.depth_bias_mode != "disparity" or config.refine == "none":
        return refined
    fit = fit_depth_bias(
        source, target, refined.transformation, config.icp_max_distance_factor * config.voxel_size,
        config.icp_kernel_factor * config.voxel_size, config.depth_bias_iterations, config.icp_anneal_stages,
        config.depth_bias_min_observability, config.depth_bias_max_error, config.go_min_bias_factor * config.voxel_size,
        noise_range=config.depth_bias_noise_range_m)
    if not fit.used:
        return refined
    return RefineResult(fit.transformation, refined.method + "+bias", refined.patches, fit.kappa)


def go_near_pass(source: Cloud, target: Cloud, tgt: o3d.geometry.PointCloud, full: IcpResult,
                 config: "RegistrationConfig") -> np.ndarray:  # noqa: F821
    """With config.go_max_range, a second ICP from the full pass's pose of the source's near points (go_near_points),
    kept when the far points it leaves out read too far or too near along their rays (range_bias); else the full pass."""
    near = go_near_points(source, target, full, config)
    if near is None:
        return full.transformation
    T = icp_point_to_plane(source.points[near], tgt, full.transformation, **_icp_args(config)).transformation
    bias = range_bias(source.points[~near], source.sensor(), target, T, config.icp_max_distance_factor * config.voxel_size)
    if abs(bias) < config.go_min_bias_factor * config.voxel_size:
        log.debug("GO near pass: far points' range bias %.3f m; keeping the full pass", bias)
        return full.transformation
    log.debug("GO near pass kept: far points' range bias %.3f m", bias)
    return T


def range_bias(points: np.ndarray, viewpoint: np.ndarray, target: Cloud, T: np.ndarray, max_distance: float) -> float:
    """Median signed distance (m) that source points moved by T must travel along their rays from the viewpoint to
    reach the target's plane at their nearest target point (within max_distance; grazing rays left out): > 0 when
    they read too near, < 0 too far; 0 when none qualifies."""
    if len(points) == 0 or len(target.points) == 0:
        return 0.0
    moved = transform_points(T, points)
    origin = transform_points(T, viewpoint[None])[0]
    idx, dist = (a[:, 0] for a in knn_search(target.points, moved, 1))
    rays = moved - origin
    rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-12)
    n = target.normals[idx]
    cos = np.einsum("ij,ij->i", n, rays)
    ok = (dist < max_distance) & (np.abs(cos) > 0.3)
    if not ok.any():
        return 0.0
    along = np.einsum("ij,ij->i", n[ok], target.points[idx[ok]] - moved[ok]) / cos[ok]
    return float(np.median(along))


def go_near_points(source: Cloud, target: Cloud, full: IcpResult, config: "RegistrationConfig") -> np.ndarray | None:  # noqa: F821
    """GO's near pass: a mask of the source points within the smallest range of go_range_steps x go_max_range from the
    viewpoint whose matches in the full pass (at least go_min_points) constrain every degree of freedom (point-to-plane
    eigenvalue ratio >= degeneracy_eig_ratio; a road alone does not); None when none does, when go_max_range is 0,
    or when every point is that near."""
    limit = config.go_max_range_m
    corr = full.correspondences
    if limit <= 0.0 or len(corr) < 6:
        return None
    dist = np.linalg.norm(source.points - source.sensor(), axis=1)
    matched = transform_points(full.transformation, source.points[corr[:, 0]])
    for step in sorted(config.go_range_steps):
        near = dist <= step * limit
        if near.all():
            return None
        sel = near[corr[:, 0]]
        if sel.sum() >= config.go_min_points and point_to_plane_eig_ratio(
                matched[sel], target.normals[corr[sel, 1]]) >= config.degeneracy_eig_ratio:
            log.debug("GO near pass: %d of %d source points within %.1f m", int(near.sum()), len(near), step * limit)
            return near
    return None


def refine_patch(
    source: Cloud, patch: np.ndarray, keypoint: np.ndarray, tgt_pcd: o3d.geometry.PointCloud, tgt_normals: np.ndarray,
    T_init: np.ndarray, config: "RegistrationConfig",  # noqa: F821
) -> PatchResult:
    """Point-to-plane ICP of one key region, then the few-points / degeneracy / divergence checks."""
    if config.patch_max_points > 0 and len(patch) > config.patch_max_points:
        patch = patch[np.linspace(0, len(patch) - 1, config.patch_max_points).astype(np.int64)]
    pts = source.points[patch]
    if config.min_patch_check and len(pts) < config.min_patch_points:
        return PatchResult(keypoint, len(pts), 0, 0.0, 0.0, 0.0, T_init.copy(), "few_points", 0.0)
    res = icp_point_to_plane(pts, tgt_pcd, T_init, **_icp_args(config))
    n_match = len(res.correspondences)
    status, weight = "ok", 1.0
    ratio = 0.0
    if n_match >= 6:
        moved = transform_points(res.transformation, pts[res.correspondences[:, 0]])
        ratio = point_to_plane_eig_ratio(moved, tgt_normals[res.correspondences[:, 1]])
    if config.min_patch_check and n_match < config.min_patch_points:
        status, weight = "few_points", 0.0
    elif config.min_patch_fitness > 0.0 and res.fitness < config.min_patch_fitness:
        status, weight = "low_overlap", 0.0
    elif config.degeneracy_check and ratio < config.degeneracy_eig_ratio:
        status = "degenerate"
        weight = 0.0 if config.degeneracy_action == "drop" else ratio / config.degeneracy_eig_ratio
    if config.divergence_check and weight > 0.0:
        rot, disp = delta_from(res.transformation, T_init, keypoint)
        if rot > config.divergence_max_rotation_deg or disp > config.divergence_max_translation_m:
            status, weight = "diverged", 0.0
    if config.patch_weighting == "fitness":
        weight *= res.fitness
    return PatchResult(keypoint, len(pts), n_match, res.fitness, res.inlier_rmse, ratio, res.transformation, status, weight)


def fitness_of(source: Cloud, target: Cloud, T: np.ndarray, distance: float) -> tuple[float, float]:
    """(fitness, inlier RMSE) of T: share of source points with a target point within distance, and their RMSE."""
    res = o3d.pipelines.registration.evaluate_registration(to_o3d(source.points), to_o3d(target.points), distance, T)
    return float(res.fitness), float(res.inlier_rmse)


def refine_logo(
    source: Cloud, target: Cloud, T_init: np.ndarray, config: "RegistrationConfig",  # noqa: F821
    score_target: Cloud | None = None, score_source: Cloud | None = None, patch_target: Cloud | None = None,
) -> RefineResult:
    """LOGO: n FPS key regions of K^, point-to-plane ICP of each against L~ from T_init, fusion of the key points.

    patch_target (default target) is what the patches register against, per config.logo_patch_target; GO passes use
    target.

    With config.logo_select the fused T_f competes with every converged patch's own T_key,n (local hypotheses) on
    global fitness of score_source (default source) against score_target (L^; default target) and the best one
    wins; logo_polish adds a GO pass. With config.logo_guard_loss > 0 a GO pass (the polish, or the fallback) that
    scores below (1 - logo_guard_loss) x the pose it started from is undone.
    """
    regions = key_regions(source.points, config.num_keypoints, config.patch_radius_factor)
    mode = config.logo_patch_target
    patches = _patches(source, regions, patch_target if mode == "all" and patch_target is not None else target,
                       T_init, config)
    usable = [p for p in patches if p.weight > 0.0]
    if len(usable) < 3 and mode == "fallback" and patch_target is not None and patch_target is not target:
        log.debug("LOGO: %d usable patches against L~; the patches again against L^", len(usable))
        patches = _patches(source, regions, patch_target, T_init, config)
        usable = [p for p in patches if p.weight > 0.0]
    log.debug("LOGO patches: %s", [p.status for p in patches])
    candidates: list[np.ndarray] = []
    labels: list[str] = []
    if len(usable) >= 3:
        candidates.append(fuse_local_transforms(
            np.array([p.keypoint for p in usable]), np.array([p.transformation for p in usable]), np.array([p.weight for p in usable])
        ))
        labels.append("logo")
    if config.logo_select:
        local = [p.transformation for p in patches if p.status in _HYPOTHESIS_STATUSES]
        candidates += local
        labels += ["logo:patch"] * len(local)
    start = np.asarray(T_init, dtype=np.float64).copy()
    scored = (score_source or source, score_target or target)
    overlap = (source, score_target or target)  # the guard's plain fitness: all of K^ against L^
    if not candidates:
        log.info("LOGO: only %d usable patches of %d; falling back to %s", len(usable), len(patches), config.logo_fallback)
        if config.logo_fallback == "go":
            return _guarded_go(source, target, start, "logo->go", "logo->coarse", patches, overlap, config)
        return RefineResult(start, "logo->coarse", patches)
    best = 0
    if len(candidates) > 1:
        best, scores = select_hypothesis(*scored, candidates, config.fitness_distance_factor * config.voxel_size,
                                         config.hypothesis_normal_angle_deg)
        log.debug("LOGO hypotheses: %s -> %s", np.round(scores, 3).tolist(), labels[best])
    T, method = candidates[best], labels[best]
    if config.logo_polish:
        return _guarded_go(source, target, T, method + "+go", method, patches, overlap, config)
    return RefineResult(T, method, patches)


def _patches(source: Cloud, regions: KeyRegions, target: Cloud, T_init: np.ndarray, config: "RegistrationConfig",  # noqa: F821
             ) -> list[PatchResult]:
    """Each key region of source refined against target from T_init (refine_patch)."""
    tgt_pcd = to_o3d(target.points, target.normals)
    return [refine_patch(source, patch, source.points[k], tgt_pcd, target.normals, T_init, config)
            for k, patch in zip(regions.keypoint_idx, regions.patches)]


def _guarded_go(source: Cloud, target: Cloud, T: np.ndarray, method: str, kept_method: str,
                patches: list[PatchResult], overlap: tuple[Cloud, Cloud], config: "RegistrationConfig",  # noqa: F821
                ) -> RefineResult:
    """GO from T (labelled method); with config.logo_guard_loss > 0, T itself (kept_method) when GO's pose has a
    plain fitness of overlap's (source, target) below (1 - logo_guard_loss) x T's: a GO that slides along a weakly
    constrained direction loses the overlap."""
    T_go = refine_go(source, target, T, config).transformation
    if config.logo_guard_loss <= 0.0:
        return RefineResult(T_go, method, patches)
    scores = select_hypothesis(*overlap, [T_go, T], config.fitness_distance_factor * config.voxel_size)[1]
    if scores[0] < (1.0 - config.logo_guard_loss) * scores[1]:
        log.debug("LOGO: the GO pass has fitness %.3f against its start's %.3f; keeping the start", scores[0], scores[1])
        return RefineResult(np.asarray(T, dtype=np.float64).copy(), kept_method, patches)
    return RefineResult(T_go, method, patches)


# patch outcomes whose own transform is a local hypothesis for logo_select (the patch converged; it may have moved far)
_HYPOTHESIS_STATUSES = ("ok", "diverged")


def refine(
    source: Cloud, target: Cloud, T_init: np.ndarray, config: "RegistrationConfig",  # noqa: F821
    score_target: Cloud | None = None, score_source: Cloud | None = None, patch_target: Cloud | None = None,
) -> RefineResult:
    """Refine T_init with config.refine: logo, go, or none (returns T_init); score_* are LOGO's selection sets,
    patch_target its patches' other target (config.logo_patch_target)."""
    if config.refine == "logo":
        return refine_logo(source, target, T_init, config, score_target, score_source, patch_target)
    if config.refine == "go":
        return refine_go(source, target, T_init, config)
    if config.refine == "none":
        return RefineResult(np.asarray(T_init, dtype=np.float64).copy(), "none")
    raise ValueError(f"unknown refine {config.refine!r}; use 'logo', 'go' or 'none'")
