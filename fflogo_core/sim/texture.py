"""Procedural surface appearance of rendered camera images: band-limited fractal texture, lighting, sensor noise."""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from .scenes import Scene

_SIZE = 1024  # cells per side of the wrapped texture table
_OCTAVES = 9  # value-noise octaves with lattice spacings of 2, 4, ... 512 cells


@dataclass
class TextureConfig:
    """Surface texture, light and camera noise of the rendered images (intensities 0-1)."""

    cell: float = 0.002  # metres per texture cell at scale 1: the finest texture is ~4 mm, the coarsest ~1 m
    roughness: float = 1.0  # amplitude ratio from one octave to the next finer one (1: every scale alike)
    contrast: tuple[float, float] = (0.1, 0.4)  # per-surface relative std of the texture (textured surfaces)
    textureless_contrast: float = 0.004  # contrast left on texture-less surfaces (paint, glass)
    scale: tuple[float, float] = (0.5, 2.0)  # per-surface multiplier of the texture's size
    grazing: float = 0.2  # smallest cosine of the view angle used to stretch a pixel's footprint on a surface
    ambient: float = 0.5
    sun: tuple[float, float, float] = (0.4, 0.25, 0.88)  # direction towards the light, map frame
    sky: float = 0.85  # radiance of rays that hit nothing
    exposure: float = 0.45  # auto-exposure: the left image's median radiance is mapped to this intensity
    blur: float = 0.0  # lens blur, Gaussian sigma in pixels (0: none)
    sensor_noise: float = 0.008  # 1-sigma per pixel and image, before 8-bit quantisation
    gain_jitter: float = 0.02  # relative exposure difference between the two cameras


def _octave(rng: np.random.Generator, spacing: int) -> np.ndarray:
    """One wrapped value-noise octave (unit std) on the _SIZE^2 table: a random lattice, bilinearly upsampled."""
    n = _SIZE // spacing
    grid = np.pad(rng.uniform(-1.0, 1.0, (n, n)).astype(np.float32), 1, mode="wrap")
    big = cv2.resize(grid, ((n + 2) * spacing, (n + 2) * spacing), interpolation=cv2.INTER_LINEAR)
    out = big[spacing: spacing + _SIZE, spacing: spacing + _SIZE]
    return (out - out.mean()) / out.std()


@lru_cache(maxsize=4)
def texture_levels(roughness: float, seed: int = 5) -> tuple[np.ndarray, ...]:
    """Band-limited versions of one fractal table: level j keeps octaves j.. (lattice >= 2^(j+1) cells).

    Level 0 has unit std; the coarser levels lose the variance of the octaves they drop, as a pixel that averages
    fine texture sees less contrast.
    """
    rng = np.random.default_rng(seed)
    octaves = [_octave(rng, 2 ** (k + 1)) * roughness ** (_OCTAVES - 1 - k) for k in range(_OCTAVES)]
    levels, acc = [], np.zeros((_SIZE, _SIZE), dtype=np.float32)
    for k in reversed(range(_OCTAVES)):
        acc = acc + octaves[k]
        levels.append(acc)
    return tuple(lv / acc.std() for lv in reversed(levels))


def triangle_table(scene: Scene) -> np.ndarray:
    """(T,6) float32 per-triangle look: two keys from the object colour, lattice offsets (cells), dominant axis, gray."""
    key = np.abs(np.modf(scene.colors @ np.array([12.9898, 78.233, 37.719]) * 43758.5453)[0])
    key2 = np.abs(np.modf(key * 7.31)[0])
    off = np.abs(np.modf(key[:, None] * np.array([3.17, 5.41]))[0]) * _SIZE
    if not scene.mesh.has_triangle_normals():
        scene.mesh.compute_triangle_normals()
    axis = np.argmax(np.abs(np.asarray(scene.mesh.triangle_normals)), axis=1)
    gray = scene.colors @ np.array([0.299, 0.587, 0.114])
    return np.column_stack([key, key2, off, axis, gray]).astype(np.float32)


def _lookup(table: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Bilinear, wrapped lookups of a 2D table at (N,2) cell coordinates (OpenCV remap: fast and threaded)."""
    n = len(cells)
    m = np.zeros((-(-n // 1024) * 1024, 2), dtype=np.float32)  # maps of at most 32767 rows: 1024 columns
    m[:n] = cells
    m = m.reshape(-1, 1024, 2)
    return cv2.remap(table, m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).reshape(-1)[:n]


def _surface_table(scene: Scene, cfg: TextureConfig) -> np.ndarray:
    """(T,6) float32 per triangle: texture cell size (m), texture contrast, base gray, dominant normal axis, lattice
    offsets (cells)."""
    look = scene.look
    lo, hi = np.log(cfg.scale[0]), np.log(cfg.scale[1])
    cell = cfg.cell * np.exp(lo + (hi - lo) * look[:, 1])
    contrast = np.where(scene.textureless, cfg.textureless_contrast,
                        cfg.contrast[0] + (cfg.contrast[1] - cfg.contrast[0]) * look[:, 0])
    return np.column_stack([cell, contrast, look[:, 5], look[:, 4], look[:, 2:4]]).astype(np.float32)


def albedo_texture(surface: np.ndarray, hits: np.ndarray, footprint: np.ndarray, cfg: TextureConfig) -> np.ndarray:
    """Multiplicative texture of each hit: 1 + contrast x fractal noise with the octaves its pixel cannot resolve cut
    (surface: the hits' rows of _surface_table)."""
    cell, axis = surface[:, 0], surface[:, 3]
    # texture coordinates: the two world axes across the dominant normal axis (x: y, z; y: x, z; z: x, y)
    u = np.where(axis == 0, hits[:, 1], hits[:, 0])
    v = np.where(axis == 2, hits[:, 1], hits[:, 2])
    cells = np.empty((len(hits), 2), dtype=np.float32)
    np.divide(u, cell, out=cells[:, 0])
    np.divide(v, cell, out=cells[:, 1])
    cells += surface[:, 4:6]
    level = np.clip(np.ceil(np.log2(np.fmax(footprint / cell, np.float32(1e-6)))), 0, _OCTAVES - 1).astype(np.int8)
    levels = texture_levels(cfg.roughness)
    noise = np.empty(len(hits), dtype=np.float32)
    counts = np.bincount(level, minlength=_OCTAVES)
    if counts.max() == len(level):  # one level for every hit: no subsetting
        noise[:] = _lookup(levels[int(level[0])], cells)
    else:
        order = np.argsort(level, kind="stable")
        bounds = np.r_[0, np.cumsum(counts)]
        for j in np.flatnonzero(counts):
            idx = order[bounds[j]: bounds[j + 1]]
            noise[idx] = _lookup(levels[j], cells[idx])
    return np.fmax(1.0 + surface[:, 1] * noise, np.float32(0.05))


def shade(scene: Scene, tri: np.ndarray, hits: np.ndarray, normals: np.ndarray, dirs: np.ndarray, depth: np.ndarray,
          focal: float, cfg: TextureConfig, colour: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """(gray (N,), rgb (N,3) or None) radiance of rays (float32 inputs): textured albedo, ambient + sun, sky on a miss."""
    gray = np.full(len(tri), cfg.sky, dtype=np.float32)
    rgb = np.tile(np.array([0.6, 0.7, 0.9], dtype=np.float32), (len(tri), 1)) if colour else None
    hit = tri >= 0
    if not hit.all():  # indoors every ray hits: no subsetting then
        idx = np.flatnonzero(hit)
        if len(idx) == 0:
            return gray, rgb
        tri, hits, normals, dirs, depth = tri[idx], hits[idx], normals[idx], dirs[idx], depth[idx]
    surface = _surface_table(scene, cfg)[tri]
    nd = np.einsum("ij,ij->i", normals, dirs)
    sun = np.asarray(cfg.sun, dtype=np.float32) / np.float32(np.linalg.norm(cfg.sun))
    lambert = np.clip(np.copysign(normals @ sun, -nd), 0.0, 1.0)  # the normal turned to face the camera
    footprint = depth.astype(np.float32) / np.float32(focal) / np.fmax(np.abs(nd), np.float32(cfg.grazing))
    shading = (np.float32(cfg.ambient) + np.float32(1.0 - cfg.ambient) * lambert) * albedo_texture(
        surface, hits, footprint, cfg)
    out = np.fmin(surface[:, 2] * shading, 1.0)
    if hit.all():
        gray = out
    else:
        gray[idx] = out
    if colour:
        col = np.fmin(scene.colors[tri].astype(np.float32) * shading[:, None], 1.0)
        if hit.all():
            rgb = col
        else:
            rgb[idx] = col
    return gray, rgb


def exposure_gain(gray: np.ndarray, cfg: TextureConfig) -> float:
    """Auto-exposure gain that maps the image's median radiance to cfg.exposure."""
    return float(cfg.exposure / max(float(np.median(gray)), 1e-3))


def expose(gray: np.ndarray, gain: float, cfg: TextureConfig, rng: np.random.Generator) -> np.ndarray:
    """8-bit image of a radiance image: lens blur, exposure gain with jitter, Gaussian sensor noise, quantisation."""
    if cfg.blur > 0:
        gray = cv2.GaussianBlur(gray, (0, 0), cfg.blur)
    gain = gain * (1.0 + rng.uniform(-cfg.gain_jitter, cfg.gain_jitter))
    img = gray * np.float32(gain) + np.float32(cfg.sensor_noise) * rng.standard_normal(gray.shape, dtype=np.float32)
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
