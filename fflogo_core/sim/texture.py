"""Procedural surface appearance for rendered camera images: band-limited 3D value noise, lighting, sensor noise."""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import cv2

from .scenes import Scene

_TABLE = 256  # cells per side of the wrapped 2D noise lattice


@dataclass
class TextureConfig:
    """Surface texture, light and camera noise of the rendered images (intensities 0-1)."""

    wavelengths: tuple[float, ...] = (0.008, 0.02, 0.05, 0.12, 0.3, 0.8, 2.0)  # metres, one noise octave each
    roughness: float = 1.0  # amplitude ratio from one octave to the next finer one
    contrast: tuple[float, float] = (0.1, 0.4)  # per-surface relative std of the texture (textured surfaces)
    textureless_contrast: float = 0.004  # contrast left on texture-less surfaces (paint, glass)
    scale: tuple[float, float] = (0.5, 2.0)  # per-surface multiplier of the wavelengths
    ambient: float = 0.5
    sun: tuple[float, float, float] = (0.4, 0.25, 0.88)  # direction towards the light, map frame
    sky: float = 0.85  # intensity of rays that hit nothing
    exposure: float = 0.45  # auto-exposure: the left image's median radiance is mapped to this intensity
    sensor_noise: float = 0.008  # 1-sigma per pixel and image, before 8-bit quantisation
    gain_jitter: float = 0.02  # relative exposure difference between the two cameras


@lru_cache(maxsize=1)
def _lattice(seed: int = 5) -> np.ndarray:
    """Wrapped 2D table of noise scaled so that its bilinear interpolation has unit std (same in every view)."""
    rng = np.random.default_rng(seed)
    table = rng.uniform(-1.0, 1.0, (_TABLE, _TABLE)).astype(np.float32)
    probe = _lookup(table, rng.uniform(0, _TABLE, (100_000, 2)).astype(np.float32))
    return table / np.float32(probe.std())


def _lookup(table: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear, wrapped lookups of a 2D table at (N,2) cell coordinates (OpenCV remap: fast and threaded)."""
    n = len(uv)
    m = np.zeros((-(-n // 1024) * 1024, 2), dtype=np.float32)  # maps of at most 32767 rows: 1024 columns
    m[:n] = np.mod(uv, _TABLE)
    m = m.reshape(-1, 1024, 2)
    return cv2.remap(table, m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).reshape(-1)[:n]


def _surface_params(scene: Scene, tri: np.ndarray, cfg: TextureConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-hit (contrast, wavelength scale, lattice offset) drawn from the hit object's colour (one object, one look)."""
    key = np.abs(np.modf(scene.colors[tri] @ np.array([12.9898, 78.233, 37.719]) * 43758.5453)[0])
    contrast = cfg.contrast[0] + (cfg.contrast[1] - cfg.contrast[0]) * key
    contrast = np.where(scene.textureless[tri], cfg.textureless_contrast, contrast)
    lo, hi = np.log(cfg.scale[0]), np.log(cfg.scale[1])
    scale = np.exp(lo + (hi - lo) * np.abs(np.modf(key * 7.31)[0]))
    offset = np.abs(np.modf(key[:, None] * np.array([3.17, 5.41]))[0]) * _TABLE
    return contrast, scale, offset


def surface_coordinates(hits: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(N,2) metres on each hit's surface: the two world axes across its dominant normal axis (planar mapping)."""
    axis = np.argmax(np.abs(normals), axis=1)
    first = np.where(axis == 0, hits[:, 1], hits[:, 0])
    second = np.where(axis == 2, hits[:, 1], hits[:, 2])
    return np.column_stack([first, second])


def albedo_noise(scene: Scene, tri: np.ndarray, uv: np.ndarray, footprint: np.ndarray, cfg: TextureConfig) -> np.ndarray:
    """Multiplicative texture of each hit (1 + contrast x unit-std noise), octaves finer than 2 pixel footprints faded."""
    contrast, scale, offset = _surface_params(scene, tri, cfg)
    table = _lattice()
    total = np.zeros(len(tri), dtype=np.float32)
    norm = np.zeros(len(tri), dtype=np.float32)
    amp = 1.0
    for k, lam in enumerate(sorted(cfg.wavelengths, reverse=True)):
        wl = lam * scale
        fade = np.clip(wl / (2.0 * footprint) - 1.0, 0.0, 1.0).astype(np.float32)
        if fade.any():
            cells = uv / wl[:, None] + offset + 37.0 * k  # each octave reads another part of the table
            total += amp * fade * _lookup(table, cells)
            norm += (amp * fade) ** 2
        amp *= cfg.roughness
    return np.clip(1.0 + contrast * total / np.sqrt(np.fmax(norm, 1e-6)), 0.05, None)


def shade(scene: Scene, tri: np.ndarray, hits: np.ndarray, normals: np.ndarray, dirs: np.ndarray, depth: np.ndarray,
          focal: float, cfg: TextureConfig) -> tuple[np.ndarray, np.ndarray]:
    """(gray (N,), rgb (N,3)) radiance of rays: textured albedo, ambient + sun (Lambert), sky where nothing is hit."""
    hit = tri >= 0
    gray = np.full(len(tri), cfg.sky, dtype=np.float32)
    rgb = np.tile(np.array([0.6, 0.7, 0.9], dtype=np.float32), (len(tri), 1))
    if not hit.any():
        return gray, rgb
    n, d = normals[hit], dirs[hit]
    n = np.where((np.einsum("ij,ij->i", n, d) > 0)[:, None], -n, n)  # face the camera
    cos_view = np.abs(np.einsum("ij,ij->i", n, d))
    footprint = depth[hit] / focal / np.fmax(cos_view, 0.2)
    sun = np.asarray(cfg.sun, dtype=np.float64)
    light = cfg.ambient + (1.0 - cfg.ambient) * np.clip(n @ (sun / np.linalg.norm(sun)), 0.0, 1.0)
    tex = albedo_noise(scene, tri[hit], surface_coordinates(hits[hit], n), footprint, cfg)
    base = scene.colors[tri[hit]]
    col = np.clip(base * (light * tex)[:, None], 0.0, 1.0).astype(np.float32)
    rgb[hit] = col
    gray[hit] = col @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    return gray, rgb


def exposure_gain(gray: np.ndarray, cfg: TextureConfig) -> float:
    """Auto-exposure gain that maps the image's median radiance to cfg.exposure."""
    return float(cfg.exposure / max(float(np.median(gray)), 1e-3))


def expose(gray: np.ndarray, gain: float, cfg: TextureConfig, rng: np.random.Generator) -> np.ndarray:
    """8-bit image of a radiance image: exposure gain with jitter, Gaussian sensor noise, quantisation."""
    gain = gain * (1.0 + rng.uniform(-cfg.gain_jitter, cfg.gain_jitter))
    img = gray * gain + rng.normal(0.0, cfg.sensor_noise, gray.shape).astype(np.float32)
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
