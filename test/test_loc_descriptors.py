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
