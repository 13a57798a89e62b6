"""The depth-bias fit (depth_bias.py): a planted range-proportional stereo error is found with the pose; its gates."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fflogo_core import RegistrationConfig, prepare, refine_from
from fflogo_core.depth_bias import corrected, fit_depth_bias, range_noise_weight
from fflogo_core.features.base import Cloud
from fflogo_core.geometry import make_transform, registration_errors
from scipy.spatial.transform import Rotation
from test_reg_helpers import sample_surface, scene_mesh

VIEW = np.array([0.4, 0.4, 1.2])  # the camera, inside the room corner: ranges 0.5 ... 4 m
KAPPA = 0.01  # 1/m: a point at 3 m reads 9 cm too far


def biased(points: np.ndarray, kappa: float) -> np.ndarray:
    """What a camera at VIEW with depth bias kappa reads for true points (the inverse of corrected())."""
    rays = points - VIEW
    r = np.linalg.norm(rays, axis=1)
    return VIEW + rays / (1.0 - kappa * r)[:, None]


@pytest.fixture(scope="module")
def room() -> tuple[np.ndarray, np.ndarray]:
    """(true source points, target points) of the room corner in one frame."""
    rng = np.random.default_rng(11)
    mesh = scene_mesh(7)
    return sample_surface(mesh, 30_000, rng, 0.002), sample_surface(mesh, 15_000, rng, 0.002)


def test_corrected_inverts_the_bias() -> None:
    """corrected() moves each point along its ray back to its true range."""
    pts = np.random.default_rng(0).uniform(-3, 3, (100, 3))
    assert np.allclose(corrected(biased(pts, KAPPA), VIEW, KAPPA), pts)


def test_planted_bias_is_found_with_the_pose(room) -> None:
    """A source read with kappa = 0.01 /m: the rigid pose slides to answer it, the fit finds kappa and the pose;
    an unbiased source keeps the rigid pose (the 'small' gate)."""
    true, tgt = room
    cfg = RegistrationConfig(refine="go", target_set="all", go_depth_bias="disparity")
    T_init = make_transform(Rotation.from_euler("z", 1.0, degrees=True).as_matrix(), [0.03, -0.02, 0.01])
    source = biased(true, KAPPA)
    fit = refine_from(source, tgt, T_init, cfg, source_viewpoint=VIEW)
    rigid = refine_from(source, tgt, T_init, replace(cfg, go_depth_bias="off"), source_viewpoint=VIEW)
    re_fit, te_fit = registration_errors(fit.transformation, np.eye(4))
    re_rigid, te_rigid = registration_errors(rigid.transformation, np.eye(4))
    assert fit.depth_bias == pytest.approx(KAPPA, rel=0.15), fit.depth_bias
    assert fit.refine_method == "go+bias" and rigid.depth_bias == 0.0
    assert te_fit < 0.01 and re_fit < 0.3, (te_fit, re_fit)
    assert te_rigid > 0.015 and te_rigid > 3 * te_fit, (te_rigid, te_fit)
    clean = refine_from(true, tgt, T_init, cfg, source_viewpoint=VIEW)
    clean_rigid = refine_from(true, tgt, T_init, replace(cfg, go_depth_bias="off"), source_viewpoint=VIEW)
    assert clean.depth_bias == 0.0 and clean.refine_method == "go"
    assert np.allclose(clean.transformation, clean_rigid.transformation)


def test_gates_unobservable_and_implausible(room) -> None:
    """A patch seen from far in a narrow cone (every point at about one range: kappa is a translation along the view)
    is unobservable; a fitted error beyond max_relative_error of the farthest range is implausible."""
    true, tgt = room
    cfg = RegistrationConfig()
    L = prepare(tgt, cfg)
    far_view = np.array([40.0, 30.0, 20.0])  # ~55 m away: the room spans a few degrees
    K_far = prepare(true, cfg, viewpoint=far_view)
    out = fit_depth_bias(K_far, L, np.eye(4), 0.15, 0.02)
    assert (out.used, out.reason, out.kappa) == (False, "unobservable", 0.0)
    K = prepare(biased(true, KAPPA), cfg, viewpoint=VIEW)
    used = fit_depth_bias(K, L, np.eye(4), 0.15, 0.02)
    assert used.used and used.reason == "used"
    strict = fit_depth_bias(K, L, np.eye(4), 0.15, 0.02, max_relative_error=0.01)
    assert (strict.used, strict.reason) == (False, "implausible") and np.allclose(strict.transformation, np.eye(4))


def test_auto_picks_the_fit_outdoors_and_the_near_pass_indoors() -> None:
    """go_depth_bias 'auto' resolves by scale; an explicit choice wins."""
    assert RegistrationConfig.preset("outdoor").depth_bias_mode == "disparity"
    assert RegistrationConfig.preset("indoor").depth_bias_mode == "near"
    assert RegistrationConfig(voxel_size=0.3, go_depth_bias="off").depth_bias_mode == "off"
    assert RegistrationConfig(go_depth_bias="disparity").depth_bias_mode == "disparity"
    with pytest.raises(ValueError, match="go_depth_bias"):
        RegistrationConfig(go_depth_bias="scale")


def test_range_noise_weight_follows_the_stereo_noise() -> None:
    """The weight is 1 / (1 + (|cos| (r / r0)^2)^2): 1/2 at r0 seen head-on, 1 on a surface the ray grazes."""
    rays = np.array([[0.0, 0.0, 4.0], [0.0, 0.0, 4.0], [0.0, 0.0, 8.0], [0.0, 0.0, 1.0]])
    normals = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    w = range_noise_weight(rays, normals, np.linalg.norm(rays, axis=1), 4.0)
    assert np.allclose(w, [0.5, 1.0, 1.0 / 17.0, 1.0 / (1.0 + 1.0 / 256.0)])


def test_far_stereo_errors_pull_the_unweighted_fit_more(room) -> None:
    """Far points (beyond 2.5 m) read with a planted error that is not a disparity offset (a 6 cm sideways streak):
    weighted by the stereo's range noise, the fit stays closer to the truth than unweighted."""
    true, tgt = room
    cfg = RegistrationConfig()
    L = prepare(tgt, cfg)
    r = np.linalg.norm(true - VIEW, axis=1)
    streaked = true + np.where(r > 2.5, 1.0, 0.0)[:, None] * np.array([0.06, -0.06, 0.0]) / np.sqrt(2.0)
    K = prepare(streaked, cfg, viewpoint=VIEW)
    errs = {}
    for noise_range in (0.0, 1.0):
        fit = fit_depth_bias(K, L, np.eye(4), 0.15, 0.02, max_relative_error=1.0, noise_range=noise_range)
        errs[noise_range] = registration_errors(fit.transformation, np.eye(4))[1]
    assert errs[1.0] < 0.7 * errs[0.0] and errs[0.0] > 0.01 and errs[1.0] < 0.009, errs


def test_outcomes_are_scored_as_corrected_by_their_own_depth_bias() -> None:
    """Two outcomes with the same pose: one carries the source's true depth bias, one none. Scored as corrected, the
    first explains every point; the uncorrected source is read too far and scores less (select_after_bias)."""
    from fflogo_core.pipeline import _best_outcome
    from fflogo_core.refine import RefineResult

    rng = np.random.default_rng(11)
    truth = np.column_stack([rng.uniform(-5, 5, 3000), rng.uniform(-1, 2, 3000), rng.uniform(8, 25, 3000)])
    kappa = 0.004
    r = np.linalg.norm(truth, axis=1)
    source = truth * (1.0 + kappa * r)[:, None]  # read too far, in proportion to range
    normals = np.tile([0.0, 0.0, -1.0], (len(truth), 1))
    K, L = Cloud(source, normals, np.zeros(3)), Cloud(truth, normals)
    cfg = RegistrationConfig(voxel_size=0.3)
    plain, biased = RefineResult(np.eye(4), "go"), RefineResult(np.eye(4), "go+bias", depth_bias=kappa)
    assert _best_outcome(K, K, L, [plain, biased], cfg) == 1
    assert _best_outcome(K, K, L, [plain, RefineResult(np.eye(4), "go")], cfg) == 0
