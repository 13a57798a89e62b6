"""Scene families, determinism, distinctiveness; robot drives and the camera extrinsic."""
from __future__ import annotations

import numpy as np
import pytest

from fflogo_core.geometry import xyz_rpy_to_matrix
from fflogo_core.sim.robot import CAMERA_EXTRINSIC, CAMERA_RPY, CAMERA_XYZ, drive
from fflogo_core.sim.scenes import FAMILIES, generate_scene
from fflogo_core.sim.seeds import BENCHMARK_SEEDS, DRIVE_SEEDS, TRAINING_SEEDS, check_seed


@pytest.mark.parametrize("family", FAMILIES)
def test_family_is_deterministic_distinctive_and_walkable(family):
    a, b = generate_scene(1_000_010, family), generate_scene(1_000_010, family)
    assert np.array_equal(np.asarray(a.mesh.vertices), np.asarray(b.mesh.vertices))
    c = generate_scene(1_000_011, family)
    assert len(a.mesh.vertices) != len(c.mesh.vertices) or not np.allclose(a.bounds, c.bounds)
    assert len(a.textureless) == len(a.mesh.triangles) and 0.0 < a.textureless.mean() < 0.6
    assert a.bounds[1, 0] <= 50.5 and a.bounds[1, 1] <= 50.5 and a.free_grid.sum() * 0.01 > 20.0
    xy = a.free_space(np.random.default_rng(0), 50, clearance=0.6)
    assert (a.clearance_at(xy) >= 0.5).all()
    occ = ~a.free_grid  # not symmetric: the free space differs from its mirror images and its half-turn
    for flip in (occ[::-1], occ[:, ::-1], occ[::-1, ::-1]):
        assert np.mean(flip != occ) > 0.03


def test_seed_ranges_are_disjoint():
    assert TRAINING_SEEDS.stop <= BENCHMARK_SEEDS.start and BENCHMARK_SEEDS.stop <= DRIVE_SEEDS.start
    with pytest.raises(ValueError):
        check_seed(1_000_000, TRAINING_SEEDS)


def test_camera_extrinsic_follows_rep103():
    np.testing.assert_allclose(xyz_rpy_to_matrix(CAMERA_XYZ, CAMERA_RPY), CAMERA_EXTRINSIC, atol=1e-12)
    z_opt, x_opt, y_opt = CAMERA_EXTRINSIC[:3, 2], CAMERA_EXTRINSIC[:3, 0], CAMERA_EXTRINSIC[:3, 1]
    assert z_opt[0] > 0.95 and x_opt[1] < -0.99 and y_opt[2] < -0.95  # z forward, x right, y down


def test_drive_is_smooth_planar_and_collision_free():
    scene = generate_scene(2_000_001)
    frames = drive(scene, np.random.default_rng(5), duration=20.0, rate=10.0)
    assert len(frames) == 200
    t = np.array([s for s, _ in frames])
    np.testing.assert_allclose(np.diff(t), 0.1)
    P = np.array([T[:3, 3] for _, T in frames])
    v = np.linalg.norm(np.diff(P[:, :2], axis=0), axis=1) * 10.0
    assert v.max() <= 1.55 and np.median(v) >= 0.3
    assert np.abs(np.diff(v)).max() < 0.2  # smooth: |acceleration| < 2 m/s^2
    assert (scene.clearance_at(P) >= 0.3).all() and np.abs(P[:, 2]).max() < 0.01
    up = np.array([T[:3, 2] for _, T in frames])
    tilt = np.degrees(np.arccos(np.clip(up[:, 2], -1, 1)))
    assert 0.05 < tilt.max() < 2.0  # small pitch/roll wobble


def _yaw_and_moves(frames: list) -> tuple[np.ndarray, np.ndarray]:
    """Unwrapped yaw (deg) of each frame of a drive and its planar move (m) to the next."""
    yaw = np.degrees(np.unwrap([np.arctan2(T[1, 0], T[0, 0]) for _, T in frames]))
    return yaw, np.diff(np.array([T[:2, 3] for _, T in frames]), axis=0)


def test_drive_turns_at_a_bounded_rate_and_in_place_where_the_route_doubles_back():
    from fflogo_core.sim.bag import BagConfig, plan_drive
    from fflogo_core.sim.robot import DriveConfig

    cfg = DriveConfig()
    # warehouse 3100001 drives into the end of an aisle: the old drive flipped its heading by ~180 deg in one frame
    _, frames, _ = plan_drive(3_100_001, BagConfig(family="warehouse", duration=20.0))
    yaw, moves = _yaw_and_moves(frames)
    step = np.linalg.norm(moves, axis=1)
    rate = np.abs(np.diff(yaw)) * 10.0
    assert rate.max() <= cfg.max_yaw_rate_deg + 1e-6
    assert np.abs(np.diff(rate)).max() <= cfg.max_yaw_accel_deg * 0.1 + 1e-6  # deg/s change per 0.1 s frame
    still = step < 0.005
    assert np.abs(np.diff(yaw))[still].sum() > 90.0  # it stopped and turned in place
    assert step.max() <= cfg.v_max * 0.1 + 1e-6
    mov = step > 0.02  # while it drives, it looks where it goes (within the turn-in-place lag)
    d = moves[mov]
    lag = np.degrees(np.abs(np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - np.radians(yaw[1:][mov]))))))
    assert np.percentile(lag, 95) < cfg.turn_in_place_deg


def test_street_has_ground_everywhere_under_its_footprint():
    """Looking straight down anywhere along a street scene (across it: out to its farthest building, beyond its
    bounds where a building is set back that far) hits a surface (road, sidewalk, lawn or a roof) at or above the
    ground: no void between the sidewalks and the buildings for the LiDAR and the camera to look into."""
    for seed in (4_000_000, 4_000_003, 4_000_005):
        scene = generate_scene(seed, "street")
        v = np.asarray(scene.mesh.vertices)
        lo, hi = scene.bounds.copy()
        lo[1], hi[1] = v[:, 1].min(), v[:, 1].max()
        g = np.stack(np.meshgrid(np.linspace(lo[0] + 1, hi[0] - 1, 40), np.linspace(lo[1] + 1, hi[1] - 1, 40)), -1)
        origins = np.c_[g.reshape(-1, 2), np.full(1600, hi[2] + 5.0)]
        t, _, _ = scene.cast(origins, np.tile([0.0, 0.0, -1.0], (1600, 1)))
        assert np.isfinite(t).all(), f"seed {seed}: {int((~np.isfinite(t)).sum())} of 1600 rays fall through"
        assert (origins[:, 2] - t).min() > -0.1



def test_sidewalk_trees_not_planted_leave_the_rest_of_the_street_as_it_was():
    """sidewalk_tree_share only drops sidewalk trees: every triangle of the street without them (road, cars,
    facades, yard trees) is one of the street with them, and what is dropped is canopy and trunks (the default
    plants none)."""
    from collections import Counter

    from fflogo_core.sim.scenes import SceneConfig

    def triangles(scene) -> Counter:
        v, t = np.asarray(scene.mesh.vertices), np.asarray(scene.mesh.triangles)
        return Counter(map(tuple, np.round(v[t].reshape(len(t), 9), 6)))

    assert SceneConfig().sidewalk_tree_share == 0.0
    seed = 4_000_002
    full = triangles(generate_scene(seed, "street", SceneConfig(sidewalk_tree_share=1.0)))
    bare = triangles(generate_scene(seed, "street", SceneConfig(sidewalk_tree_share=0.0)))
    assert not bare - full  # nothing new, nothing moved
    dropped = np.array(list((full - bare).elements())).reshape(-1, 3, 3)
    assert len(dropped) >= 2 * 48  # at least two trees (a trunk and its clumps)
    assert dropped[..., 2].max() > 2.5 and dropped[..., 2].min() > -0.01  # canopies; nothing under the ground
    half = generate_scene(seed, "street", SceneConfig(sidewalk_tree_share=0.5))
    assert sum(bare.values()) < sum(triangles(half).values()) < sum(full.values())
