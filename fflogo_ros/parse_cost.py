"""Cost of reading a camera-sized cloud: PointCloud2 (x,y,z,rgb, point_step 16) -> points -> the tracking frame.

    python -m fflogo_ros.parse_cost [--repeat 30]

Builds organised clouds at 640x480 and 1280x720 as ZED / RealSense drivers publish them (float32 x,y,z + packed
rgb, NaN where stereo found no match, here 35 % of the pixels), serialises them as CDR (what a subscriber
receives), and times deserialisation, `cloud_to_xyz` (field offsets, numpy only; every pixel, and decimated to
`frame_max_pixels` as the node reads it) and the Localizer's frame preprocessing (range cut, voxel grid, subsample)
separately; prints p50 / p95 in ms.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2

from fflogo_core.localization import LocalizerConfig
from fflogo_core.localization.localizer import decimation, tracking_frame, valid_points

from .pointcloud import cloud_to_xyz, xyz_to_cloud

RESOLUTIONS = ((640, 480), (1280, 720))


def camera_cloud(width: int, height: int, seed: int = 0) -> PointCloud2:
    """An organised stereo-like cloud (a slanted floor and a wall, 0.5-8 m, 35 % NaN) with rgb."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid((np.arange(width) - width / 2) / (0.9 * width), (np.arange(height) - height / 2) / (0.9 * width))
    z = np.where(v > 0.05, 1.2 / np.maximum(v, 0.05), 8.0) * rng.uniform(0.98, 1.02, size=u.shape)
    pts = np.stack([u * z, v * z, z], axis=-1).astype(np.float32)
    pts[rng.random(u.shape) < 0.35] = np.nan
    rgb = rng.random((height, width, 3))
    return xyz_to_cloud(pts, "camera_optical", 0.0, rgb=rgb)


def _pct(x: list[float]) -> str:
    """'p50 / p95' of seconds, in ms."""
    a = 1e3 * np.asarray(x)
    return f"{np.percentile(a, 50):.1f} / {np.percentile(a, 95):.1f}"


def main(argv: list[str] | None = None) -> int:
    """CLI: print the cost table."""
    ap = argparse.ArgumentParser(prog="python -m fflogo_ros.parse_cost", description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=30)
    args = ap.parse_args(argv)
    cfg = LocalizerConfig()
    print("| resolution | message | pixels read | deserialise (ms) | cloud_to_xyz (ms) | frame preprocessing (ms) | "
          "points -> tracking points |")
    print("|---|---|---|---|---|---|---|")
    for w, h in RESOLUTIONS:
        raw = serialize_message(camera_cloud(w, h))
        for max_pixels in (0, cfg.frame_max_pixels):
            t_de, t_xyz, t_pre = [], [], []
            for _ in range(args.repeat):
                t = time.perf_counter()
                msg = deserialize_message(raw, PointCloud2)
                t_de.append(time.perf_counter() - t)
                t = time.perf_counter()
                pts = cloud_to_xyz(msg, max_pixels=max_pixels)
                t_xyz.append(time.perf_counter() - t)
                t = time.perf_counter()
                frame = tracking_frame(valid_points(pts, cfg), cfg)
                t_pre.append(time.perf_counter() - t)
            k = decimation(h, w, max_pixels)
            read = "every pixel" if k == 1 else f"1 in {k} rows and columns"
            print(f"| {w}x{h} | {len(raw) / 1e6:.1f} MB | {read} | {_pct(t_de)} | {_pct(t_xyz)} | {_pct(t_pre)} | "
                  f"{len(pts)} -> {len(frame.points)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
