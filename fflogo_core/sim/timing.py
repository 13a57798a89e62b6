"""Cost of one stereo frame per camera model and resolution (render, match), on an indoor benchmark scene."""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..geometry import make_transform
from .robot import CAMERA_EXTRINSIC
from .scenes import generate_scene
from .matcher import capture_matcher
from .stereo import StereoConfig, capture, stereo_preset

STAGES = ("render_left", "render_right", "match")  # the matcher's stages (ms in the table)

CAMERAS: dict[str, StereoConfig] = {
    "analytic 640x480": StereoConfig(model="analytic", width=640, height=480),
    "matcher 640x480 (zed-vga optics)": stereo_preset("zed-vga", width=640, height=480),
    "matcher 640x480, right view ray cast": stereo_preset("zed-vga", width=640, height=480, matcher=replace(
        stereo_preset("zed-vga").matcher, right_view="cast")),
    "matcher zed-vga 672x376": stereo_preset("zed-vga"),
    "matcher zed-hd720 1280x720": stereo_preset("zed-hd720"),
}


def time_frames(frames: int = 5, seed: int = 1_000_001) -> list[dict]:
    """Median wall time of `frames` captures per camera (after one warm-up), the matcher's stages, valid-pixel share."""
    import cv2

    cv2.setNumThreads(2)
    scene = generate_scene(seed)
    rng = np.random.default_rng(0)
    xy = scene.free_space(rng, 1, clearance=1.0)[0]
    T = make_transform(np.eye(3), (xy[0], xy[1], 0.0)) @ CAMERA_EXTRINSIC
    rows = []
    for name, cfg in CAMERAS.items():
        capture(scene, T, cfg, rng)
        times, valid, stages = [], [], []
        for _ in range(frames):
            stage: dict[str, float] = {}
            t0 = time.perf_counter()
            f = capture_matcher(scene, T, cfg, rng, stage) if cfg.model == "matcher" else capture(scene, T, cfg, rng)
            times.append(time.perf_counter() - t0)
            valid.append(float(f.valid.mean()))
            stages.append(stage)
        row = {"camera": name, "ms": 1000 * float(np.median(times)), "valid": float(np.mean(valid))}
        for key in STAGES:
            row[key] = 1000 * float(np.median([s[key] for s in stages])) if stages[0] else float("nan")
        rows.append(row)
    return rows
