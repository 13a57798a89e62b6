"""Wheeled robot: camera extrinsic (REP-103) and smooth collision-free drives through a scene's free space."""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.csgraph import dijkstra
from scipy.spatial.transform import Rotation

from ..geometry import make_transform
from .scenes import GRID_RES, Scene

log = logging.getLogger(__name__)

# camera optical frame (z forward, x right, y down) on base_link (x forward, y left, z up), pitched down a little
CAMERA_XYZ: tuple[float, float, float] = (0.25, 0.0, 0.55)
_R_BASE_OPTICAL = Rotation.from_euler("y", np.radians(8.0)).as_matrix() @ np.array(
    [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
CAMERA_RPY: tuple[float, float, float] = tuple(float(a) for a in Rotation.from_matrix(_R_BASE_OPTICAL).as_euler("xyz"))
CAMERA_EXTRINSIC: np.ndarray = make_transform(_R_BASE_OPTICAL, CAMERA_XYZ)  # T_base_camera_optical
LIDAR_HEIGHT = 1.0  # mapping LiDAR height above the floor


@dataclass
class DriveConfig:
    """Trajectory parameters: speed range, lateral acceleration, yaw rate, clearance and body wobble."""

    v_min: float = 0.3
    v_max: float = 1.5
    a_lat: float = 0.6
    # a wheeled base turns at a bounded rate: it slows in curves to keep its yaw rate, and where the route doubles
    # back (a dead end, the end of an aisle) it stops and turns in place (nav2's rotate-to-heading runs at ~1 rad/s)
    max_yaw_rate_deg: float = 60.0
    max_yaw_accel_deg: float = 180.0
    turn_in_place_deg: float = 45.0  # heading error beyond which the base stops and turns in place
    clearance: float = 0.6
    goal_clearance: float = 1.0
    wobble_deg: float = 0.6
    smooth_m: float = 0.8
    leg_range: tuple[float, float] = (4.0, 14.0)


def _grid_graph(scene: Scene, step: int) -> tuple[sparse.csr_matrix, np.ndarray]:
    """8-connected free-space graph (edge cost favours clearance) on a grid subsampled by `step`."""
    free = scene.free_grid[::step, ::step]
    clear = scene.clearance[::step, ::step]
    nx, ny = free.shape
    idx = -np.ones(free.shape, dtype=np.int64)
    cells = np.argwhere(free)
    idx[free] = np.arange(len(cells))
    rows, cols, w = [], [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = cells
        b = a + np.array([di, dj])
        ok = (b[:, 0] >= 0) & (b[:, 0] < nx) & (b[:, 1] >= 0) & (b[:, 1] < ny)
        a, b = a[ok], b[ok]
        ok = free[b[:, 0], b[:, 1]]
        a, b = a[ok], b[ok]
        c = np.minimum(clear[a[:, 0], a[:, 1]], clear[b[:, 0], b[:, 1]])
        rows.append(idx[a[:, 0], a[:, 1]])
        cols.append(idx[b[:, 0], b[:, 1]])
        w.append(np.hypot(di, dj) * step * GRID_RES * (1.0 + 1.5 / np.maximum(c, 0.1)))
    r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    g = sparse.coo_matrix((np.concatenate([ww, ww]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                          shape=(len(cells), len(cells))).tocsr()
    return g, cells


def plan_route(scene: Scene, rng: np.random.Generator, length: float, cfg: DriveConfig,
               start: np.ndarray | None = None) -> np.ndarray:
    """A chain of shortest paths between random goals, at least `length` metres long: (K,2) xy."""
    step = 2
    g, cells = _grid_graph(scene, step)
    xy_cells = scene.grid_origin + (cells * step + 0.5) * GRID_RES
    clear = scene.clearance[cells[:, 0] * step, cells[:, 1] * step]
    good = np.flatnonzero(clear >= cfg.clearance)
    open_goals = np.flatnonzero(clear >= cfg.goal_clearance)
    if len(open_goals) == 0:
        open_goals = good
    if start is None:
        cur = int(rng.choice(good))
    else:
        cur = int(np.argmin(np.linalg.norm(xy_cells - start, axis=1)))
    route, total, visited = [xy_cells[cur]], 0.0, np.zeros(len(cells))
    while total < length:
        dist, pred = dijkstra(g, indices=cur, return_predecessors=True)
        eucl = np.linalg.norm(xy_cells - xy_cells[cur], axis=1)
        cand = open_goals[(eucl[open_goals] > cfg.leg_range[0]) & (eucl[open_goals] < cfg.leg_range[1])
                          & np.isfinite(dist[open_goals])]
        if len(route) > 5:  # keep going forward: no U-turns in front of a wall
            heading = route[-1] - route[-6]
            ahead = (xy_cells[cand] - xy_cells[cur]) @ heading > 0.3 * eucl[cand] * np.linalg.norm(heading)
            if ahead.any():
                cand = cand[ahead]
        if len(cand) == 0:
            cand = good[np.isfinite(dist[good]) & (eucl[good] > 1.0)]
        if len(cand) == 0:
            raise ValueError(f"scene {scene.seed}: no reachable free space to drive through")
        score = rng.random(len(cand)) / (1.0 + visited[cand])  # prefer unexplored goals
        goal = int(cand[np.argmax(score)])
        path = [goal]
        while path[-1] != cur:
            path.append(int(pred[path[-1]]))
        path = path[::-1][1:]
        pts = xy_cells[path]
        total += float(np.linalg.norm(np.diff(np.vstack([route[-1], pts]), axis=0), axis=1).sum())
        route.extend(pts)
        near = np.linalg.norm(xy_cells[:, None] - pts[None, :: max(1, len(pts) // 10)], axis=2).min(axis=1) < 3.0
        visited += near
        cur = goal
    return np.asarray(route)


def _smooth(scene: Scene, route: np.ndarray, cfg: DriveConfig, spacing: float = 0.05) -> np.ndarray:
    """Resample a route at `spacing` and low-pass it, keeping it collision-free."""
    seg = np.linalg.norm(np.diff(route, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 1e-9])
    s, route = s[keep], route[keep]
    su = np.arange(0.0, s[-1], spacing)
    xy = np.stack([np.interp(su, s, route[:, 0]), np.interp(su, s, route[:, 1])], axis=1)
    for sigma in (cfg.smooth_m, cfg.smooth_m / 2, cfg.smooth_m / 4, 0.0):
        sm = ndimage.gaussian_filter1d(xy, sigma / spacing, axis=0, mode="nearest") if sigma > 0 else xy
        if scene.clearance_at(sm).min() >= 0.35:
            return sm
    return xy


def drive(scene: Scene, rng: np.random.Generator, duration: float, rate: float, cfg: DriveConfig | None = None,
          start_time: float = 0.0, start: np.ndarray | None = None) -> list[tuple[float, np.ndarray]]:
    """Frames at `rate` Hz for `duration` s: (stamp, T_map_base), planar with a small pitch/roll wobble."""
    cfg = cfg or DriveConfig()
    n = int(round(duration * rate))
    route = plan_route(scene, rng, cfg.v_max * duration + 2.0, cfg, start)
    path = _smooth(scene, route, cfg)
    d = np.gradient(path, axis=0)
    yaw_path = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    ds = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s_path = np.concatenate([[0.0], np.cumsum(ds)])
    kappa = np.abs(np.gradient(yaw_path, s_path, edge_order=1))
    kappa = ndimage.maximum_filter1d(ndimage.gaussian_filter1d(kappa, 10), 40)
    dt = 1.0 / rate
    # smooth random speed profile in time, capped by lateral acceleration in curves
    t_fine = np.arange(0, n + 1) * dt
    noise = ndimage.gaussian_filter1d(rng.normal(size=len(t_fine) + 60), 3.0 * rate, mode="wrap")[30:-30]
    noise = (noise - noise.min()) / max(np.ptp(noise), 1e-9)
    v_des = cfg.v_min + (cfg.v_max - cfg.v_min) * (0.25 + 0.75 * noise)
    ramp = min(int(rate), len(v_des))  # gentle start (over the whole drive when it is under a second)
    v_des[:ramp] *= np.linspace(0.5, 1.0, ramp)
    ss, yaw, v = _follow(s_path, yaw_path, kappa, v_des, dt, cfg)
    x, y = np.interp(ss, s_path, path[:, 0]), np.interp(ss, s_path, path[:, 1])
    tt = np.arange(n) * dt
    ph = rng.uniform(0, 2 * np.pi, 4)
    fr = rng.uniform(0.4, 1.6, 4)
    amp = np.radians(cfg.wobble_deg)
    roll = amp * (0.6 * np.sin(2 * np.pi * fr[0] * tt + ph[0]) + 0.4 * np.sin(2 * np.pi * fr[1] * tt + ph[1]))
    pitch = amp * (0.6 * np.sin(2 * np.pi * fr[2] * tt + ph[2]) + 0.4 * np.sin(2 * np.pi * fr[3] * tt + ph[3]))
    z = 0.004 * np.sin(2 * np.pi * fr[0] * 1.7 * tt + ph[3])
    out = []
    for k in range(n):
        R = Rotation.from_euler("ZYX", [yaw[k], pitch[k], roll[k]]).as_matrix()
        out.append((start_time + k * dt, make_transform(R, (x[k], y[k], z[k]))))
    log.debug("drive: %d frames, %.1f m, mean speed %.2f m/s", n, ss[-1], np.mean(v))
    return out


def _follow(s_path: np.ndarray, yaw_path: np.ndarray, kappa: np.ndarray, v_des: np.ndarray, dt: float,
            cfg: DriveConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc length, yaw and speed per frame along the path: speed in [v_min, v_max] capped by lateral acceleration and
    the yaw rate in curves (+-1 m/s^2), yaw following the path's heading at bounded rate and acceleration, a stop and
    a turn in place where the heading lags more than turn_in_place_deg (the route doubles back)."""
    w_max, a_w = np.radians(cfg.max_yaw_rate_deg), np.radians(cfg.max_yaw_accel_deg)
    s, heading, w, ss, yaws, v = 0.0, float(yaw_path[0]), 0.0, [], [], []
    for k in range(len(v_des) - 1):
        ss.append(min(s, s_path[-1]))
        yaws.append(heading)
        kap = max(float(np.interp(s, s_path, kappa)), 1e-6)
        cap = min(v_des[k], np.sqrt(cfg.a_lat / kap), w_max / kap)
        ahead = s + (v[-1] ** 2 / 2.0 + v[-1] * dt if v else 0.0)  # where it could stop (1 m/s^2)
        turning = abs(float(np.interp(ahead, s_path, yaw_path)) - heading) > np.radians(cfg.turn_in_place_deg)
        vk = 0.0 if turning else float(np.clip(cap, cfg.v_min, cfg.v_max))
        if v:  # limit acceleration to 1 m/s^2
            vk = float(np.clip(vk, max(v[-1] - dt, 0.0), v[-1] + dt))
        v.append(vk)
        s += vk * dt
        err = float(np.interp(min(s, s_path[-1]), s_path, yaw_path)) - heading
        w_des = np.sign(err) * min(w_max, abs(err) / dt, np.sqrt(2.0 * a_w * abs(err)))  # brakes before the heading
        w = float(np.clip(w_des, w - a_w * dt, w + a_w * dt))
        heading += w * dt
    return np.asarray(ss), np.asarray(yaws), np.asarray(v)


def camera_pose(T_map_base: np.ndarray) -> np.ndarray:
    """T_map_camera_optical from the base pose and CAMERA_EXTRINSIC."""
    return T_map_base @ CAMERA_EXTRINSIC
