"""Coarse pose T_c from putative correspondences: Open3D RANSAC, or local-to-global hypotheses (GeoTransformer-like)."""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from .features.base import Cloud
from .geometry import KnnIndex, rotation_error_deg, to_o3d, transform_points
from .refine import icp_point_to_plane
from .verify import FreeSpace, free_space_for, scoring_source, select_hypothesis

log = logging.getLogger(__name__)


@dataclass
class CoarseResult:
    """T_c and which correspondences it explains (distance below the inlier threshold)."""

    transformation: np.ndarray  # (4,4)
    inliers: np.ndarray  # (C,) bool
    method: str
    hypotheses: list[np.ndarray] = field(default_factory=list)  # ranked candidates, best (= transformation) first

    @property
    def num_inliers(self) -> int:
        """Number of inlier correspondences."""
        return int(self.inliers.sum())


def inlier_mask(T: np.ndarray, src: np.ndarray, dst: np.ndarray, threshold: float) -> np.ndarray:
    """Correspondences whose residual ||T src - dst|| is below threshold."""
    return np.linalg.norm(transform_points(T, src) - dst, axis=1) < threshold


def ransac_coarse(
    src: np.ndarray,
    dst: np.ndarray,
    threshold: float,
    max_iterations: int = 100_000,
    confidence: float = 0.999,
    edge_ratio: float = 0.9,
    seed: int = 0,
) -> np.ndarray:
    """Open3D RANSAC on matched points src[i] <-> dst[i] with edge-length and distance checkers."""
    o3d.utility.random.seed(int(seed))
    corres = o3d.utility.Vector2iVector(np.repeat(np.arange(len(src), dtype=np.int32)[:, None], 2, axis=1))
    est = o3d.pipelines.registration.TransformationEstimationPointToPoint(False)
    checkers = [
        o3d.pipelines.registration.CorrespondenceCheckerBasedOnEdgeLength(edge_ratio),
        o3d.pipelines.registration.CorrespondenceCheckerBasedOnDistance(threshold),
    ]
    criteria = o3d.pipelines.registration.RANSACConvergenceCriteria(max_iterations, confidence)
    res = o3d.pipelines.registration.registration_ransac_based_on_correspondence(
        to_o3d(src), to_o3d(dst), corres, threshold, est, 3, checkers, criteria
    )
    return np.asarray(res.transformation, dtype=np.float64).copy()


def batched_kabsch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """(B,4,4) weighted least-squares rigid transforms for (B,G,3) groups src -> dst (or (G,3) clouds shared by all B
    weight rows (B,G)); uniform weights by default."""
    if weights is None:
        weights = np.ones(src.shape[:2])
    w = weights / np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
    src = np.broadcast_to(src, w.shape + (3,))
    dst = np.broadcast_to(dst, w.shape + (3,))
    mu_s, mu_d = np.einsum("bn,bni->bi", w, src), np.einsum("bn,bni->bi", w, dst)
    H = np.einsum("bn,bni,bnj->bij", w, src - mu_s[:, None], dst - mu_d[:, None])
    U, _, Vt = np.linalg.svd(H)
    V, Ut = Vt.transpose(0, 2, 1), U.transpose(0, 2, 1)
    D = np.tile(np.eye(3), (len(w), 1, 1))
    D[:, 2, 2] = np.sign(np.linalg.det(V @ Ut))
    R = V @ D @ Ut
    T = np.tile(np.eye(4), (len(w), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = mu_d - np.einsum("bij,bj->bi", R, mu_s)
    return T


def lgr_hypotheses(src: np.ndarray, dst: np.ndarray, threshold: float, num_seeds: int = 256,
                   group_size: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Local hypotheses (B,4,4), one Kabsch fit per spatial-compatibility group, and their truncated losses (B,).

    Groups are compatibility cliques: each seed (highest compatibility degree first) gathers the matches that
    preserve their distance to it (|d_src - d_dst| < threshold) and share most compatible matches with it. The loss
    is sum(min(residual, threshold)) / threshold over all matches: lower is better.
    """
    n = len(src)
    if n < 3:
        raise ValueError(f"coarse registration needs >= 3 correspondences, got {n}")
    ds = np.linalg.norm(src[:, None, :] - src[None, :, :], axis=2).astype(np.float32)
    dd = np.linalg.norm(dst[:, None, :] - dst[None, :, :], axis=2).astype(np.float32)
    compat = (np.abs(ds - dd) < threshold).astype(np.float32)
    np.fill_diagonal(compat, 0.0)
    degree = compat.sum(axis=1)
    seeds = np.argsort(-degree, kind="stable")[: min(num_seeds, n)]
    sc2 = (compat[seeds] @ compat) * compat[seeds]  # shared compatible matches, only among those compatible with the seed
    g = min(group_size - 1, n - 1)
    members = np.argsort(-sc2, axis=1, kind="stable")[:, :g]
    groups = np.concatenate([seeds[:, None], members], axis=1)
    hyps = batched_kabsch(src[groups], dst[groups])
    resid = np.linalg.norm(np.einsum("bij,nj->bni", hyps[:, :3, :3], src) + hyps[:, None, :3, 3] - dst[None], axis=2)
    return hyps, np.minimum(resid, threshold).sum(axis=1) / threshold


def refit(T: np.ndarray, src: np.ndarray, dst: np.ndarray, threshold: float, iterations: int = 5) -> np.ndarray:
    """Re-estimate T from the matches it explains, Tukey-like re-weighted Kabsch, a few times."""
    return refit_batch(np.asarray(T, dtype=np.float64)[None], src, dst, threshold, iterations)[0]


def refit_batch(Ts: np.ndarray, src: np.ndarray, dst: np.ndarray, threshold: float, iterations: int = 5) -> np.ndarray:
    """refit of each of (B,4,4) hypotheses side by side: one batched weighted Kabsch per iteration; a hypothesis with
    fewer than 3 matches within threshold stops where it is."""
    T = np.array(Ts, dtype=np.float64, copy=True)
    active = np.ones(len(T), dtype=bool)
    for _ in range(iterations):
        if not active.any():
            break
        a = np.flatnonzero(active)
        r = np.linalg.norm(np.einsum("bij,nj->bni", T[a, :3, :3], src) + T[a, None, :3, 3] - dst[None], axis=2)
        inl = r < threshold
        enough = inl.sum(axis=1) >= 3
        active[a[~enough]] = False
        a, r, inl = a[enough], r[enough], inl[enough]
        if not len(a):
            break
        w = np.where(inl, (1.0 - (np.minimum(r, threshold) / threshold) ** 2) ** 2 + 1e-6, 0.0)
        T[a] = batched_kabsch(src, dst, w)
    return T


def lgr_coarse(
    src: np.ndarray,
    dst: np.ndarray,
    threshold: float,
    num_seeds: int = 256,
    group_size: int = 16,
    refine_iterations: int = 5,
) -> np.ndarray:
    """Local-to-global: the local hypothesis with the lowest truncated loss over all matches, refitted."""
    hyps, loss = lgr_hypotheses(src, dst, threshold, num_seeds, group_size)
    return refit(hyps[int(np.argmin(loss))], src, dst, threshold, refine_iterations)


def distinct(hyps: list[np.ndarray], limit: int, min_rotation_deg: float, min_translation: float) -> list[int]:
    """Indices of up to limit hypotheses in their given order, skipping any within both limits of one kept."""
    kept: list[int] = []
    for i, T in enumerate(hyps):
        if len(kept) >= limit:
            break
        if all(rotation_error_deg(T[:3, :3], hyps[k][:3, :3]) >= min_rotation_deg
               or np.linalg.norm(T[:3, 3] - hyps[k][:3, 3]) >= min_translation for k in kept):
            kept.append(i)
    return kept


def quick_fitness(hyps: np.ndarray, source: np.ndarray, target: Cloud, distance: float, points: int) -> np.ndarray:
    """(B,) share of source (evenly thinned to points) within distance of target under each of hyps (B,4,4)."""
    if 0 < points < len(source):
        source = source[np.linspace(0, len(source) - 1, points).astype(np.int64)]
    if not len(source) or not len(target.points):
        return np.zeros(len(hyps))
    moved = np.einsum("bij,nj->bni", hyps[:, :3, :3], source) + hyps[:, None, :3, 3]
    _, dist = KnnIndex(target.points).query(moved.reshape(-1, 3), 1)
    return (dist[:, 0] < distance).reshape(len(hyps), -1).mean(axis=1)


def coarse_candidates(src: np.ndarray, dst: np.ndarray, threshold: float, config: "RegistrationConfig",  # noqa: F821
                      limit: int | None = None) -> list[np.ndarray]:
    """Distinct coarse hypotheses (RANSAC's first when enabled, then local groups by loss), refitted on their
    inliers, at most limit (default config.coarse_hypotheses); unscored."""
    return candidates_and_extras(src, dst, threshold, config, limit)[0]


def candidates_and_extras(src: np.ndarray, dst: np.ndarray, threshold: float, config: "RegistrationConfig",  # noqa: F821
                          limit: int | None = None, quick: tuple[Cloud, Cloud] | None = None
                          ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """coarse_candidates, and with quick (source, target clouds) up to config.coarse_fitness_candidates more distinct
    local groups, refitted: the best by quick_fitness among those the loss left out (a right group explains few of
    the matches when most lie on repeated structure)."""
    hyps, loss = lgr_hypotheses(src, dst, threshold, config.lgr_num_seeds, config.lgr_group_size)
    ranked = [hyps[i] for i in np.argsort(loss, kind="stable")]
    if config.coarse_ransac_candidate:
        ranked.insert(0, ransac_coarse(src, dst, threshold, config.ransac_max_iterations, config.ransac_confidence,
                                       config.ransac_edge_ratio, config.seed))
    min_t = config.distinct_translation_factor * config.voxel_size
    keep = distinct(ranked, config.coarse_hypotheses if limit is None else limit, config.distinct_rotation_deg, min_t)
    if not keep:
        return [], []
    chosen = [ranked[i] for i in keep]
    extra: list[np.ndarray] = []
    if config.coarse_fitness_candidates > 0 and quick is not None:
        fit = quick_fitness(hyps, quick[0].points, quick[1], config.hypothesis_distance_factor * config.voxel_size,
                            config.coarse_fitness_points)
        pool = chosen + [hyps[i] for i in np.argsort(-fit, kind="stable")]
        extra = [pool[i] for i in distinct(pool, len(chosen) + config.coarse_fitness_candidates,
                                           config.distinct_rotation_deg, min_t)[len(chosen):]]
    out = list(refit_batch(np.array(chosen + extra), src, dst, threshold, config.lgr_refine_iterations))
    return out[: len(chosen)], out[len(chosen):]


def polish_candidates(cands: list[np.ndarray], source: Cloud, target: Cloud,
                      config: "RegistrationConfig") -> list[np.ndarray]:  # noqa: F821
    """Each candidate after a short point-to-plane ICP of source (evenly thinned to coarse_polish_points) onto target,
    within the scoring distance, so a right pose a little off its basin scores as it should; a candidate whose source
    centroid the ICP moves more than coarse_polish_max_shift x that distance keeps its unpolished pose."""
    pts = source.points
    if 0 < config.coarse_polish_points < len(pts):
        pts = pts[np.linspace(0, len(pts) - 1, config.coarse_polish_points).astype(np.int64)]
    if len(pts) < 6 or len(target.points) < 6:
        return cands
    tgt = to_o3d(target.points, target.normals)
    distance = config.hypothesis_distance_factor * config.voxel_size
    centroid = pts.mean(axis=0, keepdims=True)
    out = []
    for T in cands:
        P = icp_point_to_plane(pts, tgt, T, distance, config.coarse_polish_iterations, kernel=config.icp_kernel,
                               kernel_scale=config.coarse_inlier_factor * config.voxel_size).transformation
        moved = float(np.linalg.norm(transform_points(P, centroid) - transform_points(T, centroid)))
        out.append(P if moved <= config.coarse_polish_max_shift * distance else T)  # a long slide finds an alias
    return out


def multi_coarse(src: np.ndarray, dst: np.ndarray, threshold: float, config: "RegistrationConfig",  # noqa: F821
                 score_source: Cloud, score_target: Cloud,
                 match_sets: list[tuple[np.ndarray, np.ndarray]] | None = None,
                 free_space: FreeSpace | None = None) -> tuple[list[np.ndarray], list[float]]:
    """Several coarse hypotheses (coarse_candidates), ranked by their score of score_source against score_target
    (verify.py); returns (hypotheses, scores), best first. With match_sets, each set (one backend's matches) yields
    its own candidates, and the distinct ones of all sets compete; with config.hybrid_pooling "each" every set
    ranks its own, and the result takes each set's best, then each set's second, and so on. free_space adds its
    term to the score (verify.select_hypothesis). The quick-fitness extras (config.coarse_fitness_candidates) come
    last, unranked: they never displace a ranked candidate, only the structure pick (structure_ranked) refines one."""
    match_sets = [(s, d) for s, d in match_sets or () if len(s) >= 3] or None  # none with 3 matches: the pool
    if match_sets and config.hybrid_pooling == "each":
        ranked = [multi_coarse(s, d, threshold, config, score_source, score_target, free_space=free_space)
                  for s, d in match_sets]
        rounds = [sorted(((r[1][i], r[0][i]) for r in ranked if i < len(r[0])), key=lambda p: -p[0])
                  for i in range(max(len(r[0]) for r in ranked))]  # rank i of every set, best score first
        merged = [pair for rnd in rounds for pair in rnd]
        return [T for _, T in merged], [sc for sc, _ in merged]
    quick = (scoring_source(score_source, config, "structure"), score_target) if config.coarse_fitness_candidates else None
    found = [candidates_and_extras(s, d, threshold, config, quick=quick) for s, d in (match_sets or [(src, dst)])]
    cands, extras = [T for f in found for T in f[0]], [T for f in found for T in f[1]]
    if match_sets:
        cands = [cands[i] for i in distinct(cands, len(cands), config.distinct_rotation_deg,
                                            config.distinct_translation_factor * config.voxel_size)]
    if config.coarse_polish_iterations > 0:
        cands, extras = (polish_candidates(c, score_source, score_target, config) for c in (cands, extras))
    _, scores = select_hypothesis(score_source, score_target, cands + extras,
                                  config.hypothesis_distance_factor * config.voxel_size,
                                  config.hypothesis_normal_angle_deg, free_space)
    order = [int(i) for i in np.argsort(-np.asarray(scores[: len(cands)]), kind="stable")] + list(
        range(len(cands), len(scores)))  # the quick-fitness extras last, in their own order
    if config.coarse_distinct_polished:  # copies converged by the refit or the polish: the best-scored one stays
        pool = [(cands + extras)[i] for i in order]
        order = [order[i] for i in distinct(pool, len(pool), config.distinct_rotation_deg,
                                            config.distinct_translation_factor * config.voxel_size)]
    log.debug("coarse multi: %d hypotheses (+%d extra), best scores %s", len(cands), len(extras),
              np.round(np.asarray(scores)[order[:5]], 3))
    return [(cands + extras)[i] for i in order], [float(scores[i]) for i in order]


def structure_ranked(cands: list[np.ndarray], source: Cloud, target: Cloud, config: "RegistrationConfig",  # noqa: F821
                     limit: int) -> list[np.ndarray]:
    """The best limit of cands by the structure score of source (off its dominant plane) on target, less the
    free-space term of source's view (the score refined candidates are chosen on), best first."""
    if not cands or limit <= 0:
        return []
    _, scores = select_hypothesis(scoring_source(source, config, "structure"), target, cands,
                                  config.hypothesis_distance_factor * config.voxel_size,
                                  config.hypothesis_normal_angle_deg, free_space_for(source, target, config))
    order = np.argsort(-np.asarray(scores), kind="stable")[:limit]
    log.debug("structure-ranked extra hypotheses: scores %s", np.round(np.asarray(scores)[order], 3).tolist())
    return [cands[i] for i in order]


def estimate_coarse(
    src: np.ndarray, dst: np.ndarray, config: "RegistrationConfig",  # noqa: F821
    score_source: Cloud | None = None, score_target: Cloud | None = None,
    match_sets: list[tuple[np.ndarray, np.ndarray]] | None = None, free_space: FreeSpace | None = None,
) -> CoarseResult:
    """T_c from matched points with the estimator named by config.coarse_method ('multi' needs the score clouds;
    match_sets splits src/dst by backend for it and free_space joins its score, see multi_coarse)."""
    if len(src) < 3:
        raise ValueError(f"coarse registration needs >= 3 correspondences, got {len(src)}")
    threshold = config.coarse_inlier_factor * config.voxel_size
    hypotheses: list[np.ndarray] = []
    if config.coarse_method == "ransac":
        T = ransac_coarse(
            src, dst, threshold, config.ransac_max_iterations, config.ransac_confidence, config.ransac_edge_ratio, config.seed
        )
    elif config.coarse_method == "lgr":
        T = lgr_coarse(src, dst, threshold, config.lgr_num_seeds, config.lgr_group_size, config.lgr_refine_iterations)
    elif config.coarse_method == "multi":
        if score_source is None or score_target is None:
            raise ValueError("coarse_method 'multi' needs the clouds to score its hypotheses on")
        hypotheses, _ = multi_coarse(src, dst, threshold, config, score_source, score_target, match_sets, free_space)
        T = hypotheses[0]
    else:
        raise ValueError(f"unknown coarse_method {config.coarse_method!r}; use 'ransac', 'lgr' or 'multi'")
    mask = inlier_mask(T, src, dst, threshold)
    log.debug("coarse %s: %d/%d inliers", config.coarse_method, int(mask.sum()), len(src))
    return CoarseResult(T, mask, config.coarse_method, hypotheses or [T])
