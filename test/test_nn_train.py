"""A few training iterations on a tiny generated set lower the loss; checkpoints, CSV and curves are written."""
from __future__ import annotations

import argparse
import csv

import numpy as np
import pytest
import torch

from fflogo_core.nn.config import LossConfig, ModelConfig, PrepareConfig
from fflogo_core.nn.data import build_cache, load_example
from fflogo_core.nn.synthetic import SyntheticConfig, synthetic_pair
from fflogo_core.nn.train import TrainConfig, train
from fflogo_core.nn.weights import load_model

PREP = PrepareConfig(voxel_size=0.1, max_superpoints=64)


def test_training_lowers_loss_and_resumes(tmp_path):
    small = SyntheticConfig(density=150.0, room=(4.0, 5.0))
    paths = build_cache(tmp_path / "cache", [11, 12], lambda s: synthetic_pair(s, small), PREP, LossConfig(), progress=False)
    assert len(paths) == 2 and load_example(paths[0]).overlaps.max() > 0.1
    cfg = TrainConfig(out_dir=str(tmp_path / "run"), epochs=6, lr=2e-3, threads=1, val_ransac=False,
                      model=ModelConfig(hidden=32, local_dim=32, out_dim=32), prepare=PREP)
    train(cfg, paths, paths[:1], progress=False)
    with open(tmp_path / "run" / "log.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6
    assert float(rows[-1]["train_loss"]) < float(rows[0]["train_loss"])
    assert float(rows[-1]["val_loss"]) < float(rows[0]["val_loss"])
    assert (tmp_path / "run" / "curves.png").stat().st_size > 0
    net = load_model(tmp_path / "run" / "best.pt")
    assert isinstance(net, torch.nn.Module)
    cfg.epochs = 7  # resume runs only the missing epoch
    train(cfg, paths, paths[:1], progress=False)
    with open(tmp_path / "run" / "log.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 7


def test_training_clouds_are_what_the_pipeline_ff_stage_sees():
    """frontend_clouds = register()'s K^/L^ -> source filter -> FF grid, so the FPFH input equals the FPFH backend's."""
    import numpy as np

    from fflogo_core.config import RegistrationConfig
    from fflogo_core.features.fpfh import compute_fpfh
    from fflogo_core.nn.data import build_example, frontend_clouds
    from fflogo_core.nn.synthetic import RawPair

    rng = np.random.default_rng(3)
    near = synthetic_pair(11, SyntheticConfig(density=150.0, room=(4.0, 5.0)))
    far = rng.uniform(-1, 1, (400, 3)) * 0.3 + [9.0, 0.0, 0.0]  # a blob beyond the 6 m stereo range cap
    raw = RawPair(np.vstack([near.source, far]), near.target, near.T_source_to_target, "synthetic", 11)
    prep = PrepareConfig(voxel_size=0.1, max_superpoints=64)
    src, tgt = frontend_clouds(raw, prep)
    cfg = RegistrationConfig()
    assert np.linalg.norm(src.points, axis=1).max() <= cfg.source_max_range_m
    assert len(src.points) < len(frontend_clouds(raw, PrepareConfig(voxel_size=0.05))[0].points)
    ex = build_example(raw, prep, LossConfig())
    assert len(ex.src.points) == len(src.points)  # under max_points: no crop
    radius = cfg.fpfh_radius_factor * cfg.feature_voxel_m
    assert ex.src.fpfh.shape[1] == 33 * len(prep.fpfh_radius_factors) == 99
    np.testing.assert_allclose(ex.src.fpfh[:, :33] * 100.0, compute_fpfh(src, radius, cfg.fpfh_max_nn), atol=1e-6)
    for i, f in enumerate(prep.fpfh_radius_factors):  # multi-scale input: one Open3D FPFH per radius
        ref = compute_fpfh(src, f * prep.voxel_size, prep.fpfh_max_nn)
        np.testing.assert_allclose(ex.src.fpfh[:, 33 * i : 33 * (i + 1)] * 100.0, ref, atol=1e-6)
    off = build_example(raw, PrepareConfig(voxel_size=0.1, max_superpoints=64, frontend=False), LossConfig())
    assert np.linalg.norm(off.src.points, axis=1).max() > 8.0  # without the front end the far blob stays


def test_cached_single_radius_fpfh_is_upgraded_to_the_multiscale_input(tmp_path):
    """ensure_fpfh keeps a cache's first FPFH block and appends only the missing radii."""
    import numpy as np

    from fflogo_core.nn.data import build_example, ensure_fpfh, save_example
    from fflogo_core.nn.prepare import point_fpfh

    raw = synthetic_pair(12, SyntheticConfig(density=150.0, room=(4.0, 5.0)))
    one = PrepareConfig(voxel_size=0.1, max_superpoints=64, fpfh_extra_radius_factors=())
    ex = build_example(raw, one, LossConfig())
    assert ex.src.fpfh.shape[1] == 33
    path = tmp_path / "pair.npz"
    save_example(path, ex)
    multi = PrepareConfig(voxel_size=0.1, max_superpoints=64)
    ensure_fpfh([path], multi, progress=False)
    up = load_example(path)
    for old, new in ((ex.src, up.src), (ex.tgt, up.tgt)):
        assert new.fpfh.shape[1] == 99
        np.testing.assert_array_equal(new.fpfh[:, :33], old.fpfh)
        np.testing.assert_allclose(new.fpfh[:, 33:], point_fpfh(old.points, old.normals, multi, (3.0, 8.0)), atol=1e-12)


def test_street_pairs_are_the_kitti_rig_at_the_networks_scale():
    """A street training pair: KITTI-rig stereo against the LiDAR scan of the same instant (T = I), scaled by the
    network's grid over the outdoor FF grid (0.1 / 0.6), the stereo's 40 m depth limit with it; the stereo lies on
    the LiDAR's surfaces. `--data` takes several sources."""
    from scipy.spatial import cKDTree

    from fflogo_core.nn import cli
    from fflogo_core.nn.data import FACTORIES, street_pair

    p = street_pair(5)
    assert FACTORIES["street"] is street_pair and p.family == "street"
    np.testing.assert_array_equal(p.T_source_to_target, np.eye(4))
    assert 5.0 < p.source[:, 2].max() <= 40.0 / 6.0 + 1e-6
    near = p.source[p.source[:, 2] < 15.0 / 6.0]
    assert np.median(cKDTree(p.target).query(near[::20])[0]) < 0.05  # 0.3 m at street scale
    with pytest.raises(ValueError, match="seed"):
        street_pair(4_000_000)  # a calibration seed, not a training one
    ap = argparse.ArgumentParser()
    cli.add_arguments(ap)
    assert ap.parse_args(["--data", "sim", "street"]).data == ["sim", "street"]
