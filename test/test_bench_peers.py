"""Each peer (and our methods through the same registry) returns a rigid 4x4 on a tiny synthetic pair."""
from __future__ import annotations

import importlib.util

import numpy as np
import open3d as o3d
import pytest

from fflogo_core.bench import peers
from fflogo_core.bench.methods import all_methods, resolve
from fflogo_core.geometry import random_rigid, registration_errors, transform_points, xyz_rpy_to_matrix

VOXEL = 0.08
HAS_PROBREG = importlib.util.find_spec("probreg") is not None
HAS_SMALL_GICP = importlib.util.find_spec("small_gicp") is not None
HAS_KISS_MATCHER = importlib.util.find_spec("kiss_matcher") is not None


@pytest.fixture(scope="module")
def pair() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An L-shaped room corner with a box, and a copy moved by a small known motion plus noise."""
    rng = np.random.default_rng(7)
    o3d.utility.random.seed(7)
    parts = [o3d.geometry.TriangleMesh.create_box(2.0, 2.0, 0.02),
             o3d.geometry.TriangleMesh.create_box(2.0, 0.02, 1.0),
             o3d.geometry.TriangleMesh.create_box(0.02, 2.0, 1.0),
             o3d.geometry.TriangleMesh.create_box(0.5, 0.4, 0.3).translate([0.8, 0.9, 0.0])]
    src = np.vstack([np.asarray(m.sample_points_uniformly(1500).points) for m in parts])
    T = random_rigid(rng, max_angle_deg=5.0, max_translation=0.05)
    tgt = transform_points(T, src) + rng.normal(0.0, 0.002, src.shape)
    return src, tgt, T


def _check(T: np.ndarray) -> None:
    assert T.shape == (4, 4) and np.isfinite(T).all()
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
    np.testing.assert_allclose(T[3], [0, 0, 0, 1], atol=1e-12)


def _check_recovers(name: str, pair: tuple, max_deg: float = 5.0, max_m: float = 0.1) -> None:
    """Peer `name` (seed 0) returns a rigid 4x4 within max_deg and max_m of the pair's ground truth."""
    src, tgt, T_gt = pair
    T = getattr(peers, name)(src, tgt, 0, VOXEL)
    _check(T)
    re, te = registration_errors(T, T_gt)
    assert re < max_deg and te < max_m, (name, re, te)


@pytest.mark.parametrize("name", ["icp", "fpfh_ransac", "fpfh_ransac_icp", "fgr"])
def test_open3d_peers(pair: tuple, name: str) -> None:
    _check_recovers(name, pair)


@pytest.mark.skipif(not HAS_PROBREG, reason="probreg is not installed in this environment")
@pytest.mark.parametrize("name", ["filterreg", "gmmreg", "gmmtree", "cpd"])
def test_probreg_peers(pair: tuple, name: str) -> None:
    src, tgt, _ = pair
    _check(getattr(peers, name)(src, tgt, 0, 0.25))  # coarse voxel: a few hundred points keep the EM fast


@pytest.mark.skipif(not HAS_SMALL_GICP, reason="small_gicp is not installed in this environment")
def test_small_gicp_peer(pair: tuple) -> None:
    _check_recovers("gicp", pair)


def test_ransac_is_reproducible_per_seed(pair: tuple) -> None:
    src, tgt, _ = pair
    np.testing.assert_array_equal(peers.fpfh_ransac(src, tgt, 3, VOXEL), peers.fpfh_ransac(src, tgt, 3, VOXEL))


def test_our_methods_return_4x4(pair: tuple) -> None:
    try:
        from fflogo_core import register  # noqa: F401
    except ImportError:
        pytest.skip("fflogo_core.register is not built yet")
    src, tgt, _ = pair
    out = all_methods()["fflogo-fpfh"].run(src, tgt, 0, VOXEL)
    _check(out.transformation)
    assert out.timings, "our methods report per-stage timings"


@pytest.fixture(scope="module")
def room() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A room corner with boxes, a pillar and a ball (6.4k points), and a copy turned 120 degrees and moved 0.5 m."""
    o3d.utility.random.seed(11)
    mesh = o3d.geometry.TriangleMesh
    parts = [mesh.create_box(4.0, 3.0, 0.02), mesh.create_box(4.0, 0.02, 1.5), mesh.create_box(0.02, 3.0, 1.5),
             mesh.create_box(0.6, 0.4, 0.8).translate([0.5, 0.6, 0.0]),
             mesh.create_box(1.2, 0.5, 0.4).translate([2.2, 1.8, 0.0]),
             mesh.create_cylinder(0.15, 1.0).translate([3.0, 0.7, 0.5]),
             mesh.create_sphere(0.3).translate([1.4, 2.2, 0.3])]
    src = np.vstack([np.asarray(m.sample_points_uniformly(max(200, int(120 * m.get_surface_area()))).points)
                     for m in parts])
    T = xyz_rpy_to_matrix((0.4, -0.3, 0.05), (0.02, -0.03, np.radians(120.0)))
    tgt = transform_points(T, src) + np.random.default_rng(3).normal(0.0, 0.003, src.shape)
    return src, tgt, T


@pytest.mark.skipif(not HAS_KISS_MATCHER, reason="kiss-matcher is not installed in this environment")
def test_kiss_matcher_recovers_a_large_motion(room: tuple) -> None:
    _check_recovers("kiss_matcher", room, 3.0, 0.08)  # not seedable: 0.3-0.5 deg, 2-3 cm over 30 calls


@pytest.mark.skipif(not HAS_KISS_MATCHER, reason="kiss-matcher is not installed in this environment")
def test_kiss_matcher_refuses_a_cloud_it_would_crash_on(room: tuple) -> None:
    sparse = np.random.default_rng(0).uniform(0.0, 3.0, (30, 3))  # no point has a neighbour within 3 x voxel
    with pytest.raises(ValueError, match="too sparse"):
        peers.kiss_matcher(sparse, room[1], 0, VOXEL)


def test_icp_polish_improves_a_perturbed_pose(pair: tuple) -> None:
    src, tgt, T_gt = pair
    T0 = xyz_rpy_to_matrix((0.02, -0.02, 0.01), np.radians([1.0, -1.0, 1.5])) @ T_gt
    T = peers.icp_polish(src, tgt, T0, VOXEL)
    _check(T)
    (re0, te0), (re, te) = registration_errors(T0, T_gt), registration_errors(T, T_gt)
    assert re < 0.5 * re0 and te < 0.5 * te0 and re < 0.5 and te < 0.01, (re0, te0, re, te)


def test_ransac_icp_keeps_its_behaviour(pair: tuple) -> None:
    src, tgt, _ = pair
    out = all_methods()["ransac-icp"].run(src, tgt, 5, VOXEL)
    np.testing.assert_allclose(out.transformation, peers.fpfh_ransac_icp(src, tgt, 5, VOXEL), atol=1e-6)


def test_icp_rows_follow_every_global_peer() -> None:
    methods = all_methods()
    for base in ("ransac", "fgr", "kiss-matcher", "filterreg", "gmmreg", "gicp"):
        polished = methods[f"{base}-icp"]
        assert polished.label.endswith("+ ICP (Open3D)") and polished.randomised == methods[base].randomised
        assert polished.optional == (base in ("filterreg", "gmmreg"))
    assert methods["fgr-icp"].label == "FGR + ICP (Open3D)"
    assert {"fgr-icp", "kiss-matcher-icp", "gicp-icp"} <= {m.name for m in resolve(["default"])}


def test_icp_row_reuses_the_memoised_base_run(pair: tuple, monkeypatch: pytest.MonkeyPatch) -> None:
    src, tgt, T_gt = pair
    calls: list[int] = []

    def fake_fgr(source: np.ndarray, target: np.ndarray, seed: int, voxel: float) -> np.ndarray:
        calls.append(seed)
        return xyz_rpy_to_matrix((0.01, 0.0, 0.0), (0.0, 0.0, 0.01)) @ T_gt

    monkeypatch.setattr(peers, "fgr", fake_fgr)
    peers.clear_memo()
    methods = all_methods()
    base = methods["fgr"].run(src, tgt, 1, VOXEL)
    first = methods["fgr-icp"].run(src, tgt, 1, VOXEL)
    assert calls == [1] and first.extra == {"base_cached": True}
    assert set(first.timings) == {"base_s", "polish_s"} and first.timings["base_s"] > 0.0
    np.testing.assert_allclose(first.transformation, peers.icp_polish(src, tgt, base.transformation, VOXEL), atol=1e-6)
    other = methods["fgr-icp"].run(src, tgt, 2, VOXEL)  # another seed: the base runs inside the +ICP row
    assert calls == [1, 2] and other.extra == {"base_cached": False}
    methods["fgr-icp"].run(src, tgt[::-1].copy(), 2, VOXEL)  # other clouds: no reuse
    assert calls == [1, 2, 2]


def test_memo_is_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(peers, "MEMO_SIZE", 3)
    peers.clear_memo()
    pts = np.random.default_rng(0).normal(size=(50, 3))
    for seed in range(5):
        peers.run_base("id", lambda s, t, seed, voxel: np.eye(4), pts, pts, seed, VOXEL)
    assert len(peers._MEMO) == 3 and min(key[1] for key in peers._MEMO) == 2
    peers.clear_memo()


def test_oriented_ransac_peer_faces_its_normals_to_the_sensors(pair: tuple) -> None:
    """`_down` with a viewpoint orients every normal towards it (the tutorial's own leaves the sign to the eigen
    solver); the 'ransac-view-icp' row takes the source's viewpoint from the runner and still recovers the pair."""
    src, tgt, T_gt = pair
    view = np.array([1.0, 1.0, 3.0])
    pcd = peers._down(src, VOXEL, peers.DEFAULT, view)
    facing = np.einsum("ij,ij->i", np.asarray(pcd.normals), view - np.asarray(pcd.points))
    assert (facing >= 0).all()
    method = all_methods()["ransac-view-icp"]
    assert method.optional and method.run.takes_viewpoint
    re, te = registration_errors(method.run(src, tgt, 0, VOXEL, source_viewpoint=np.zeros(3)).transformation, T_gt)
    assert re < 5.0 and te < 0.1, (re, te)
