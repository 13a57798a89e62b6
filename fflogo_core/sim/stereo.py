"""Stereo camera models: analytic (noisy quantised disparity, flying pixels, holes) or matcher (rendered pair + SGBM)."""
from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field, replace
from typing import Literal

import numpy as np

from .scenes import Scene
from .texture import TextureConfig

log = logging.getLogger(__name__)


@dataclass
class MatcherConfig:
    """OpenCV StereoSGBM settings of the matcher model (P1/P2 are multiplied by channels x block_size^2)."""

    num_disparities: int | None = None  # None: enough for the camera's min_range (a multiple of 16)
    block_size: int = 5
    p1: int = 8
    p2: int = 32
    uniqueness: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    disp12_max_diff: int = 1
    pre_filter_cap: int = 63
    mode: Literal["sgbm", "sgbm_3way", "hh"] = "sgbm_3way"
    # the right image: warped from the left one, ray casting only what the left view cannot show ('warp'), or every
    # pixel ray cast and shaded ('cast': twice the render cost, the same image up to resampling)
    right_view: Literal["warp", "cast"] = "warp"
    # drop matches where the left image's mean |horizontal gradient| over the block is below this many gray levels
    # (the texture-confidence filter of camera SDKs; 0 keeps everything SGBM returns)
    texture_threshold: float = 1.6
    texture: TextureConfig = field(default_factory=TextureConfig)


@dataclass
class StereoConfig:
    """Stereo camera parameters. Analytic model: disparity noise at `native_width` columns; matcher: SGBM at width."""

    model: Literal["analytic", "matcher"] = "matcher"
    width: int = 320
    height: int = 240
    hfov_deg: float = 87.0
    baseline: float = 0.12
    native_width: int | None = 1280  # None: match at the output resolution
    sigma_disparity: float = 0.1  # native pixels, 1-sigma
    disparity_step: float = 0.125  # native sub-pixel quantisation (0 disables)
    # the rig's calibration error: matched disparity = true + this, in the pixels it is
    # matched in (native for analytic, width for matcher); < 0 reads far surfaces too far (real KITTI: BENCHMARKS.md)
    disparity_offset: float = 0.0
    min_range: float = 0.3
    max_range: float = 10.0
    flying_pixel_prob: float = 0.5  # chance that a depth-edge pixel is mixed between fore- and background
    edge_threshold: float = 0.1  # relative depth jump that makes a depth edge
    textureless_fail: float = 0.92  # chance that a pixel on a texture-less surface gets no match
    blob_rate: float = 2.0  # mean number of random hole blobs per frame
    blob_radius: tuple[float, float] = (0.02, 0.07)  # as a share of the image width
    occlusion: bool = True  # invalidate pixels the right camera cannot see
    rgb: bool = True
    matcher: MatcherConfig = field(default_factory=MatcherConfig)

    @property
    def focal(self) -> float:
        """Focal length in output pixels."""
        return self.width / 2.0 / np.tan(np.radians(self.hfov_deg) / 2.0)

    @property
    def disparities(self) -> int:
        """SGBM disparity search range: matcher.num_disparities, else enough to see min_range (multiple of 16)."""
        if self.matcher.num_disparities:
            return int(self.matcher.num_disparities)
        need = self.focal * self.baseline / max(self.min_range, 1e-3)
        return int(np.clip(np.ceil(need / 16.0) * 16, 16, 256))

    @property
    def focal_native(self) -> float:
        """Focal length in the pixels where disparity is matched."""
        return self.focal * (self.native_width or self.width) / self.width

    def sigma_z(self, z: np.ndarray | float) -> np.ndarray | float:
        """Depth noise of the model: sigma_z = z^2 sigma_d / (f b)."""
        return np.asarray(z) ** 2 * self.sigma_disparity / (self.focal_native * self.baseline)

    def intrinsics(self) -> np.ndarray:
        """3x3 camera matrix K in output pixels."""
        f = self.focal
        return np.array([[f, 0.0, (self.width - 1) / 2.0], [0.0, f, (self.height - 1) / 2.0], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        """Plain-dict form for JSON metadata."""
        d = asdict(self)
        d["focal_px"] = self.focal
        return d


@dataclass
class StereoFrame:
    """One organised stereo cloud in the camera optical frame (NaN = invalid) with optional colours."""

    points: np.ndarray  # (H,W,3) float32
    rgb: np.ndarray | None  # (H,W,3) float32 0-1
    true_depth: np.ndarray  # (H,W) float64 noise-free z (inf on miss)

    @property
    def valid(self) -> np.ndarray:
        """(H,W) mask of valid pixels."""
        return np.isfinite(self.points).all(axis=-1)

    def cloud(self) -> np.ndarray:
        """Valid points as an (N,3) float64 array."""
        return self.points[self.valid].astype(np.float64)


def pixel_rays(cfg: StereoConfig) -> np.ndarray:
    """(H,W,3) optical-frame rays (x/z, y/z, 1) of every pixel centre."""
    K = cfg.intrinsics()
    u, v = np.meshgrid(np.arange(cfg.width), np.arange(cfg.height))
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, dtype=np.float64)], axis=-1)


def _flying_pixels(z: np.ndarray, cfg: StereoConfig, rng: np.random.Generator) -> np.ndarray:
    """Mix depth-edge pixels between their depth and a neighbour's (the stereo 'flying pixel' artefact)."""
    zf = np.where(np.isfinite(z), z, np.nan)
    out = z.copy()
    best = np.zeros_like(z)
    target = np.full_like(z, np.nan)
    for shift in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        nb = np.roll(zf, shift, axis=(0, 1))
        jump = np.abs(nb - zf) / np.fmax(zf, 1e-6)
        jump = np.nan_to_num(jump, nan=0.0)
        better = jump > best
        best = np.where(better, jump, best)
        target = np.where(better, nb, target)
    edge = (best > cfg.edge_threshold) & np.isfinite(target) & np.isfinite(zf)
    edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = False
    fly = edge & (rng.random(z.shape) < cfg.flying_pixel_prob)
    u = rng.uniform(0.15, 0.85, z.shape)
    out[fly] = z[fly] + u[fly] * (target[fly] - z[fly])
    return out


def _blobs(cfg: StereoConfig, rng: np.random.Generator) -> np.ndarray:
    """(H,W) mask of random elliptic hole blobs."""
    mask = np.zeros((cfg.height, cfg.width), dtype=bool)
    v, u = np.mgrid[0:cfg.height, 0:cfg.width]
    for _ in range(rng.poisson(cfg.blob_rate)):
        cu, cv = rng.uniform(0, cfg.width), rng.uniform(0, cfg.height)
        ru, rv = rng.uniform(*cfg.blob_radius, size=2) * cfg.width
        mask |= ((u - cu) / ru) ** 2 + ((v - cv) / rv) ** 2 <= 1.0
    return mask


def _colours(scene: Scene, tri: np.ndarray, normals: np.ndarray, hits: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Per-ray colour: triangle colour, Lambert-like shading and a procedural texture on textured surfaces."""
    col = np.zeros((len(tri), 3))
    ok = tri >= 0
    base = scene.colors[tri[ok]]
    shade = 0.45 + 0.55 * np.abs(np.einsum("ij,ij->i", normals[ok], dirs[ok]))
    p = hits[ok]
    tex = 0.8 + 0.2 * np.sign(np.sin(6.0 * p[:, 0]) * np.sin(6.0 * p[:, 1]) * np.sin(6.0 * p[:, 2]))
    tex = np.where(scene.textureless[tri[ok]], 1.0, tex)
    col[ok] = np.clip(base * (shade * tex)[:, None], 0.0, 1.0)
    return col


def capture(scene: Scene, T_map_camera: np.ndarray, cfg: StereoConfig, rng: np.random.Generator) -> StereoFrame:
    """One stereo frame of cfg.model from the left camera at T_map_camera (optical frame: z forward, x right, y down)."""
    if cfg.model == "matcher":
        from .matcher import capture_matcher  # the matcher imports this module

        return capture_matcher(scene, T_map_camera, cfg, rng)
    return capture_analytic(scene, T_map_camera, cfg, rng)


def capture_analytic(scene: Scene, T_map_camera: np.ndarray, cfg: StereoConfig, rng: np.random.Generator) -> StereoFrame:
    """The analytic model: true depth through disparity noise and quantisation, flying pixels, holes, occlusion."""
    H, W = cfg.height, cfg.width
    rays = pixel_rays(cfg).reshape(-1, 3)
    norm = np.linalg.norm(rays, axis=1)
    dirs_cam = rays / norm[:, None]
    R, o = T_map_camera[:3, :3], T_map_camera[:3, 3]
    dirs = dirs_cam @ R.T
    t, tri, normals = scene.cast(np.broadcast_to(o, dirs.shape), dirs)
    z_true = t / norm  # depth along the optical axis
    valid = np.isfinite(z_true)
    hits = o + dirs * np.where(valid, t, 0.0)[:, None]
    if cfg.occlusion:
        o_right = o + R[:, 0] * cfg.baseline
        to_hit = hits - o_right
        dist = np.linalg.norm(to_hit, axis=1)
        t_r, _, _ = scene.cast(np.broadcast_to(o_right, dirs.shape), to_hit / np.fmax(dist, 1e-9)[:, None])
        valid &= ~(t_r < dist - 0.02)
    flat = np.zeros(len(tri), dtype=bool)
    flat[tri >= 0] = scene.textureless[tri[tri >= 0]]
    valid &= ~(flat & (rng.random(len(tri)) < cfg.textureless_fail))
    valid &= ~_blobs(cfg, rng).reshape(-1)
    z = _flying_pixels(z_true.reshape(H, W), cfg, rng).reshape(-1)
    fb = cfg.focal_native * cfg.baseline
    disp = fb / np.where(np.isfinite(z), z, np.inf)
    disp = disp + rng.normal(0.0, cfg.sigma_disparity, disp.shape) + cfg.disparity_offset
    if cfg.disparity_step > 0:
        disp = np.round(disp / cfg.disparity_step) * cfg.disparity_step
    with np.errstate(divide="ignore", invalid="ignore"):
        z_meas = np.where(disp > 0, fb / disp, np.inf)
    valid &= np.isfinite(z_meas) & (z_meas >= cfg.min_range) & (z_meas <= cfg.max_range)
    pts = np.where(valid[:, None], rays * z_meas[:, None], np.nan).astype(np.float32).reshape(H, W, 3)
    rgb = None
    if cfg.rgb:
        rgb = _colours(scene, tri, normals, hits, dirs).astype(np.float32).reshape(H, W, 3)
    log.debug("stereo frame: %d of %d pixels valid", int(valid.sum()), H * W)
    return StereoFrame(points=pts, rgb=rgb, true_depth=z_true.reshape(H, W))


STEREO_PRESETS: dict[str, StereoConfig] = {
    # ZED-like 0.12 m rigs at their VGA and 720p modes, matched by SGBM like a host-side driver would
    "zed-vga": StereoConfig(model="matcher", width=672, height=376, hfov_deg=90.0, baseline=0.12, min_range=0.5,
                            max_range=15.0),
    "zed-hd720": StereoConfig(model="matcher", width=1280, height=720, hfov_deg=90.0, baseline=0.12, min_range=0.5,
                              max_range=20.0),
    # the KITTI rig (f = 721.5 px at 1242 columns, 0.54 m), with the SGBM settings of kitti_sl_dev; lens blur,
    # texture filter and disparity offset chosen by `fflogo simulate calibrate` against kitti_sl_dev (BENCHMARKS.md,
    # stereo realism)
    "kitti": StereoConfig(model="matcher", width=1242, height=375, hfov_deg=81.4, baseline=0.54, min_range=1.0,
                          max_range=40.0, disparity_offset=-0.3,
                          matcher=MatcherConfig(num_disparities=128, block_size=5, texture_threshold=1.0,
                                                texture=TextureConfig(blur=0.8))),
}


def stereo_preset(name: str, **overrides) -> StereoConfig:
    """A copy of a named camera preset, with fields overridden."""
    if name not in STEREO_PRESETS:
        raise ValueError(f"unknown stereo preset {name!r}; choose from {sorted(STEREO_PRESETS)}")
    return replace(STEREO_PRESETS[name], **overrides)
