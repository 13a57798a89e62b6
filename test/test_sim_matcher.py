"""Matcher stereo model (rendered pair + OpenCV SGBM), camera presets, the street family and the realism statistics."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import open3d as o3d
import pytest

from fflogo_core.sim.calibrate import CalibrationConfig, View, view_statistics
from fflogo_core.sim.scenes import FAMILIES, generate_scene, scene_from_mesh
from fflogo_core.sim.stereo import STEREO_PRESETS, MatcherConfig, StereoConfig, capture, capture_analytic, stereo_preset

SMALL = StereoConfig(model="matcher", width=160, height=120, hfov_deg=60.0, baseline=0.12, max_range=12.0,
                     matcher=MatcherConfig(num_disparities=16, block_size=5))


def _wall(distance: float, textureless: bool = False):
    """A large wall facing a camera at the origin looking along +z."""
    box = o3d.geometry.TriangleMesh.create_box(40.0, 40.0, 0.1)
    box.translate((-20.0, -20.0, distance))
    return scene_from_mesh(box, np.full(len(box.triangles), textureless))


def _right_of_band(frame, cfg: StereoConfig) -> np.ndarray:
    """Pixels SGBM can match at all (right of the num_disparities band at the left border)."""
    mask = np.zeros(frame.valid.shape, dtype=bool)
    mask[:, cfg.disparities:] = True
    return mask


def test_matcher_gives_depth_of_a_textured_plane_within_its_quantisation():
    rng = np.random.default_rng(0)
    for z in (2.0, 3.5):
        f = capture(_wall(z), np.eye(4), SMALL, rng)
        area = _right_of_band(f, SMALL)
        assert f.valid[area].mean() > 0.8, f.valid[area].mean()
        depth = f.points[..., 2][f.valid]
        fb = SMALL.focal * SMALL.baseline
        step = z * z / fb / 16.0  # depth of one 1/16-pixel disparity step
        assert abs(np.median(depth) - z) < 4 * step, (np.median(depth), z, step)
        assert np.mean(np.abs(depth - z) < z * z / fb * 0.5) > 0.9  # within half a pixel of disparity
        assert not f.valid[:, : SMALL.disparities - 1].any()  # nothing where the matcher cannot look


def test_disparity_offset_reads_depth_as_a_miscalibrated_rig_would():
    """A rig's disparity offset moves each depth to f b / (f b / z + offset), in both models: a negative offset reads
    the wall farther, and by more the farther it is."""
    for cfg in (SMALL, replace(SMALL, model="analytic", sigma_disparity=0.0, disparity_step=0.0, native_width=None,
                               flying_pixel_prob=0.0, blob_rate=0.0)):
        fb = cfg.focal * cfg.baseline
        for z in (2.0, 3.5):
            plain = capture(_wall(z), np.eye(4), cfg, np.random.default_rng(5))
            off = capture(_wall(z), np.eye(4), replace(cfg, disparity_offset=-0.5), np.random.default_rng(5))
            both = plain.valid & off.valid
            assert both.mean() > 0.5
            zp, zo = plain.points[..., 2][both], off.points[..., 2][both]
            np.testing.assert_allclose(zo, fb / (fb / zp - 0.5), rtol=1e-5)
            assert np.median(zo / zp) > 1.0 + 0.4 * z / fb


def test_matcher_finds_nothing_on_a_textureless_wall():
    rng = np.random.default_rng(1)
    f = capture(_wall(3.0, textureless=True), np.eye(4), SMALL, rng)
    assert f.valid[_right_of_band(f, SMALL)].mean() < 0.1
    assert np.isnan(f.points[~f.valid]).all()


def test_analytic_model_stays_an_option_unchanged():
    scene = _wall(3.0)
    cfg = StereoConfig(model="analytic", width=64, height=48)
    assert StereoConfig().model == "matcher"
    a = capture(scene, np.eye(4), cfg, np.random.default_rng(3))
    b = capture_analytic(scene, np.eye(4), cfg, np.random.default_rng(3))
    np.testing.assert_array_equal(a.points, b.points)


def test_presets_and_an_unknown_preset():
    k = stereo_preset("kitti")
    assert (k.width, k.height, k.baseline, k.model) == (1242, 375, 0.54, "matcher")
    assert abs(k.focal - 721.5) < 2.0
    assert {"zed-vga", "zed-hd720", "kitti"} <= set(STEREO_PRESETS)
    assert stereo_preset("zed-vga", max_range=5.0).max_range == 5.0
    assert STEREO_PRESETS["zed-vga"].max_range != 5.0
    with pytest.raises(ValueError, match="unknown stereo preset"):
        stereo_preset("kinect")


def test_street_family_is_asked_for_by_name_and_has_a_drivable_road():
    assert "street" not in FAMILIES  # indoor seeds keep their families
    s = generate_scene(4_000_000, "street")
    assert s.family == "street"
    length, width = s.bounds[1, :2] - s.bounds[0, :2]
    assert length > 1.5 * width
    assert s.free_grid.sum() * 0.01 > 0.3 * length * 6.0  # at least the road is free
    assert s.textureless.any() and not s.textureless.all()


def test_view_statistics_see_holes_error_and_density():
    cfg = CalibrationConfig(bins=(3.0, 10.0, 20.0))
    K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    rng = np.random.default_rng(4)
    xy = rng.uniform(-0.4, 0.4, (4000, 2))
    z = rng.uniform(4.0, 18.0, 4000)
    lidar = np.column_stack([xy * z[:, None], z])
    full = view_statistics(View(lidar.copy(), lidar, "same"), K, (100, 100), cfg)
    np.testing.assert_allclose(full[0], 0.0, atol=0.01)
    assert (full[1] < 0.01).all() and (full[2] > 0.3).all()
    near = lidar[lidar[:, 2] < 10.0]
    half = view_statistics(View(near + [0.05, 0.0, 0.0], lidar, "near only"), K, (100, 100), cfg)
    assert half[0, 0] < 0.05 and half[0, 1] > 0.9
    assert abs(half[1, 0] - 0.05) < 0.02
    assert np.isnan(half[1, 1]) and half[2, 1] == 0.0
    np.testing.assert_allclose(full[3], 0.0, atol=1e-9)  # the same points: no depth bias
    far = view_statistics(View(lidar * 1.02, lidar, "2 % too far"), K, (100, 100), cfg)
    np.testing.assert_allclose(far[3], 2.0, atol=1e-6)  # same pixels, 2 % deeper


def test_disparity_range_follows_the_minimum_range():
    auto = StereoConfig(model="matcher", width=672, height=376, hfov_deg=90.0, baseline=0.12, min_range=0.5)
    assert auto.disparities == 96  # f b / 0.5 m = 80.6 px, rounded up to a multiple of 16
    assert replace(auto, min_range=0.25).disparities == 176
    assert replace(auto, matcher=MatcherConfig(num_disparities=32)).disparities == 32


def test_right_view_warp_shifts_by_the_disparity_and_leaves_disocclusions_open():
    """A plane at 2 m (5 px) behind a strip at 1 m (10 px): the right view is the left one shifted by each
    surface's disparity, the nearer strip wins where both land, the 5 px it uncovers and the right border stay NaN."""
    from fflogo_core.sim.matcher import warp_to_right

    H, W, f, b = 4, 60, 100.0, 0.1
    gray = np.tile(np.arange(W, dtype=np.float32) * 0.01, (H, 1))
    z = np.full((H, W), 2.0)
    tri = np.zeros((H, W), dtype=np.int64)
    z[:, 20:30], tri[:, 20:30] = 1.0, 1
    out = warp_to_right(gray, z, tri, f, b)
    np.testing.assert_allclose(out[:, :10], gray[:, 5:15], atol=1e-6)  # background, 5 px
    np.testing.assert_allclose(out[:, 10:20], gray[:, 20:30], atol=1e-6)  # the strip, 10 px, over the background
    assert np.isnan(out[:, 20:25]).all()  # behind the strip from the left camera: disoccluded
    np.testing.assert_allclose(out[:, 25:W - 5], gray[:, 30:W], atol=1e-6)
    assert np.isnan(out[:, W - 5:]).all()  # beyond the left image's right edge


def test_right_view_warped_matches_the_ray_cast_one():
    """On a benchmark room the warped right image equals the fully ray-cast one up to resampling, and SGBM finds
    the same disparities on both."""
    from fflogo_core.geometry import make_transform
    from fflogo_core.sim.matcher import render, render_right, sgbm
    from fflogo_core.sim.robot import CAMERA_EXTRINSIC

    scene = generate_scene(1_000_001)
    xy = scene.free_space(np.random.default_rng(0), 1, clearance=1.0)[0]
    T = make_transform(np.eye(3), (xy[0], xy[1], 0.0)) @ CAMERA_EXTRINSIC
    cfg = stereo_preset("zed-vga", width=224, height=168)
    gray_l, _, z, tri = render(scene, T, cfg, colour=False)
    T_r = T.copy()
    T_r[:3, 3] += T[:3, 0] * cfg.baseline
    cast = render_right(scene, T_r, replace(cfg, matcher=replace(cfg.matcher, right_view="cast")), gray_l, z, tri)
    warped = render_right(scene, T_r, cfg, gray_l, z, tri)
    assert np.isfinite(warped).all()
    assert np.mean(np.abs(warped - cast) < 0.02) > 0.95
    to8 = lambda g: np.clip(np.rint(g / np.median(gray_l) * 0.45 * 255), 0, 255).astype(np.uint8)  # noqa: E731
    d_cast, d_warp = (sgbm(to8(gray_l), to8(g), cfg.matcher, cfg.disparities) for g in (cast, warped))
    both = np.isfinite(d_cast) & np.isfinite(d_warp)
    assert abs(np.isfinite(d_warp).mean() - np.isfinite(d_cast).mean()) < 0.03
    assert np.median(np.abs(d_cast - d_warp)[both]) < 0.05 and np.mean(np.abs(d_cast - d_warp)[both] < 0.5) > 0.9
