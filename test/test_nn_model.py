"""The FF network is invariant to rigid motions and normal-sign flips of its inputs; weights errors name the file."""
from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from fflogo_core.geometry import random_rigid, transform_points
from fflogo_core.nn.config import ModelConfig, PrepareConfig
from fflogo_core.nn.model import FFNet
from fflogo_core.nn.prepare import prepare_cloud
from fflogo_core.nn.synthetic import SyntheticConfig, synthetic_pair
from fflogo_core.nn.weights import WeightsError, load_model, save_weights
from fflogo_core.sampling import isopycnic_sample

PREP = PrepareConfig(voxel_size=0.1)
PPF_ONLY = ModelConfig(fpfh_dim=0)  # the invariant-by-construction network without the FPFH input


@pytest.fixture(scope="module")
def clouds():
    """A small synthetic pair, sampled at 0.1 m."""
    raw = synthetic_pair(7, SyntheticConfig(density=150.0))
    return [isopycnic_sample(c, PREP.voxel_size) for c in (raw.source, raw.target)]


def _features(net: FFNet, clouds, motions, flips=None):
    """Fine and superpoint features of both clouds after rigid motions (and optional normal flips)."""
    batches = []
    for c, T, flip in zip(clouds, motions, flips or [None, None]):
        n = c.normals @ T[:3, :3].T
        if flip is not None:
            n = n * flip[:, None]
        batches.append(prepare_cloud(transform_points(T, c.points), n, PREP).tensors(dtype=torch.float64))
    with torch.no_grad():
        out = net(*batches)
    return [x.numpy() for x in (out.fine_src, out.fine_tgt, out.sp_src, out.sp_tgt)]


def test_features_invariant_under_rigid_motion(clouds):
    torch.manual_seed(0)
    net = FFNet(PPF_ONLY, PREP).double().eval()
    rng = np.random.default_rng(1)
    ref = _features(net, clouds, [np.eye(4), np.eye(4)])
    moved = _features(net, clouds, [random_rigid(rng, 180, 5.0), random_rigid(rng, 180, 5.0)])
    for a, b in zip(ref, moved):
        assert a.shape == b.shape
        assert np.abs(a - b).max() <= 1e-4 * np.abs(a).max()


def test_fpfh_input_network_invariant_up_to_histogram_ties(clouds):
    """FPFH histograms are discontinuous (bin edges, radius boundary): rare flips, small spread through attention."""
    torch.manual_seed(0)
    net = FFNet(ModelConfig(), PREP).double().eval()
    rng = np.random.default_rng(1)
    ref = _features(net, clouds, [np.eye(4), np.eye(4)])
    moved = _features(net, clouds, [random_rigid(rng, 180, 5.0), random_rigid(rng, 180, 5.0)])
    for a, b in zip(ref, moved):
        dev = np.abs(a - b).max(axis=1)
        assert np.median(dev) <= 1e-3 * np.abs(a).max()
        assert np.mean(dev > 1e-2) <= 0.01  # the few points whose FPFH histogram flips a bin (measured 0.5 %)


def test_ppf_features_invariant_to_normal_sign(clouds):
    torch.manual_seed(0)
    net = FFNet(PPF_ONLY, PREP).double().eval()  # FPFH inputs depend on the normal sign
    rng = np.random.default_rng(2)
    flips = [rng.choice([-1.0, 1.0], len(c.points)) for c in clouds]
    ref = _features(net, clouds, [np.eye(4), np.eye(4)])
    flipped = _features(net, clouds, [np.eye(4), np.eye(4)], flips)
    for a, b in zip(ref, flipped):
        assert np.abs(a - b).max() <= 1e-4 * np.abs(a).max()


def test_size_fits_two_cores():
    assert sum(p.numel() for p in FFNet().parameters()) < 2_000_000


def test_missing_weights_name_the_file(tmp_path):
    path = tmp_path / "nope.pt"
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_model(path)


def test_corrupt_weights_name_the_file(tmp_path):
    path = tmp_path / "bad.pt"
    path.write_bytes(b"\x00not a torch file" * 10)
    with pytest.raises(WeightsError, match="bad.pt"):
        load_model(path)
    path.write_bytes(b"")
    with pytest.raises(WeightsError, match="bad.pt"):
        load_model(path)


def test_weights_round_trip_and_backend_error(tmp_path):
    from fflogo_core.features.learned import LearnedBackend

    torch.manual_seed(0)
    net = FFNet(ModelConfig(), PREP)
    path = tmp_path / "w.pt"
    save_weights(path, net)
    loaded = load_model(path)
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), loaded.state_dict().values()))
    with pytest.raises(FileNotFoundError, match="missing_weights.pt"):
        LearnedBackend(weights_path=str(tmp_path / "missing_weights.pt"))
    # one network per weights file across backends (register() builds a backend per call); a rewrite reloads
    assert LearnedBackend(weights_path=str(path)).net is LearnedBackend(weights_path=str(path)).net
    first = LearnedBackend(weights_path=str(path)).net
    save_weights(path, FFNet(ModelConfig(), PREP))
    os.utime(path, ns=(1, 1))  # a different modification time, whatever the clock's resolution
    assert LearnedBackend(weights_path=str(path)).net is not first


def test_weights_from_before_multiscale_fpfh_load_as_one_radius(tmp_path, clouds):
    """A file whose prepare_config predates fpfh_extra_radius_factors / frontend / max_points loads and runs."""
    from fflogo_core.features.learned import LearnedBackend

    torch.manual_seed(0)
    one = PrepareConfig(voxel_size=0.1, fpfh_extra_radius_factors=())
    path = tmp_path / "old.pt"
    save_weights(path, FFNet(ModelConfig(fpfh_dim=33), one))
    ckpt = torch.load(path, weights_only=False)
    for key in ("fpfh_extra_radius_factors", "frontend", "max_points"):
        del ckpt["prepare_config"][key]
    torch.save(ckpt, path)
    net = load_model(path)
    assert net.prep.fpfh_radius_factors == (5.0,) and not net.prep.frontend and net.prep.max_points == 3000
    fs, ft = LearnedBackend(weights_path=str(path)).describe_pair(*clouds)
    assert fs.descriptors.shape[1] == 33 + 64 and np.isfinite(ft.descriptors).all()


def test_unit_fpfh_normalises_each_radius_block():
    """Every 33-bin block of the skip gets equal weight: unit length / sqrt(blocks), whatever its raw scale."""
    from fflogo_core.nn.model import unit_fpfh

    x = torch.rand(5, 99, dtype=torch.float64) * torch.tensor([1.0, 10.0, 100.0], dtype=torch.float64).repeat_interleave(33)
    u = unit_fpfh(x).view(5, 3, 33)
    np.testing.assert_allclose(u.norm(dim=-1).numpy(), np.full((5, 3), 1 / np.sqrt(3)), rtol=1e-12)
    np.testing.assert_allclose((u[:, 1] / u[:, 1].norm(dim=-1, keepdim=True)).numpy(),
                               (x[:, 33:66] / x[:, 33:66].norm(dim=-1, keepdim=True)).numpy(), rtol=1e-12)


def test_backend_describes_pair(tmp_path, clouds):
    from fflogo_core.features.learned import LearnedBackend

    torch.manual_seed(0)
    path = tmp_path / "w.pt"
    save_weights(path, FFNet(ModelConfig(), PREP))
    fs, ft = LearnedBackend(weights_path=str(path)).describe_pair(*clouds)
    assert fs.points.shape == clouds[0].points.shape and ft.descriptors.shape == (
        len(clouds[1].points), 33 * len(PREP.fpfh_radius_factors) + 64)
    np.testing.assert_allclose(np.linalg.norm(fs.descriptors, axis=1), 1.0, rtol=1e-5)
    sp, _ = LearnedBackend(weights_path=str(path), level="superpoint").describe_pair(*clouds)
    assert len(sp.points) == len(sp.descriptors) <= PREP.max_superpoints


def test_shipped_weights_load():
    from fflogo_core.nn.weights import DEFAULT_WEIGHTS

    assert DEFAULT_WEIGHTS.stat().st_size < 20 * 2**20
    net = load_model()
    from fflogo_core.config import RegistrationConfig

    # trained on the clouds the FF stage describes: front end on, the FF grid of the default config
    assert net.prep.voxel_size == RegistrationConfig().feature_voxel_m and net.prep.frontend and not net.training
