"""register(): recovers a random rigid motion, registers the real 3DMatch pair, rejects bad input clearly."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fflogo_core import RegistrationConfig, register
from fflogo_core.geometry import registration_errors
from test_reg_helpers import scene_pair

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "3dmatch_demo"


def test_register_recovers_random_motion_of_scene_pair() -> None:
    """FF+LOGO on the procedural pair: within 2 deg / 5 cm of the true motion."""
    source, target, T = scene_pair(1)
    res = register(source, target, RegistrationConfig(seed=0))
    re, te = registration_errors(res.transformation, T)
    assert re < 2.0 and te < 0.05, (re, te, res.refine_method)
    assert res.num_correspondences > 0 and res.fitness > 0.3
    assert set(res.timings) >= {"sampling", "features", "matching", "coarse", "refine", "total"}


@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/real/3dmatch_demo absent")
@pytest.mark.parametrize("features", ["fpfh", "learned"])
def test_real_pair_ff_logo(features: str) -> None:
    """The real 3DMatch pair (source onto target = T_gt) within RE < 5 deg, TE < 0.1 m, with either backend."""
    source, target = np.load(REAL / "source.npy"), np.load(REAL / "target.npy")
    T_gt = np.load(REAL / "T_gt.npy")
    res = register(source, target, RegistrationConfig(refine="logo", features=features))
    re, te = registration_errors(res.transformation, T_gt)
    assert re < 5.0 and te < 0.1, (re, te, res.refine_method, res.patch_status)


@pytest.mark.parametrize(
    "bad",
    [np.zeros((0, 3)), np.full((50, 3), np.nan), np.random.default_rng(0).normal(size=(4, 3)), np.zeros((10, 2))],
    ids=["empty", "all-nan", "too-few", "bad-shape"],
)
def test_bad_input_raises_value_error(bad: np.ndarray) -> None:
    """Empty, all-NaN, tiny or mis-shaped clouds give a ValueError naming the problem."""
    good = np.random.default_rng(1).uniform(size=(500, 3))
    with pytest.raises(ValueError):
        register(bad, good)
    with pytest.raises(ValueError):
        register(good, bad)


def test_register_cli_prints_matrix_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`fflogo register a.npy b.ply --refine go` prints the 4x4 then a JSON object with the result fields."""
    import json

    from fflogo_core.cli import main
    from fflogo_core.io import write_cloud

    source, target, _ = scene_pair(2)
    write_cloud(tmp_path / "a.npy", source)
    write_cloud(tmp_path / "b.ply", target)
    assert main(["register", str(tmp_path / "a.npy"), str(tmp_path / "b.ply"), "--refine", "go", "--voxel", "0.1"]) == 0
    out = capsys.readouterr().out
    data = json.loads(out[out.index("{") :])
    assert np.asarray(data["transformation"]).shape == (4, 4) and data["refine_method"] == "go"
    assert main(["register", str(tmp_path / "missing.npy"), str(tmp_path / "b.ply")]) == 1
    args = ["register", str(tmp_path / "a.npy"), str(tmp_path / "b.ply"), "--refine", "none", "--voxel", "0.1"]
    poses = []
    for extra in (["--source-viewpoint", "0", "0", "0"], [], ["--source-viewpoint", "0", "0", "50"]):
        assert main(args + extra) == 0
        out = capsys.readouterr().out
        poses.append(np.asarray(json.loads(out[out.index("{") :])["transformation"]))
    np.testing.assert_allclose(poses[0], poses[1], atol=1e-9)  # the default viewpoint, spelled out
    assert not np.allclose(poses[0], poses[2], atol=1e-6)  # a viewpoint 50 m away flips the normals FPFH sees


KITTI = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "kitti_sl_dev"


@pytest.mark.skipif(not KITTI.is_dir(), reason="../shared/data/real/kitti_sl_dev absent")
def test_real_kitti_stereo_to_lidar_with_the_outdoor_preset() -> None:
    """Real KITTI stereo vs the real Velodyne scan, source moved by the bench's seeded motion: the outdoor preset
    (voxel 0.3 m, no other change) registers it within KITTI's RE < 5 deg / TE < 2 m."""
    from fflogo_core.bench.sets import detect, set_refs
    from fflogo_core.bench.data import load_pair

    ref = next(r for r in set_refs(detect(KITTI, motions=1)) if "000095" in r.name)
    pair = load_pair(ref)
    res = register(pair.source, pair.target, RegistrationConfig.preset("outdoor"))
    re, te = registration_errors(res.transformation, pair.T_source_to_target)
    assert re < 5.0 and te < 2.0, (re, te, res.refine_method)


@pytest.mark.skipif(not KITTI.is_dir(), reason="../shared/data/real/kitti_sl_dev absent")
def test_real_kitti_moved_source_registers_with_its_viewpoint() -> None:
    """Scene 000013 under its second motion: the moved stereo camera lies 4 m from the source frame's origin, so
    normals oriented towards the origin disagree with the LiDAR's and FF finds no right hypothesis (BENCHMARKS.md);
    with the camera's position passed as source_viewpoint it registers within KITTI's thresholds."""
    from fflogo_core.bench.sets import detect, set_refs
    from fflogo_core.bench.data import load_pair

    ref = next(r for r in set_refs(detect(KITTI, motions=2)) if r.name.endswith("000013/m1"))
    pair = load_pair(ref)
    assert np.linalg.norm(pair.source_viewpoint) > 1.0
    res = register(pair.source, pair.target, RegistrationConfig.preset("outdoor"),
                   source_viewpoint=pair.source_viewpoint)
    re, te = registration_errors(res.transformation, pair.T_source_to_target)
    assert re < 5.0 and te < 2.0, (re, te, res.refine_method)


_SEEDED_RUN = """
import json, sys
sys.path.insert(0, {test_dir!r})
import numpy as np
from fflogo_core import RegistrationConfig, register
from test_reg_helpers import scene_pair
source, target, _ = scene_pair(2)
res = register(source, target, RegistrationConfig(seed=0))
print(json.dumps({{"coarse": [np.asarray(T).tolist() for T in res.coarse_hypotheses],
                  "final": np.asarray(res.transformation).tolist()}}))
"""


def test_a_seeded_register_gives_the_same_poses_with_one_and_two_threads() -> None:
    """The default pipeline's coarse candidates and pose do not depend on the OpenMP thread count (Open3D's parallel
    correspondence RANSAC draws differently per thread count, so its candidate is off by default): a seeded run
    gives the same result on any machine."""
    import json
    import os
    import subprocess
    import sys

    code = _SEEDED_RUN.format(test_dir=str(Path(__file__).resolve().parent))
    out = []
    for threads in ("1", "2"):
        env = {**os.environ, "OMP_NUM_THREADS": threads}
        run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr[-2000:]
        out.append(json.loads(run.stdout.strip().splitlines()[-1]))
    assert len(out[0]["coarse"]) == len(out[1]["coarse"]) > 1
    np.testing.assert_allclose(np.array(out[0]["coarse"]), np.array(out[1]["coarse"]), atol=1e-6)
    np.testing.assert_allclose(np.array(out[0]["final"]), np.array(out[1]["final"]), atol=1e-6)
