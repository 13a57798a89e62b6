"""The no-autograd inference path of the FF network computes the training path's features (float rounding only)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from fflogo_core.nn.config import ModelConfig, PrepareConfig
from fflogo_core.nn.model import FFNet
from fflogo_core.nn.prepare import farthest_point_sampling, prepare_cloud
from fflogo_core.nn.synthetic import SyntheticConfig, synthetic_pair
from fflogo_core.nn.weights import load_model
from fflogo_core.sampling import isopycnic_sample

PREP = PrepareConfig(voxel_size=0.1)


@pytest.fixture(scope="module")
def clouds():
    """A small synthetic pair, sampled at 0.1 m."""
    raw = synthetic_pair(7, SyntheticConfig(density=150.0))
    return [isopycnic_sample(c, PREP.voxel_size) for c in (raw.source, raw.target)]


def _both_paths(net: FFNet, batches):
    """Outputs of the autograd (training) path and of the inference path."""
    with torch.enable_grad():
        ref = net(*batches)
    with torch.inference_mode():
        fast = net(*batches)
    names = ("fine_src", "fine_tgt", "sp_src", "sp_tgt")
    return [(getattr(ref, k).detach().numpy(), getattr(fast, k).numpy()) for k in names]


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 1e-5)])
@pytest.mark.parametrize("model", ["shipped", "ppf_only"])
def test_inference_path_matches_training_path(clouds, dtype, tol, model):
    torch.manual_seed(0)
    if model == "shipped":
        net = load_model()
        prep = net.prep
    else:
        net, prep = FFNet(ModelConfig(fpfh_dim=0), PREP).eval(), PREP
    net = net.to(dtype)
    batches = [prepare_cloud(c.points, c.normals, prep).tensors(dtype=dtype) for c in clouds]
    for ref, fast in _both_paths(net, batches):
        assert ref.shape == fast.shape
        assert np.abs(ref - fast).max() <= tol


def test_inference_path_chunking(clouds, monkeypatch):
    """Many small chunks (and a remainder) give the same features as one chunk per cloud."""
    import fflogo_core.nn.model as model

    net = load_model()
    batches = [prepare_cloud(c.points, c.normals, net.prep).tensors() for c in clouds]
    with torch.inference_mode():
        whole = net(*batches).fine_tgt.numpy()
        monkeypatch.setattr(model, "_CHUNK_ROWS", 16 * 37)
        chunked = net(*batches).fine_tgt.numpy()
    assert np.abs(whole - chunked).max() <= 1e-5


def test_farthest_point_sampling_matches_plain_loop():
    pts = np.random.default_rng(3).uniform(-4.0, 4.0, (3000, 3))
    start = int(np.argmin(np.linalg.norm(pts - pts.mean(0), axis=1)))
    chosen, dist = [start], np.linalg.norm(pts - pts[start], axis=1)
    while len(chosen) < 200:
        nxt = int(np.argmax(dist))
        if dist[nxt] < 0.6:
            break
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(pts - pts[nxt], axis=1))
    assert farthest_point_sampling(pts, 0.6, 200).tolist() == chosen
    assert farthest_point_sampling(pts, 1.5, 200).tolist() == chosen[: len(farthest_point_sampling(pts, 1.5, 200))]


def _plane_cloud(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A dense floor and wall (exactly flat, exactly axis-aligned normals: degenerate pair features) plus a noisy blob.

    In-plane positions are random: on a perfect grid, distance ties at the max_nn-th neighbour are broken
    differently by Open3D's FLANN and nanoflann searches."""
    floor = np.c_[rng.uniform(0.0, 2.0, (4000, 2)), np.zeros(4000)]
    wall = rng.uniform(0.0, 2.0, (3000, 3)) * [1.0, 0.0, 1.0]
    blob = rng.normal([1.0, 1.0, 0.5], 0.2, (400, 3))
    bn = rng.normal(size=(400, 3))
    normals = np.concatenate([np.tile([0.0, 0.0, 1.0], (len(floor), 1)), np.tile([0.0, -1.0, 0.0], (len(wall), 1)),
                              bn / np.linalg.norm(bn, axis=1, keepdims=True)])
    return np.concatenate([floor, wall, blob]), normals


@pytest.mark.parametrize("radius", [0.1, 0.25])
def test_fast_fpfh_equals_open3d(clouds, radius):
    from fflogo_core.features.fast_fpfh import fpfh
    from fflogo_core.features.fpfh import compute_fpfh
    from fflogo_core.features.base import Cloud

    cases = [(c.points, c.normals) for c in clouds] + [_plane_cloud(np.random.default_rng(0))]
    for pts, nrm in cases:
        ref = compute_fpfh(Cloud(pts, nrm), radius, 100)
        assert np.abs(fpfh(pts, nrm, radius, 100) - ref).max() <= 1e-9
