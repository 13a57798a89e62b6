"""Matcher stereo model: render the rectified left/right images by ray casting, match them with OpenCV StereoSGBM."""
from __future__ import annotations

import logging
import time
from functools import lru_cache

import cv2
import numpy as np
import open3d as o3d

from .scenes import Scene
from .stereo import MatcherConfig, StereoConfig, StereoFrame, pixel_rays
from .texture import expose, exposure_gain, shade

log = logging.getLogger(__name__)

_MODES = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY, "hh": cv2.STEREO_SGBM_MODE_HH}


@lru_cache(maxsize=8)
def _unit_rays(width: int, height: int, hfov_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(N,3) float32 unit ray directions of the pixels (optical frame) and each ray's length per unit depth."""
    rays = pixel_rays(StereoConfig(width=width, height=height, hfov_deg=hfov_deg)).reshape(-1, 3)
    norm = np.linalg.norm(rays, axis=1)
    return (rays / norm[:, None]).astype(np.float32), norm.astype(np.float32)


def _cast(scene: Scene, T_map_camera: np.ndarray, cfg: StereoConfig, pixels: np.ndarray | None = None
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ray cast of the camera's pixels (all, or the flat indices given): triangle id (-1 on a miss), hit points,
    triangle normals, ray directions (map frame, float32) and the optical depth z (inf on a miss)."""
    unit, norm = _unit_rays(cfg.width, cfg.height, cfg.hfov_deg)
    if pixels is not None:
        unit, norm = unit[pixels], norm[pixels]
    rays = np.empty((len(unit), 6), dtype=np.float32)
    rays[:, :3] = T_map_camera[:3, 3]
    np.matmul(unit, T_map_camera[:3, :3].T.astype(np.float32), out=rays[:, 3:])
    ans = scene.raycaster.cast_rays(o3d.core.Tensor.from_numpy(rays))
    t = ans["t_hit"].numpy()
    tri = ans["primitive_ids"].numpy().astype(np.int64)
    tri[~np.isfinite(t)] = -1
    dirs = rays[:, 3:]
    hits = rays[:, :3] + dirs * np.where(tri >= 0, t, 0.0)[:, None]
    return tri, hits, ans["primitive_normals"].numpy(), dirs, t / norm


def render(scene: Scene, T_map_camera: np.ndarray, cfg: StereoConfig, colour: bool = True
           ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """Radiance of one camera: gray (H,W), rgb (H,W,3) or None, the noise-free optical depth z (H,W, inf on miss)
    and the triangle each pixel sees (H,W, -1 on a miss)."""
    tri, hits, normals, dirs, z = _cast(scene, T_map_camera, cfg)
    gray, rgb = shade(scene, tri, hits, normals, dirs, z, cfg.focal, cfg.matcher.texture, colour)
    H, W = cfg.height, cfg.width
    return (gray.reshape(H, W), None if rgb is None else rgb.reshape(H, W, 3), z.astype(np.float64).reshape(H, W),
            tri.reshape(H, W))


def warp_to_right(gray: np.ndarray, z: np.ndarray, tri: np.ndarray, focal: float, baseline: float,
                  max_step: float = 0.5) -> np.ndarray:
    """The right camera's radiance (H,W) from the left view's, NaN where the left view does not show what it sees.

    A rectified right pixel u sees the left pixel u + f b / z on its row. Each pair of neighbouring left pixels on
    one surface (same triangle, or disparities within max_step px, both hit or both missed) spans a stretch of the
    right row; the right pixel centres on it get the radiance interpolated along it, and where stretches
    overlap the nearer one (larger disparity) wins. Disoccluded pixels, the band at the right border and stretches
    longer than 1 + 2 max_step px are left NaN, for the caller to ray cast. Surfaces are Lambertian here, so the
    radiance of a point is the same from both cameras."""
    H, W = gray.shape
    d = np.where(np.isfinite(z), focal * baseline / np.where(np.isfinite(z), z, 1.0), 0.0).astype(np.float32)
    u_r = np.arange(W, dtype=np.float32)[None, :] - d
    a, b = u_r[:, :-1], u_r[:, 1:]
    ta, tb = tri[:, :-1], tri[:, 1:]
    same = (ta == tb) | ((np.abs(d[:, 1:] - d[:, :-1]) <= max_step) & ((ta >= 0) == (tb >= 0)))
    ok = same & (b > a) & (b - a <= 1.0 + 2.0 * max_step)
    rows, cols = np.nonzero(ok)
    a, b = a[rows, cols], b[rows, cols]
    first = np.ceil(a)
    count = (np.floor(b) - first + 1).astype(np.int64)  # right pixel centres k with a <= k <= b: 0 to 3
    seg = np.repeat(np.arange(len(rows)), count)
    k = first[seg] + (np.arange(len(seg)) - np.repeat(np.cumsum(count) - count, count))
    inside = (k >= 0) & (k <= W - 1)
    seg, k = seg[inside], k[inside]
    r, c = rows[seg], cols[seg]
    t = (k - a[seg]) / (b[seg] - a[seg])
    value = gray[r, c] * (1.0 - t) + gray[r, c + 1] * t
    disp = (d[r, c] * (1.0 - t) + d[r, c + 1] * t).astype(np.float32)
    flat = r * W + k.astype(np.int64)
    nearest = np.full(H * W, -1.0, dtype=np.float32)
    np.maximum.at(nearest, flat, disp)  # a z-buffer in disparity: the nearest stretch over each pixel wins
    win = disp >= nearest[flat]
    out = np.full(H * W, np.nan, dtype=np.float32)
    out[flat[win]] = value[win]
    return out.reshape(H, W)


def render_right(scene: Scene, T_right: np.ndarray, cfg: StereoConfig, gray_l: np.ndarray, z_l: np.ndarray,
                 tri_l: np.ndarray) -> np.ndarray:
    """The right view: warped from the left one (warp_to_right), only the pixels it leaves open ray cast and shaded;
    every pixel cast when cfg.matcher.right_view is 'cast'."""
    if cfg.matcher.right_view == "cast":
        return render(scene, T_right, cfg, colour=False)[0]
    gray = warp_to_right(gray_l, z_l, tri_l, cfg.focal, cfg.baseline)
    flat = gray.reshape(-1)
    todo = np.flatnonzero(np.isnan(flat))
    if len(todo):
        tri, hits, normals, dirs, z = _cast(scene, T_right, cfg, todo)
        flat[todo] = shade(scene, tri, hits, normals, dirs, z, cfg.focal, cfg.matcher.texture, False)[0]
    log.debug("right view: %d of %d pixels ray cast", len(todo), flat.size)
    return gray


def sgbm(left: np.ndarray, right: np.ndarray, m: MatcherConfig, disparities: int) -> np.ndarray:
    """Disparity in pixels (float32, NaN where OpenCV found no match) of a rectified 8-bit pair."""
    cn = 1 if left.ndim == 2 else left.shape[2]
    matcher = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=disparities, blockSize=m.block_size,
        P1=m.p1 * cn * m.block_size ** 2, P2=m.p2 * cn * m.block_size ** 2, disp12MaxDiff=m.disp12_max_diff,
        preFilterCap=m.pre_filter_cap, uniquenessRatio=m.uniqueness, speckleWindowSize=m.speckle_window,
        speckleRange=m.speckle_range, mode=_MODES[m.mode])
    raw = matcher.compute(left, right)  # int16, 4 fractional bits; invalid = minDisparity - 1 (scaled)
    disp = raw.astype(np.float32) / 16.0
    disp[raw <= 0] = np.nan
    if m.texture_threshold > 0:
        disp[texture_energy(left, m.block_size) < m.texture_threshold] = np.nan
    return disp


def texture_energy(image: np.ndarray, block: int) -> np.ndarray:
    """Mean absolute horizontal gradient (gray levels per pixel) over a block x block window."""
    grad = np.abs(cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=1)) * 0.5
    return cv2.blur(grad, (block, block))


def capture_matcher(scene: Scene, T_map_camera: np.ndarray, cfg: StereoConfig, rng: np.random.Generator,
                    timings: dict[str, float] | None = None) -> StereoFrame:
    """One stereo frame of the matcher model: render both views, add sensor noise, SGBM, disparity -> points."""
    t0 = time.perf_counter()
    gray_l, rgb_l, z_true, tri_l = render(scene, T_map_camera, cfg, colour=cfg.rgb)
    t1 = time.perf_counter()
    T_right = T_map_camera.copy()
    T_right[:3, 3] = T_map_camera[:3, 3] + T_map_camera[:3, 0] * cfg.baseline
    gray_r = render_right(scene, T_right, cfg, gray_l, z_true, tri_l)
    t2 = time.perf_counter()
    tex = cfg.matcher.texture
    gain = exposure_gain(gray_l, tex)
    disp = sgbm(expose(gray_l, gain, tex, rng), expose(gray_r, gain, tex, rng), cfg.matcher, cfg.disparities)
    if timings is not None:  # seconds per stage, for `fflogo simulate timing`
        timings.update(render_left=t1 - t0, render_right=t2 - t1, match=time.perf_counter() - t2)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = cfg.focal * cfg.baseline / (disp + cfg.disparity_offset)
    valid = np.isfinite(z) & (z >= cfg.min_range) & (z <= cfg.max_range)
    pts = np.where(valid[..., None], pixel_rays(cfg) * np.where(valid, z, 0.0)[..., None], np.nan).astype(np.float32)
    log.debug("matcher stereo frame: %d of %d pixels valid", int(valid.sum()), valid.size)
    return StereoFrame(points=pts, rgb=rgb_l, true_depth=z_true)
