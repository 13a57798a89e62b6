"""Sensor models against their parameters: stereo noise ~ z^2, holes, range; LiDAR rings, noise, dropouts."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import open3d as o3d
import pytest

from fflogo_core.geometry import make_transform, transform_points
from fflogo_core.sim.lidar import LidarConfig, scan
from fflogo_core.sim.robot import CAMERA_EXTRINSIC, LIDAR_HEIGHT
from fflogo_core.sim.scenes import generate_scene, scene_from_mesh
from fflogo_core.sim.stereo import StereoConfig, capture

CLEAN = StereoConfig(model="analytic", width=96, height=72, flying_pixel_prob=0.0, blob_rate=0.0, disparity_step=0.0, occlusion=False,
                     rgb=False, max_range=12.0, sigma_disparity=0.2, native_width=640)


def _wall(distance: float, textureless: bool = False):
    """A large wall facing a camera at the origin looking along +z."""
    box = o3d.geometry.TriangleMesh.create_box(40.0, 40.0, 0.1)
    box.translate((-20.0, -20.0, distance))
    return scene_from_mesh(box, np.full(len(box.triangles), textureless))


def test_stereo_depth_noise_grows_with_z_squared():
    rng = np.random.default_rng(0)
    zs = np.array([1.0, 2.0, 4.0, 7.0])
    measured = []
    for z in zs:
        f = capture(_wall(z), np.eye(4), CLEAN, rng)
        measured.append(np.nanstd(f.points[..., 2] - z))
    measured = np.array(measured)
    expected = CLEAN.sigma_z(zs)
    np.testing.assert_allclose(measured, expected, rtol=0.15)
    slope = np.polyfit(np.log(zs), np.log(measured), 1)[0]
    assert 1.8 < slope < 2.2, slope


def test_stereo_quantisation_range_and_holes():
    rng = np.random.default_rng(1)
    q = replace(CLEAN, disparity_step=0.5, sigma_disparity=0.0)
    f = capture(_wall(3.0), np.eye(4), q, rng)
    disp = q.focal_native * q.baseline / f.points[..., 2][f.valid]
    np.testing.assert_allclose(disp / 0.5, np.round(disp / 0.5), atol=1e-3)
    assert not capture(_wall(14.0), np.eye(4), replace(CLEAN, max_range=10.0), rng).valid.any()
    assert not capture(_wall(0.2), np.eye(4), CLEAN, rng).valid.any()
    flat = capture(_wall(3.0, textureless=True), np.eye(4), CLEAN, rng).valid.mean()
    assert abs(flat - (1.0 - CLEAN.textureless_fail)) < 0.03
    blobs = capture(_wall(3.0), np.eye(4), replace(CLEAN, blob_rate=6.0), rng).valid.mean()
    assert 0.3 < blobs < 0.999


def test_stereo_frame_is_organised_with_flying_pixels_at_edges():
    scene = generate_scene(1_000_001)
    rng = np.random.default_rng(2)
    xy = scene.free_space(rng, 1, clearance=1.0)[0]
    cfg = StereoConfig(model="analytic", width=160, height=120)
    f = capture(scene, make_transform(np.eye(3), (xy[0], xy[1], 0.0)) @ CAMERA_EXTRINSIC, cfg, rng)
    assert f.points.shape == (120, 160, 3) and f.points.dtype == np.float32 and f.rgb.shape == (120, 160, 3)
    assert np.isnan(f.points[~f.valid]).all() and 0.2 < f.valid.mean() < 0.99
    z = f.points[..., 2][f.valid]
    assert z.min() >= cfg.min_range and z.max() <= cfg.max_range
    err = np.abs(f.points[..., 2] - f.true_depth)[f.valid]
    assert np.mean(err > 0.3) > 0.0  # flying pixels exist, but few
    assert np.mean(err > 0.3) < 0.1


def test_lidar_rings_noise_dropout_and_range():
    scene = generate_scene(1_000_002)
    rng = np.random.default_rng(3)
    xy = scene.free_space(rng, 1, clearance=1.0)[0]
    T = make_transform(np.eye(3), (xy[0], xy[1], LIDAR_HEIGHT))
    cfg = LidarConfig(beams=16, vfov_deg=(-15.0, 15.0), azimuth_step_deg=0.4, range_noise=0.02, dropout=0.1,
                      max_range=12.0)
    pts, rings = scan(scene, T, cfg, rng, return_rings=True)
    elev = np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1])))
    expected = np.linspace(-15.0, 15.0, 16)
    for k in range(16):  # one thin ring of elevations per beam
        e = elev[rings == k]
        assert len(e) > 50 and abs(np.median(e) - expected[k]) < 0.1 and np.std(e) < 0.3
    hist, _ = np.histogram(elev, bins=np.arange(-16.0, 16.01, 0.25))
    assert (hist > 0).sum() <= 16 * 3  # only narrow elevation bands are occupied
    rng_clean = np.random.default_rng(3)
    clean = replace(cfg, range_noise=0.0, dropout=0.0)
    p0, r0 = scan(scene, T, clean, rng_clean, return_rings=True)
    assert abs(1.0 - len(pts) / len(p0) - cfg.dropout) < 0.02
    assert np.linalg.norm(p0, axis=1).max() <= cfg.max_range
    # range noise: ray-wise comparison on a common set of directions
    d0 = {tuple(np.round(p / np.linalg.norm(p), 5)): np.linalg.norm(p) for p in p0[:20000]}
    diffs = [np.linalg.norm(p) - d0[k] for p in pts[:20000] if (k := tuple(np.round(p / np.linalg.norm(p), 5))) in d0]
    assert len(diffs) > 1000 and abs(np.std(diffs) - cfg.range_noise) < 0.005


def test_lidar_beams_follow_an_explicit_elevation_table():
    """An HDL-64E-like table (two blocks, the upper one denser): each ring at its own angle, the denser block's
    rings closer together; a table that does not fit beams or the vertical FOV is refused."""
    from fflogo_core.sim.calibrate import HDL64_ELEVATIONS
    scene = generate_scene(1_000_002)
    rng = np.random.default_rng(4)
    xy = scene.free_space(rng, 1, clearance=1.0)[0]
    T = make_transform(np.eye(3), (xy[0], xy[1], LIDAR_HEIGHT))
    table = (-15.0, -10.0, -5.0, -4.0, -3.0, -2.0, 0.0, 2.0)
    cfg = LidarConfig(beams=8, vfov_deg=(-15.0, 2.0), azimuth_step_deg=0.5, range_noise=0.0, dropout=0.0,
                      elevations_deg=table[::-1])  # any order; rings count from the lowest
    pts, rings = scan(scene, T, cfg, rng, return_rings=True)
    elev = np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1])))
    for k, e in enumerate(table):
        assert abs(np.median(elev[rings == k]) - e) < 0.05, (k, e)
    assert np.allclose(np.degrees(cfg.elevations()), table)
    hdl = np.sort(HDL64_ELEVATIONS)
    assert len(hdl) == 64 and np.diff(hdl[hdl > -8.5]).max() < 0.34 < np.diff(hdl[hdl < -8.5]).min()
    with pytest.raises(ValueError, match="beams"):
        LidarConfig(beams=4, elevations_deg=(0.0, 1.0))
    with pytest.raises(ValueError, match="outside"):
        LidarConfig(beams=2, vfov_deg=(-5.0, 5.0), elevations_deg=(-6.0, 0.0))


def test_lidar_and_stereo_statistics_differ():
    scene = generate_scene(1_000_003)
    rng = np.random.default_rng(4)
    xy = scene.free_space(rng, 1, clearance=1.0)[0]
    T_base = make_transform(np.eye(3), (xy[0], xy[1], 0.0))
    st = capture(scene, T_base @ CAMERA_EXTRINSIC, StereoConfig(model="analytic", width=320, height=240), rng).cloud()
    T_l = make_transform(np.eye(3), (xy[0], xy[1], LIDAR_HEIGHT))
    li = transform_points(T_l, scan(scene, T_l, LidarConfig(), rng))
    st_map = transform_points(T_base @ CAMERA_EXTRINSIC, st)
    r_st = np.linalg.norm(st_map[:, :2] - xy, axis=1)
    r_li = np.linalg.norm(li[:, :2] - xy, axis=1)
    assert st[:, 2].max() <= 10.0 and r_li.max() > r_st.max()  # range: depth-limited stereo vs far LiDAR
    az_li = np.degrees(np.arctan2(li[:, 1] - xy[1], li[:, 0] - xy[0]))
    assert np.ptp(az_li) > 300  # LiDAR covers 360 deg, stereo ~87 deg
    az_st = np.degrees(np.arctan2(st_map[:, 1] - xy[1], st_map[:, 0] - xy[0]))
    assert np.ptp(az_st) < 120
    # density: stereo has far more points inside its own view cone within 5 m
    in_view = (np.abs(az_li) < 40) & (r_li < 5)
    assert (r_st < 5).sum() > 5 * max(in_view.sum(), 1)
