"""FF-LOGO pipeline: isopycnic sampling -> FF (features, mutual top-k, T_c, K~/L~) -> LOGO (or GO) -> T_f.

The feature-coupled target set L~ (the paper leaves it open; ours, `feature_coupled_target`):
    C_in = { target feature points q_j of correspondences (i, j) with ||T_c p_i - q_j|| < coarse_inlier_factor * voxel }
    L~   = { q in L^ : min_{c in C_in} ||q - c|| <= feature_coupled_factor * voxel }
i.e. the isopycnic target points within a few voxels of a correspondence that T_c explains. L~ = L^ (all target
points) when config.target_set == "all", when |C_in| < min_coupled_inliers, or when |L~| < min_coupled_points.
K~ is the source side of C_in (reported as a count); LOGO's patches come from all of K^, as in the paper.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import open3d as o3d

from .coarse import estimate_coarse, inlier_mask, structure_ranked
from .config import RegistrationConfig
from .depth_bias import corrected
from .features import FeatureBackend, backend_kinds, make_backend
from .features.base import Cloud, Features
from .geometry import ArrayLike, to_o3d
from .matching import mutual_topk
from .refine import RefineResult, fitness_of, refine, refine_depth_bias
from .sampling import coarser, filter_source, sample_for
from .verify import free_space_for, scoring_source, select_hypothesis

log = logging.getLogger(__name__)


@dataclass
class RegistrationResult:
    """Output of register(): T_f (source onto target), T_c, quality figures and seconds per stage."""

    transformation: np.ndarray
    coarse_transformation: np.ndarray
    fitness: float  # share of K^ points with an L^ point within fitness_distance_factor * voxel under T_f
    inlier_rmse: float  # RMSE of those inlier distances (m)
    num_correspondences: int
    timings: dict[str, float] = field(default_factory=dict)
    num_inliers: int = 0  # correspondences explained by T_c (|K~|)
    num_coupled_target: int = 0  # |L~|
    refine_method: str = "none"  # logo, go, none, or a fallback chain such as logo->go
    patch_status: list[str] = field(default_factory=list)
    hypothesis: int = 0  # rank of the coarse hypothesis the refined pose came from (0 = T_c)
    # the source's fitted depth bias kappa (1/m, 0 = none used): it read a point at range r at r (1 + kappa r), so
    # transformation maps the corrected source (depth_bias.corrected) onto the target; kappa x f x b = disparity offset (px)
    depth_bias: float = 0.0
    # the coarse stage's ranked candidates (best first), the ones refined, and what refinement made of each, in order
    coarse_hypotheses: list[np.ndarray] = field(default_factory=list)
    refined_from: list[np.ndarray] = field(default_factory=list)
    refined_hypotheses: list[np.ndarray] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view."""
        return {
            "transformation": np.asarray(self.transformation).tolist(),
            "coarse_transformation": np.asarray(self.coarse_transformation).tolist(),
            "fitness": self.fitness,
            "inlier_rmse": self.inlier_rmse,
            "num_correspondences": self.num_correspondences,
            "num_inliers": self.num_inliers,
            "num_coupled_target": self.num_coupled_target,
            "refine_method": self.refine_method,
            "patch_status": list(self.patch_status),
            "hypothesis": self.hypothesis,
            "depth_bias": self.depth_bias,
            "timings": dict(self.timings),
        }


def prepare(cloud: ArrayLike | Cloud, config: RegistrationConfig | None = None, name: str = "cloud",
            viewpoint: np.ndarray | None = None) -> Cloud:
    """Isopycnic sampling + normals towards viewpoint (K^ or L^); sample a static map once and pass the Cloud on."""
    return sample_for(cloud, config or RegistrationConfig(), name, viewpoint)


def feature_coupled_target(target: Cloud, inlier_points: np.ndarray, config: RegistrationConfig) -> Cloud:
    """L~: target points within feature_coupled_factor * voxel of an inlier correspondence (see module docstring)."""
    if config.target_set == "all" or len(inlier_points) < config.min_coupled_inliers:
        return target
    tree = o3d.geometry.KDTreeFlann(to_o3d(target.points))
    radius = config.feature_coupled_factor * config.voxel_size
    keep = np.zeros(len(target.points), dtype=bool)
    for c in np.asarray(inlier_points, dtype=np.float64):
        keep[np.asarray(tree.search_radius_vector_3d(c, radius)[1], dtype=np.int64)] = True
    if keep.sum() < config.min_coupled_points:
        log.debug("L~ has %d points (< %d); using all of L^", int(keep.sum()), config.min_coupled_points)
        return target
    return target.subset(keep)


def register(
    source: ArrayLike | Cloud,
    target: ArrayLike | Cloud,
    config: RegistrationConfig | None = None,
    backend: FeatureBackend | None = None,
    source_viewpoint: np.ndarray | None = None,
    target_viewpoint: np.ndarray | None = None,
) -> RegistrationResult:
    """Register source onto target with FF-LOGO; returns T_f mapping source points onto the target.

    A viewpoint is the sensor's position in its cloud's frame (default the origin: a cloud in its sensor's frame).
    Normals are oriented towards it and the source range cap is measured from it; pass it for a moved cloud. A
    prepared Cloud (prepare()) keeps the viewpoint it was sampled with."""
    cfg = config or RegistrationConfig()
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    K, L = _sample_pair(source, target, cfg, timings, source_viewpoint, target_viewpoint)
    if cfg.source_max_range_m > 0.0 or cfg.source_outlier_filter:
        t = time.perf_counter()
        K = filter_source(K, cfg)
        timings["source_filter"] = time.perf_counter() - t
    ff_cfg = cfg.at_feature_grid()
    t = time.perf_counter()
    K_f, L_f = coarser(K, cfg), coarser(L, cfg)
    backends = [backend] if backend is not None else [make_backend(replace(ff_cfg, features=kind))
                                                      for kind in backend_kinds(cfg)]
    described = [b.describe_pair(K_f, L_f) for b in backends]
    timings["features"] = time.perf_counter() - t
    t = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    matched = [_matches(fs, ft, cfg, rng) for fs, ft in described]  # one correspondence set per backend, pooled
    src_m, dst_m = (np.concatenate([m[i] for m in matched]) for i in (0, 1))
    n_corr = len(src_m)
    timings["matching"] = time.perf_counter() - t
    t = time.perf_counter()
    multi = cfg.coarse_method == "multi"
    split = matched if len(matched) > 1 and cfg.hybrid_pooling != "matches" else None
    coarse_free = free_space_for(K_f, L_f, ff_cfg) if multi and cfg.free_space_stages == "both" else None
    coarse = estimate_coarse(src_m, dst_m, ff_cfg, scoring_source(K_f, ff_cfg, cfg.coarse_score) if multi else None,
                             L_f if multi else None, split, coarse_free)
    timings["coarse"] = time.perf_counter() - t
    per = len(matched) if split and cfg.hybrid_pooling == "each" else 1  # "each": every backend's best refined
    hyps = coarse.hypotheses[: max(1, cfg.refine_hypotheses) * per] if cfg.refine != "none" else [coarse.transformation]
    if cfg.refine != "none" and multi and cfg.structure_hypotheses > 0:
        hyps = hyps + structure_ranked(coarse.hypotheses[len(hyps):], K_f, L_f, ff_cfg, cfg.structure_hypotheses)
    t = time.perf_counter()
    score_K = scoring_source(K, cfg) if len(hyps) > 1 or _logo_selects(cfg) else K
    threshold = ff_cfg.coarse_inlier_factor * ff_cfg.voxel_size
    couplings = [feature_coupled_target(L, dst_m[inlier_mask(T_h, src_m, dst_m, threshold)], cfg) for T_h in hyps]
    timings["coupling"] = time.perf_counter() - t
    t = time.perf_counter()
    outcomes = [refine(K, L_h, T_h, cfg, score_target=L, score_source=score_K, patch_target=L)
                for T_h, L_h in zip(hyps, couplings)]
    best = 0
    biased = cfg.select_after_bias and len(outcomes) > 1
    if biased:  # each outcome gets its depth-bias fit before the choice, and is scored as corrected
        t_bias = time.perf_counter()
        outcomes = [refine_depth_bias(K, L, o, cfg) for o in outcomes]
        timings["depth_bias"] = time.perf_counter() - t_bias
    if len(outcomes) > 1:  # each coarse hypothesis refined; the best on the same score as the hypotheses
        best = _best_outcome(K, score_K, L, outcomes, cfg)
    refined, L_tilde = outcomes[best], couplings[best]
    timings["refine"] = time.perf_counter() - t - timings.get("depth_bias", 0.0)
    if not biased:
        refined = _depth_bias_stage(K, L, refined, cfg, timings)
    result = _result(K, L, refined, coarse.transformation, n_corr, cfg, timings, t_all)
    result.num_inliers = coarse.num_inliers
    result.hypothesis = best
    result.num_coupled_target = len(L_tilde.points)
    result.coarse_hypotheses = list(coarse.hypotheses)
    result.refined_from = list(hyps)
    result.refined_hypotheses = [o.transformation for o in outcomes]
    log.debug("register: %d corr, %d inliers, |L~|=%d, %s, %.3fs", n_corr, coarse.num_inliers,
              len(L_tilde.points), refined.method, timings["total"])
    return result


def _best_outcome(K: Cloud, score_K: Cloud, L: Cloud, outcomes: list[RefineResult], cfg: RegistrationConfig) -> int:
    """Index of the refined outcome with the best score of score_K (each corrected by its own depth bias) on L,
    with the free-space term of K's view when free_space_weight > 0 (times the plain fitness of all of K with
    hypothesis_times_fitness), among the outcomes whose plain fitness of all of K is at least
    hypothesis_min_fitness_ratio x the best one's."""
    distance = cfg.fitness_distance_factor * cfg.voxel_size
    free = free_space_for(K, L, cfg)
    if not any(o.depth_bias for o in outcomes):
        scores = select_hypothesis(score_K, L, [o.transformation for o in outcomes], distance,
                                   cfg.hypothesis_normal_angle_deg, free)[1]
    else:
        scores = [select_hypothesis(Cloud(corrected(score_K.points, score_K.sensor(), o.depth_bias), score_K.normals,
                                          score_K.viewpoint), L, [o.transformation], distance,
                                    cfg.hypothesis_normal_angle_deg, free)[1][0] for o in outcomes]
    scores = np.asarray(scores, dtype=np.float64)
    if cfg.hypothesis_min_fitness_ratio > 0.0 or cfg.hypothesis_times_fitness:
        fitness = np.asarray(select_hypothesis(K, L, [o.transformation for o in outcomes], distance)[1])
    if cfg.hypothesis_times_fitness:  # a pose must fit the source's structure and the whole of it
        # a negative score (more of the map in the view's free space than structure fitted) stays as it is: times a
        # better fitness it would rank higher
        scores = np.where(scores >= 0.0, scores * fitness, scores)
    if cfg.hypothesis_min_fitness_ratio > 0.0:
        low = fitness < cfg.hypothesis_min_fitness_ratio * fitness.max()
        if low.any():
            log.debug("refined hypotheses %s left out: plain fitness %s", np.flatnonzero(low).tolist(),
                      np.round(fitness, 3).tolist())
        scores[low] = -np.inf
    return int(np.argmax(scores))


def _logo_selects(cfg: RegistrationConfig) -> bool:
    """Whether refinement scores hypotheses on the source (LOGO with logo_select); else no scoring cloud is needed."""
    return cfg.refine == "logo" and cfg.logo_select


def _matches(feats_s: Features, feats_t: Features, cfg: RegistrationConfig, rng: np.random.Generator
             ) -> tuple[np.ndarray, np.ndarray]:
    """Matched (source, target) points of one backend's features: mutual top-k on at most max_match_points each."""
    sel_s = _subset(len(feats_s.points), cfg.max_match_points, rng)
    sel_t = _subset(len(feats_t.points), cfg.max_match_points, rng)
    corr = mutual_topk(
        feats_s.descriptors[sel_s], feats_t.descriptors[sel_t], cfg.topk, cfg.num_correspondences, cfg.min_mutual_matches,
        cfg.mutual_topk_source,
    )
    return feats_s.points[sel_s][corr.source_idx], feats_t.points[sel_t][corr.target_idx]


def _sample_pair(
    source: ArrayLike | Cloud, target: ArrayLike | Cloud, cfg: RegistrationConfig, timings: dict[str, float],
    source_viewpoint: np.ndarray | None = None, target_viewpoint: np.ndarray | None = None,
) -> tuple[Cloud, Cloud]:
    """K^ and L^ (pass-through for prepared Clouds), timed as the sampling stage."""
    t = time.perf_counter()
    K = sample_for(source, cfg, "source", source_viewpoint)
    L = sample_for(target, cfg, "target", target_viewpoint)
    timings["sampling"] = time.perf_counter() - t
    return K, L


def _subset(n: int, limit: int, rng: np.random.Generator) -> np.ndarray:
    """Sorted indices of at most limit of n items (all when limit <= 0 or n <= limit), drawn with rng."""
    if limit <= 0 or n <= limit:
        return np.arange(n)
    return np.sort(rng.choice(n, size=limit, replace=False))


def refine_from(
    source: ArrayLike | Cloud,
    target: ArrayLike | Cloud,
    T_init: np.ndarray,
    config: RegistrationConfig | None = None,
    source_viewpoint: np.ndarray | None = None,
    target_viewpoint: np.ndarray | None = None,
) -> RegistrationResult:
    """Refine a given pose (tracking) with config.refine against all of the target (L~ = L^), without FF;
    viewpoints as in register()."""
    cfg = config or RegistrationConfig()
    T_init = np.asarray(T_init, dtype=np.float64)
    if T_init.shape != (4, 4) or not np.isfinite(T_init).all():
        raise ValueError(f"T_init must be a finite 4x4 matrix, got shape {T_init.shape}")
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    K, L = _sample_pair(source, target, cfg, timings, source_viewpoint, target_viewpoint)
    t = time.perf_counter()
    refined = refine(K, L, T_init, cfg, score_source=scoring_source(K, cfg) if _logo_selects(cfg) else None)
    timings["refine"] = time.perf_counter() - t
    refined = _depth_bias_stage(K, L, refined, cfg, timings)
    result = _result(K, L, refined, T_init, 0, cfg, timings, t_all)
    result.num_coupled_target = len(L.points)
    return result


def _depth_bias_stage(K: Cloud, L: Cloud, refined: RefineResult, cfg: RegistrationConfig,
                      timings: dict[str, float]) -> RefineResult:
    """refine_depth_bias against all of L^, timed as the depth_bias stage."""
    t = time.perf_counter()
    out = refine_depth_bias(K, L, refined, cfg)
    timings["depth_bias"] = time.perf_counter() - t
    return out


def _result(
    K: Cloud, L: Cloud, refined: RefineResult, T_c: np.ndarray, n_corr: int, cfg: RegistrationConfig,
    timings: dict[str, float], t_all: float,
) -> RegistrationResult:
    """Assemble a RegistrationResult with fitness / RMSE of T_f against all of L^."""
    t = time.perf_counter()
    fitness, rmse = fitness_of(K, L, refined.transformation, cfg.fitness_distance_factor * cfg.voxel_size)
    timings["evaluate"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_all
    return RegistrationResult(
        transformation=refined.transformation,
        coarse_transformation=np.asarray(T_c, dtype=np.float64).copy(),
        fitness=fitness,
        inlier_rmse=rmse,
        num_correspondences=n_corr,
        timings=timings,
        refine_method=refined.method,
        patch_status=[p.status for p in refined.patches],
        depth_bias=refined.depth_bias,
    )
