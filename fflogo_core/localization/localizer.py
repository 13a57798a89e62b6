"""The Localizer state machine: global localization, constant-velocity tracking, fallback, gating, relocalization.

States: no pose / lost -> global localization (whole map, or near an initial pose); tracking -> predict with the
constant-velocity model and refine (default FF-LOGO: FF of the frame against the cached descriptors of the map crop
under the predicted footprint, LOGO from the best-fitting of the FF coarse poses and the prediction; or LOGO / ICP
from the prediction alone), gate; a rejected refinement falls back (default: FF on the whole predicted crop plus
in-place spins; or the planar search, or the full pipeline on the crop), gated with a looser jump limit; a pose that
moved beyond the base tracking limits is flagged as ambiguous if the search within jump_check_radius finds a distinct
pose that fits better; a frame tracking cannot place after a gap re-searches around the prediction; after
`max_consecutive_rejections` rejections in a row the localizer declares itself lost and runs global localization on
that same frame; with wheel odometry, a lost frame is first tracked from the odometry's prediction (within
`odometry_bridge_max_distance` of odometry motion since the last pose, jump limits grown by `odometry_bridge_error`),
and searched for only when that fails; after such a bridge every pose must agree with the odometry's dead reckoning
from the last pose before the loss (`odometry_bridge_floor`) until a whole-map search places the robot. A pose of a
whole-map search is accepted at once when decisive (its best distinct rival fits below `global_decisive_ratio` of
it), else only once the searches of `global_confirm_frames` frames in a row agree on it (one failed search between
them tolerated; frames in between, given to `catch_up`, are tracked from it, and a pending pose they cannot track is
dropped); after a global pose the first `catch_up_full_frames` caught-up frames take the full
tracking path. A frame that is not accepted still gets a pose (the prediction) once the robot was localized,
flagged with status 'rejected' or 'lost'.
"""
from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from ..geometry import invert, to_o3d, transform_points
from .alignment import Alignment, FramePoints, footprint, frame_points, icp_point_to_plane, score
from .backend import RegisterFn, default_register_fn
from .covariance import profile_inflated, with_floor
from .config import LocalizerConfig
from .descriptors import Described, load_or_build, map_viewpoint
from .ff_engine import FFEngine
from .gating import GateThresholds, gate, pose_jump
from .logo_tracking import logo_track
from .globalloc import GlobalLocalizer
from .map import LocalizationMap
from .motion import MotionModel

log = logging.getLogger(__name__)

Status = Literal["initializing", "tracking", "rejected", "lost"]
Mode = Literal["global", "tracking", "fallback"]
UNKNOWN_COVARIANCE = np.eye(6) * 1e3


@dataclass
class Estimate:
    """One frame's result: T_map_base, 6x6 covariance (x,y,z,roll,pitch,yaw), status, scores, latency (s)."""

    stamp: float
    pose: np.ndarray | None  # None only before the first successful localization
    covariance: np.ndarray
    status: Status
    mode: Mode
    fitness: float = 0.0
    inlier_rmse: float = float("inf")
    latency: float = 0.0
    reason: str = ""  # why the frame was not accepted ('' when accepted)
    num_points: int = 0  # frame points used for tracking (after range cut and voxel)
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def accepted(self) -> bool:
        """True when the pose passed the gate in this frame."""
        return self.status == "tracking"


def catch_up_subset(n: int, limit: int, spread: bool = True) -> list[int]:
    """Indices (ascending) of at most limit of n dropped frames (oldest first) to catch up: spread evenly between the
    last pose (index -1) and the next live frame (index n), so that no ICP step is longer than about
    (n + 1) / (limit + 1) frame periods; or the newest limit. All when n <= limit, none when limit <= 0."""
    if limit <= 0 or n <= 0:
        return []
    if n <= limit:
        return list(range(n))
    if not spread:
        return list(range(n - limit, n))
    return [int(np.floor(-1.0 + (n + 1) * j / (limit + 1) + 0.5)) for j in range(1, limit + 1)]


def decimation(height: int, width: int, max_pixels: int) -> int:
    """The smallest k for which every k-th row and column of an organised height x width frame is at most max_pixels
    pixels (1 when max_pixels <= 0 or the frame is one row: unorganised)."""
    if max_pixels <= 0 or height <= 1:
        return 1
    k = 1
    while -(-height // k) * -(-width // k) > max_pixels:
        k += 1
    return k


def valid_points(points: np.ndarray, c: LocalizerConfig) -> np.ndarray:
    """Valid sensor-frame points within [frame_min_range, frame_max_range]; an organised (H,W,3) frame is decimated
    first (frame_max_pixels), (N,3) points are taken as they are."""
    pts = np.asarray(points)
    if pts.ndim == 3:
        k = decimation(pts.shape[0], pts.shape[1], c.frame_max_pixels)
        pts = pts[::k, ::k]
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    with np.errstate(over="ignore", invalid="ignore"):
        r2 = np.einsum("ij,ij->i", pts, pts)  # NaN / Inf rows compare False below; (0,0,0) rows are r2 = 0
    return pts[(r2 >= c.frame_min_range**2) & (r2 <= c.frame_max_range**2) & (r2 > 0.0)]


def tracking_frame(sensor: np.ndarray, c: LocalizerConfig) -> FramePoints:
    """Tracking points in base_link: voxelised, at most max_track_points (fixed-seed subsample), noise weights."""
    if len(sensor) == 0:
        return FramePoints(np.zeros((0, 3)), np.zeros(0))
    pts = np.asarray(to_o3d(sensor).voxel_down_sample(c.frame_voxel).points)
    if len(pts) > c.max_track_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), c.max_track_points, replace=False)]
    ranges = np.linalg.norm(pts, axis=1)
    return frame_points(transform_points(c.T_base_sensor, pts), ranges, c.stereo_sigma0, c.stereo_sigma_range2)


@dataclass
class Pending:
    """An unconfirmed global pose: where it was (or was tracked to), when, how many searches agree, failed since."""

    pose: np.ndarray
    stamp: float
    agreeing: int = 1
    misses: int = 0
    track_failures: int = 0  # frames in a row its track could not place
    track: list[Estimate] = field(default_factory=list)  # the frames placed from it so far, oldest first
    motion: MotionModel = field(default_factory=MotionModel)  # constant velocity over the track


class Localizer:
    """Stereo-frame-to-LiDAR-map localizer; see the module docstring for the state machine."""

    def __init__(self, map_points: np.ndarray, config: LocalizerConfig | None = None, register_fn: RegisterFn | None = None,
                 descriptor_cache: Path | None = None) -> None:
        """Voxelise the map, compute its normals, KD-tree and (for FF-LOGO) FF descriptors once; the descriptors are
        read from / written to descriptor_cache when given. register_fn (the full pipeline) defaults to FF-LOGO."""
        self.cfg = config or LocalizerConfig()
        c = self.cfg
        self.map = LocalizationMap(map_points, c.map_voxel, c.map_normal_radius, c.map_normal_max_nn, c.map_tile,
                                   fine_voxel=c.registration.voxel_size)
        # FF normals face the camera: a frame's its place in base_link, the map's its centre at camera height
        self._camera = camera = c.T_base_sensor[:3, 3].copy()
        map_view = map_viewpoint(map_points, camera[2])
        self.register_fn = register_fn or default_register_fn(c.registration, (camera, map_view))
        self.engine: FFEngine | None = None
        self.descriptor_cache_status, self.descriptor_seconds = "off", 0.0
        if c.tracking_refiner == "ff_logo" or c.global_method != "planar" or c.fallback == "ff":
            ff_reg = c.registration if c.ff_voxel is None else replace(c.registration, feature_voxel_size=c.ff_voxel)
            descriptors, self.descriptor_cache_status, self.descriptor_seconds = load_or_build(
                map_points, ff_reg, descriptor_cache, c.map_tile, map_view)
            self.engine = FFEngine(descriptors, ff_reg, c.ff_max_points, c.ff_search_radius, c.ff_search_max_nn,
                                   c.ff_correspondences, c.ff_tracking_seeds, c.registration.seed)
        self.global_localizer = GlobalLocalizer(self.map, c, self.register_fn, self.engine)
        self.global_localizer.prepare()
        self.motion = MotionModel(c.max_prediction_dt)
        self._lock = threading.Lock()
        self._initial_pose: np.ndarray | None = None
        self._localized_once = False
        self._lost = True  # no pose yet: the first frame runs global localization
        self._last_pose: np.ndarray | None = None
        self._last_stamp: float | None = None
        self._rejections = 0
        self._tracked_fitness = 0.0  # tracking's fitness on the last frame tracked
        self._recent_fitness: deque[float] = deque(maxlen=10)
        self._full_catch_ups = 0  # frames after a global pose that the catch-up still tracks by the full path
        self._last_covariance = UNKNOWN_COVARIANCE.copy()
        self._ff_memo: tuple[FramePoints | None, Described | None] = (None, None)  # the last frame's FF descriptors
        self._odom: np.ndarray | None = None  # T_odom_base at the frame being processed, when odometry gave it
        self._velocity_prediction: np.ndarray | None = None  # constant velocity's, when odometry made the prediction
        self._pending: Pending | None = None  # the global pose waiting for the next searches to agree
        self._confirmed: list[Estimate] = []  # earlier frames' poses of the global pose the last frame confirmed
        self._anchor: tuple[np.ndarray, np.ndarray] | None = None  # (pose, T_odom_base) before a bridged loss

    # --- external commands ---------------------------------------------------------------------------------------
    def set_initial_pose(self, T_map_base: np.ndarray) -> None:
        """Use T_map_base as the hint of the next global localization (searched within global_initial_pose_radius)."""
        T = np.asarray(T_map_base, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError("initial pose must be a finite 4x4 matrix")
        with self._lock:
            self._initial_pose = T.copy()
            self._lost = True
            self._anchor = None
            self._pending = None
            self._confirmed = []
            self.motion.reset()

    def relocalize(self) -> None:
        """Forget the current pose: the next frame runs global localization over the whole map."""
        with self._lock:
            self._initial_pose = None
            self._lost = True
            self._rejections = 0
            self._anchor = None
            self._pending = None
            self._confirmed = []
            self.motion.reset()

    @property
    def state(self) -> str:
        """'initializing', 'lost' or 'tracking'."""
        if not self._localized_once:
            return "initializing"
        return "lost" if self._lost else "tracking"

    @property
    def confirming(self) -> bool:
        """True while a global pose waits for the searches of the next frames to agree (global_confirm_frames)."""
        return self._lost and self._pending is not None

    # --- per frame -------------------------------------------------------------------------------------------------
    def process(self, points: np.ndarray, stamp: float, odom: np.ndarray | None = None) -> Estimate:
        """Localize one frame of sensor-frame points (N,3) taken at stamp (s); odom is the wheel odometry's
        T_odom_base at that stamp when known (the motion prior then follows its delta, see MotionModel)."""
        with self._lock:
            t0 = time.perf_counter()
            self._odom = None if odom is None else np.asarray(odom, dtype=np.float64)
            est = self._process(points, float(stamp))
            est.latency = time.perf_counter() - t0
            log.debug("frame %.3f: %s/%s fit %.3f rmse %.4f %.1f ms %s", stamp, est.status, est.mode, est.fitness,
                      est.inlier_rmse, 1e3 * est.latency, est.reason)
            return est

    def catch_up(self, frames: list[tuple[np.ndarray, float, np.ndarray | None]]) -> list[Estimate]:
        """Track quickly through frames dropped while the node was busy (a global search, a slow frame), oldest first:
        point-to-plane ICP from the prediction, the tracking gate and fitness_drop_ratio of the recent fitness, or the
        full tracking path for a frame more than reacquire_gap after the last pose; so that the next frame is tracked
        from a fresh pose, not one seconds old. Stops at the first frame that is rejected; returns the estimates made."""
        c = self.cfg
        out: list[Estimate] = []
        with self._lock:
            if self.confirming:
                self._advance_pending(frames)
                return out
            for points, stamp, odom in frames:
                t0 = time.perf_counter()
                self._odom = odom
                prediction = self.motion.predict(stamp, odom)
                if self._lost or prediction is None or (self._last_stamp is not None and stamp <= self._last_stamp):
                    break
                sensor = self._valid(points)
                frame = self._frame(sensor)
                if len(frame.points) < c.min_frame_points:
                    continue
                timings: dict[str, float] = {}
                if self._full_catch_ups > 0 or (self._last_stamp is not None and stamp - self._last_stamp > c.reacquire_gap):
                    # the oldest kept frame can be seconds after the global pose, beyond ICP's reach from it (on the
                    # matcher demo ICP slid 0.64 m off and was accepted), and from a search's pose ICP alone can
                    # slide (catch_up_full_frames): the full tracking path, checks included
                    al, mode, _ = self._track(sensor, frame, prediction, stamp, timings)
                    if al is None:
                        break
                else:
                    mode = "tracking"
                    al = self._catch_up_icp(frame, self._still_or(frame, prediction), prediction, stamp)
                    if al is None and odom is None and c.catch_up_jump_velocity \
                            and (jump := self.motion.predict_jump(stamp)) is not None:
                        # after a fallback that kept the old velocity: its correction may be motion (a turn in place
                        # that started meanwhile; on vga_ware the kept 4 deg/s left the next frame 5-11 deg off)
                        al = self._catch_up_icp(frame, jump, jump, stamp)
                    if al is None:
                        break
                if (anchor := self._live_anchor()) is not None and self._off_dead_reckoning(al.pose, anchor):
                    break
                # the full path's mode: a fallback's pose keeps the track's velocity (fallback_keeps_velocity)
                est = self._accept(al, stamp, mode, len(frame.points), {**timings, "catch_up": time.perf_counter() - t0},
                                   frame)
                est.latency = time.perf_counter() - t0
                out.append(est)
        return out

    def _catch_up_icp(self, frame: FramePoints, start: np.ndarray, prediction: np.ndarray,
                      stamp: float) -> Alignment | None:
        """The catch-up's ICP from start, or None when the tracking gate (jumps from prediction) or fitness_drop_ratio
        of the recent fitness rejects it."""
        c = self.cfg
        T = icp_point_to_plane(self.map, frame, start, *self._icp_settings)
        al = score(self.map, frame, T, c.eval_distance, c.floor_weight_power)
        if not gate(self._thresholds(*self._jump_limits(stamp)), al.floor, al.inlier_rmse, T, prediction,
                    al.covariance).accepted:
            return None
        if al.fitness < c.fitness_drop_ratio * self._usual_fitness():
            # tracking would reject it too (in a fast turn the catch-up ICP slid 0.14 -> 0.57 m off over three frames
            # at fitness 0.58 -> 0.53, against 0.92 before, each past the gate)
            return None
        return al

    def _process(self, points: np.ndarray, stamp: float) -> Estimate:
        """The state machine for one frame (called under the lock)."""
        c = self.cfg
        timings: dict[str, float] = {}
        t = time.perf_counter()
        sensor = self._valid(points)
        frame = self._frame(sensor)
        n_track = len(frame.points)
        timings["preprocess"] = time.perf_counter() - t
        prediction = self.motion.predict(stamp, self._odom)
        recent = self._last_stamp is not None and stamp - self._last_stamp <= c.odometry_check_max_gap
        self._velocity_prediction = self.motion.predict(stamp) if self._odom is not None and recent else None
        if n_track < c.min_frame_points:
            return self._reject(stamp, prediction, "global" if prediction is None else "tracking",
                                f"weak overlap: {n_track} frame points < {c.min_frame_points}", n_track, timings)
        # a lost frame with odometry: tracked from its prediction first, unless a whole-map search already found a
        # pose elsewhere that waits for confirmation (a kidnap: the odometry went on from the old place)
        limits = self._bridge_limits() if self._lost and prediction is not None and self._pending is None else None
        if limits is not None:
            anchor = self._live_anchor() or (self.motion.pose.copy(), self.motion.odom.copy())
            al, mode, reason = self._track(sensor, frame, prediction, stamp, timings, limits)
            if al is not None and not self._off_dead_reckoning(al.pose, anchor):
                log.info("lost, and the odometry's prediction tracked again (%s)", mode)
                self._anchor = anchor
                self._lost = False
                self._confirmed = []
                return self._accept(al, stamp, mode, n_track, timings, frame)
        if self._lost or prediction is None:
            return self._global(sensor, frame, stamp, prediction, timings)
        al, mode, reason = self._track(sensor, frame, prediction, stamp, timings)
        if al is None and self._last_stamp is not None and stamp - self._last_stamp > c.reacquire_gap:
            al, why = self._reacquire(sensor, frame, prediction, stamp - self._last_stamp, timings)
            mode, reason = ("global", "") if al is not None else (mode, f"{reason}; {why}")
        anchor = self._live_anchor() if al is not None else None
        if anchor is not None and (why := self._off_dead_reckoning(al.pose, anchor)):
            al, reason = None, why
        if al is not None:
            if mode != "tracking" and not gate(self._thresholds(*self._jump_limits(stamp)), 1.0, 0.0, al.pose, prediction).accepted:
                self.motion.reset()  # a spin or jump the model missed: a velocity from it would overshoot the next frame
            return self._accept(al, stamp, mode, n_track, timings, frame)
        self._rejections += 1
        far = self._far_below(self._tracked_fitness)
        if far or self._rejections >= c.max_consecutive_rejections:
            if far:
                log.warning("lost: tracked fitness %.3f < %.2f x recent %.3f (%s); relocalizing",
                            self._tracked_fitness, c.lost_fitness_ratio, self._usual_fitness(), reason)
            else:
                log.warning("lost after %d rejections in a row (%s); relocalizing", self._rejections, reason)
            self._lost = True
            return self._global(sensor, frame, stamp, prediction, timings)
        return self._reject(stamp, prediction, mode, reason, n_track, timings)

    def _valid(self, points: np.ndarray) -> np.ndarray:
        """Valid sensor-frame points within range (valid_points)."""
        return valid_points(points, self.cfg)

    def _frame(self, sensor: np.ndarray) -> FramePoints:
        """The tracking frame of valid sensor points (tracking_frame)."""
        return tracking_frame(sensor, self.cfg)

    def _fine(self, sensor: np.ndarray) -> np.ndarray:
        """Frame in base_link at the registration voxel, for FF-LOGO and the global search."""
        pts = np.asarray(to_o3d(sensor).voxel_down_sample(self.cfg.registration.voxel_size).points)
        return transform_points(self.cfg.T_base_sensor, pts)

    def _ff_frame(self, frame: FramePoints) -> Described | None:
        """FF descriptors of the tracking frame (base_link, already on a grid near the FF grid; None without the FF
        engine or with too few points); computed once per frame (tracking, fallback and a search may all ask)."""
        if self.engine is None:
            return None
        if self._ff_memo[0] is not frame:
            self._ff_memo = (frame, self.engine.describe_frame(frame.points, self._camera))
        return self._ff_memo[1]

    def _search_ff(self, frame: FramePoints) -> Described | None:
        """The frame's FF descriptors when the global search uses them ('ff_logo', 'planar+ff'), else None (not
        computed)."""
        return self._ff_frame(frame) if self.cfg.global_method != "planar" else None

    def _jump_limits(self, stamp: float) -> tuple[float, float]:
        """Tracking jump limits (m, deg), widened to what max_speed / max_yaw_rate_deg allow since the last pose."""
        c = self.cfg
        return self._reach(0.0 if self._last_stamp is None else max(stamp - self._last_stamp, 0.0))

    def _reach(self, dt: float) -> tuple[float, float]:
        """Tracking jump limits (m, deg) over dt s: the base limits, or what max_speed / max_yaw_rate_deg allow."""
        c = self.cfg
        return max(c.max_jump_translation, c.max_speed * dt), max(c.max_jump_rotation_deg, c.max_yaw_rate_deg * dt)

    def _bridge_limits(self) -> tuple[float, float] | None:
        """Tracking jump limits (m, deg) for a lost frame predicted by the odometry from the last accepted pose (the
        base limits plus odometry_bridge_error of the odometry's motion since), or None when there is no such
        prediction or the odometry moved beyond odometry_bridge_max_distance (see LocalizerConfig)."""
        c = self.cfg
        if c.odometry_bridge_max_distance <= 0 or self._odom is None or self.motion.odom is None:
            return None
        dt, dr = pose_jump(self.motion.odom, self._odom)
        if dt > c.odometry_bridge_max_distance:
            return None
        e = c.odometry_bridge_error
        return c.max_jump_translation + e * dt, c.max_jump_rotation_deg + e * dr

    def _live_anchor(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The anchor of a bridged loss while this frame's odometry is within odometry_bridge_max_distance of it; beyond
        that the odometry vouches for nothing and the anchor is dropped. None without an anchor or odometry."""
        if self._anchor is None or self._odom is None:
            return None
        if pose_jump(self._anchor[1], self._odom)[0] > self.cfg.odometry_bridge_max_distance:
            self._anchor = None
        return self._anchor

    def _off_dead_reckoning(self, pose: np.ndarray, anchor: tuple[np.ndarray, np.ndarray]) -> str:
        """Why pose disagrees with the odometry's dead reckoning from anchor (the last pose before a loss it bridged,
        and T_odom_base there): farther than odometry_bridge_floor + odometry_bridge_error per metre moved since, or
        than the base rotation limit + odometry_bridge_error per degree; '' when it agrees (or without odometry)."""
        c = self.cfg
        if self._odom is None:
            return ""
        a_pose, a_odom = anchor
        travel, turn = pose_jump(a_odom, self._odom)
        off_t, off_r = pose_jump(a_pose @ invert(a_odom) @ self._odom, pose)
        bound_t = c.odometry_bridge_floor + c.odometry_bridge_error * travel
        bound_r = c.max_jump_rotation_deg + c.odometry_bridge_error * turn
        if off_t <= bound_t and off_r <= bound_r:
            return ""
        log.info("pose %.2f m / %.1f deg off the odometry since the bridged loss (> %.2f m / %.1f deg)",
                 off_t, off_r, bound_t, bound_r)
        return f"odometry: {off_t:.2f} m / {off_r:.1f} deg off its dead reckoning since the loss (> {bound_t:.2f} m)"

    def _track(self, sensor: np.ndarray, frame: FramePoints, prediction: np.ndarray, stamp: float,
               timings: dict[str, float], limits: tuple[float, float] | None = None) -> tuple[Alignment | None, Mode, str]:
        """Refine from the prediction; if rejected or unusually poor, the fallback. Returns (alignment, mode, reason).
        limits: the jump limits (m, deg) of tracking's gate and the fallback's; default _jump_limits of the time since
        the last pose for tracking, fallback_max_jump_* for the fallback."""
        c = self.cfg
        t = time.perf_counter()
        T = self._refine(frame, prediction, timings)
        al = score(self.map, frame, T, c.eval_distance, c.floor_weight_power)
        self._tracked_fitness = al.fitness
        timings["refine"] = time.perf_counter() - t
        verdict = gate(self._thresholds(*(limits or self._jump_limits(stamp))), al.floor, al.inlier_rmse, T, prediction,
                       al.covariance)
        usual = self._usual_fitness()
        if verdict.accepted and al.fitness >= c.fitness_consistency * usual:
            return self._checked(sensor, frame, prediction, al, "tracking", timings)
        why = verdict.reason or f"fitness {al.fitness:.3f} < {c.fitness_consistency:.2f} x recent {usual:.3f}"
        candidates: list[tuple[Alignment, Mode]] = [(al, "tracking")] if verdict.accepted else []
        reasons = [f"tracking: {why}"]
        if self._carried_off(al.fitness, stamp):
            reasons.append(f"fallback skipped: {stamp - self._last_stamp:.2f} s after the last pose")
        elif c.fallback != "none":
            log.info("tracking doubtful (%s); %s fallback", why, c.fallback)
            t = time.perf_counter()
            fb = self._fallback(sensor, frame, prediction)
            timings["fallback"] = time.perf_counter() - t
            if fb is None:
                reasons.append("fallback: no hypothesis")
            else:
                fb_limits = limits or (c.fallback_max_jump_translation, c.fallback_max_jump_rotation_deg)
                v2 = gate(self._thresholds(*fb_limits),
                          fb.floor, fb.inlier_rmse, fb.pose, prediction, fb.covariance)
                if v2.accepted:
                    candidates.append((fb, "fallback"))
                else:
                    reasons.append(f"fallback: {v2.reason}")
        if not candidates:
            return None, "fallback" if c.fallback != "none" else "tracking", "; ".join(reasons)
        best, mode = max(candidates, key=lambda x: x[0].fitness)
        if mode == "fallback" and verdict.accepted and self._same_pose(best.pose, al.pose):
            # the fallback found the tracked pose again: no correction, so tracking's drop ratio applies (in a turn in
            # place the view fits 0.86 of the frames before it, and the stricter fallback ratio lost the track)
            mode = "tracking"
        ratio = c.fallback_fitness_ratio if mode == "fallback" else c.fitness_drop_ratio
        if best.fitness < ratio * usual:  # a kidnap or jump often leaves a poor fit, or an alias, near the old place
            return None, mode, f"{mode} fitness {best.fitness:.3f} < {ratio:.2f} x recent {usual:.3f}"
        checked = self._checked(sensor, frame, prediction, best, mode, timings)
        if checked[0] is not None and mode == "tracking" and c.fallback != "none":
            # the fallback found nothing better: the scene fits less from here, and that is the new baseline (else
            # every frame of a poorer-fitting stretch runs the fallback, ~10x tracking's cost, and drops frames)
            self._recent_fitness.clear()
        return checked

    def _far_below(self, fitness: float) -> bool:
        """Whether a tracked fitness is below lost_fitness_ratio x the recent median (never when the ratio is 0 or
        no recent fitness is known): the frame shows no fit near the old place."""
        return self.cfg.lost_fitness_ratio > 0.0 and fitness < self.cfg.lost_fitness_ratio * self._usual_fitness()

    def _carried_off(self, fitness: float, stamp: float) -> bool:
        """Whether a frame tracked at fitness skips the fallback: _far_below, at most lost_skip_fallback_gap s after
        the last accepted pose."""
        gap = self.cfg.lost_skip_fallback_gap
        return gap > 0.0 and self._last_stamp is not None and stamp - self._last_stamp <= gap and self._far_below(fitness)

    def _same_pose(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether two poses are within same_pose_translation / same_pose_rotation_deg of each other."""
        dt, dr = pose_jump(a, b)
        return dt <= self.cfg.same_pose_translation and dr <= self.cfg.same_pose_rotation_deg

    def _usual_fitness(self) -> float:
        """Median fitness of the last accepted frames (0 when none since the last global pose)."""
        return float(np.median(self._recent_fitness)) if self._recent_fitness else 0.0

    def _checked(self, sensor: np.ndarray, frame: FramePoints, prediction: np.ndarray, al: Alignment, mode: Mode,
                 timings: dict[str, float]) -> tuple[Alignment | None, Mode, str]:
        """(al, mode, '') unless al moved beyond the base tracking jump limits and a distinct pose nearby fits better."""
        c = self.cfg
        if gate(self._thresholds(c.max_jump_translation, c.max_jump_rotation_deg), 1.0, 0.0, al.pose, prediction).accepted:
            return al, mode, ""
        t = time.perf_counter()
        why = self._better_elsewhere(sensor, frame, prediction, al)
        timings["jump_check"] = time.perf_counter() - t
        return (None, mode, why) if why else (al, mode, "")

    def _better_elsewhere(self, sensor: np.ndarray, frame: FramePoints, prediction: np.ndarray, pose: Alignment) -> str:
        """Why a pose that jumped from the prediction is ambiguous: the global search within jump_check_radius of
        the prediction has a distinct pose that fits better; '' when none does."""
        c = self.cfg
        if c.jump_check_radius <= 0:
            return ""
        hyps = self.global_localizer.hypotheses(self._fine(sensor), frame, prediction, self._search_ff(frame), c.jump_check_radius)
        apart = [(h.fitness, d) for h in hyps if h.fitness > pose.fitness
                 and (d := pose_jump(h.pose, pose.pose)[0]) > c.global_distinct_distance]
        if not apart:
            return ""
        fit, dist = max(apart)
        log.info("pose ambiguous: fitness %.3f vs %.3f at %.2f m", pose.fitness, fit, dist)
        return f"ambiguous: fitness {pose.fitness:.3f} < {fit:.3f} of a pose {dist:.2f} m away"

    @property
    def _icp_settings(self) -> tuple[float, int, float, float]:
        """Tracking's ICP settings (max distance, iterations, kernel scale, min step), as icp_point_to_plane takes them."""
        c = self.cfg
        return c.icp_max_distance, c.icp_max_iterations, c.icp_kernel_scale, c.icp_min_step

    def _fallback(self, sensor: np.ndarray, frame: FramePoints, prediction: np.ndarray) -> Alignment | None:
        """Best polished hypothesis near the prediction (hypotheses: FF on the crop (cached descriptors), the local
        correlative search, or the full FF-LOGO pipeline on the crop); tracking's ICP on the whole frame follows a
        polish on fallback_polish_points of it."""
        c = self.cfg
        gl = self.global_localizer
        ff_frame = self._ff_frame(frame) if c.fallback == "ff" else None
        if c.fallback == "planar":
            hyps = gl.local_hypotheses(self._fine(sensor), prediction, c.fallback_radius, c.fallback_max_hypotheses)
        elif c.fallback == "ff":
            if ff_frame is None:
                return None
            hyps = gl.local_ff_hypotheses(ff_frame, frame, prediction, c.fallback_max_hypotheses)
        else:
            center, radius = footprint(prediction, frame.points, c.crop_margin, c.crop_radius)
            try:
                hyps = [self.register_fn(self._fine(sensor), self.map.crop_fine(center, radius))]
            except ValueError as exc:
                log.info("FF-LOGO fallback failed: %s", exc)
                return None
        polished = gl.polish_all(frame, hyps, fine_points=c.fallback_polish_points,
                                 fine_iterations=c.fallback_polish_iterations)
        best = max(polished, key=lambda a: a.fitness, default=None)
        if best is None or not 0 < c.fallback_polish_points < len(frame.points):
            return best
        # polished on part of the frame: the best one gets tracking's ICP on all of it
        T = icp_point_to_plane(self.map, frame, best.pose, *self._icp_settings)
        return score(self.map, frame, T, c.eval_distance, c.floor_weight_power)

    def _refine(self, frame: FramePoints, prediction: np.ndarray, timings: dict[str, float]) -> np.ndarray:
        """Tracking refinement: FF-LOGO (LOGO from the best-fitting of the FF coarse poses and the prediction), LOGO
        from the prediction, or one weighted point-to-plane ICP from it."""
        c = self.cfg
        args = self._icp_settings
        if c.tracking_refiner == "icp":
            return icp_point_to_plane(self.map, frame, prediction, *args)
        start = prediction
        if c.tracking_refiner == "ff_logo":
            t = time.perf_counter()
            start = self._ff_start(frame, prediction)
            timings["ff"] = time.perf_counter() - t
        T = logo_track(self.map, frame, start, c.registration, *args, c.logo_patch_points)[0]
        alt = self._velocity_prediction
        if alt is not None:
            jump_t, jump_r = pose_jump(alt, prediction)
            if jump_t > c.odometry_check_translation or jump_r > c.odometry_check_rotation_deg:  # wheel slip?
                T_alt = logo_track(self.map, frame, alt, c.registration, *args, c.logo_patch_points)[0]
                fits = [self.map.fitness(frame.points, X, c.eval_distance) for X in (T, T_alt)]
                log.debug("odometry and velocity disagree by %.3f m / %.1f deg: fits %.3f / %.3f", jump_t, jump_r, *fits)
                T = T_alt if fits[1] > fits[0] else T
        return T

    def _still(self, prediction: np.ndarray) -> list[np.ndarray]:
        """[the last pose] when the motion model moves the prediction away from it, else []: after a gap in a turn
        that slows down (a spin in place), the velocity of the gap overshoots the next frame by 10 deg and more."""
        last = self.motion.pose
        if not self.cfg.still_start or last is None or np.allclose(last, prediction, atol=1e-9):
            return []
        return [last]

    def _still_or(self, frame: FramePoints, prediction: np.ndarray) -> np.ndarray:
        """The last pose when it fits better than the prediction by ff_min_gain (see _still), else the prediction."""
        still = self._still(prediction)
        if not still:
            return prediction
        probe = frame.points[:: max(1, len(frame.points) // 500)]
        fits = [self.map.fitness(probe, T, self.cfg.eval_distance) for T in (prediction, still[0])]
        return still[0] if fits[1] >= fits[0] + self.cfg.ff_min_gain else prediction

    def _ff_start(self, frame: FramePoints, prediction: np.ndarray) -> np.ndarray:
        """The best-fitting (at eval_distance) of the prediction, the FF coarse poses and the last pose (_still); an
        FF pose or the last one must beat the prediction by ff_min_gain."""
        c = self.cfg
        ff_frame = self._ff_frame(frame)
        if ff_frame is None:
            return prediction
        # with odometry, the constant-velocity prediction competes too (wheel slip makes the odometry delta wrong)
        preds = [prediction] + ([self._velocity_prediction] if self._velocity_prediction is not None else [])
        cands = preds + self.engine.tracking_hypotheses(ff_frame, prediction, c.ff_hypotheses) + self._still(prediction)
        probe = frame.points[:: max(1, len(frame.points) // 500)]  # ~500 points rank the candidates
        fits = [self.map.fitness(probe, T, c.eval_distance) for T in cands]
        base = int(np.argmax(fits[:len(preds)]))
        best = int(np.argmax(fits))
        if best >= len(preds) and fits[best] < fits[base] + c.ff_min_gain:  # corridors/walls: flat fitness, no slide
            best = base
        if best:
            log.debug("FF start: candidate %d fits %.3f vs prediction %.3f", best, fits[best], fits[0])
        return cands[best]

    def _global(self, sensor: np.ndarray, frame: FramePoints, stamp: float, prediction: np.ndarray | None,
                timings: dict[str, float]) -> Estimate:
        """Global localization (near the initial pose when one was set); accept or flag."""
        c = self.cfg
        t = time.perf_counter()
        al, top, account = self.global_localizer.search(self._fine(sensor), frame, self._initial_pose, self._search_ff(frame))
        timings["global"] = time.perf_counter() - t
        n = len(frame.points)
        if al is None:
            self._missed(top, stamp)
            reason = f"global localization failed ({account})"
            return self._reject(stamp, prediction, "global", reason, n, timings)
        if self._initial_pose is None and (agree := self._agreeing(al, stamp, n)) < c.global_confirm_frames:
            if c.global_decisive_ratio is None or al.runner_up >= c.global_decisive_ratio:
                reason = f"relocalization unconfirmed: {agree} of {c.global_confirm_frames} frames agree ({account})"
                return self._reject(stamp, prediction, "global", reason, n, timings)
            log.info("global pose decisive (runner-up %.2f of its fitness < %.2f): accepted unconfirmed", al.runner_up,
                     c.global_decisive_ratio)
        self._confirmed = [] if self._pending is None else self._pending.track[:-1]
        self._initial_pose = None
        self._pending = None
        self._anchor = None  # an independent whole-map pose: the odometry's dead reckoning no longer bounds the track
        self._lost = False
        if prediction is None or not gate(self._thresholds(c.fallback_max_jump_translation, c.fallback_max_jump_rotation_deg),
                                          1.0, 0.0, al.pose, prediction).accepted:
            self.motion.reset()  # a real jump (kidnap, new initial pose): the old velocity means nothing
        for e in self._confirmed[-1:]:  # the velocity from the last frame the confirmed pose was tracked to
            self.motion.update(e.pose, e.stamp)
        return self._accept(al, stamp, "global", n, timings, frame)

    def take_confirmed(self) -> list[Estimate]:
        """The poses, now accepted, of the earlier frames that the global pose confirmed by the last frame placed
        (its first search's frame and those tracked from it, oldest first); each is returned once."""
        with self._lock:
            out, self._confirmed = self._confirmed, []
            return out

    def _agreeing(self, al: Alignment, stamp: float, n: int) -> int:
        """How many consecutive frames' searches agree on al's pose (this frame's included); it becomes the pending
        pose. Agreeing: within global_distinct_distance of the pending pose, plus the reach of the time between them."""
        c = self.cfg
        pose = al.pose
        agrees = self._agrees(pose, stamp)
        count = self._pending.agreeing + 1 if agrees else 1
        track = self._pending.track if agrees else []
        motion = self._pending.motion if agrees else MotionModel(c.max_prediction_dt)
        motion.update(pose, stamp)
        self._pending = Pending(pose.copy(), stamp, count, track=track + [self._estimate(al, stamp, "global", n)], motion=motion)
        log.info("global pose %s: %d of %d frames agree", np.round(pose[:3, 3], 2), count, c.global_confirm_frames)
        return count

    def _agrees(self, pose: np.ndarray, stamp: float) -> bool:
        """True when pose lies within global_distinct_distance of the pending pose, plus the reach of the time since
        it (at most max_prediction_dt)."""
        if (p := self._pending) is None:
            return False
        dt = stamp - p.stamp
        reach_t, reach_r = self._reach(dt)
        jump_t, jump_r = pose_jump(pose, p.pose)
        return 0.0 < dt <= self.cfg.max_prediction_dt and jump_t <= self.cfg.global_distinct_distance + reach_t and jump_r <= reach_r

    def _missed(self, top: Alignment | None, stamp: float) -> None:
        """A search that accepted nothing: a miss against the pending pose (dropped after global_confirm_max_misses in a
        row), unless it was ambiguous with the pending pose as its best (no evidence against it)."""
        if self._pending is None or (top is not None and self._agrees(top.pose, stamp)):
            return
        self._pending.misses += 1
        if self._pending.misses > self.cfg.global_confirm_max_misses:
            self._pending = None

    def _advance_pending(self, frames: list[tuple[np.ndarray, float, np.ndarray | None]]) -> None:
        """Track the pending global pose through frames newer than it (ICP from its constant-velocity prediction, the
        tracking gate and fitness_drop_ratio of the track's last fitness; a rejected frame is skipped), so that the
        next frame's search is compared with where the robot got to. After pending_track_max_failures rejected frames
        in a row the pending pose is dropped."""
        c = self.cfg
        args = self._icp_settings
        tracked = 0
        for points, stamp, _ in frames:
            p = self._pending
            frame = self._frame(self._valid(points))
            if stamp <= p.stamp or len(frame.points) < c.min_frame_points:
                continue
            prediction = p.motion.predict(stamp)  # constant velocity along the track (none yet: its last pose)
            T = icp_point_to_plane(self.map, frame, prediction, *args)
            al = score(self.map, frame, T, c.eval_distance, c.floor_weight_power)
            if gate(self._thresholds(*self._reach(stamp - p.stamp)), al.floor, al.inlier_rmse, T, prediction,
                    al.covariance).accepted and al.fitness >= c.fitness_drop_ratio * p.track[-1].fitness:
                p.pose, p.stamp = T, stamp
                p.motion.update(T, stamp)
                p.track.append(self._estimate(al, stamp, "tracking", len(frame.points)))
                tracked += 1
                p.track_failures = 0
                continue
            p.track_failures += 1
            if p.track_failures >= c.pending_track_max_failures:
                log.info("unconfirmed global pose %s dropped: %d frames in a row did not track", np.round(p.pose[:3, 3], 2),
                         p.track_failures)
                self._pending = None
                return
        log.info("unconfirmed global pose tracked through %d of %d frames", tracked, len(frames))

    def _reacquire(self, sensor: np.ndarray, frame: FramePoints, prediction: np.ndarray, gap: float,
                   timings: dict[str, float]) -> tuple[Alignment | None, str]:
        """After a gap (dropped frames, a long global search, an occlusion) that tracking could not bridge: the
        global search around the prediction, within the distance max_speed allows (+ crop_margin)."""
        c = self.cfg
        radius = min(c.max_speed * gap + c.crop_margin, c.reacquire_max_radius)
        t = time.perf_counter()
        al, account = self.global_localizer.localize(self._fine(sensor), frame, prediction, self._search_ff(frame), radius)
        timings["reacquire"] = time.perf_counter() - t
        log.info("reacquire after a %.2f s gap within %.1f m: %s", gap, radius, account)
        return al, f"reacquire within {radius:.1f} m failed ({account})"

    def _thresholds(self, jump_t: float, jump_r: float) -> GateThresholds:
        """Tracking/fallback gate with the given jump limits."""
        c = self.cfg
        return GateThresholds(c.min_fitness, c.max_inlier_rmse, jump_t, jump_r, c.max_translation_std)

    def _accept(self, al: Alignment, stamp: float, mode: Mode, n: int, timings: dict[str, float],
                frame: FramePoints | None = None) -> Estimate:
        """Record an accepted pose and return its estimate (its covariance raised by the fitness profile of frame
        when covariance_profile_max_shift is set)."""
        c = self.cfg
        if frame is not None and c.covariance_profile_max_shift > 0.0:
            probe = frame.points[:: max(1, len(frame.points) // 500)]
            shifts = tuple(np.arange(1, int(c.covariance_profile_max_shift / c.eval_distance + 1e-9) + 1) * c.eval_distance)
            al = replace(al, covariance=profile_inflated(al.covariance, al.pose, lambda T: self.map.fitness(
                probe, T, c.eval_distance), shifts, c.covariance_profile_ratio))
        self._localized_once = True
        self._rejections = 0
        self._pending = None
        if mode == "global":
            # a search's pose (whole map or a reacquire) starts a new baseline for the consistency checks: after a
            # gap the scene may fit far less than the frames before it (vga_ware in real time: 0.97 before a turn in
            # place, 0.64 after it, and every frame after a right reacquire failed 0.8 x the old median)
            self._recent_fitness.clear()
        self._recent_fitness.append(al.fitness)
        self._full_catch_ups = c.catch_up_full_frames if mode == "global" else max(self._full_catch_ups - 1, 0)
        # a fallback corrects the track: the jump from the last pose is its error, and a velocity from it overshoots
        # the frames after it (on vga_ware3 the catch-up slid from 0.24 to 0.47 m off)
        keep = mode == "fallback" and c.fallback_keeps_velocity
        self.motion.update(al.pose, stamp, self._odom, keep_velocity=keep)
        self._last_pose = al.pose.copy()
        self._last_stamp = stamp
        self._last_covariance = al.covariance
        return self._estimate(al, stamp, mode, n, timings)

    def _estimate(self, al: Alignment, stamp: float, mode: Mode, n: int,
                  timings: dict[str, float] | None = None) -> Estimate:
        """The accepted estimate of al, its covariance with the configured floor (covariance_floor_*)."""
        c = self.cfg
        cov = with_floor(al.covariance, c.covariance_floor_translation, np.radians(c.covariance_floor_rotation_deg))
        return Estimate(stamp, al.pose.copy(), cov, "tracking", mode, al.fitness, al.inlier_rmse, 0.0, "", n, timings or {})

    def _reject(self, stamp: float, prediction: np.ndarray | None, mode: Mode, reason: str, n: int,
                timings: dict[str, float]) -> Estimate:
        """A flagged estimate: the prediction as pose once localized, status rejected / lost / initializing."""
        if not self._localized_once:
            status: Status = "initializing"
        elif self._lost:
            status = "lost"
        else:
            status = "rejected"
        pose = prediction if prediction is not None else self._last_pose
        pose = None if pose is None else pose.copy()
        return Estimate(stamp, pose, UNKNOWN_COVARIANCE.copy(), status, mode, 0.0, float("inf"), 0.0, reason, n, timings)
