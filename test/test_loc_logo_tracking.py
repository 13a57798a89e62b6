"""LOGO tracking on the prebuilt map: recovers a perturbed prediction; falls back to GO on too few patches; the
patches of the batched ICP do not disturb each other; polishing hypotheses together equals polishing each alone."""
from __future__ import annotations

import numpy as np
import pytest

from fflogo_core.config import RegistrationConfig
from fflogo_core.geometry import finite_points, registration_errors, transform_points, xyz_rpy_to_matrix
from fflogo_core.localization.alignment import (FramePoints, frame_points, icp_point_to_plane, icp_point_to_plane_batch,
                                                score)
from fflogo_core.localization.config import LocalizerConfig
from fflogo_core.localization.globalloc import GlobalLocalizer, thinned
from fflogo_core.localization.logo_tracking import logo_track
from fflogo_core.localization.map import LocalizationMap
from fflogo_core.localization.synthetic import T_BASE_CAMERA, make_scene


def _setup():
    rng = np.random.default_rng(7)
    scene = make_scene()
    lmap = LocalizationMap(scene.map_points(rng), voxel=0.1)
    T_true = xyz_rpy_to_matrix((5.0, 4.0, 0.0), (0.0, 0.0, 0.4))
    cam = finite_points(scene.frame(T_true, rng, width=160, height=120))
    cam = cam[np.linalg.norm(cam, axis=1) < 8.0]
    pts = transform_points(T_BASE_CAMERA, cam)
    pts = pts[rng.permutation(len(pts))[:2000]]
    return lmap, frame_points(pts, np.ones(len(pts)), 0.01, 0.0015), T_true


def test_logo_track_recovers_a_perturbed_prediction() -> None:
    lmap, frame, T_true = _setup()
    init = T_true @ xyz_rpy_to_matrix((0.06, -0.05, 0.0), (0.0, 0.0, np.radians(1.5)))
    re0, te0 = registration_errors(init, T_true)
    assert te0 > 0.07
    T, method = logo_track(lmap, frame, init, RegistrationConfig(), 0.3, 15, 0.1, 1e-4)
    re, te = registration_errors(T, T_true)
    assert method == "logo"
    # measured: 7.8 cm / 1.5 deg -> 4.0 cm / 2.0 deg: the small rim patches of this frame leave rotation poorly
    # fixed, which is why whole-frame ICP stays the tracking default (see BENCHMARKS.md)
    assert te < 0.6 * te0 and re < 3.0


def test_logo_track_falls_back_to_go_without_enough_patches() -> None:
    lmap, frame, T_true = _setup()
    init = xyz_rpy_to_matrix((0.05, 0.0, 0.0), (0.0, 0.0, 0.0)) @ T_true
    T, method = logo_track(lmap, frame, init, RegistrationConfig(min_patch_points=10**6), 0.3, 15, 0.1, 1e-4)
    assert method == "logo->go"
    assert registration_errors(T, T_true)[1] < 0.02


def test_batched_patch_icp_equals_each_patch_alone() -> None:
    lmap, frame, T_true = _setup()
    init = T_true @ xyz_rpy_to_matrix((0.08, -0.05, 0.02), (0.0, 0.01, np.radians(2.0)))
    rng = np.random.default_rng(3)
    sizes = [150, 150, 40, 400, 12, 150]  # 12 points: too few matches, that patch stops at init at once
    patches = [FramePoints(frame.points[i], frame.weights[i]) for i in (rng.choice(len(frame.points), n, replace=False) for n in sizes)]
    far = FramePoints(frame.points[:50] + 100.0, frame.weights[:50])  # no map within reach: never moves
    patches.append(far)
    for args in [(0.3, 10, 0.1, 3e-4), (0.3, 30, None, 1e-6), (0.2, 1, 0.1, 1e-4)]:
        batch = icp_point_to_plane_batch(lmap, patches, init, *args)
        single = [icp_point_to_plane(lmap, p, init, *args) for p in patches]
        assert len(batch) == len(patches)
        for a, b in zip(batch, single):
            assert np.allclose(a, b, atol=1e-9), np.abs(a - b).max()
        assert np.array_equal(batch[-1], init)
    moved = [registration_errors(T, T_true)[1] for T in icp_point_to_plane_batch(lmap, patches[:2], init, 0.3, 10, 0.1, 3e-4)]
    assert max(moved) < registration_errors(init, T_true)[1]  # the patches do move towards the truth
    assert icp_point_to_plane_batch(lmap, [], init, 0.3, 10) == []


def test_batched_icp_takes_one_start_per_patch() -> None:
    lmap, frame, T_true = _setup()
    starts = np.array([T_true @ xyz_rpy_to_matrix((dx, -0.04, 0.0), (0.0, 0.0, np.radians(a)))
                       for dx, a in ((0.08, 2.0), (-0.1, -1.0), (0.0, 0.0))])
    batch = icp_point_to_plane_batch(lmap, [frame] * 3, starts, 0.3, 10, 0.1, 3e-4)
    for T0, T in zip(starts, batch):
        assert np.allclose(T, icp_point_to_plane(lmap, frame, T0, 0.3, 10, 0.1, 3e-4), atol=1e-9)
    with pytest.raises(ValueError, match="init must be"):
        icp_point_to_plane_batch(lmap, [frame] * 2, starts, 0.3, 10)


def test_polishing_hypotheses_together_equals_each_alone() -> None:
    lmap, frame, T_true = _setup()
    cfg = LocalizerConfig(polish_coarse_points=300)
    gl = GlobalLocalizer(lmap, cfg, lambda *a: np.eye(4))
    seeds = [T_true @ xyz_rpy_to_matrix((dx, 0.1, 0.0), (0.0, 0.0, np.radians(a))) for dx, a in ((0.15, 3.0), (-0.2, -3.0))]
    seeds.append(xyz_rpy_to_matrix((40.0, 40.0, 0.0), (0.0, 0.0, 0.0)))  # off the map: stays, scores 0
    together = gl.polish_all(frame, seeds)
    for T0, al in zip(seeds, together):
        alone = gl.polish(frame, T0)
        assert np.allclose(al.pose, alone.pose, atol=1e-9) and al.fitness == alone.fitness
    assert registration_errors(together[0].pose, T_true)[1] < 0.5 * registration_errors(seeds[0], T_true)[1]
    assert together[2].fitness == 0.0
    assert len(thinned(frame, 300).points) == 300 and thinned(frame, 0) is frame


def test_a_searchs_fine_polish_runs_on_search_fine_points_and_scores_the_whole_frame(monkeypatch) -> None:
    lmap, frame, T_true = _setup()
    cfg = LocalizerConfig(polish_coarse_points=300, search_fine_points=600, global_max_free_space=None)
    gl = GlobalLocalizer(lmap, cfg, lambda *a: np.eye(4))
    sizes: list[int] = []
    batch = icp_point_to_plane_batch

    def recording(lmap_, patches, *args):
        sizes.append(len(patches[0].points))
        return batch(lmap_, patches, *args)

    monkeypatch.setattr("fflogo_core.localization.globalloc.icp_point_to_plane_batch", recording)
    start = T_true @ xyz_rpy_to_matrix((0.3, -0.2, 0.0), (0.0, 0.0, np.radians(8.0)))
    best, top, _ = gl.search(frame.points, frame, start, None, 1.0)
    assert sizes[:2] == [300, 600]  # wide stage, fine stage: both thinned
    assert top is not None and registration_errors(top.pose, T_true)[1] < 0.05
    assert top.fitness == score(lmap, frame, top.pose, cfg.eval_distance).fitness  # scored on every frame point
    assert len(frame.points) > 600
    sizes.clear()
    gl.polish_all(frame, [start])  # the fallback's and the jump check's polish: the whole frame
    assert sizes == [300, len(frame.points)]


def test_the_fine_polish_runs_its_own_iteration_count() -> None:
    """fine_iterations sets the fine stage's count (the fallback's fallback_polish_iterations): with one wide and one
    fine iteration a seed 0.25 m / 6 deg off is still off, with 40 fine ones it converges."""
    lmap, frame, T_true = _setup()
    gl = GlobalLocalizer(lmap, LocalizerConfig(polish_icp_iterations=1), lambda *a: np.eye(4))
    seed = T_true @ xyz_rpy_to_matrix((0.25, -0.1, 0.0), (0.0, 0.0, np.radians(6.0)))
    short, long = (gl.polish_all(frame, [seed], fine_iterations=n)[0] for n in (0, 40))
    assert registration_errors(short.pose, T_true)[1] > 0.05
    assert registration_errors(long.pose, T_true)[1] < 0.03 and long.fitness > short.fitness
    with pytest.raises(ValueError, match="fallback_polish_iterations"):
        LocalizerConfig(fallback_polish_iterations=-1)
