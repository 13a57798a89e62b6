"""Global localization: hypotheses over the whole map (or near an initial pose), FF-LOGO on crops, ICP verification.

Hypothesis sources (`global_method`):
- 'planar' (wheeled-robot prior, default): gravity-aligned correlative search over drivable cells x yaw steps on a
  likelihood field of the map (planar.py); independent of feature quality.
- 'ff_logo' (no prior): the map is cut into crops of radius `global_crop_radius` around a grid of XY positions; FF
  of the frame against each crop's cached descriptors (ff_engine.py) gives `global_ff_hypotheses` coarse poses per
  crop.
- 'planar+ff': the hypotheses of both, polished and gated together.
With an initial pose, the initial pose itself is a hypothesis and the search is limited to
`global_initial_pose_radius` around it. FF-LOGO (`register_fn`) runs on the crop under the best hypotheses'
footprint (or around the initial pose) for up to `global_top_k` crops. Every hypothesis is polished by
coarse-to-fine point-to-plane ICP and scored against the whole map; the best that passes the gate (fitness, RMSE,
optional tilt prior) wins, unless a distinct runner-up scores within `global_ambiguity_ratio` of it (ambiguous
place: rejected, tried again on the next frame). A hypothesis that puts more than `global_max_free_space` map points
(per frame point) in front of what the camera saw (verify.FreeSpaceView) is never accepted; it still counts as a
rival, so the check can only turn an acceptance into a rejection.
"""
from __future__ import annotations

import logging
import time

import numpy as np
from scipy.spatial.transform import Rotation

from ..features.base import Cloud
from ..geometry import to_o3d, transform_points
from ..verify import FreeSpaceView
from .alignment import Alignment, FramePoints, footprint, frame_points, icp_point_to_plane_batch, score
from .backend import RegisterFn
from .config import LocalizerConfig
from .descriptors import Described
from .ff_engine import FFEngine
from .gating import GateThresholds, gate, pose_jump
from .map import LocalizationMap
from .planar import PlanarSearch, PlanarSearchConfig

log = logging.getLogger(__name__)


def spun(T: np.ndarray, yaw_deg: float) -> np.ndarray:
    """T turned about the map's vertical through its own origin by yaw_deg."""
    out = T.copy()
    out[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix() @ T[:3, :3]
    return out


def thinned(frame: FramePoints, limit: int) -> FramePoints:
    """At most limit of the frame's points, evenly spaced through it (all when limit <= 0 or it has fewer)."""
    if limit <= 0 or len(frame.points) <= limit:
        return frame
    keep = np.linspace(0, len(frame.points) - 1, limit).astype(np.int64)
    return FramePoints(frame.points[keep], frame.weights[keep])


class GlobalLocalizer:
    """Finds T_map_base for a frame with no usable prediction."""

    def __init__(self, lmap: LocalizationMap, config: LocalizerConfig, register_fn: RegisterFn,
                 engine: FFEngine | None = None) -> None:
        """Keep the map, the FF engine ('ff_logo') and backend; search structures are built on first use (or by
        prepare())."""
        if config.global_method != "planar" and engine is None:
            raise ValueError(f"global_method {config.global_method!r} needs the FF engine (map descriptors)")
        self.map, self.cfg, self.register_fn, self.engine = lmap, config, register_fn, engine
        self._centers: np.ndarray | None = None
        self._planar: PlanarSearch | None = None

    def prepare(self) -> None:
        """Build the search structures now (start-up) instead of at the first global localization."""
        if self.cfg.global_method != "ff_logo":
            self.planar()
        if self.cfg.global_method != "planar":
            self.centers()

    @property
    def thresholds(self) -> GateThresholds:
        """Gate of a global result: no prediction, optional tilt prior."""
        c = self.cfg
        return GateThresholds(c.global_min_fitness, c.max_inlier_rmse, max_tilt_deg=c.planar_max_tilt_deg,
                              max_translation_std=c.global_max_translation_std)

    def planar(self) -> PlanarSearch:
        """Likelihood field and drivable cells (built once)."""
        if self._planar is None:
            c = self.cfg
            pcfg = PlanarSearchConfig(base_height=c.planar_base_height)
            self._planar = PlanarSearch(self.map.points, pcfg, pad=c.frame_max_range + 1.0)
        return self._planar

    def centers(self) -> np.ndarray:
        """Candidate crop centres over the map (computed once)."""
        if self._centers is None:
            c = self.cfg
            self._centers = self.map.grid_centers(c.global_grid_stride, c.global_crop_radius, c.global_min_crop_points)[: c.global_max_candidates]
            log.info("global: %d candidate crops (stride %.1f m, radius %.1f m)", len(self._centers), c.global_grid_stride, c.global_crop_radius)
        return self._centers

    def polish(self, frame: FramePoints, T0: np.ndarray) -> Alignment:
        """Coarse-to-fine point-to-plane ICP of a hypothesis (4x, then 1x icp_max_distance), scored on the map."""
        return self.polish_all(frame, [T0])[0]

    def polish_all(self, frame: FramePoints, seeds: list[np.ndarray], fine_points: int = 0,
                   fine_iterations: int = 0, wide_iterations: int = 0) -> list[Alignment]:
        """polish of every seed, their ICPs side by side (one KD-tree query per iteration for all; the wide stage on
        polish_coarse_points of the frame for wide_iterations, the fine one on fine_points, 0 = all, for
        fine_iterations; 0 iterations = polish_icp_iterations), each scored on the whole frame."""
        if not seeds:
            return []
        c = self.cfg
        T = np.asarray(seeds, dtype=np.float64)
        stages = ((thinned(frame, c.polish_coarse_points), 4.0 * c.icp_max_distance, 4.0 * c.icp_kernel_scale,
                   wide_iterations or c.polish_icp_iterations),
                  (thinned(frame, fine_points), c.icp_max_distance, c.icp_kernel_scale,
                   fine_iterations or c.polish_icp_iterations))
        for points, dist, kernel, iterations in stages:
            T = np.asarray(icp_point_to_plane_batch(self.map, [points] * len(T), T, dist, iterations, kernel,
                                                    c.icp_min_step))
        return [score(self.map, frame, X, c.eval_distance, c.floor_weight_power) for X in T]

    def localize(self, fine_points: np.ndarray, frame: FramePoints, initial_pose: np.ndarray | None = None,
                 ff_frame: Described | None = None, radius: float | None = None) -> tuple[Alignment | None, str]:
        """Best accepted alignment (or None) and a one-line account of the search (ff_frame: the frame's FF
        descriptors, for 'ff_logo'; radius: search radius around initial_pose, default global_initial_pose_radius)."""
        best, _, account = self.search(fine_points, frame, initial_pose, ff_frame, radius)
        return best, account

    def search(self, fine_points: np.ndarray, frame: FramePoints, initial_pose: np.ndarray | None = None,
               ff_frame: Described | None = None, radius: float | None = None) -> tuple[Alignment | None, Alignment | None, str]:
        """localize, with the highest-fitness hypothesis that passed the gate even when ambiguous: (accepted, top, account)."""
        c = self.cfg
        hyps = self.hypotheses(fine_points, frame, initial_pose, ff_frame, radius, c.search_fine_points,
                               (c.search_wide_iterations, c.search_fine_iterations))
        best, top, why = self._best(hyps, fine_points)
        return best, top, f"{len(hyps)} hypotheses: {why}"

    def hypotheses(self, fine_points: np.ndarray, frame: FramePoints, initial_pose: np.ndarray | None = None,
                   ff_frame: Described | None = None, radius: float | None = None,
                   polish_points: int = 0, iterations: tuple[int, int] = (0, 0)) -> list[Alignment]:
        """Every polished hypothesis of the search (near initial_pose within radius when given), ungated; the fine
        polish on polish_points of the frame (0 = all); iterations: (wide, fine) polish stages, 0 =
        polish_icp_iterations."""
        c = self.cfg
        radius = c.global_initial_pose_radius if radius is None else radius
        seeds: list[np.ndarray] = [] if initial_pose is None else [initial_pose]
        if c.global_method != "ff_logo":
            coarse = self._coarse_frame(fine_points)
            center = None if initial_pose is None else initial_pose[:3, 3]
            seeds += [T for _, T in self.planar().search(coarse.points, coarse.weights, center, radius)]
        if c.global_method != "planar" and ff_frame is not None:
            seeds += self._ff_seeds(ff_frame, frame, initial_pose, radius)
        hyps = self.polish_all(frame, seeds, polish_points, fine_iterations=iterations[1],
                               wide_iterations=iterations[0])
        return hyps + self._ff_logo(fine_points, frame, hyps, initial_pose)

    def free_space_view(self, fine_points: np.ndarray) -> FreeSpaceView | None:
        """The frame's view from the camera (fine_points in base_link), or None when the veto is off."""
        if self.cfg.global_max_free_space is None or len(fine_points) == 0:
            return None
        return FreeSpaceView(Cloud(fine_points, np.zeros_like(fine_points), self.cfg.T_base_sensor[:3, 3]),
                             self.cfg.registration.free_space_bin_deg)

    def contradicted(self, view: FreeSpaceView | None, h: Alignment, num_points: int) -> bool:
        """True when h puts more than global_max_free_space map points (within frame_max_range of the camera, per
        frame point) clearly in front of what the camera saw; sets h.free_space."""
        c = self.cfg
        if view is None:
            return False
        near = self.map.crop_indices(transform_points(h.pose, view.viewpoint[None])[0], c.frame_max_range)
        h.free_space = view.violations(self.map.points[near], h.pose, c.registration.free_space_margin_factor * c.map_voxel,
                                       c.registration.free_space_margin_ratio) / max(num_points, 1)
        return h.free_space > c.global_max_free_space

    def local_hypotheses(self, fine_points: np.ndarray, prediction: np.ndarray, radius: float, count: int) -> list[np.ndarray]:
        """The prediction and the best correlative-search poses within radius of it (all yaws)."""
        coarse = self._coarse_frame(fine_points)
        found = self.planar().search(coarse.points, coarse.weights, prediction[:3, 3], radius)
        return [prediction] + [T for _, T in found[: max(count - 1, 0)]]

    def local_ff_hypotheses(self, ff_frame: Described, frame: FramePoints, prediction: np.ndarray, count: int) -> list[np.ndarray]:
        """The prediction and the best-ranked of: the FF poses on the crop under the predicted footprint (any
        rotation), and the prediction turned in place by multiples of fallback_spin_step_deg (a wheeled robot's
        spin that the constant-velocity model missed)."""
        c = self.cfg
        center, radius = footprint(prediction, ff_frame.points, c.crop_margin, c.crop_radius)
        seeds = self.engine.hypotheses(ff_frame, center, radius, c.global_ff_hypotheses * 3)
        if c.fallback_spin_step_deg > 0:
            seeds += [spun(prediction, a) for a in np.arange(c.fallback_spin_step_deg, 360.0 - 1e-6, c.fallback_spin_step_deg)]
        return [prediction] + self._ranked(seeds, frame, max(count - 1, 0))

    def _ranked(self, seeds: list[np.ndarray], frame: FramePoints, top: int) -> list[np.ndarray]:
        """The top seeds by one KD-tree pass at the ICP distance on seed_rank_points of the frame (coarse poses are a
        voxel or two off); only these get the ICP polish, which costs ~100x more."""
        thin = thinned(frame, self.cfg.seed_rank_points)
        quick = [self.map.fitness(thin.points, T, self.cfg.icp_max_distance) for T in seeds]
        return [seeds[i] for i in np.argsort(-np.asarray(quick), kind="stable")[:top]]

    def _coarse_frame(self, fine_points: np.ndarray) -> FramePoints:
        """Frame at the planar field resolution, with stereo-noise weights."""
        c = self.cfg
        pts = np.asarray(to_o3d(fine_points).voxel_down_sample(self.planar().cfg.field_resolution).points)
        return frame_points(pts, np.linalg.norm(pts - c.T_base_sensor[:3, 3], axis=1), c.stereo_sigma0, c.stereo_sigma_range2)

    def _ff_seeds(self, ff_frame: Described, frame: FramePoints, initial_pose: np.ndarray | None,
                  radius: float) -> list[np.ndarray]:
        """FF coarse poses per grid crop (or of the crop around the initial pose), best-fitting first."""
        c = self.cfg
        if initial_pose is None:
            crops = [(center, c.global_crop_radius) for center in self.centers()]
        else:
            reach = float(np.linalg.norm(frame.points, axis=1).max(initial=0.0))
            crops = [(initial_pose[:3, 3], radius + reach)]
        seeds = [T for center, radius in crops
                 for T in self.engine.hypotheses(ff_frame, center, radius, c.global_ff_hypotheses, c.global_ff_upright)]
        return self._ranked(seeds, frame, c.global_polish_top)

    def _ff_logo(self, fine_points: np.ndarray, frame: FramePoints, hyps: list[Alignment], initial_pose: np.ndarray | None) -> list[Alignment]:
        """FF-LOGO on up to global_top_k crops: under the best hypotheses' footprints, else around the initial pose."""
        c = self.cfg
        if c.global_top_k <= 0:
            return []
        margin = c.crop_margin + 4.0 * c.icp_max_distance
        crops = [footprint(h.pose, frame.points, margin, c.global_crop_radius) for h in sorted(hyps, key=lambda h: -h.fitness)]
        if initial_pose is not None:
            crops.append((initial_pose[:3, 3], c.global_initial_pose_radius))
        out = []
        for center, radius in crops[: c.global_top_k]:
            crop = self.map.crop_fine(center, radius)
            if len(crop) < 10:
                continue
            t = time.perf_counter()
            try:
                out.append(self.polish(frame, self.register_fn(fine_points, crop)))
            except ValueError as exc:  # too few points after sampling, etc.
                log.debug("global: FF-LOGO failed on crop at %s: %s", np.round(center, 2), exc)
            log.debug("global: FF-LOGO on %d crop points: %.2f s", len(crop), time.perf_counter() - t)
        return out

    def _rival(self, best: Alignment, hyps: list[Alignment], view: FreeSpaceView | None = None,
               num_points: int = 0, unchecked_below: float = 0.0) -> Alignment | None:
        """The best-fitting hypothesis more than global_distinct_distance from best (None when there is none); with a
        view, one the camera's free space contradicts is skipped, unless it fits below unchecked_below x best's
        fitness (then it is returned unchecked: each check costs a pass over the map points in view)."""
        for other in sorted(hyps, key=lambda h: -h.fitness):
            if other is best or pose_jump(best.pose, other.pose)[0] <= self.cfg.global_distinct_distance:
                continue
            if view is not None and other.fitness >= unchecked_below * best.fitness \
                    and self.contradicted(view, other, num_points):
                continue
            return other
        return None

    def _best(self, hyps: list[Alignment], fine_points: np.ndarray | None = None) -> tuple[Alignment | None, Alignment | None, str]:
        """Highest-fitness hypothesis that passes the gate, is not contradicted by the camera's free space (the
        frame's fine_points; not checked without them) and is not ambiguous (or None), the highest that passes the
        gate (or None), and the reason when none is accepted."""
        c = self.cfg
        verdicts = [gate(self.thresholds, h.floor, h.inlier_rmse, h.pose, covariance=h.covariance) for h in hyps]
        ok = [h for h, v in zip(hyps, verdicts) if v.accepted]
        if not ok:
            top = max(range(len(hyps)), key=lambda i: hyps[i].fitness, default=None)
            return None, None, "none passed the gate" + ("" if top is None else f" (best: {verdicts[top].reason})")
        view = None if fine_points is None else self.free_space_view(fine_points)
        n = 0 if fine_points is None else len(fine_points)
        ranked = sorted(ok, key=lambda h: -h.fitness)
        best = next((h for h in ranked if not self.contradicted(view, h, n)), None)  # checked best first, until one is clear
        if best is None:
            return None, None, (f"the camera's free space contradicts all {len(ok)} that passed the gate (best: "
                                f"fitness {ranked[0].fitness:.3f}, {ranked[0].free_space:.4f} map points in view per "
                                "frame point)")
        other = self._rival(best, hyps)  # among all hypotheses, passing or not, contradicted or not
        if other is not None and other.fitness >= c.global_ambiguity_ratio * best.fitness:
            return None, best, f"ambiguous: fitness {best.fitness:.3f} vs {other.fitness:.3f} at {pose_jump(best.pose, other.pose)[0]:.2f} m"
        if c.global_decisive_clear_rivals and c.global_decisive_ratio is not None:
            other = self._rival(best, hyps, view, n, c.global_decisive_ratio)
        best.runner_up = 0.0 if other is None else other.fitness / max(best.fitness, 1e-12)
        return best, best, f"best fitness {best.fitness:.3f}, runner-up {best.runner_up:.2f} of it"
