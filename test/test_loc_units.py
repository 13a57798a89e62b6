"""Localization building blocks: covariance from the normal equations, constant-velocity model, gating."""
from __future__ import annotations

import numpy as np
import pytest

from fflogo_core.geometry import invert, xyz_rpy_to_matrix
from fflogo_core.localization.config import LocalizerConfig
from fflogo_core.localization.covariance import point_to_plane_covariance, profile_inflated
from fflogo_core.localization.gating import GateThresholds, gate, pose_jump
from fflogo_core.localization.motion import MotionModel


def _plane_samples(rng: np.random.Generator, n: int, origin, u, v, normal, extent) -> tuple[np.ndarray, np.ndarray]:
    """n points on a plane patch and their normals."""
    a = rng.uniform(-extent[0], extent[0], n)[:, None]
    b = rng.uniform(-extent[1], extent[1], n)[:, None]
    pts = np.asarray(origin) + a * np.asarray(u) + b * np.asarray(v)
    return pts, np.tile(normal, (n, 1)).astype(np.float64)


def _covariance_of(planes: list[tuple[np.ndarray, np.ndarray]], rng: np.random.Generator, noise: float) -> np.ndarray:
    """Covariance of matched points displaced along their normals by Gaussian noise."""
    targets = np.vstack([p for p, _ in planes])
    normals = np.vstack([n for _, n in planes])
    points = targets + normals * rng.normal(scale=noise, size=(len(targets), 1))
    return point_to_plane_covariance(points, targets, normals, center=np.zeros(3)).covariance


def _corridor(rng: np.random.Generator, n: int = 1500) -> list[tuple[np.ndarray, np.ndarray]]:
    """Floor and two walls of a corridor along x: nothing constrains motion along x."""
    return [
        _plane_samples(rng, n, (0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (10, 1)),
        _plane_samples(rng, n, (0, 1, 1), (1, 0, 0), (0, 0, 1), (0, -1, 0), (10, 1)),
        _plane_samples(rng, n, (0, -1, 1), (1, 0, 0), (0, 0, 1), (0, 1, 0), (10, 1)),
    ]


def test_covariance_is_large_along_a_corridor_axis() -> None:
    rng = np.random.default_rng(0)
    cov = _covariance_of(_corridor(rng), rng, 0.02)
    var = np.diag(cov)
    assert var[0] > 1e3 * var[1] and var[0] > 1e3 * var[2], var  # x (corridor axis) is unconstrained
    assert np.all(np.linalg.eigvalsh(cov) > 0)  # floored, finite, positive definite
    assert np.isfinite(cov).all()


def test_covariance_shrinks_when_the_corridor_gets_a_cross_wall() -> None:
    rng = np.random.default_rng(1)
    planes = _corridor(rng)
    var_open = np.diag(_covariance_of(planes, rng, 0.02))[0]
    planes.append(_plane_samples(rng, 1500, (8, 0, 1), (0, 1, 0), (0, 0, 1), (-1, 0, 0), (1, 1)))
    var_closed = np.diag(_covariance_of(planes, rng, 0.02))[0]
    assert var_closed < 1e-3 * var_open
    assert var_closed < 1e-4  # std < 1 cm once the end wall pins x


def test_covariance_scales_with_residual_variance() -> None:
    planes = _corridor(np.random.default_rng(2))
    planes.append(_plane_samples(np.random.default_rng(3), 1500, (8, 0, 1), (0, 1, 0), (0, 0, 1), (-1, 0, 0), (1, 1)))
    small = _covariance_of(planes, np.random.default_rng(4), 0.01)
    large = _covariance_of(planes, np.random.default_rng(4), 0.04)
    ratio = np.diag(large)[1:3] / np.diag(small)[1:3]
    assert np.allclose(ratio, 16.0, rtol=0.2)  # variance ~ sigma^2


def test_the_fitness_profile_raises_the_covariance_along_a_flat_axis_only() -> None:
    """A pose yawed 90 deg whose fit is the same for any shift along base x (racks along an aisle) and drops 40 % a
    decimetre across it: the variance along base x (map y here) becomes the largest flat shift squared, across it
    stays the Hessian's."""
    pose = xyz_rpy_to_matrix((3.0, 1.0, 0.0), (0.0, 0.0, np.pi / 2))
    hessian = np.diag([1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6])

    def fitness_at(T: np.ndarray) -> float:
        across = abs(T[0, 3] - pose[0, 3])  # map x = base -y: across the aisle
        return 0.6 * (1.0 - min(4.0 * across, 1.0))

    out = profile_inflated(hessian, pose, fitness_at, (0.1, 0.2, 0.3), 0.95)
    assert np.isclose(out[1, 1], 0.09) and np.isclose(out[0, 0], 1e-4) and np.allclose(out[3:, 3:], hessian[3:, 3:])
    assert np.allclose(profile_inflated(hessian, pose, lambda T: 0.6 * float(np.allclose(T, pose)), (0.1, 0.2), 0.95),
                       hessian)  # a sharp optimum: unchanged
    with pytest.raises(ValueError, match="covariance_profile"):
        LocalizerConfig(covariance_profile_max_shift=-0.1)


def test_constant_velocity_prediction() -> None:
    model = MotionModel(max_dt=1.0)
    assert model.predict(0.0) is None
    T0 = xyz_rpy_to_matrix((1.0, 2.0, 0.0), (0.0, 0.0, 0.3))
    step = xyz_rpy_to_matrix((0.1, 0.0, 0.0), (0.0, 0.0, np.radians(2.0)))  # body frame: 1 m/s, 20 deg/s
    model.update(T0, 10.0)
    model.update(T0 @ step, 10.1)
    expected = T0 @ step @ step @ step  # two more steps at 10.3 s
    pred = model.predict(10.3)
    dt, dr = pose_jump(expected, pred)
    assert dt < 1e-9 and dr < 1e-4  # exact up to arccos round-off
    # half a frame: half the motion
    dt, dr = pose_jump(T0 @ step @ xyz_rpy_to_matrix((0.05, 0.0, 0.0), (0.0, 0.0, np.radians(1.0))), model.predict(10.15))
    assert dt < 1e-3 and dr < 1e-3


def test_a_corrected_pose_keeps_the_velocity_the_track_had() -> None:
    step = xyz_rpy_to_matrix((0.05, 0.0, 0.0), (0.0, 0.0, 0.0))  # 0.5 m/s
    fix = xyz_rpy_to_matrix((0.0, 0.3, 0.0), (0.0, 0.0, 0.0))  # a fallback moves the track 0.3 m sideways
    for keep, expected in ((True, fix @ step @ step @ step), (False, fix @ step @ step @ fix @ step)):
        model = MotionModel(max_dt=1.0)
        model.update(np.eye(4), 0.0)
        model.update(step, 0.1)
        model.update(fix @ step @ step, 0.2, keep_velocity=keep)
        dt, _ = pose_jump(model.predict(0.3), expected)
        assert dt < 1e-9, (keep, dt)  # kept: on at 0.5 m/s; not kept: the 0.3 m correction repeats as motion
        # the increment a kept update did not use is the jump velocity; a plain update forgets it
        jump = model.predict_jump(0.3)
        assert (jump is None) if not keep else pose_jump(jump, fix @ step @ step @ (invert(step) @ fix @ step @ step))[0] < 1e-9
    model.update(np.eye(4), 0.4)
    assert model.predict_jump(0.5) is None


def test_constant_velocity_stale_gap_predicts_no_motion() -> None:
    model = MotionModel(max_dt=0.5)
    T0 = np.eye(4)
    T1 = xyz_rpy_to_matrix((0.1, 0.0, 0.0), (0.0, 0.0, 0.0))
    model.update(T0, 0.0)
    model.update(T1, 0.1)
    assert np.allclose(model.predict(5.0), T1)  # beyond max_dt: hold the last pose
    model.update(T1, 3.0)  # gap > max_dt: velocity forgotten
    assert np.allclose(model.predict(3.1), T1)
    model.reset()
    assert model.predict(3.2) is None


def test_odometry_delta_prediction_and_fallback() -> None:
    """With odometry at the last pose and at the new stamp, the prediction is the last pose moved by the odometry
    delta (even against the velocity and beyond max_dt); without odometry at either end, constant velocity."""
    model = MotionModel(max_dt=0.5)
    T_odom_map = xyz_rpy_to_matrix((5.0, -3.0, 0.0), (0.0, 0.0, 1.0))  # odom drifted far from map: irrelevant
    T0 = xyz_rpy_to_matrix((1.0, 2.0, 0.0), (0.0, 0.0, 0.3))
    fwd = xyz_rpy_to_matrix((0.1, 0.0, 0.0), (0.0, 0.0, 0.0))
    model.update(T0, 0.0, T_odom_map @ T0)
    model.update(T0 @ fwd, 0.1, T_odom_map @ T0 @ fwd)
    turn = xyz_rpy_to_matrix((0.0, 0.05, 0.0), (0.0, 0.0, np.radians(10.0)))  # odometry says: it turned left
    pred = model.predict(2.0, T_odom_map @ T0 @ fwd @ turn)
    assert np.allclose(pred, T0 @ fwd @ turn, atol=1e-9)
    assert np.allclose(model.predict(0.2), T0 @ fwd @ fwd, atol=1e-9)  # no odometry now: constant velocity
    model.update(T0 @ fwd @ fwd, 0.2)  # a pose without odometry: the next odometry delta has no start
    assert np.allclose(model.predict(0.3, T_odom_map @ T0 @ turn), T0 @ fwd @ fwd @ fwd, atol=1e-9)


@pytest.fixture()
def thresholds() -> GateThresholds:
    """The tracking gate of the default config."""
    c = LocalizerConfig()
    return GateThresholds(c.min_fitness, c.max_inlier_rmse, c.max_jump_translation, c.max_jump_rotation_deg)


def test_gate_accepts_a_consistent_result(thresholds: GateThresholds) -> None:
    pred = xyz_rpy_to_matrix((3.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    result = pred @ xyz_rpy_to_matrix((0.03, -0.01, 0.0), (0.0, 0.0, 0.01))
    assert gate(thresholds, 0.9, 0.03, result, pred).accepted


def test_gate_rejects_a_jumped_result(thresholds: GateThresholds) -> None:
    pred = xyz_rpy_to_matrix((3.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    jumped = pred @ xyz_rpy_to_matrix((0.6, 0.0, 0.0), (0.0, 0.0, 0.0))
    v = gate(thresholds, 0.95, 0.02, jumped, pred)
    assert not v.accepted and "jump" in v.reason
    turned = pred @ xyz_rpy_to_matrix((0.0, 0.0, 0.0), (0.0, 0.0, np.radians(40.0)))
    v = gate(thresholds, 0.95, 0.02, turned, pred)
    assert not v.accepted and "deg" in v.reason


def test_gate_rejects_poor_scores_and_tilt(thresholds: GateThresholds) -> None:
    T = np.eye(4)
    assert "fitness" in gate(thresholds, 0.2, 0.02, T).reason
    assert "rmse" in gate(thresholds, 0.9, 0.2, T).reason
    assert "non-finite" in gate(thresholds, 0.9, 0.02, np.full((4, 4), np.nan)).reason
    tilted = GateThresholds(0.5, 0.1, max_tilt_deg=10.0)
    assert "tilt" in gate(tilted, 0.9, 0.02, xyz_rpy_to_matrix((0, 0, 0), (np.radians(30), 0, 0))).reason
    degenerate = GateThresholds(0.5, 0.1, max_translation_std=0.05)
    assert "degenerate" in gate(degenerate, 0.9, 0.02, T, covariance=np.diag([1.0, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6])).reason


def test_config_round_trip_and_validation() -> None:
    c = LocalizerConfig(T_base_sensor=xyz_rpy_to_matrix((0.2, 0.0, 0.5), (0.1, 0.2, 0.3)).tolist(), min_fitness=0.7)
    back = LocalizerConfig.from_dict(c.to_dict())
    assert np.allclose(back.T_base_sensor, c.T_base_sensor) and back.min_fitness == 0.7
    with pytest.raises(ValueError, match="unknown"):
        LocalizerConfig.from_dict({"no_such_key": 1})
    with pytest.raises(ValueError, match="4x4"):
        LocalizerConfig(T_base_sensor=np.eye(3))
    for bad in (-0.5, float("nan")):
        with pytest.raises(ValueError, match="floor_weight_power"):
            LocalizerConfig(floor_weight_power=bad)


def test_odometry_buffer_interpolates_and_extrapolates_briefly() -> None:
    """Between samples: interpolated; up to `tolerance` past the newest: its velocity extrapolated; beyond or
    before the first: None; a sample not newer than the newest is refused."""
    from fflogo_core.localization.odometry import OdometryBuffer

    buf = OdometryBuffer(tolerance=0.25)
    turn = xyz_rpy_to_matrix((0.1, 0.0, 0.0), (0.0, 0.0, np.radians(5.0)))
    assert buf.add(0.0, np.eye(4)) and buf.add(0.1, turn) and not buf.add(0.05, np.eye(4))
    assert buf.at(-0.1) is None and buf.at(0.4) is None
    half = buf.at(0.05)
    assert abs(half[0, 3] - 0.05) < 1e-9 and abs(np.degrees(np.arctan2(half[1, 0], half[0, 0])) - 2.5) < 1e-6
    dt, dr = pose_jump(buf.at(0.2), turn @ turn)
    assert dt < 1e-9 and dr < 1e-6


def test_a_decimated_vga_frame_keeps_its_voxel_cells() -> None:
    """A 640x480 view of a 6 x 8 x 3 m room, decimated to every 2nd row and column (frame_max_pixels), keeps >= 97 %
    of the 0.1 m voxel cells within frame_max_range, and the organised and flattened inputs agree."""
    from fflogo_core.localization.localizer import tracking_frame, valid_points

    f, w, h = 525.0, 640, 480
    u, v = np.meshgrid((np.arange(w) - w / 2 + 0.5) / f, (np.arange(h) - h / 2 + 0.5) / f)
    rays = np.stack([u, v, np.ones_like(u)], axis=-1)  # camera optical frame: z forward, y down
    eye = np.array([0.5, 1.4, 1.0])  # in the room box [-3, 3] x [-1.6, 1.4] (y down) x [-1, 7]
    lo, hi = np.array([-3.0, -1.6, -1.0]), np.array([3.0, 1.4, 7.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rays > 0, (hi - eye) / rays, (lo - eye) / rays)
    pts = rays * np.nanmin(np.where(t > 0, t, np.inf), axis=-1, keepdims=True)
    c = LocalizerConfig()
    full = valid_points(pts, LocalizerConfig(frame_max_pixels=0))
    dec = valid_points(pts, c)
    assert len(dec) < 0.3 * len(full)
    np.testing.assert_array_equal(valid_points(pts[::2, ::2].reshape(-1, 3), c), dec)
    cells = [{tuple(k) for k in np.floor(p / c.frame_voxel).astype(int)} for p in (full, dec)]
    assert len(cells[1] & cells[0]) >= 0.97 * len(cells[0])
    assert len(tracking_frame(dec, c).points) == c.max_track_points


def test_the_floors_fitness_counts_each_point_by_its_stereo_weight() -> None:
    """score: 60 precise points on a wall fit, 40 noisy ones do not; the plain share is 0.6, the floors' share with
    weights 9 : 1 to the power 0.5 is (60 x 3) / (60 x 3 + 40) and to the power 1 (60 x 9) / (60 x 9 + 40); power 0
    leaves the floor at the plain share."""
    from fflogo_core.localization.alignment import FramePoints, score
    from fflogo_core.localization.map import LocalizationMap

    y, z = np.meshgrid(np.arange(-2.0, 2.0, 0.05), np.arange(0.0, 2.0, 0.05))
    lmap = LocalizationMap(np.c_[np.full(y.size, 3.0), y.ravel(), z.ravel()], 0.05, 0.2, 30, 5.0)
    rng = np.random.default_rng(0)
    pts = np.c_[np.full(100, 3.0), rng.uniform(-1.5, 1.5, 100), rng.uniform(0.2, 1.8, 100)]
    pts[60:, 0] += 0.5  # off the wall by 5 x eval_distance
    frame = FramePoints(pts, np.r_[np.full(60, 9.0), np.full(40, 1.0)])
    plain = score(lmap, frame, np.eye(4), 0.1)
    assert plain.fitness == pytest.approx(0.6) and plain.floor_fitness is None and plain.floor == plain.fitness
    assert score(lmap, frame, np.eye(4), 0.1, 0.5).floor == pytest.approx(180 / 220)
    assert score(lmap, frame, np.eye(4), 0.1, 1.0).floor == pytest.approx(540 / 580)
    assert score(lmap, frame, np.eye(4), 0.1, 0.5).fitness == pytest.approx(0.6)
