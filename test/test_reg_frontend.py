"""Cross-modality front end beyond the paper: source range cap, outlier removal, coarser FF grid."""
from __future__ import annotations

import numpy as np

from fflogo_core.config import RegistrationConfig
from fflogo_core.features.base import Cloud
from fflogo_core.sampling import coarser, filter_source


def _cloud(points: np.ndarray) -> Cloud:
    return Cloud(points=points, normals=np.tile([0.0, 0.0, 1.0], (len(points), 1)))


def _plane(rng: np.random.Generator, n: int, depth: float) -> np.ndarray:
    xy = rng.uniform(-1.0, 1.0, size=(n, 2))
    return np.column_stack([xy, np.full(n, depth)])


def test_range_cap_drops_far_points() -> None:
    rng = np.random.default_rng(0)
    pts = np.vstack([_plane(rng, 500, 3.0), _plane(rng, 300, 9.0)])
    out = filter_source(_cloud(pts), RegistrationConfig(source_max_range=6.0, source_outlier_filter=False))
    assert len(out.points) == 500 and np.linalg.norm(out.points, axis=1).max() <= 6.0


def test_outlier_filter_removes_flying_pixels() -> None:
    rng = np.random.default_rng(1)
    surface = _plane(rng, 2000, 2.0)
    flying = rng.uniform(-1.0, 1.0, size=(20, 3)) * [1.0, 1.0, 0.0] + [0.0, 0.0, 3.5]  # sparse, off the surface
    flying += rng.normal(scale=0.3, size=flying.shape)
    out = filter_source(_cloud(np.vstack([surface, flying])), RegistrationConfig(source_max_range=0.0))
    kept_flying = (out.points[:, 2] > 2.5).sum()
    assert kept_flying <= 2 and len(out.points) >= 1900


def test_filter_keeps_the_source_when_too_little_would_remain() -> None:
    rng = np.random.default_rng(2)
    pts = _plane(rng, 100, 9.0)
    out = filter_source(_cloud(pts), RegistrationConfig(source_max_range=6.0))
    assert len(out.points) == 100


def test_coarser_grid_only_when_asked() -> None:
    rng = np.random.default_rng(3)
    cloud = _cloud(rng.uniform(0.0, 2.0, size=(5000, 3)))
    assert coarser(cloud, RegistrationConfig(feature_voxel_size=0.0)) is cloud
    c = coarser(cloud, RegistrationConfig(feature_voxel_size=0.2))
    assert 500 < len(c.points) <= 11**3 and np.allclose(np.linalg.norm(c.normals, axis=1), 1.0)


def test_normals_face_the_viewpoint_and_move_with_the_cloud() -> None:
    """Normals point towards the sensor: the origin by default, else the given viewpoint; a cloud moved with its
    viewpoint gets the moved normals (voxel 0 keeps every point, so the sampling itself does not change)."""
    from fflogo_core.geometry import make_transform, random_rigid, transform_points
    from fflogo_core.sampling import isopycnic_sample

    rng = np.random.default_rng(4)
    pts = _plane(rng, 800, 5.0)
    assert (isopycnic_sample(pts, 0.0).normals[:, 2] < -0.99).all()  # seen from the origin, below the plane
    above = isopycnic_sample(pts, 0.0, viewpoint=np.array([0.0, 0.0, 10.0]))
    assert (above.normals[:, 2] > 0.99).all() and np.allclose(above.sensor(), [0.0, 0.0, 10.0])
    g = np.stack(np.meshgrid(np.linspace(-1.0, 1.0, 41), np.linspace(-1.0, 1.0, 41)), -1).reshape(-1, 2)
    floor = np.column_stack([g, np.full(len(g), 5.0)])
    wall = np.column_stack([np.full(len(g), 1.5), g + [0.0, 4.0]])
    scene = np.vstack([floor, wall])  # two grids (radius 2 x spacing holds 12 neighbours), both facing the origin
    base = isopycnic_sample(scene, 0.0)
    R = random_rigid(np.random.default_rng(5), 180.0, 0.0)[:3, :3]
    M = make_transform(R, -R @ [0.0, 0.0, 8.0])  # the moved frame's origin lies above the floor, beside the wall
    expected = base.normals @ M[:3, :3].T
    moved = isopycnic_sample(transform_points(M, scene), 0.0, viewpoint=M[:3, 3])
    np.testing.assert_allclose(moved.normals, expected, atol=1e-6)
    blind = isopycnic_sample(transform_points(M, scene), 0.0)  # moved without its viewpoint: a surface flips
    flipped = np.einsum("ij,ij->i", blind.normals, expected) < -0.99
    assert flipped[: len(floor)].all() and not flipped[len(floor):].any()


def test_range_cap_is_measured_from_the_viewpoint() -> None:
    rng = np.random.default_rng(6)
    pts = np.vstack([_plane(rng, 500, 3.0), _plane(rng, 300, 9.0)]) + [20.0, 0.0, 0.0]
    cloud = Cloud(points=pts, normals=np.tile([0.0, 0.0, 1.0], (len(pts), 1)), viewpoint=np.array([20.0, 0.0, 0.0]))
    out = filter_source(cloud, RegistrationConfig(source_max_range=6.0, source_outlier_filter=False))
    assert len(out.points) == 500 and np.allclose(out.sensor(), [20.0, 0.0, 0.0])
    assert np.allclose(coarser(out, RegistrationConfig(feature_voxel_size=0.2)).sensor(), [20.0, 0.0, 0.0])


def test_a_bad_viewpoint_is_a_clear_error() -> None:
    import pytest

    from fflogo_core.sampling import isopycnic_sample

    with pytest.raises(ValueError, match="viewpoint"):
        isopycnic_sample(_plane(np.random.default_rng(7), 100, 2.0), 0.05, viewpoint=np.array([0.0, np.nan, 0.0]))
