"""The verified multi-hypothesis coarse stage, the structure score, the scale knob and the feature-backend choice."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fflogo_core import RegistrationConfig, register
from fflogo_core.coarse import (distinct, estimate_coarse, inlier_mask, lgr_hypotheses, polish_candidates, refit,
                               refit_batch, structure_ranked)
from fflogo_core.features import backend_kinds
from fflogo_core.features.base import Cloud
from fflogo_core.geometry import kabsch, make_transform, random_rigid, registration_errors, transform_points
from fflogo_core.sampling import isopycnic_sample
from fflogo_core.verify import (FreeSpace, FreeSpaceView, free_space_for, off_plane_mask, scoring_source,
                                select_hypothesis, structure_cloud)
from scipy.spatial.transform import Rotation
from test_reg_helpers import scene_pair


def _planted(seed: int, n: int = 500, inliers: int = 60) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Matches src[i] <-> dst[i]: `inliers` of them follow a random T (1 cm noise), the rest are random pairs."""
    rng = np.random.default_rng(seed)
    T = random_rigid(rng, 180.0, 3.0)
    src = rng.uniform(-5, 5, size=(n, 3))
    dst = rng.uniform(-8, 8, size=(n, 3))
    true = np.zeros(n, dtype=bool)
    true[rng.choice(n, inliers, replace=False)] = True
    dst[true] = transform_points(T, src[true]) + rng.normal(0, 0.01, (inliers, 3))
    return src, dst, T, true


def _refit_one_by_one(T: np.ndarray, src: np.ndarray, dst: np.ndarray, threshold: float,
                      iterations: int = 5) -> np.ndarray:
    """The reference: re-weighted Kabsch of one hypothesis at a time (geometry.kabsch on its inliers)."""
    for _ in range(iterations):
        r = np.linalg.norm(transform_points(T, src) - dst, axis=1)
        inl = r < threshold
        if inl.sum() < 3:
            break
        T = kabsch(src[inl], dst[inl], (1.0 - (r[inl] / threshold) ** 2) ** 2 + 1e-6)
    return T


def test_batched_refit_equals_each_hypothesis_alone() -> None:
    """Side-by-side refits give each hypothesis's own refit; one explaining < 3 matches stays where it is."""
    src, dst, T, _ = _planted(3)
    rng = np.random.default_rng(4)
    hyps = [T @ make_transform(Rotation.from_rotvec(rng.normal(0, 0.02, 3)).as_matrix(), rng.normal(0, 0.03, 3))
            for _ in range(5)] + [make_transform(np.eye(3), np.array([50.0, 0.0, 0.0]))]
    batched = refit_batch(np.array(hyps), src, dst, 0.1)
    for H, B in zip(hyps, batched):
        np.testing.assert_allclose(B, _refit_one_by_one(H, src, dst, 0.1), atol=1e-9)
    np.testing.assert_array_equal(batched[-1], hyps[-1])
    assert registration_errors(batched[0], T)[1] < 0.02


def test_consistency_groups_keep_the_planted_inliers() -> None:
    """88 % outliers: the best compatibility group's refitted pose keeps >= 95 % of the planted inliers, few others."""
    src, dst, T, true = _planted(1)
    hyps, loss = lgr_hypotheses(src, dst, 0.1)
    best = refit(hyps[int(np.argmin(loss))], src, dst, 0.1)
    kept = inlier_mask(best, src, dst, 0.1)
    assert kept[true].mean() >= 0.95
    assert kept[~true].sum() <= 3
    re, te = registration_errors(best, T)
    assert re < 0.5 and te < 0.02


def test_multi_coarse_ranks_the_planted_pose_first() -> None:
    """coarse_method 'multi' scores distinct candidates on a cloud and returns the planted pose as T_c."""
    src, dst, T, _ = _planted(2)
    rng = np.random.default_rng(3)
    cloud = rng.uniform(-5, 5, size=(2000, 3))
    score_src = Cloud(cloud, np.tile([0.0, 0.0, 1.0], (len(cloud), 1)))
    score_tgt = Cloud(transform_points(T, cloud), score_src.normals)
    cfg = RegistrationConfig(coarse_method="multi", voxel_size=0.05)
    res = estimate_coarse(src, dst, cfg, score_src, score_tgt)
    assert len(res.hypotheses) > 1 and res.hypotheses[0] is res.transformation
    re, te = registration_errors(res.transformation, T)
    assert re < 0.5 and te < 0.02
    with pytest.raises(ValueError, match="score"):
        estimate_coarse(src, dst, cfg)


def test_hypotheses_pooling_keeps_the_smaller_backends_pose() -> None:
    """A backend's 600 matches agreeing on a wrong pose take every consistency seed of the pooled set, so pooling
    the matches loses the other backend's 40 true ones; candidates drawn per backend keep the planted pose."""
    rng = np.random.default_rng(4)
    T, T_wrong = random_rigid(rng, 180.0, 3.0), random_rigid(rng, 180.0, 3.0)
    cloud = rng.uniform(-5, 5, size=(2000, 3))
    score_src = Cloud(cloud, np.tile([0.0, 0.0, 1.0], (len(cloud), 1)))
    score_tgt = Cloud(transform_points(T, cloud), score_src.normals)
    src_a = cloud[rng.choice(len(cloud), 40, replace=False)]
    src_b = rng.uniform(-5, 5, size=(600, 3))
    sets = [(src_a, transform_points(T, src_a)), (src_b, transform_points(T_wrong, src_b))]
    src, dst = (np.concatenate([s[i] for s in sets]) for i in (0, 1))
    cfg = RegistrationConfig(coarse_method="multi", voxel_size=0.05)
    pooled = estimate_coarse(src, dst, cfg, score_src, score_tgt)
    assert registration_errors(pooled.transformation, T_wrong)[0] < 3.0  # near the wrong pose, far from T
    assert registration_errors(pooled.transformation, T)[0] > 20.0
    split = estimate_coarse(src, dst, cfg, score_src, score_tgt, match_sets=sets)
    re, te = registration_errors(split.transformation, T)
    assert re < 0.5 and te < 0.02
    tiny = [(src_a[:2], dst[:2]), (src_b[:2], dst[40:42])]  # no set with 3 matches: the pooled 4 are used
    assert len(estimate_coarse(np.vstack([s for s, _ in tiny]), np.vstack([d for _, d in tiny]), cfg, score_src,
                               score_tgt, match_sets=tiny).hypotheses) >= 1
    each = estimate_coarse(src, dst, replace(cfg, hybrid_pooling="each"), score_src, score_tgt, match_sets=sets)
    first, second = (registration_errors(H, T)[0] for H in each.hypotheses[:2])
    assert first < 0.5 and registration_errors(each.hypotheses[1], T_wrong)[0] < 3.0 and second > 20.0  # each set's best


def test_register_hands_each_backends_matches_to_the_coarse_stage(monkeypatch) -> None:
    """features='hybrid' with hybrid_pooling='hypotheses': register() passes one match set per backend (the pool is
    their concatenation) and still recovers a planted pair; 'matches' passes none."""
    import fflogo_core.pipeline as pipeline

    seen: list[object] = []

    def spy(src, dst, cfg, score_source=None, score_target=None, match_sets=None, free_space=None):
        seen.append(match_sets)
        if match_sets is not None:
            assert sum(len(s) for s, _ in match_sets) == len(src)
        return estimate_coarse(src, dst, cfg, score_source, score_target, match_sets, free_space)

    monkeypatch.setattr(pipeline, "estimate_coarse", spy)
    source, target, T = scene_pair(3, max_angle_deg=60.0)
    res = register(source, target, RegistrationConfig(features="hybrid", hybrid_pooling="hypotheses"))
    assert seen[-1] is not None and len(seen[-1]) == 2
    re, te = registration_errors(res.transformation, T)
    assert re < 5.0 and te < 0.1
    register(source, target, RegistrationConfig(features="hybrid", refine="none"))
    assert seen[-1] is None


def test_register_hands_the_free_space_term_to_the_stages_asked(monkeypatch) -> None:
    """free_space_stages='both' gives the coarse stage a FreeSpace of the FF-grid clouds, 'refined' none; either way
    the refined candidates' choice runs with it and a planted pair is still recovered."""
    import fflogo_core.pipeline as pipeline

    seen: list[object] = []
    chosen: list[object] = []
    real_free_space_for = pipeline.free_space_for

    def spy(src, dst, cfg, score_source=None, score_target=None, match_sets=None, free_space=None):
        seen.append(free_space)
        return estimate_coarse(src, dst, cfg, score_source, score_target, match_sets, free_space)

    def spy_free(source, target, cfg):
        out = real_free_space_for(source, target, cfg)
        chosen.append((cfg.voxel_size, out))
        return out

    monkeypatch.setattr(pipeline, "estimate_coarse", spy)
    monkeypatch.setattr(pipeline, "free_space_for", spy_free)
    source, target, T = scene_pair(3, max_angle_deg=60.0)
    for stages in ("both", "refined"):
        chosen.clear()
        cfg = RegistrationConfig(free_space_weight=1.0, free_space_stages=stages)
        res = register(source, target, cfg)
        assert isinstance(seen[-1], FreeSpace) == (stages == "both")
        assert chosen[-1][0] == cfg.voxel_size and isinstance(chosen[-1][1], FreeSpace)  # the refined choice's
        re, te = registration_errors(res.transformation, T)
        assert re < 5.0 and te < 0.1


def test_distinct_merges_near_duplicates() -> None:
    """Candidates within both limits of a kept one are skipped; far ones are kept in order."""
    a = np.eye(4)
    b = make_transform(Rotation.from_euler("z", 1.0, degrees=True).as_matrix(), (0.01, 0.0, 0.0))
    c = make_transform(Rotation.from_euler("z", 90.0, degrees=True).as_matrix(), (0.0, 0.0, 0.0))
    d = make_transform(np.eye(3), (1.0, 0.0, 0.0))
    assert distinct([a, b, c, d], 10, 5.0, 0.15) == [0, 2, 3]
    assert distinct([a, b, c, d], 2, 5.0, 0.15) == [0, 2]


def _street(rng: np.random.Generator) -> np.ndarray:
    """A 30 x 30 m ground plane (0.25 m grid) with four boxes at asymmetric places."""
    g = np.arange(-15, 15, 0.25)
    gx, gy = np.meshgrid(g, g)
    parts = [np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]]
    for cx, cy, h in ((4.0, 2.0, 2.0), (7.0, -3.0, 1.5), (-2.0, 6.0, 3.0), (10.0, 8.0, 1.0)):
        parts.append(np.c_[rng.uniform(cx - 1, cx + 1, 150), rng.uniform(cy - 1, cy + 1, 150), rng.uniform(0, h, 150)])
    return np.vstack(parts)


def test_structure_score_rejects_a_ground_aligned_flip() -> None:
    """A pose flipped 180 deg about the ground normal keeps the ground aligned: plain fitness cannot tell it from the
    truth, the structure score (source off its dominant plane) picks the truth."""
    rng = np.random.default_rng(4)
    world = _street(rng)
    view = world[(world[:, 0] > -2) & (world[:, 0] < 12) & (np.abs(world[:, 1]) < 10)]
    T = random_rigid(rng, 180.0, 2.0)  # source -> target
    src = transform_points(np.linalg.inv(T), view)
    normals = np.tile([0.0, 0.0, 1.0], (len(src), 1))
    K, L = Cloud(src, normals), Cloud(world, np.tile([0.0, 0.0, 1.0], (len(world), 1)))
    centre = view.mean(axis=0)
    flip = make_transform(Rotation.from_euler("z", 180.0, degrees=True).as_matrix(), (0.0, 0.0, 0.0))
    flip[:3, 3] = centre - flip[:3, :3] @ centre
    wrong = flip @ T
    _, plain = select_hypothesis(K, L, [wrong, T], 0.3)
    assert abs(plain[0] - plain[1]) < 0.15  # the ground dominates plain fitness
    keep = off_plane_mask(src, 0.1)
    assert 0 < keep.sum() < len(src) and np.all(np.abs(view[~keep, 2]) < 0.1)
    best, scores = select_hypothesis(structure_cloud(K, 0.1), L, [wrong, T], 0.3)
    assert best == 1 and scores[1] > 0.9 and scores[0] < 0.5
    assert scoring_source(K, RegistrationConfig(hypothesis_score="fitness")) is K


def test_normal_agreement_rejects_a_pose_that_shows_a_wall_its_back() -> None:
    """A 180 deg turn about a wall's vertical axis lays every wall point on the wall again, normals reversed: plain
    fitness ties it with the truth (and keeps the first), the signed normal check prefers the truth."""
    rng = np.random.default_rng(5)
    half = np.column_stack([np.zeros(400), rng.uniform(0, 2, 400), rng.uniform(0, 2, 400)])
    wall = np.vstack([half, half * [1.0, -1.0, 1.0]])  # symmetric about the turn's axis
    cloud = Cloud(wall, np.tile([1.0, 0.0, 0.0], (len(wall), 1)))  # facing a sensor at +x
    flip = make_transform(Rotation.from_euler("z", 180, degrees=True).as_matrix(), np.zeros(3))
    best, scores = select_hypothesis(cloud, cloud, [flip, np.eye(4)], 0.05)
    assert best == 0 and scores[0] == scores[1] == 1.0
    best, scores = select_hypothesis(cloud, cloud, [flip, np.eye(4)], 0.05, max_normal_angle_deg=45.0)
    assert best == 1 and scores[0] == 0.0 and scores[1] == 1.0


def test_off_plane_mask_keeps_all_without_a_dominant_plane() -> None:
    """A blob with no plane holding >= 10 % of it keeps every point."""
    pts = np.random.default_rng(5).normal(size=(500, 3))
    assert off_plane_mask(pts, 0.01).all()


def test_lengths_follow_voxel_size_unless_set() -> None:
    """Every absolute length scales with voxel_size; an explicit value wins; presets name the scales."""
    indoor, outdoor = RegistrationConfig(), RegistrationConfig(voxel_size=0.3)
    assert (indoor.source_max_range_m, indoor.feature_voxel_m, indoor.divergence_max_translation_m) == (6.0, 0.1, 0.25)
    assert outdoor.source_max_range_m == pytest.approx(36.0) and outdoor.feature_voxel_m == pytest.approx(0.6)
    assert (indoor.go_max_range_m, outdoor.go_max_range_m) == (pytest.approx(4.0), pytest.approx(24.0))
    assert outdoor.divergence_max_translation_m == pytest.approx(1.5)
    assert RegistrationConfig(voxel_size=0.3, source_max_range=10.0).source_max_range_m == 10.0
    assert RegistrationConfig.preset("outdoor").voxel_size == 0.3 and RegistrationConfig.preset("indoor").voxel_size == 0.05
    assert outdoor.at_feature_grid().voxel_size == pytest.approx(0.6)
    with pytest.raises(ValueError, match="preset"):
        RegistrationConfig.preset("space")


def test_auto_features_pick_by_scale() -> None:
    """'auto': the learned network at indoor scale (its training grid), FPFH outdoors; 'hybrid' runs both."""
    assert backend_kinds(RegistrationConfig()) == ["learned"]
    assert backend_kinds(RegistrationConfig.preset("outdoor")) == ["fpfh"]
    assert backend_kinds(RegistrationConfig(features="hybrid")) == ["fpfh", "learned"]
    assert backend_kinds(RegistrationConfig(features="fpfh")) == ["fpfh"]


def test_scaled_pair_with_scaled_voxel_gives_the_scaled_result() -> None:
    """The pair x 6 registered with voxel_size x 6 (no other change) gives the same rotation and 6 x the translation."""
    source, target, T = scene_pair(1)
    base = register(source, target, RegistrationConfig(features="fpfh", seed=0))
    big = register(6.0 * source, 6.0 * target, RegistrationConfig(voxel_size=0.3, features="fpfh", seed=0))
    T6 = T.copy()
    T6[:3, 3] *= 6.0
    re1, te1 = registration_errors(base.transformation, T)
    re6, te6 = registration_errors(big.transformation, T6)
    assert re1 < 2.0 and te1 < 0.05, (re1, te1)
    assert re6 < 2.0 and te6 < 6 * 0.05, (re6, te6)
    re_d, te_d = registration_errors(big.transformation, np.diag([6.0, 6.0, 6.0, 1.0]) @ base.transformation
                                     @ np.diag([1 / 6.0, 1 / 6.0, 1 / 6.0, 1.0]))
    assert re_d < 1.0 and te_d < 6 * 0.03, (re_d, te_d)


def test_make_backend_resolves_auto_and_refuses_hybrid() -> None:
    """make_backend follows 'auto' to one backend; 'hybrid' is two and needs backend_kinds."""
    from fflogo_core.features import FPFHBackend, make_backend

    assert isinstance(make_backend(RegistrationConfig.preset("outdoor")), FPFHBackend)
    with pytest.raises(ValueError, match="backend_kinds"):
        make_backend(RegistrationConfig(features="hybrid"))


def test_coarse_polish_pulls_a_near_pose_into_its_basin() -> None:
    """A candidate 3 deg / 0.25 m off the truth: the polish brings it within 0.3 deg / 3 cm and raises its score; a
    far-off candidate is not pulled onto the truth; a slide beyond the shift limit is refused."""
    rng = np.random.default_rng(6)
    world = _street(rng)
    view = world[(world[:, 0] > -2) & (world[:, 0] < 12) & (np.abs(world[:, 1]) < 10)]
    T = random_rigid(rng, 180.0, 2.0)
    src = transform_points(np.linalg.inv(T), view)
    K = isopycnic_sample(src, 0.25, 2.0, 30, 10, "source")
    L = isopycnic_sample(world, 0.25, 2.0, 30, 10, "target")
    near = make_transform(Rotation.from_euler("zyx", [3.0, 1.0, 0.5], degrees=True).as_matrix(), (0.2, -0.15, 0.05)) @ T
    far = make_transform(Rotation.from_euler("z", 90.0, degrees=True).as_matrix(), (3.0, 0.0, 0.0)) @ T
    cfg = RegistrationConfig(voxel_size=0.25, coarse_polish_iterations=15)
    polished = polish_candidates([near, far], K, L, cfg)
    re, te = registration_errors(polished[0], T)
    assert re < 0.3 and te < 0.03, (re, te)
    assert registration_errors(polished[1], T)[0] > 45.0
    distance = cfg.hypothesis_distance_factor * cfg.voxel_size / 4
    _, before = select_hypothesis(K, L, [near], distance)
    _, after = select_hypothesis(K, L, polished[:1], distance)
    assert after[0] > before[0] + 0.2, (before, after)
    # a polish that would slide the source centroid beyond max_shift x the ICP distance (0.5 m) is not taken
    capped = polish_candidates([near], K, L, RegistrationConfig(voxel_size=0.25, coarse_polish_iterations=15,
                                                                coarse_polish_max_shift=0.1))
    assert np.array_equal(capped[0], near)


def test_free_space_counts_target_points_in_front_of_what_the_camera_saw() -> None:
    """A camera at the origin sees a wall 8 m ahead: under the truth the target wall is no violation; a pose that puts
    the target 3 m nearer puts every wall point it brings into the view in the camera's free space; a post in front counts, one behind not."""
    rng = np.random.default_rng(6)
    wall = np.column_stack([rng.uniform(-4, 4, 3000), rng.uniform(-2, 2, 3000), np.full(3000, 8.0)])
    view = FreeSpaceView(Cloud(wall, np.tile([0.0, 0.0, -1.0], (len(wall), 1))), bin_deg=1.0)
    assert view.violations(wall, np.eye(4), 0.3, 0.05) == 0
    nearer = make_transform(np.eye(3), (0.0, 0.0, 3.0))  # source -> target: the target is 3 m farther along z
    seen = np.count_nonzero((np.abs(wall[:, 0]) < 4 * 5 / 8) & (np.abs(wall[:, 1]) < 2 * 5 / 8))  # at 5 m, in view
    assert 0.8 * seen < view.violations(wall, nearer, 0.3, 0.05) <= seen
    posts = np.array([[0.5, 0.0, 4.0], [0.5, 0.0, 12.0], [30.0, 0.0, -5.0]])  # in front, behind, outside the view
    assert view.violations(posts, np.eye(4), 0.3, 0.05) == 1


def test_free_space_term_prefers_the_pose_that_leaves_the_cameras_view_empty() -> None:
    """Two identical walls 20 m apart; the one on the right has a post 4 m in front of it. Both poses lay the seen
    wall on a wall (same fitness: the first is kept), but on the right one the camera would have seen the post."""
    rng = np.random.default_rng(7)
    wall = np.column_stack([rng.uniform(-4, 4, 2000), rng.uniform(-2, 2, 2000), np.full(2000, 8.0)])
    post = np.column_stack([rng.uniform(19.8, 20.2, 200), rng.uniform(-0.8, 0.8, 200), rng.uniform(3.8, 4.2, 200)])
    world = np.vstack([wall, wall + [20.0, 0.0, 0.0], post])
    K = Cloud(wall, np.tile([0.0, 0.0, -1.0], (len(wall), 1)))
    L = Cloud(world, np.tile([0.0, 0.0, -1.0], (len(world), 1)))
    right = make_transform(np.eye(3), (20.0, 0.0, 0.0))
    best, scores = select_hypothesis(K, L, [right, np.eye(4)], 0.1)
    assert best == 0 and scores[0] == scores[1]
    cfg = RegistrationConfig(voxel_size=0.1, free_space_weight=1.0)
    free = free_space_for(K, L, cfg)
    assert free_space_for(K, L, RegistrationConfig(voxel_size=0.1, free_space_weight=0.0)) is None  # 0: off
    best, scores = select_hypothesis(K, L, [right, np.eye(4)], 0.1, free_space=free)
    assert best == 1 and scores[1] == 1.0 and scores[0] < 1.0 - 0.5 * len(post) / len(wall)


def test_free_space_settings_out_of_range_are_refused() -> None:
    """A zero bin size or a negative weight or margin is a clear ValueError at construction, not a bad score later."""
    for field_value in ({"free_space_bin_deg": 0.0}, {"free_space_weight": -1.0}, {"free_space_margin_ratio": -0.1},
                        {"free_space_margin_factor": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(field_value))):
            RegistrationConfig(**field_value)
    empty = FreeSpaceView(Cloud(np.zeros((0, 3)), np.zeros((0, 3))))
    assert empty.violations(np.array([[0.0, 0.0, 5.0]]), np.eye(4), 0.1, 0.1) == 0


def test_structure_ranked_picks_the_truth_among_ground_aligned_poses() -> None:
    """Of poses that all keep the street's ground aligned (the truth, it turned 180 deg about the ground normal, it
    slid 3 m along the street), the structure-ranked extra hypothesis is the truth, wherever it stands in the list,
    although the map lacks the ground under half the view, so plain fitness prefers the slide."""
    rng = np.random.default_rng(6)
    world = _street(rng)
    view = world[(world[:, 0] > -2) & (world[:, 0] < 12) & (np.abs(world[:, 1]) < 10)]
    world = world[~((np.abs(world[:, 2]) < 1e-9) & (world[:, 0] > -2) & (world[:, 0] < 5))]  # a map without that ground
    T = random_rigid(rng, 180.0, 2.0)
    K = Cloud(transform_points(np.linalg.inv(T), view), np.tile([0.0, 0.0, 1.0], (len(view), 1)))
    L = Cloud(world, np.tile([0.0, 0.0, 1.0], (len(world), 1)))
    centre = view.mean(axis=0)
    flip = make_transform(Rotation.from_euler("z", 180.0, degrees=True).as_matrix(), (0.0, 0.0, 0.0))
    flip[:3, 3] = centre - flip[:3, :3] @ centre
    slide = make_transform(np.eye(3), (3.0, 0.0, 0.0))
    cfg = RegistrationConfig(voxel_size=0.15, free_space_weight=0.0)
    _, plain = select_hypothesis(K, L, [slide @ T, T], 2 * 0.15)
    assert plain[0] > plain[1]  # on all of the source, the slide fits better
    for cands in ([flip @ T, slide @ T, T], [T, slide @ T, flip @ T]):
        picked = structure_ranked(cands, K, L, cfg, 1)
        assert len(picked) == 1 and np.allclose(picked[0], T)
    assert len(structure_ranked([flip @ T, slide @ T, T], K, L, cfg, 2)) == 2
    assert structure_ranked([T], K, L, cfg, 0) == [] and structure_ranked([], K, L, cfg, 1) == []


def test_register_refines_the_structure_ranked_extra_hypotheses(monkeypatch) -> None:
    """structure_hypotheses=n refines n more coarse candidates than refine_hypotheses alone, and a planted pair is
    still recovered."""
    import fflogo_core.pipeline as pipeline

    calls: list[int] = []
    real_refine = pipeline.refine

    def spy(*args, **kwargs):
        calls.append(1)
        return real_refine(*args, **kwargs)

    monkeypatch.setattr(pipeline, "refine", spy)
    source, target, T = scene_pair(3, max_angle_deg=60.0)
    counts = []
    for extra in (0, 2):
        calls.clear()
        res = register(source, target, RegistrationConfig(structure_hypotheses=extra, features="fpfh"))
        counts.append(len(calls))
        re, te = registration_errors(res.transformation, T)
        assert re < 5.0 and te < 0.1
    assert counts[0] == 3 and counts[1] == 5


def test_refined_choice_leaves_out_a_pose_that_lifts_the_ground_off_the_map() -> None:
    """The map holds half the source's box at the truth and a whole copy floating 5 m up over no ground: the copy
    scores better on structure, but it puts the ground in the air (plain fitness ~0.06 against ~0.97), so with
    hypothesis_min_fitness_ratio 0.5 the truth is chosen, and without it the copy (unless the score is multiplied by
    the plain fitness)."""
    from fflogo_core.pipeline import _best_outcome
    from fflogo_core.refine import RefineResult

    rng = np.random.default_rng(7)
    g = np.arange(-5.0, 5.0, 0.1)
    gx, gy = np.meshgrid(g, g)
    ground = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    box = rng.uniform([1.5, 1.5, 0.2], [2.5, 2.5, 1.2], (600, 3))
    lift = make_transform(np.eye(3), (18.0, 18.0, 5.0))
    src = np.vstack([ground, box])
    dst = np.vstack([ground, box[box[:, 0] < 2.0], transform_points(lift, box)])
    up = np.tile([0.0, 0.0, 1.0], (len(src), 1))
    K, L = Cloud(src, up), Cloud(dst, np.tile([0.0, 0.0, 1.0], (len(dst), 1)))
    outcomes = [RefineResult(np.eye(4), "go"), RefineResult(lift, "go")]
    for ratio, times, expected in ((0.5, False, 0), (0.0, False, 1), (0.0, True, 0)):  # the product alone also does
        cfg = RegistrationConfig(voxel_size=0.1, free_space_weight=0.0, hypothesis_min_fitness_ratio=ratio,
                                 hypothesis_times_fitness=times)
        assert _best_outcome(K, scoring_source(K, cfg), L, outcomes, cfg) == expected


def test_fitness_candidates_recover_a_right_group_the_loss_ranks_last() -> None:
    """40 wrong poses with 30 matches each (repeated structure) outrank 20 true matches on loss and take the loss's 32
    candidates; the quick-fitness extras bring the planted pose back after them, and the structure pick finds it."""
    rng = np.random.default_rng(7)
    T = random_rigid(rng, 180.0, 3.0)
    cloud = rng.uniform(-5, 5, size=(3000, 3))
    score_src = Cloud(cloud, np.tile([0.0, 0.0, 1.0], (len(cloud), 1)))
    score_tgt = Cloud(transform_points(T, cloud), score_src.normals)
    sets = [(s := cloud[rng.choice(len(cloud), 20, replace=False)], transform_points(T, s))]
    for _ in range(40):
        s = rng.uniform(-5, 5, size=(30, 3))
        sets.append((s, transform_points(random_rigid(rng, 180.0, 3.0), s)))
    src, dst = (np.concatenate([m[i] for m in sets]) for i in (0, 1))
    cfg = RegistrationConfig(coarse_method="multi", voxel_size=0.05, lgr_num_seeds=len(src))
    right = lambda H: registration_errors(H, T)[0] < 0.5 and registration_errors(H, T)[1] < 0.02  # noqa: E731
    off = estimate_coarse(src, dst, replace(cfg, coarse_fitness_candidates=0), score_src, score_tgt)
    assert not any(right(H) for H in off.hypotheses)
    on = estimate_coarse(src, dst, replace(cfg, coarse_fitness_candidates=16), score_src, score_tgt)
    assert len(off.hypotheses) == 32 and len(on.hypotheses) > 32
    assert all(a is b or np.allclose(a, b) for a, b in zip(on.hypotheses[:32], off.hypotheses))  # extras come last
    picked = structure_ranked(on.hypotheses[3:], score_src, score_tgt, cfg, 1)
    assert right(picked[0])
    assert not right(structure_ranked(off.hypotheses[3:], score_src, score_tgt, cfg, 1)[0])


def test_candidates_the_polish_brings_together_are_kept_once(monkeypatch) -> None:
    """Three candidates 2-3 deg off the truth, distinct before the polish, all converge onto it; with
    coarse_distinct_polished the copies go and the refined slots reach the other poses, without it they repeat."""
    import fflogo_core.coarse as coarse

    rng = np.random.default_rng(6)
    world = _street(rng)
    view = world[(world[:, 0] > -2) & (world[:, 0] < 12) & (np.abs(world[:, 1]) < 10)]
    T = random_rigid(rng, 180.0, 2.0)
    K = isopycnic_sample(transform_points(np.linalg.inv(T), view), 0.25, 2.0, 30, 10, "source")
    L = isopycnic_sample(world, 0.25, 2.0, 30, 10, "target")
    near = [make_transform(Rotation.from_euler("zyx", a, degrees=True).as_matrix(), t) @ T for a, t in
            (([2.5, 0, 0], (0.1, 0, 0)), ([0, 2.0, 0], (0, 0.1, 0)), ([-2.5, 0, 1.0], (0, 0, 0.1)))]
    far = [make_transform(Rotation.from_euler("z", z, degrees=True).as_matrix(), (x, 0.0, 0.0)) @ T
           for z, x in ((90.0, 3.0), (180.0, -2.0))]
    monkeypatch.setattr(coarse, "candidates_and_extras", lambda *a, **k: (near + far, []))
    cfg = RegistrationConfig(voxel_size=0.25, coarse_polish_iterations=15, distinct_rotation_deg=1.5)
    right = lambda H: registration_errors(H, T)[0] < 0.5  # noqa: E731
    assert len(coarse.distinct(near + far, 5, 1.5, 3.0 * 0.25)) == 5  # distinct as they come
    dup, _ = coarse.multi_coarse(np.zeros((3, 3)), np.zeros((3, 3)), 0.3, cfg, K, L)
    assert len(dup) == 5 and all(right(H) for H in dup[:3])
    once, scores = coarse.multi_coarse(np.zeros((3, 3)), np.zeros((3, 3)), 0.3,
                                       replace(cfg, coarse_distinct_polished=True), K, L)
    assert len(once) == 3 and right(once[0]) and not any(right(H) for H in once[1:])
    assert len(scores) == 3 and list(scores) == sorted(scores, reverse=True)  # the scores follow the poses kept
    d = cfg.hypothesis_distance_factor * cfg.voxel_size
    assert np.allclose(scores, select_hypothesis(K, L, once, d)[1])
    assert np.allclose(once[0], dup[0])  # the best-scored copy stays


def test_refined_choice_times_fitness_prefers_the_pose_that_fits_all_of_the_source() -> None:
    """The map holds the truth's ground, 70 % of its structure, and a copy 50 m away of 90 % of the structure with a
    tenth of the ground: the copy scores better on structure alone (0.9 against 0.7) and passes the fitness floor
    (0.5 against 0.85), so the structure score picks it; times the plain fitness (0.45 against 0.6) the truth wins."""
    from fflogo_core.pipeline import _best_outcome
    from fflogo_core.refine import RefineResult

    rng = np.random.default_rng(8)
    ground = rng.uniform([-5, -5, 0], [5, 5, 0], (500, 3))
    structure = rng.uniform([-5, -5, 0.5], [5, 5, 4], (500, 3))
    away = make_transform(np.eye(3), (50.0, 0.0, 0.0))
    dst = np.vstack([ground, structure[:350], transform_points(away, np.vstack([structure[:450], ground[:50]]))])
    src = np.vstack([ground, structure])
    K, L = Cloud(src, np.tile([0.0, 0.0, 1.0], (len(src), 1))), Cloud(dst, np.tile([0.0, 0.0, 1.0], (len(dst), 1)))
    score_K = K.subset(np.arange(len(src)) >= 500)  # the structure, as scoring_source would keep it
    outcomes = [RefineResult(np.eye(4), "go"), RefineResult(away, "go")]
    cfg = RegistrationConfig(voxel_size=0.05, free_space_weight=0.0)
    assert cfg.hypothesis_times_fitness and _best_outcome(K, score_K, L, outcomes, cfg) == 0
    assert _best_outcome(K, score_K, L, outcomes, replace(cfg, hypothesis_times_fitness=False)) == 1


def test_times_fitness_keeps_negative_scores_in_their_order(monkeypatch) -> None:
    """Two poses whose structure score is negative (the map in the view's free space): multiplied by the fitness, the
    worse-fitting one would rank higher; the product applies to non-negative scores only, so the better one wins."""
    import fflogo_core.pipeline as pipeline
    from fflogo_core.refine import RefineResult

    K = Cloud(np.zeros((10, 3)), np.tile([0.0, 0.0, 1.0], (10, 1)))
    score_K = K.subset(np.arange(10) < 5)
    fake = {id(score_K): [-0.05, -0.1], id(K): [0.9, 0.3]}
    monkeypatch.setattr(pipeline, "select_hypothesis", lambda src, *a, **k: (0, fake[id(src)]))
    monkeypatch.setattr(pipeline, "free_space_for", lambda *a, **k: None)
    outcomes = [RefineResult(np.eye(4), "go"), RefineResult(np.eye(4), "go")]
    cfg = RegistrationConfig(voxel_size=0.05, hypothesis_min_fitness_ratio=0.0)
    assert pipeline._best_outcome(K, score_K, K, outcomes, cfg) == 0  # -0.05 beats -0.1 (as products: -0.045 < -0.03)
