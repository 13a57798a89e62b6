"""Stage tests with known answers: sampling, matching, FPS/patches, fusion, LOGO refinement, degeneracy checks."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fflogo_core import RegistrationConfig, prepare, refine_from
from fflogo_core.coarse import batched_kabsch, lgr_coarse
from fflogo_core.config import mutual_topk_for
from fflogo_core.fusion import fuse_local_transforms
from fflogo_core.geometry import make_transform, random_rigid, registration_errors, to_o3d, transform_points
from fflogo_core.keyregions import farthest_point_sampling, key_regions
from fflogo_core.matching import gaussian_correlation, mutual_topk, normalize_features
from fflogo_core.refine import (fitness_of, go_near_points, icp_point_to_plane, point_to_plane_eig_ratio, range_bias,
                                 refine_go, refine_logo)
from fflogo_core.verify import select_hypothesis
from fflogo_core.sampling import isopycnic_sample
from scipy.spatial.transform import Rotation
from test_reg_helpers import sample_surface, scene_mesh


@pytest.fixture(scope="module")
def scene_clouds():
    """K^ and L^ of one procedural scene in the same frame (so the true motion is identity)."""
    rng = np.random.default_rng(7)
    mesh = scene_mesh(7)
    cfg = RegistrationConfig()
    return prepare(sample_surface(mesh, 30_000, rng, 0.005), cfg), prepare(sample_surface(mesh, 12_000, rng, 0.002), cfg)


def test_isopycnic_sampling_density_and_normals() -> None:
    """Voxel sampling leaves at most one point per voxel; normals are unit and deterministic."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, size=(20_000, 3)) * [2.0, 2.0, 0.0]
    pts[:5] = np.nan
    a = isopycnic_sample(pts, 0.1)
    b = isopycnic_sample(pts, 0.1)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.normals, b.normals)
    assert len(a.points) <= 21 * 21 and np.isfinite(a.points).all()
    assert np.allclose(np.linalg.norm(a.normals, axis=1), 1.0)
    assert np.abs(a.normals[:, 2]).min() > 0.99  # flat xy plane


def test_gaussian_correlation_and_mutual_topk() -> None:
    """s_ij = exp(-||h_i - h_j||^2) on unit features; a permuted copy is matched back exactly."""
    rng = np.random.default_rng(1)
    desc = rng.random((200, 33))
    perm = rng.permutation(200)
    h = normalize_features(desc)
    S = gaussian_correlation(h, h)
    assert np.allclose(np.diag(S), 1.0) and (S <= 1.0 + 1e-12).all()
    i, j = 3, 5
    assert np.isclose(S[i, j], np.exp(-np.sum((h[i] - h[j]) ** 2)))
    corr = mutual_topk(desc, desc[perm], k=1, max_correspondences=1000)
    assert len(corr) == 200
    assert np.array_equal(perm[corr.target_idx], corr.source_idx)
    assert len(mutual_topk(desc, desc[perm], k=1, max_correspondences=50)) == 50
    assert [mutual_topk_for(n) for n in (250, 500, 1000, 2500, 5000)] == [1, 1, 1, 2, 3]


def test_mutual_topk_is_the_same_in_narrow_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    """A wide target is scored in fewer rows at a time (memory bound); the matches do not change."""
    import fflogo_core.matching as matching

    rng = np.random.default_rng(2)
    src, tgt = rng.random((300, 16)), rng.random((900, 16))
    whole = mutual_topk(src, tgt, k=2, max_correspondences=400)
    monkeypatch.setattr(matching, "_CHUNK_ELEMENTS", 64 * 900)  # 64 rows per chunk
    chunked = mutual_topk(src, tgt, k=2, max_correspondences=400)
    assert len(whole) > 50
    assert np.array_equal(whole.source_idx, chunked.source_idx) and np.array_equal(whole.target_idx, chunked.target_idx)


def test_a_longer_source_list_keeps_a_true_match_that_look_alikes_crowd_out() -> None:
    """A small source against a large target with near look-alikes: symmetric mutual top-k drops the true partner,
    a longer source-side list (k_source) adds it after the symmetric pairs; the target side still filters."""
    rng = np.random.default_rng(3)
    src = rng.normal(size=(5, 32))
    true = src[0] + 0.06 * rng.normal(size=32)  # the true partner of source point 0
    looks = src[0] + 0.03 * rng.normal(size=(6, 32))  # target points that look more like it than its partner does
    tgt = np.vstack([looks, true, rng.normal(size=(300, 32))])
    symmetric = mutual_topk(src, tgt, k=2, max_correspondences=100)
    assert 6 not in symmetric.target_idx
    corr = mutual_topk(src, tgt, k=2, max_correspondences=100, k_source=10)
    assert len(corr) > len(symmetric)
    # the symmetric pairs come first, so a budget of their number gives exactly them
    first = mutual_topk(src, tgt, k=2, max_correspondences=len(symmetric), k_source=10)
    assert np.array_equal(first.source_idx, symmetric.source_idx) and np.array_equal(first.target_idx, symmetric.target_idx)
    pairs = set(zip(corr.source_idx.tolist(), corr.target_idx.tolist()))
    assert (0, 6) in pairs
    # a target point stays matched only to a source point in its own top-2, however long the source's list
    for i, j in pairs:
        assert i in np.argsort(-(normalize_features(tgt[j:j + 1]) @ normalize_features(src).T)[0])[:2]


def test_fps_starts_at_centroid_and_spreads() -> None:
    """First key point is the point nearest the centroid; the rest are farther apart than random picks."""
    rng = np.random.default_rng(2)
    pts = rng.uniform(-1, 1, size=(3000, 3))
    idx, dist = farthest_point_sampling(pts, 8)
    assert idx[0] == np.argmin(np.linalg.norm(pts - pts.mean(0), axis=1))
    assert len(set(idx.tolist())) == 8
    sel = pts[idx]
    min_sep = min(np.linalg.norm(sel[a] - sel[b]) for a in range(8) for b in range(a))
    rand = pts[rng.choice(3000, 8, replace=False)]
    rand_sep = min(np.linalg.norm(rand[a] - rand[b]) for a in range(8) for b in range(a))
    assert min_sep > 1.0 > rand_sep
    # each FPS pick is the farthest point from those before it
    for k in range(1, 8):
        d_prev = np.min(np.linalg.norm(pts[:, None] - sel[None, :k], axis=2), axis=1)
        assert np.isclose(d_prev[idx[k]], d_prev.max())
    assert np.isclose(dist.max(), np.min(np.linalg.norm(pts[:, None] - sel[None], axis=2), axis=1).max())


def test_patches_follow_radius_rule() -> None:
    """Each patch is exactly the points within 1.5 x d(p,S)_max of its key point."""
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, size=(2000, 3))
    reg = key_regions(pts, 8, 1.5)
    _, dist = farthest_point_sampling(pts, 8)
    assert np.isclose(reg.radius, 1.5 * dist.max())
    for k, patch in zip(reg.keypoint_idx, reg.patches):
        expect = np.flatnonzero(np.linalg.norm(pts - pts[k], axis=1) <= reg.radius)
        assert set(patch.tolist()) == set(expect.tolist())
        assert k in patch


def test_fusion_of_identical_local_transforms_is_exact() -> None:
    """n key points each moved by the same T give back T."""
    rng = np.random.default_rng(4)
    T = random_rigid(rng, 180.0, 2.0)
    kp = rng.uniform(-2, 2, size=(8, 3))
    T_f = fuse_local_transforms(kp, np.repeat(T[None], 8, axis=0))
    assert np.allclose(T_f, T, atol=1e-9)
    # weights: a zero-weight outlier patch has no influence
    Ts = np.repeat(T[None], 8, axis=0)
    Ts[2] = random_rigid(rng, 90.0, 1.0)
    w = np.ones(8)
    w[2] = 0.0
    assert np.allclose(fuse_local_transforms(kp, Ts, w), T, atol=1e-9)
    with pytest.raises(ValueError):
        fuse_local_transforms(kp[:2], Ts[:2])


def test_batched_kabsch_and_lgr_recover_motion_with_outliers() -> None:
    """Batched Kabsch is exact on clean groups; local-to-global finds T among 60 % outlier matches."""
    rng = np.random.default_rng(5)
    T = random_rigid(rng, 180.0, 1.0)
    src = rng.uniform(-2, 2, size=(300, 3))
    dst = transform_points(T, src)
    assert np.allclose(batched_kabsch(src[None, :10], dst[None, :10])[0], T, atol=1e-9)
    dst_noisy = dst + rng.normal(0, 0.01, dst.shape)
    out = rng.random(300) < 0.6
    dst_noisy[out] = rng.uniform(-3, 3, size=(out.sum(), 3))
    re, te = registration_errors(lgr_coarse(src, dst_noisy, 0.075), T)
    assert re < 1.0 and te < 0.03


def test_logo_recovers_known_perturbation(scene_clouds) -> None:
    """The paper's LOGO from T_c = truth perturbed by 5 cm / 4 deg returns to the truth within 0.5 deg / 1 cm."""
    K, L = scene_clouds
    cfg = RegistrationConfig(refine="logo", target_set="all", logo_select=False, logo_polish=False)
    T_c = make_transform(Rotation.from_rotvec(np.radians(4.0) * np.array([0.3, -0.5, 0.81])).as_matrix(), [0.04, -0.03, 0.0])
    res = refine_logo(K, L, T_c, cfg)
    re, te = registration_errors(res.transformation, np.eye(4))
    assert res.method == "logo", [p.status for p in res.patches]
    assert re < 0.5 and te < 0.01, (re, te)
    out = refine_from(K, L, T_c, RegistrationConfig(refine="go"))  # the tracking entry point
    assert max(registration_errors(out.transformation, np.eye(4))) < 0.5 and out.num_correspondences == 0


def test_single_plane_patch_is_degenerate_and_handled() -> None:
    """A planar patch has a near-zero eigenvalue ratio; with all patches planar LOGO falls back as configured."""
    rng = np.random.default_rng(6)
    plane = np.c_[rng.uniform(-1, 1, (3000, 2)) * 2.0, np.zeros(3000)]
    normals = np.tile([0.0, 0.0, 1.0], (3000, 1))
    assert point_to_plane_eig_ratio(plane, normals) < 1e-6
    box = sample_surface(scene_mesh(0), 5000, rng)
    box_cloud = isopycnic_sample(box, 0.05)
    assert point_to_plane_eig_ratio(box_cloud.points, box_cloud.normals) > 0.02
    K = isopycnic_sample(plane + rng.normal(0, 0.002, plane.shape), 0.05)
    L = isopycnic_sample(plane, 0.05)
    T_c = make_transform(np.eye(3), [0.02, 0.0, 0.03])
    go = refine_logo(K, L, T_c, RegistrationConfig(logo_fallback="go"))
    assert go.method == "logo->go" and {p.status for p in go.patches} == {"degenerate"}
    kept = refine_logo(K, L, T_c, RegistrationConfig(logo_fallback="coarse"))
    assert kept.method == "logo->coarse" and np.allclose(kept.transformation, T_c)
    off = refine_logo(K, L, T_c, RegistrationConfig(degeneracy_check=False, logo_select=False, logo_polish=False))
    assert off.method == "logo"


def test_diverging_and_small_patches_are_rejected(scene_clouds) -> None:
    """A tight divergence bound rejects patches that move; a high min_patch_points rejects every patch."""
    K, L = scene_clouds
    T_c = make_transform(np.eye(3), [0.06, 0.0, 0.0])
    res = refine_logo(K, L, T_c, RegistrationConfig(target_set="all", divergence_max_translation=0.01))
    assert any(p.status == "diverged" for p in res.patches)
    few = refine_logo(K, L, T_c, RegistrationConfig(min_patch_points=10**6, logo_fallback="coarse", logo_polish=False))
    assert {p.status for p in few.patches} == {"few_points"} and few.method == "logo->coarse"


def test_logo_polish_runs_go_from_the_fused_pose(scene_clouds) -> None:
    """logo_polish: the fused T_f is refined once more by GO; the result stays at the truth."""
    K, L = scene_clouds
    T_c = make_transform(Rotation.from_rotvec(np.radians(4.0) * np.array([0.3, -0.5, 0.81])).as_matrix(), [0.04, -0.03, 0.0])
    res = refine_logo(K, L, T_c, RegistrationConfig(refine="logo", target_set="all", logo_select=False, logo_polish=True))
    assert res.method == "logo+go", [p.status for p in res.patches]
    re, te = registration_errors(res.transformation, np.eye(4))
    assert re < 0.5 and te < 0.01, (re, te)


def test_logo_guard_undoes_a_go_pass_that_loses_the_overlap(scene_clouds, monkeypatch) -> None:
    """A GO pass that slides 0.3 m off a right start (as ICP does along a corridor) is kept without logo_guard_loss
    and undone with it, both as LOGO's polish and as its fallback; a GO pass that improves the pose is kept."""
    import fflogo_core.refine as refine_mod

    K, L = scene_clouds
    T_c = make_transform(np.eye(3), [0.01, 0.0, 0.0])
    slid = make_transform(np.eye(3), [0.3, 0.0, 0.0])
    real_go = refine_mod.refine_go
    monkeypatch.setattr(refine_mod, "refine_go", lambda *a, **k: refine_mod.RefineResult(slid.copy(), "go"))
    base = dict(target_set="all", logo_polish=True)
    plain = refine_logo(K, L, T_c, RegistrationConfig(logo_guard_loss=0.0, **base))
    assert np.allclose(plain.transformation, slid) and plain.method.endswith("+go")
    guarded = refine_logo(K, L, T_c, RegistrationConfig(logo_guard_loss=0.2, **base))
    assert not guarded.method.endswith("+go"), guarded.method
    assert registration_errors(guarded.transformation, np.eye(4))[1] < 0.015
    few = dict(min_patch_points=10**6, logo_fallback="go")
    assert np.allclose(refine_logo(K, L, T_c, RegistrationConfig(logo_guard_loss=0.0, **few)).transformation, slid)
    kept = refine_logo(K, L, T_c, RegistrationConfig(logo_guard_loss=0.2, **few))
    assert kept.method == "logo->coarse" and np.allclose(kept.transformation, T_c)
    monkeypatch.setattr(refine_mod, "refine_go", real_go)
    T_off = make_transform(Rotation.from_rotvec(np.radians(4.0) * np.array([0.3, -0.5, 0.81])).as_matrix(), [0.04, -0.03, 0.0])
    good = refine_logo(K, L, T_off, RegistrationConfig(logo_guard_loss=0.2, logo_select=False, **base))
    assert good.method == "logo+go", good.method
    re, te = registration_errors(good.transformation, np.eye(4))
    assert re < 0.5 and te < 0.01, (re, te)


def test_logo_patches_fall_back_to_all_of_the_target_when_the_coupled_set_holds_too_little(scene_clouds, monkeypatch
                                                                                             ) -> None:
    """An L~ of a few target points leaves no patch usable: "coupled" falls back to GO, "fallback" runs the patches
    again against L^ and fuses them at the truth, "all" registers them against L^ at once; GO stays on L~."""
    import fflogo_core.refine as refine_mod

    K, L = scene_clouds
    near = np.linalg.norm(L.points - L.points[0], axis=1) < 0.2
    L_tilde = L.subset(near)
    assert 5 < len(L_tilde.points) < 100
    T_c = make_transform(Rotation.from_rotvec(np.radians(4.0) * np.array([0.3, -0.5, 0.81])).as_matrix(), [0.04, -0.03, 0.0])
    base = dict(logo_select=False, logo_polish=False)
    coupled = refine_logo(K, L_tilde, T_c, RegistrationConfig(logo_patch_target="coupled", **base), patch_target=L)
    assert coupled.method == "logo->go" and not any(p.weight > 0.0 for p in coupled.patches)
    for mode in ("fallback", "all"):
        res = refine_logo(K, L_tilde, T_c, RegistrationConfig(logo_patch_target=mode, **base), patch_target=L)
        re, te = registration_errors(res.transformation, np.eye(4))
        assert res.method == "logo" and re < 0.5 and te < 0.01, (mode, res.method, re, te)
    go_targets: list[int] = []
    real_go = refine_mod.refine_go
    monkeypatch.setattr(refine_mod, "refine_go", lambda s, t, *a: go_targets.append(len(t.points)) or real_go(s, t, *a))
    polished = refine_logo(K, L_tilde, T_c, RegistrationConfig(logo_patch_target="fallback", logo_select=False),
                           patch_target=L)
    assert polished.method.startswith("logo") and go_targets == [len(L_tilde.points)]


def test_select_hypothesis_prefers_the_best_global_fit(scene_clouds) -> None:
    """Of three candidate poses, the global-fitness selection picks the true one (identity), not the perturbed ones."""
    K, L = scene_clouds
    off_t = make_transform(np.eye(3), [0.2, 0.0, 0.0])
    off_r = make_transform(Rotation.from_euler("z", 5.0, degrees=True).as_matrix(), [0.0, 0.0, 0.0])
    best, scores = select_hypothesis(K, L, [off_t, np.eye(4), off_r], 0.075)
    assert best == 1 and scores[1] > max(scores[0], scores[2]) + 0.1, scores
    # one KD-tree for every candidate, yet the same fitness as Open3D's evaluate_registration per candidate
    np.testing.assert_allclose(scores, [fitness_of(K, L, T, 0.075)[0] for T in (off_t, np.eye(4), off_r)], atol=1e-12)
    with pytest.raises(ValueError):
        select_hypothesis(K, L, [], 0.075)


def test_logo_select_lets_a_patch_hypothesis_beat_a_stuck_fusion(scene_clouds) -> None:
    """Every patch converges 6 cm from T_c and is held out of the fusion (tight divergence bound): the paper's LOGO
    keeps T_c, while logo_select picks a patch's own transform, which lies at the truth."""
    K, L = scene_clouds
    T_c = make_transform(np.eye(3), [0.06, 0.0, 0.0])
    base = dict(target_set="all", divergence_max_translation=0.01, logo_polish=False, logo_fallback="coarse")
    paper = refine_logo(K, L, T_c, RegistrationConfig(logo_select=False, **base))
    assert paper.method == "logo->coarse" and np.allclose(paper.transformation, T_c)
    sel = refine_logo(K, L, T_c, RegistrationConfig(logo_select=True, **base))
    re, te = registration_errors(sel.transformation, np.eye(4))
    assert sel.method == "logo:patch" and {p.status for p in sel.patches} == {"diverged"}
    assert re < 0.5 and te < 0.01, (re, te)


def test_go_near_pass_keeps_go_on_the_near_points() -> None:
    """GO's near pass: far points read 2 cm too far along their rays (a range-dependent stereo bias) pull the full
    pass with them; the near pass (go_max_range) re-aligns on the near points and is kept, since the far points
    show the bias. Without a bias the full pass stands. The smallest range whose matches are not degenerate is
    taken; too few near points or every point near -> no pass."""
    rng = np.random.default_rng(7)
    mesh = scene_mesh(7)
    cfg = RegistrationConfig()
    clean, tgt = sample_surface(mesh, 30_000, rng, 0.002), sample_surface(mesh, 12_000, rng, 0.002)
    view = np.array([0.5, 0.5, 1.0])
    dist = np.linalg.norm(clean - view, axis=1)
    near = float(np.percentile(dist, 35))
    far = dist > near
    biased = clean.copy()
    biased[far] += (clean[far] - view) / dist[far, None] * 0.02
    L = prepare(tgt, cfg)
    on = RegistrationConfig(go_depth_bias="near", go_max_range=near, go_min_bias_factor=0.2)
    off = RegistrationConfig(go_depth_bias="off")

    def go(points: np.ndarray, config: RegistrationConfig) -> np.ndarray:
        return refine_go(prepare(points, cfg, viewpoint=view), L, np.eye(4), config).transformation

    te_all, te_near = (registration_errors(go(biased, c), np.eye(4))[1] for c in (off, on))
    assert te_all > 0.004 and te_near < 0.002, (te_all, te_near)
    K = prepare(biased, cfg, viewpoint=view)
    k_dist = np.linalg.norm(K.points - view, axis=1)
    assert range_bias(K.points[k_dist > near], view, L, np.eye(4), 0.15) < -0.015  # reads too far
    assert np.allclose(go(clean, on), go(clean, off))  # zero-mean noise: the near pass is not kept
    assert np.allclose(go(biased, replace(on, go_min_bias_factor=0.5)), go(biased, off))  # 2 cm < 0.5 x 5 cm
    full = icp_point_to_plane(K.points, to_o3d(L.points, L.normals), np.eye(4), 0.15, 30, kernel="tukey",
                              kernel_scale=0.02, anneal_stages=3)
    picked = go_near_points(K, L, full, on)
    # within 0.5 and 0.625 x near the matches are degenerate (eigenvalue ratio < 0.02): the 0.75 step is taken
    assert picked is not None and int(picked.sum()) == int((k_dist <= 0.75 * near).sum())
    assert int(go_near_points(K, L, full, replace(on, degeneracy_eig_ratio=0.01)).sum()) == int((k_dist <= 0.5 * near).sum())
    assert go_near_points(K, L, full, replace(on, go_min_points=len(K.points))) is None
    assert go_near_points(K, L, full, replace(on, go_max_range=10.0 * near)) is None  # every point that near: no pass
