"""Upright coarse poses (yaw + translation voted by pairs of matches) for the node's FF global search."""
from __future__ import annotations

import numpy as np

from fflogo_core.geometry import make_transform, registration_errors, xyz_rpy_to_matrix
from fflogo_core.localization.upright import fit_upright, upright_hypotheses, yaw_matrix


def _matches(rng: np.random.Generator, T: np.ndarray, n: int, outliers: float) -> tuple[np.ndarray, np.ndarray]:
    """n matches of points in a 10 m x 10 m x 2.5 m room under T, 5 cm noise, a share of them random."""
    src = np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(0, 2.5, n)])
    dst = src @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.05, (n, 3))
    bad = rng.random(n) < outliers
    dst[bad] = np.column_stack([rng.uniform(-8, 8, (bad.sum(), 2)), rng.uniform(0, 2.5, bad.sum())])
    return src, dst


def test_fit_upright_recovers_yaw_and_translation() -> None:
    rng = np.random.default_rng(0)
    T = make_transform(yaw_matrix(np.radians(-100.0)), [1.0, 2.0, -0.3])
    src = rng.normal(size=(20, 3))
    re, te = registration_errors(fit_upright(src, src @ T[:3, :3].T + T[:3, 3]), T)
    assert re < 1e-6 and te < 1e-6


def test_upright_pose_found_first_among_nine_in_ten_false_matches() -> None:
    rng = np.random.default_rng(1)
    T = make_transform(yaw_matrix(np.radians(130.0)), [3.0, -2.0, 0.05])
    src, dst = _matches(rng, T, 300, outliers=0.9)
    hyps = upright_hypotheses(src, dst, 0.3, 3)
    assert 1 <= len(hyps) <= 3
    re, te = registration_errors(hyps[0], T)
    assert re < 2.0 and te < 0.1
    for H in hyps:  # every hypothesis is upright
        assert np.allclose(H[2, :3], [0, 0, 1]) and np.allclose(H[:3, 2], [0, 0, 1])


def test_matches_that_agree_only_under_a_tilted_pose_give_no_strong_upright_pose() -> None:
    rng = np.random.default_rng(2)
    tilted = xyz_rpy_to_matrix((1.0, 0.5, 0.0), np.radians((35.0, 0.0, 60.0)))
    src, dst = _matches(rng, tilted, 300, outliers=0.0)
    best = upright_hypotheses(src, dst, 0.3, 1)
    inliers = 0 if not best else int((np.linalg.norm(src @ best[0][:3, :3].T + best[0][:3, 3] - dst, axis=1) < 0.3).sum())
    upright = make_transform(yaw_matrix(np.radians(60.0)), [1.0, 0.5, 0.0])
    assert inliers < 0.2 * len(src)  # a tilt of 35 deg cannot be explained by a yaw
    src_u, dst_u = _matches(np.random.default_rng(2), upright, 300, outliers=0.0)
    assert registration_errors(upright_hypotheses(src_u, dst_u, 0.3, 1)[0], upright)[1] < 0.05


def test_no_pose_from_fewer_than_two_matches() -> None:
    assert upright_hypotheses(np.zeros((1, 3)), np.zeros((1, 3)), 0.3, 3) == []
    assert upright_hypotheses(np.zeros((5, 3)), np.zeros((5, 3)), 0.3, 0) == []
