"""FF against the prebuilt map: frame FPFH on the FF grid, mutual top-k against a map crop, coarse hypotheses.

The node's FF stage: the frame (in base_link) is sampled on the FF grid with normals and FPFH and matched against
the map's precomputed descriptors, and the correspondences give distinct coarse hypotheses
(coarse.coarse_candidates: consistency groups, optional RANSAC, refitted). Choosing among them, LOGO and the gate
are the Localizer's.
- Global localization: mutual top-k (Gaussian correlation, matching.py) against each candidate crop.
- Tracking: the crop is per point: each frame point, placed by the prediction, is matched to the most correlated
  map descriptor within `search_radius` of it (the `max_nn` nearest, among one described map point per cell of
  twice the FF grid), one frame point per map point (the most correlated). FPFH alone is too generic indoors to
  match a frame against a whole 10 m crop (walls and floors look alike everywhere); the predicted neighbourhood
  keeps the matches that feature correlation can tell apart, while reaching prediction errors of up to about
  search_radius (a dropped frame, a jolt, a slip).
"""
from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import open3d as o3d

from ..coarse import coarse_candidates
from ..config import RegistrationConfig
from ..geometry import transform_points
from ..matching import mutual_topk, normalize_features
from .descriptors import Described, MapDescriptors, describe_points
from .upright import upright_hypotheses

log = logging.getLogger(__name__)


class FFEngine:
    """FF of frames against one map's precomputed descriptors."""

    def __init__(self, descriptors: MapDescriptors, reg: RegistrationConfig, max_points: int, search_radius: float,
                 max_nn: int, correspondences: int, tracking_seeds: int, seed: int = 0) -> None:
        """Keep the map descriptors (and a radius index over them for tracking); the FF grid, radii and coarse
        settings come from reg, with the best `correspondences` matches. Tracking uses tracking_seeds consistency
        groups and no RANSAC candidate (cost); global localization reg's coarse settings."""
        self.map = descriptors
        self.reg = reg
        self.ff = replace(reg.at_feature_grid(), num_correspondences=correspondences)
        self.ff_tracking = replace(self.ff, lgr_num_seeds=tracking_seeds, coarse_ransac_candidate=False)
        self.max_points, self.search_radius, self.max_nn = max_points, search_radius, max_nn
        self.seed = seed
        # tracking searches one described map point per cell of twice the FF grid: max_nn then reaches ~2x farther
        pts = descriptors.described.points
        cells = np.floor(pts / (2.0 * self.ff.voxel_size)).astype(np.int64)
        self._search = np.sort(np.unique(cells, axis=0, return_index=True)[1])
        self._unit = normalize_features(descriptors.described.descriptors[self._search]).astype(np.float32)
        self._nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(np.ascontiguousarray(pts[self._search])))
        self._nns.hybrid_index(search_radius)

    def describe_frame(self, points_base: np.ndarray, viewpoint: np.ndarray | None = None) -> Described | None:
        """The frame on the FF grid with FPFH (normals towards viewpoint: the camera in base_link), at most
        max_points (fixed seed) of its points; None when too few points."""
        if len(points_base) < self.ff.min_points:
            return None
        try:  # only the max_points kept are described (FPFH of a subset: the cost of a frame's FF)
            return describe_points(points_base, self.reg, "frame", viewpoint, self.max_points, self.seed)
        except ValueError as exc:  # too few points on the FF grid
            log.debug("FF: frame not described: %s", exc)
            return None

    def hypotheses(self, frame: Described, center: np.ndarray, radius: float, limit: int,
                   upright: bool = False) -> list[np.ndarray]:
        """Distinct coarse poses T_map_base of the frame against the map crop (center, radius), best loss first
        (upright: yaw + translation only, voted by pairs of matches, most inliers first; upright.py)."""
        crop = self.map.crop(center, radius)
        if len(crop) < 3 or len(frame) < 3:
            return []
        cfg = self.ff
        corr = mutual_topk(frame.descriptors, crop.descriptors, cfg.topk, cfg.num_correspondences, cfg.min_mutual_matches)
        if len(corr) < 3:
            return []
        src, dst = frame.points[corr.source_idx], crop.points[corr.target_idx]
        if upright:
            return upright_hypotheses(src, dst, cfg.coarse_inlier_factor * cfg.voxel_size, limit)
        return coarse_candidates(src, dst, cfg.coarse_inlier_factor * cfg.voxel_size, cfg, limit)

    def tracking_hypotheses(self, frame: Described, prediction: np.ndarray, limit: int) -> list[np.ndarray]:
        """Distinct coarse poses of the frame from matches within search_radius of the predicted points."""
        if len(frame) < 3:
            return []
        moved = np.ascontiguousarray(transform_points(prediction, frame.points))
        idx, _, counts = self._nns.hybrid_search(o3d.core.Tensor(moved), self.search_radius, self.max_nn)
        idx, counts = idx.numpy(), counts.numpy()
        valid = np.arange(idx.shape[1])[None, :] < counts[:, None]
        if not valid.any():
            return []
        unit = normalize_features(frame.descriptors).astype(np.float32)
        sims = np.einsum("nd,nkd->nk", unit, self._unit[np.where(valid, idx, 0)])
        sims[~valid] = -np.inf
        best = np.argmax(sims, axis=1)
        rows = np.flatnonzero(counts > 0)
        target, score = idx[rows, best[rows]], sims[rows, best[rows]]
        order = np.lexsort((-score, target))  # per map point, its most correlated frame point first
        first = np.ones(len(order), dtype=bool)
        first[1:] = target[order][1:] != target[order][:-1]
        keep = order[first]
        keep = keep[np.argsort(-score[keep], kind="stable")][: self.ff_tracking.num_correspondences]
        if len(keep) < 3:
            return []
        src, dst = frame.points[rows[keep]], self.map.described.points[self._search[target[keep]]]
        cfg = self.ff_tracking
        return coarse_candidates(src, dst, cfg.coarse_inlier_factor * cfg.voxel_size, cfg, limit)

