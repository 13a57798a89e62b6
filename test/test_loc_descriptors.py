"""Map FF descriptors: the disk cache returns what a fresh computation gives, and a stale cache is rebuilt."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fflogo_core.config import RegistrationConfig
from fflogo_core.localization.descriptors import cache_path_for, describe_points, load_or_build
from fflogo_core.localization.synthetic import make_scene


@pytest.fixture(scope="module")
def map_points() -> np.ndarray:
    """A small synthetic room map (fixed seed)."""
    return make_scene(seed=2_000_100).map_points(np.random.default_rng(1), spacing=0.12)


def _same(a, b) -> bool:
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("points", "normals", "descriptors"))


def test_cache_hit_equals_fresh(map_points: np.ndarray, tmp_path: Path) -> None:
    reg = RegistrationConfig()
    cache = cache_path_for(tmp_path / "site.pcd")
    assert cache.name == "site.pcd.ffdesc.npz"
    fresh = describe_points(map_points, reg, "map")
    built, status, _ = load_or_build(map_points, reg, cache)
    assert status == "built" and cache.is_file()
    hit, status, _ = load_or_build(map_points, reg, cache)
    assert status == "hit"
    assert _same(built.described, fresh) and _same(hit.described, fresh)
    assert fresh.descriptors.shape[1] == 33 and len(fresh) > 1000
    # crops index the same points either way
    c = fresh.points.mean(0)
    assert np.array_equal(hit.crop(c, 3.0).points, built.crop(c, 3.0).points)


def test_stale_cache_is_rebuilt(map_points: np.ndarray, tmp_path: Path) -> None:
    reg = RegistrationConfig()
    cache = tmp_path / "site.pcd.ffdesc.npz"
    load_or_build(map_points, reg, cache)
    moved = map_points + np.array([0.5, 0.0, 0.0])  # another (edited) map under the same file name
    other, status, _ = load_or_build(moved, reg, cache)
    assert status == "rebuilt"
    assert _same(other.described, describe_points(moved, reg, "map"))
    assert load_or_build(moved, reg, cache)[1] == "hit"
    wider = replace(reg, fpfh_radius_factor=4.0)  # other descriptor settings
    rebuilt, status, _ = load_or_build(moved, wider, cache)
    assert status == "rebuilt" and _same(rebuilt.described, describe_points(moved, wider, "map"))
    cache.write_bytes(b"not an npz")  # a corrupt file is rebuilt, not fatal
    assert load_or_build(moved, wider, cache)[1] == "rebuilt"
    assert load_or_build(moved, wider, cache)[1] == "hit"


def test_unwritable_cache_keeps_descriptors_in_memory(map_points: np.ndarray, tmp_path: Path) -> None:
    cache = tmp_path / "missing-dir" / "site.pcd.ffdesc.npz"
    desc, status, _ = load_or_build(map_points, RegistrationConfig(), cache)
    assert status == "built" and len(desc) > 1000 and not cache.exists()


def test_map_normals_face_a_camera_above_the_floor(map_points: np.ndarray, tmp_path: Path) -> None:
    """Towards the map frame's origin (on the floor) the floor's normals get a random sign; towards map_viewpoint
    (the map's centre at camera height) they all face up, as a robot's camera sees the floor, and the viewpoint is
    part of the cache key."""
    from fflogo_core.localization.descriptors import map_viewpoint

    reg = RegistrationConfig()
    view = map_viewpoint(map_points, 0.55)
    assert view[2] == pytest.approx(np.percentile(map_points[:, 2], 1.0) + 0.55)
    with_nan = np.vstack([map_points, [[np.nan, 0.0, 0.0], [np.inf, 1.0, 1.0]]])  # invalid rows are ignored
    np.testing.assert_allclose(map_viewpoint(with_nan, 0.55), view)
    floor_z = np.percentile(map_points[:, 2], 1.0)

    def floor_up(d) -> float:  # noqa: ANN001
        floor = (np.abs(d.normals[:, 2]) > 0.9) & (d.points[:, 2] < floor_z + 0.1)
        assert floor.sum() > 100
        return float((d.normals[floor, 2] > 0).mean())

    assert floor_up(describe_points(map_points, reg, "map", view)) > 0.95
    assert floor_up(describe_points(map_points - [0.0, 0.0, floor_z], reg, "map")) < 0.9  # origin on the floor
    cache = tmp_path / "site.pcd.ffdesc.npz"
    load_or_build(map_points, reg, cache, viewpoint=view)
    assert load_or_build(map_points, reg, cache, viewpoint=view)[1] == "hit"
    assert load_or_build(map_points, reg, cache)[1] == "rebuilt"


def test_the_localizers_ff_logo_passes_the_camera_and_map_viewpoints(monkeypatch: pytest.MonkeyPatch) -> None:
    """The full pipeline the localizer runs on map crops (global ff_logo, fallback fflogo) orients the frame's normals
    towards the camera in base_link and the crop's towards the map viewpoint, like the FF engine."""
    import fflogo_core.pipeline as pipeline
    from fflogo_core.localization.backend import default_register_fn

    seen = {}

    class _Result:
        transformation = np.eye(4)

    def spy(source, target, config, source_viewpoint=None, target_viewpoint=None):  # noqa: ANN001, ANN202
        seen.update(source=source_viewpoint, target=target_viewpoint)
        return _Result()

    monkeypatch.setattr(pipeline, "register", spy)
    camera, view = np.array([0.25, 0.0, 0.55]), np.array([7.0, 5.0, 0.55])
    T = default_register_fn(RegistrationConfig(), (camera, view))(np.zeros((5, 3)), np.zeros((5, 3)))
    assert np.array_equal(T, np.eye(4))
    np.testing.assert_array_equal(seen["source"], camera)
    np.testing.assert_array_equal(seen["target"], view)


def test_a_capped_frame_describes_only_the_points_it_keeps(map_points: np.ndarray) -> None:
    """max_points keeps a fixed-seed subset and describes only it: the same descriptors as describing every point and
    then taking that subset (FPFH neighbourhoods still span the whole cloud)."""
    reg = RegistrationConfig()
    full = describe_points(map_points, reg, "map")
    capped = describe_points(map_points, reg, "map", max_points=300, seed=7)
    keep = np.sort(np.random.default_rng(7).choice(len(full), 300, replace=False))
    assert len(capped) == 300
    assert np.array_equal(capped.points, full.points[keep]) and np.array_equal(capped.normals, full.normals[keep])
    np.testing.assert_allclose(capped.descriptors, full.descriptors[keep], atol=1e-5)
    assert _same(describe_points(map_points, reg, "map", max_points=len(full) + 1), full)
