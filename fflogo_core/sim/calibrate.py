"""Stereo realism check: the same view statistics per range bin on simulated KITTI-rig frames and on real KITTI-SL."""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..geometry import make_transform, to_o3d, transform_points
from .lidar import LidarConfig, scan
from .scenes import SceneConfig, generate_scene
from .seeds import CALIBRATION_SEEDS, check_seed
from .stereo import StereoConfig, capture, stereo_preset

log = logging.getLogger(__name__)

STATISTICS = ("holes", "error", "density", "bias")
# KITTI's Velodyne HDL-64E: two blocks of 32 lasers, the upper one from +2 to -8.33 deg (about 1/3 deg apart), the
# lower one from -8.83 to -24.9 deg (about 1/2 deg apart): the ground beyond 12 m is seen by the denser upper block
HDL64_ELEVATIONS = tuple(np.linspace(-8.33, 2.0, 32)) + tuple(np.linspace(-24.9, -8.83, 32))
HDL64 = LidarConfig(beams=64, vfov_deg=(-24.9, 2.0), azimuth_step_deg=0.17,  # ~2,100 returns per laser at 10 Hz
                    min_range=2.0, max_range=80.0,
                    range_noise=0.02, dropout=0.05, elevations_deg=HDL64_ELEVATIONS)
KITTI_CAMERA_HEIGHT, KITTI_LIDAR_HEIGHT, KITTI_LIDAR_BEHIND = 1.65, 1.73, 0.27
_R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical z = base x, x = -y


@dataclass
class CalibrationConfig:
    """Range bins (optical depth z, metres) and the thresholds of the view statistics."""

    bins: tuple[float, ...] = (3.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0)
    voxel: float = 0.1  # both stereo clouds at kitti_sl_dev's voxel
    hole_radius: tuple[float, float] = (0.2, 0.02)  # a LiDAR point is covered by a stereo point within a + b z
    bias_pixels: float = 2.0  # depth bias: a LiDAR point against the stereo point nearest it in the image, this close
    frames: int = 17
    seed: int = CALIBRATION_SEEDS.start


@dataclass
class View:
    """One stereo cloud and the LiDAR scan of the same instant, both in the camera optical frame."""

    stereo: np.ndarray
    lidar: np.ndarray
    name: str


def view_statistics(view: View, K: np.ndarray, size: tuple[int, int], cfg: CalibrationConfig) -> np.ndarray:
    """(statistics, bins) array of one view: hole share, median stereo-to-LiDAR error (m), stereo per LiDAR point,
    median depth bias (%: z_stereo / z_LiDAR - 1 at the same pixel)."""
    W, H = size
    st = np.asarray(to_o3d(view.stereo).voxel_down_sample(cfg.voxel).points) if len(view.stereo) else np.zeros((0, 3))
    st = st[st[:, 2] > 0.5]
    li = view.lidar[view.lidar[:, 2] > 0.5]
    uv = _pixels(li, K)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    li, uv = li[inside], uv[inside]
    out = np.full((len(STATISTICS), len(cfg.bins) - 1), np.nan)
    if len(st) == 0 or len(li) == 0:
        return out
    d_li, _ = cKDTree(st).query(li, k=1)
    d_st, _ = cKDTree(li).query(st, k=1)
    d_px, i_px = cKDTree(_pixels(st, K)).query(uv, k=1, distance_upper_bound=cfg.bias_pixels)
    seen = np.isfinite(d_px)
    ratio = np.full(len(li), np.nan)
    ratio[seen] = st[i_px[seen], 2] / li[seen, 2] - 1.0
    li_bin = np.digitize(li[:, 2], cfg.bins) - 1
    st_bin = np.digitize(st[:, 2], cfg.bins) - 1
    for b in range(len(cfg.bins) - 1):
        in_li, in_st = li_bin == b, st_bin == b
        if in_li.sum() < 20:
            continue
        r = cfg.hole_radius[0] + cfg.hole_radius[1] * li[in_li, 2]
        out[0, b] = float(np.mean(d_li[in_li] > r))
        out[1, b] = float(np.median(d_st[in_st])) if in_st.sum() >= 20 else np.nan
        out[2, b] = float(in_st.sum() / in_li.sum())
        paired = in_li & seen
        out[3, b] = float(np.median(ratio[paired]) * 100.0) if paired.sum() >= 20 else np.nan
    return out


def _pixels(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N,2) image coordinates of camera-frame points (z > 0)."""
    return points[:, :2] / points[:, 2:3] * K[[0, 1], [0, 1]] + K[:2, 2]


def real_views(root: str | Path) -> list[View]:
    """kitti_sl_dev's scenes as Views (T_gt maps the LiDAR scan into the stereo frame)."""
    from ..datasets import threedcsr

    return [View(p.source, transform_points(p.T_gt, p.target), p.scene) for p in threedcsr.load_pairs(root)]


def kitti_rig() -> tuple[np.ndarray, np.ndarray]:
    """(T_base_camera_optical, T_base_lidar) of a KITTI-like car (base on the ground, x forward)."""
    T_cam = make_transform(_R_BASE_OPTICAL, (0.0, 0.0, KITTI_CAMERA_HEIGHT))
    T_lidar = make_transform(np.eye(3), (-KITTI_LIDAR_BEHIND, 0.0, KITTI_LIDAR_HEIGHT))
    return T_cam, T_lidar


def street_view(seed: int, stereo: StereoConfig) -> View:
    """One frame of street scene `seed` seen by the KITTI rig driving along the road: stereo and LiDAR scan of the
    same instant, both in the camera optical frame."""
    T_cam, T_lidar = kitti_rig()
    scene = generate_scene(seed, "street", SceneConfig(max_size=50.0))
    rng = np.random.default_rng(np.random.SeedSequence([seed, 17]))
    W, D = scene.bounds[1, :2] - 0.2
    heading = 0.0 if rng.random() < 0.5 else np.pi
    x = rng.uniform(0.1, 0.3) * W if heading == 0.0 else rng.uniform(0.7, 0.9) * W
    y = D / 2 + rng.uniform(-1.5, 1.5)
    R = Rotation.from_euler("ZYX", [heading + rng.normal(0, 0.05), *rng.normal(0, 0.01, 2)]).as_matrix()
    T_map_base = make_transform(R, (x, y, 0.0))
    frame = capture(scene, T_map_base @ T_cam, stereo, rng)
    lidar = transform_points(np.linalg.inv(T_cam) @ T_lidar, scan(scene, T_map_base @ T_lidar, HDL64, rng))
    return View(frame.cloud(), lidar, f"street {seed}")


def sim_views(stereo: StereoConfig, cfg: CalibrationConfig, progress: Callable[[], None] | None = None) -> list[View]:
    """Street scenes of the calibration seeds seen by the KITTI rig: one frame per scene."""
    views = []
    for k in range(cfg.frames):
        views.append(street_view(check_seed(cfg.seed + k, CALIBRATION_SEEDS), stereo))
        if progress:
            progress()
    return views


def analytic_kitti() -> StereoConfig:
    """The analytic model at the KITTI rig (for the comparison column)."""
    k = stereo_preset("kitti")
    return replace(StereoConfig(), model="analytic", width=k.width, height=k.height, hfov_deg=k.hfov_deg,
                   baseline=k.baseline, native_width=None, min_range=k.min_range, max_range=k.max_range)


def summarise(views: list[View], stereo: StereoConfig, cfg: CalibrationConfig) -> np.ndarray:
    """(statistics, bins) medians over views of the per-view statistics."""
    K = stereo.intrinsics()
    per = np.stack([view_statistics(v, K, (stereo.width, stereo.height), cfg) for v in views])
    with np.errstate(all="ignore"):
        return np.nanmedian(per, axis=0)


def table(results: dict[str, np.ndarray], cfg: CalibrationConfig, tolerance: float = 0.25) -> str:
    """Markdown table: each statistic per range bin for each model, and each simulated model's relative gap to real
    (the depth bias: its difference in percentage points)."""
    names = list(results)
    sims = [n for n in names if n != "real"]
    head = "| statistic | range (m) | " + " | ".join(names) + " | " + " | ".join(f"{n} vs real" for n in sims) + " |"
    rows = [head, "|" + "---|" * (2 + len(names) + len(sims))]
    for s, stat in enumerate(STATISTICS):
        for b in range(len(cfg.bins) - 1):
            real = results["real"][s, b]
            vals = " | ".join(f"{results[n][s, b]:.3f}" for n in names)
            gaps = []
            for n in sims:
                if stat == "bias":  # a share near zero: its gap in percentage points, not relative
                    gaps.append(f"{results[n][s, b] - real:+.2f} pp")
                    continue
                gap = (results[n][s, b] - real) / real if real else np.nan
                ok = "" if not np.isfinite(gap) else (" ok" if abs(gap) <= tolerance else " **out**")
                gaps.append(f"{gap:+.0%}{ok}" if np.isfinite(gap) else "n/a")
            rows.append(f"| {stat} | {cfg.bins[b]:g}-{cfg.bins[b + 1]:g} | {vals} | " + " | ".join(gaps) + " |")
    return "\n".join(rows)


def figure(results: dict[str, np.ndarray], examples: dict[str, View], cfg: CalibrationConfig, path: Path) -> Path:
    """PNG: the statistics against range for each model (top), one real and one simulated cloud from above (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    centres = (np.array(cfg.bins[:-1]) + np.array(cfg.bins[1:])) / 2
    fig, axes = plt.subplots(2, len(STATISTICS), figsize=(5 * len(STATISTICS), 8.5))
    labels = {"holes": "LiDAR points with no stereo point near (share)", "error": "median stereo-to-LiDAR distance (m)",
              "density": "stereo points per LiDAR point in view",
              "bias": "median depth bias, z_stereo / z_LiDAR - 1 (%)"}
    for s, stat in enumerate(STATISTICS):
        ax = axes[0, s]
        for name, res in results.items():
            ax.plot(centres, res[s], marker="o", label=name, lw=2.5 if name == "real" else 1.5)
        ax.set_xlabel("depth z (m)"), ax.set_title(labels[stat], fontsize=10), ax.legend(fontsize=8)
    for ax, (name, v) in zip(axes[1], examples.items()):
        li = v.lidar[(v.lidar[:, 2] > 0) & (v.lidar[:, 2] < 40) & (np.abs(v.lidar[:, 0]) < 25)]
        ax.scatter(li[:, 0], li[:, 2], s=0.2, c="0.6", label="LiDAR")
        ax.scatter(v.stereo[:, 0], v.stereo[:, 2], s=0.2, c="tab:red", label="stereo")
        ax.set_title(f"{name}: {v.name} (from above)", fontsize=10), ax.set_xlabel("x (m)"), ax.set_ylabel("z (m)")
        ax.set_xlim(-25, 25), ax.set_ylim(0, 40), ax.set_aspect("equal"), ax.legend(fontsize=8, markerscale=20)
    for ax in axes[1, len(examples):]:
        ax.axis("off")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
