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


def render(scene: Scene, T_map_camera: np.ndarray, cfg: StereoConfig, colour: bool = True
           ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Radiance of one camera: gray (H,W), rgb (H,W,3) or None, the noise-free optical depth z (H,W, inf on miss)."""
    unit, norm = _unit_rays(cfg.width, cfg.height, cfg.hfov_deg)
    rays = np.empty((len(unit), 6), dtype=np.float32)
    rays[:, :3] = T_map_camera[:3, 3]
    np.matmul(unit, T_map_camera[:3, :3].T.astype(np.float32), out=rays[:, 3:])
    ans = scene.raycaster.cast_rays(o3d.core.Tensor.from_numpy(rays))
    t = ans["t_hit"].numpy()
    tri = ans["primitive_ids"].numpy().astype(np.int64)
    tri[~np.isfinite(t)] = -1
    dirs = rays[:, 3:]
    hits = rays[:, :3] + dirs * np.where(tri >= 0, t, 0.0)[:, None]
    z = t / norm
    gray, rgb = shade(scene, tri, hits, ans["primitive_normals"].numpy(), dirs, z, cfg.focal, cfg.matcher.texture,
                      colour)
    H, W = cfg.height, cfg.width
    return gray.reshape(H, W), None if rgb is None else rgb.reshape(H, W, 3), z.astype(np.float64).reshape(H, W)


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
    gray_l, rgb_l, z_true = render(scene, T_map_camera, cfg, colour=cfg.rgb)
    t1 = time.perf_counter()
    T_right = T_map_camera.copy()
    T_right[:3, 3] = T_map_camera[:3, 3] + T_map_camera[:3, 0] * cfg.baseline
    gray_r, _, _ = render(scene, T_right, cfg, colour=False)
    t2 = time.perf_counter()
    tex = cfg.matcher.texture
    gain = exposure_gain(gray_l, tex)
    disp = sgbm(expose(gray_l, gain, tex, rng), expose(gray_r, gain, tex, rng), cfg.matcher, cfg.disparities)
    if timings is not None:  # seconds per stage, for `fflogo simulate timing`
        timings.update(render_left=t1 - t0, render_right=t2 - t1, match=time.perf_counter() - t2)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = cfg.focal * cfg.baseline / disp
    valid = np.isfinite(z) & (z >= cfg.min_range) & (z <= cfg.max_range)
    pts = np.where(valid[..., None], pixel_rays(cfg) * np.where(valid, z, 0.0)[..., None], np.nan).astype(np.float32)
    log.debug("matcher stereo frame: %d of %d pixels valid", int(valid.sum()), valid.size)
    return StereoFrame(points=pts, rgb=rgb_l, true_depth=z_true)
