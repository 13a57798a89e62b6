"""Pair readers: 3DCSR layout (ground truth inverted), 3DMatch fragments + gt.log, real-npy; and the CLI end to end."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fflogo_core.bench import cli
from fflogo_core.bench.data import list_pairs, load_pair, motion_key, motion_transform
from fflogo_core.datasets import threedmatch
from fflogo_core.geometry import random_rigid, transform_points
from fflogo_core.io import write_cloud


def _cloud(seed: int, n: int = 300) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (n, 3))


def test_3dcsr_layout_inverts_t_gt(tmp_path: Path) -> None:
    lidar = _cloud(0)
    T_gt = random_rigid(np.random.default_rng(1), 90.0, 1.0)  # maps lidar onto kinect
    d = tmp_path / "kinect_lidar" / "scene0" / "pair0"
    write_cloud(d / "lidar.ply", lidar)
    write_cloud(d / "kinect.ply", transform_points(T_gt, lidar))
    np.savetxt(d / "T_gt.txt", T_gt)
    refs = list_pairs(tmp_path, "3dcsr")
    assert [r.name for r in refs] == ["kinect_lidar/scene0/pair0"]
    p = load_pair(refs[0])
    np.testing.assert_allclose(transform_points(p.T_source_to_target, p.source), p.target, atol=1e-4)


def test_3dmatch_gt_log_maps_j_into_i(tmp_path: Path) -> None:
    scene = tmp_path / "kitchen"
    frag0 = _cloud(2)
    T = random_rigid(np.random.default_rng(3), 60.0, 0.5)  # fragment 1 into fragment 0
    write_cloud(scene / "cloud_bin_0.ply", frag0)
    write_cloud(scene / "cloud_bin_1.ply", transform_points(np.linalg.inv(T), frag0))
    body = "\n".join(" ".join(f"{v:.12f}" for v in row) for row in T)
    (tmp_path / "kitchen-evaluation").mkdir()
    (tmp_path / "kitchen-evaluation" / "gt.log").write_text(f"0 1 2\n{body}\n")
    refs = list_pairs(tmp_path, "3dmatch")
    assert [r.name for r in refs] == ["kitchen/1_0"]
    p = load_pair(refs[0])
    np.testing.assert_allclose(transform_points(p.T_source_to_target, p.source), p.target, atol=1e-4)
    with pytest.raises(ValueError, match="records of 5 lines"):
        (tmp_path / "bad.log").write_text("0 1 2\n1 0 0 0\n")
        threedmatch.read_log(tmp_path / "bad.log")


def test_cli_end_to_end_real_npy(tmp_path: Path) -> None:
    src = _cloud(4, 800)
    T = random_rigid(np.random.default_rng(5), 3.0, 0.03)
    d = tmp_path / "pair"
    d.mkdir()
    np.save(d / "source.npy", src)
    np.save(d / "target.npy", transform_points(T, src))
    np.save(d / "T_gt.npy", T)
    parser = __import__("argparse").ArgumentParser()
    cli.add_arguments(parser)
    out = tmp_path / "out"
    args = parser.parse_args([str(d), "--layout", "real-npy", "--methods", "icp,fgr", "--out", str(out),
                              "--voxel", "0.1", "--no-progress"])
    assert cli.run(args) == 0
    for f in ("results.csv", "results.md", "results.png", "run.json"):
        assert (out / f).is_file(), f
    assert "`icp`" in (out / "results.md").read_text()
    typo = parser.parse_args([str(d), "--layout", "real-npy", "--methods", "icp", "--out", str(out),
                              "--method-timeout", "gmmreg=15", "--no-progress"])
    with pytest.raises(ValueError, match="not in this run"):
        cli.run(typo)  # a limit for a method the run does not have is a mistake, not a silent no-op


def test_kitti_sl_sets_move_the_source_and_keep_the_ground_truth(tmp_path: Path) -> None:
    """A KITTI-SL folder is detected (outdoor voxel, KITTI thresholds first); each of its R motions moves the
    source by a fixed seeded rigid motion, and the ground truth still maps the moved source onto the target."""
    from fflogo_core.bench.sets import KITTI, PAPER, detect, set_refs

    lidar = _cloud(7, 400) * 10.0
    T_gt = random_rigid(np.random.default_rng(8), 30.0, 1.0)  # maps lidar onto the stereo frame (3DCSR)
    d = tmp_path / "kitti_sl" / "kinect_lidar" / "kitti" / "000001"
    write_cloud(d / "lidar.ply", lidar)
    write_cloud(d / "kinect.ply", transform_points(T_gt, lidar))
    np.savetxt(d / "T_gt.txt", T_gt)
    s = detect(tmp_path / "kitti_sl", motions=3)
    assert (s.layout, s.voxel, s.thresholds) == ("kitti-sl", 0.3, (KITTI, PAPER))
    refs = set_refs(s)
    assert [r.name for r in refs] == [f"kitti_sl/kinect_lidar/kitti/000001/m{k}" for k in range(3)]
    pairs = [load_pair(r) for r in refs]
    for p in pairs:
        np.testing.assert_allclose(transform_points(p.T_source_to_target, p.source), p.target, atol=1e-3)
    assert not np.allclose(pairs[0].source, pairs[1].source)
    np.testing.assert_allclose(load_pair(refs[1]).source, pairs[1].source)  # fixed seed per pair and motion
    for r, p in zip(refs, pairs):  # the stereo camera, at the origin as stored, moved with the source
        M = motion_transform(motion_key(r), r.motion)
        np.testing.assert_allclose(p.source_viewpoint, M[:3, 3])


def test_the_runner_passes_the_viewpoint_to_ours_only() -> None:
    """run_method hands a moved source's viewpoint to our register() (its normals face the camera again), and a
    peer keeps its plain (source, target, seed, voxel) call."""
    from fflogo_core.bench.methods import Method, MethodOutput, OursRunner
    from fflogo_core.bench.runner import RunConfig, run_method

    seen = {}

    class Spy(OursRunner):
        def __call__(self, source, target, seed, voxel, source_viewpoint=None):  # noqa: ANN001, ANN204
            seen["ours"] = source_viewpoint
            return MethodOutput(np.eye(4))

    def peer(source, target, seed, voxel):  # noqa: ANN001, ANN202
        seen["peer"] = True
        return MethodOutput(np.eye(4))

    pts = _cloud(9, 50)
    for name, fn in (("ours", Spy("fpfh", "none")), ("peer", peer)):
        ok = run_method(Method(name, name, False, fn), pts, pts, np.eye(4), 0, RunConfig(), 0.3,
                        np.array([1.0, 2.0, 3.0]))[0]
        assert ok
    np.testing.assert_allclose(seen["ours"], [1.0, 2.0, 3.0])
    assert seen["peer"]


def test_ours_rows_with_one_effective_config_run_once(tmp_path: Path) -> None:
    """'auto' at outdoor scale is the FPFH backend: its row reuses the FPFH row's output and reports base_cached."""
    from fflogo_core.bench.methods import OursRunner, _OURS_MEMO
    from test_reg_helpers import scene_pair

    _OURS_MEMO.clear()
    source, target, _ = scene_pair(3)
    first = OursRunner("fpfh", "none")(source * 6.0, target * 6.0, 0, 0.3)
    again = OursRunner("auto", "none")(source * 6.0, target * 6.0, 0, 0.3)
    assert not first.extra.get("base_cached") and again.extra["base_cached"]
    np.testing.assert_array_equal(first.transformation, again.transformation)
    assert again.timings["base_s"] > 0
    other = OursRunner("fpfh", "go")(source * 6.0, target * 6.0, 0, 0.3)
    assert not other.extra.get("base_cached")
