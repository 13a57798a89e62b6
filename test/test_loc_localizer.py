"""Localizer state machine on a synthetic non-symmetric room: global start, tracking, kidnap, commands, bad frames."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

import fflogo_core.localization.localizer as localizer_module
from fflogo_core.geometry import registration_errors, xyz_rpy_to_matrix
from fflogo_core.localization import Localizer, LocalizerConfig
from fflogo_core.localization.synthetic import T_BASE_CAMERA, SyntheticScene, drive, make_scene


@pytest.fixture(scope="module")
def scene() -> SyntheticScene:
    """The test room (fixed seed)."""
    return make_scene(seed=2_000_100)


@pytest.fixture(scope="module")
def map_points(scene: SyntheticScene) -> np.ndarray:
    """Its prebuilt map."""
    return scene.map_points(np.random.default_rng(1), spacing=0.06)


@pytest.fixture(scope="module")
def localizer_factory(map_points: np.ndarray):
    """Fresh Localizers sharing the map preprocessing cost only through the fixture's closure."""
    def make(**overrides) -> Localizer:
        return Localizer(map_points, LocalizerConfig(T_base_sensor=T_BASE_CAMERA, **overrides))
    return make


def _segment(start: np.ndarray, n: int, t0: float, rate: float = 10.0, v: float = 0.4, w: float = 0.1) -> list[tuple[float, np.ndarray]]:
    """n poses driving from start at v m/s, turning w rad/s (body frame)."""
    step = xyz_rpy_to_matrix((v / rate, 0.0, 0.0), (0.0, 0.0, w / rate))
    out, T = [], start.copy()
    for i in range(n):
        out.append((t0 + i / rate, T.copy()))
        T = T @ step
    return out


def _run(loc: Localizer, scene: SyntheticScene, poses: list[tuple[float, np.ndarray]], seed: int = 5):
    """Process ray-cast frames of the poses; return (estimate, translation error m, rotation error deg) per frame."""
    rng = np.random.default_rng(seed)
    out = []
    for stamp, T in poses:
        e = loc.process(scene.frame(T, rng), stamp)
        re, te = registration_errors(e.pose, T) if e.pose is not None else (np.nan, np.nan)
        out.append((e, te, re))
    return out


def test_global_localization_then_tracking(localizer_factory, scene: SyntheticScene) -> None:
    loc = localizer_factory()
    assert loc.state == "initializing"
    res = _run(loc, scene, drive(scene.size, 15))
    first = next(i for i, (e, _, _) in enumerate(res) if e.accepted)
    assert first < 3 and res[first][0].mode == "global"
    after = res[first:]
    assert all(e.pose is not None for e, _, _ in after)
    te = np.array([t for e, t, _ in after if e.accepted])
    re = np.array([r for e, _, r in after if e.accepted])
    assert len(te) == len(after)
    assert np.median(te) <= 0.02 and np.percentile(te, 95) <= 0.05 and np.median(re) <= 0.5
    assert {e.mode for e, _, _ in after[1:]} <= {"tracking", "fallback"}
    assert loc.state == "tracking"
    e = after[-1][0]
    assert e.covariance.shape == (6, 6) and np.all(np.linalg.eigvalsh(e.covariance) > 0)
    assert 0.0 < e.latency < 1.0 and e.fitness > 0.6


def test_kidnapped_robot_is_flagged_and_relocalized(localizer_factory, scene: SyntheticScene) -> None:
    loc = localizer_factory()
    before = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 10, 0.0)
    after = _segment(xyz_rpy_to_matrix((10.0, 6.5, 0.0), (0.0, 0.0, -2.2)), 10, 1.0)
    res = _run(loc, scene, before + after)
    k = len(before)
    assert all(e.accepted for e, _, _ in res[2:k])  # frame 0 is ambiguous here
    # the jump is detected at once and searched on its own frame (lost_fitness_ratio, the next test); that search is
    # decisive (global_decisive_ratio), so the kidnap frame itself is placed; without it the next frame's search must
    # agree first, and the frames between are flagged, their poses still published
    for ratio in (0.7, None):
        loc = localizer_factory(global_decisive_ratio=ratio)
        res = _run(loc, scene, before + after)
        back = next(i for i in range(k, len(res)) if res[i][0].accepted)
        assert back == (k if ratio else k + 1) and res[back][0].mode == "global" and res[back][1] < 0.05
        assert all(res[i][0].status == "lost" and res[i][0].pose is not None for i in range(k, back))
        assert all(t <= 0.3 for e, t, _ in res if e.accepted)  # nothing far off unflagged
        assert all(e.accepted for e, _, _ in res[back:])


def test_a_kidnap_that_leaves_no_fit_is_searched_on_its_own_frame(localizer_factory, scene: SyntheticScene) -> None:
    """lost_fitness_ratio: the kidnap frame, tracked far below the recent fitness and not placed by the fallback, is
    lost at once and runs the global search itself, so the track is back one frame sooner than after
    max_consecutive_rejections (off: the frame is only rejected, and the next one searches); with
    lost_skip_fallback_gap it skips the fallback too."""
    before = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 10, 0.0)
    after = _segment(xyz_rpy_to_matrix((10.0, 6.5, 0.0), (0.0, 0.0, -2.2)), 10, 1.0)
    k = len(before)
    backs = {}
    for ratio in (0.0, 0.5):
        res = _run(localizer_factory(lost_fitness_ratio=ratio, lost_skip_fallback_gap=0.0, global_decisive_ratio=None),
                   scene, before + after)
        kidnap = res[k][0]
        assert not kidnap.accepted
        assert ("global" in kidnap.timings) == (ratio > 0.0), (ratio, kidnap.status, kidnap.reason)
        assert kidnap.status == ("lost" if ratio > 0.0 else "rejected") and "fallback" in kidnap.timings
        backs[ratio] = next(i for i in range(k, len(res)) if res[i][0].accepted)
        assert res[backs[ratio]][0].mode == "global" and res[backs[ratio]][1] < 0.05
        assert all(t <= 0.3 for e, t, _ in res if e.accepted)
        assert all(e.accepted for e, _, _ in res[2:k])  # the ratio changes nothing while the track holds
    assert backs[0.5] == backs[0.0] - 1
    # lost_skip_fallback_gap: 0.1 s after the last pose, the kidnap frame goes straight to the search
    res = _run(localizer_factory(lost_fitness_ratio=0.5, lost_skip_fallback_gap=0.15, global_decisive_ratio=None), scene,
               before + after)
    kidnap = res[k][0]
    assert kidnap.status == "lost" and "global" in kidnap.timings and "fallback" not in kidnap.timings
    assert next(i for i in range(k, len(res)) if res[i][0].accepted) == backs[0.5]
    assert all(e.accepted for e, _, _ in res[2:k]) and all(t <= 0.3 for e, t, _ in res if e.accepted)


def test_state_transitions_tracking_rejected_lost_relocalized(localizer_factory, scene: SyntheticScene) -> None:
    loc = localizer_factory(max_consecutive_rejections=3)
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 14, 0.0)
    rng = np.random.default_rng(9)
    seen = []
    for i, (stamp, T) in enumerate(poses):
        pts = scene.frame(T, rng)
        if 5 <= i < 8:  # three frames of a blinded camera (a wall of clutter 0.5 m ahead)
            pts = rng.uniform((-1.0, -0.8, 0.4), (1.0, 0.8, 0.6), size=(3000, 3))
        e = loc.process(pts, stamp)
        seen.append((e.status, e.mode))
    assert seen[4] == ("tracking", "tracking")
    assert seen[5][0] == "rejected" and seen[6][0] == "rejected"
    assert seen[7][0] == "lost"  # third rejection in a row: lost, global localization tried on the same frame
    assert seen[8] == ("tracking", "global")  # the first good frame's global pose: decisive here, so accepted at once
    assert seen[9] == ("tracking", "tracking")  # relocalized
    assert all(s == ("tracking", "tracking") for s in seen[10:])


def test_initial_pose_and_relocalize_command(localizer_factory, scene: SyntheticScene) -> None:
    loc = localizer_factory(global_decisive_ratio=None)
    poses = _segment(xyz_rpy_to_matrix((4.0, 3.0, 0.0), (0.0, 0.0, 1.0)), 7, 0.0)
    hint = poses[0][1] @ xyz_rpy_to_matrix((0.6, -0.4, 0.0), (0.0, 0.0, np.radians(15.0)))
    loc.set_initial_pose(hint)
    res = _run(loc, scene, poses[:3])
    assert res[0][0].accepted and res[0][0].mode == "global" and res[0][1] < 0.05  # the hint's search: at once
    loc.relocalize()
    assert loc.state == "lost"
    res = _run(loc, scene, poses[3:])
    assert not res[0][0].accepted and "unconfirmed" in res[0][0].reason  # a whole-map search: a second must agree
    assert res[1][0].mode == "global" and res[1][0].accepted and res[1][1] < 0.05
    assert res[2][0].mode == "tracking"
    with pytest.raises(ValueError):
        loc.set_initial_pose(np.full((4, 4), np.nan))


def test_bad_frames_are_flagged_not_fatal(localizer_factory, scene: SyntheticScene) -> None:
    loc = localizer_factory()
    empty = np.zeros((0, 3))
    e = loc.process(empty, 0.0)
    assert e.status == "initializing" and e.pose is None and "weak overlap" in e.reason
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 6, 1.0)
    res = _run(loc, scene, poses[:3])
    assert res[-1][0].accepted
    nan_frame = np.full((100, 3), np.nan)
    e = loc.process(nan_frame, poses[3][0])
    assert e.status == "rejected" and e.pose is not None  # prediction, flagged
    assert registration_errors(e.pose, poses[3][1])[1] < 0.05
    res = _run(loc, scene, poses[4:])
    assert all(r[0].accepted and r[0].mode == "tracking" for r in res)


@pytest.mark.parametrize("refiner", ["ff_logo", "icp"])
def test_ff_logo_tracking_recovers_a_prediction_far_off(localizer_factory, scene: SyntheticScene, refiner: str) -> None:
    """After a 0.5 s gap the robot is 0.6 m and 5 deg away from the constant-velocity prediction: FF around the predicted
    points finds it (within the jump limit widened for the gap), ICP from the prediction cannot."""
    # one search places frame 1 (no confirmation): the track, and so the fitness history, this test was made on
    loc = localizer_factory(tracking_refiner=refiner, global_method="planar", global_confirm_frames=1)
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 6, 0.0)
    res = _run(loc, scene, poses)
    assert all(e.accepted for e, _, _ in res[1:])
    stamp = poses[-1][0] + 0.5
    predicted = loc.motion.predict(stamp)
    truth = predicted @ xyz_rpy_to_matrix((0.1, 0.6, 0.0), (0.0, 0.0, np.radians(5.0)))
    e = loc.process(scene.frame(truth, np.random.default_rng(11)), stamp)
    te = registration_errors(e.pose, truth)[1]
    if refiner == "ff_logo":
        assert e.accepted and e.mode == "tracking" and te < 0.05
    else:  # ICP's tracking cannot; the fallback (FF on the whole crop) may then place it
        assert not (e.accepted and e.mode == "tracking" and te < 0.05), (e.mode, te)
        assert not e.accepted or te < 0.05


@pytest.mark.parametrize("reacquire", [True, False])
def test_long_gap_is_reacquired_on_the_newest_frame(localizer_factory, scene: SyntheticScene, reacquire: bool) -> None:
    """2 s without a frame (a long global search, an occlusion), the robot 1.5 m and 40 deg on: tracking cannot bridge
    it; the search around the prediction within max_speed x gap places the newest frame at once."""
    loc = localizer_factory(reacquire_gap=0.5 if reacquire else 1e9)
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 6, 0.0)
    res = _run(loc, scene, poses)
    assert all(e.accepted for e, _, _ in res[2:])  # frame 0 is ambiguous, frame 1's global pose needs frame 2's search
    stamp = poses[-1][0] + 2.0
    truth = poses[-1][1] @ xyz_rpy_to_matrix((1.5, 0.3, 0.0), (0.0, 0.0, np.radians(40.0)))
    e = loc.process(scene.frame(truth, np.random.default_rng(12)), stamp)
    te = registration_errors(e.pose, truth)[1]
    if reacquire:
        assert e.accepted and e.mode == "global" and te < 0.05, e.reason
    else:  # without it the frame is lost and the whole-map search runs (decisive here: placed too), never the reacquire
        assert "reacquire" not in e.timings and "global" in e.timings and "reacquire" not in e.reason


def test_after_a_reacquire_the_track_goes_on_where_the_scene_fits_less(localizer_factory, scene: SyntheticScene) -> None:
    """After 2 s without a frame the view fits ~0.7 of the frames before (a 3 m wall that the map lacks fills part of
    it; after a turn in place on vga_ware in real time, 0.64 against 0.97): the reacquire places the newest frame, and
    its fitness is the new baseline, so the frames after it are tracked, not rejected against the frames before the
    gap (fitness_drop_ratio 0.8)."""
    loc = localizer_factory()
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 6, 0.0)
    before = [e.fitness for e, _, _ in _run(loc, scene, poses) if e.accepted]
    assert len(before) >= 3
    start = poses[-1][1] @ xyz_rpy_to_matrix((1.5, 0.3, 0.0), (0.0, 0.0, np.radians(40.0)))
    later = _segment(start, 5, poses[-1][0] + 2.0)
    wall = o3d.geometry.TriangleMesh.create_box(0.3, 3.0, 2.0).translate((3.0, -1.5, 0.0)).transform(start)
    changed = scene.mesh + wall
    raycaster = o3d.t.geometry.RaycastingScene()
    raycaster.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(changed))
    out = _run(loc, SyntheticScene(changed, raycaster, scene.size), later, seed=41)
    assert out[0][0].accepted and out[0][0].mode == "global", out[0][0].reason
    assert all(e.fitness < 0.8 * np.median(before) for e, _, _ in out), [e.fitness for e, _, _ in out]  # the premise
    assert all(e.accepted for e, _, _ in out[1:]), [e.reason for e, _, _ in out]
    assert all(te < 0.05 for _, te, _ in out), [te for _, te, _ in out]


def test_the_fitness_profile_only_widens_the_published_covariance(localizer_factory, scene: SyntheticScene) -> None:
    """covariance_profile_max_shift changes the covariances, never the poses; off (floors off too), the Hessian. In
    this room a shift of 0.1 m loses more than 5 % of the fit (nothing widens at the default ratio 0.95); at 0.5 the
    profile is flat enough to widen them."""
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 5, 0.0)
    off, on, sharp = (_run(localizer_factory(covariance_profile_max_shift=s, covariance_profile_ratio=r,
                                             covariance_floor_translation=0.0, covariance_floor_rotation_deg=0.0), scene, poses)
                      for s, r in ((0.0, 0.95), (0.3, 0.5), (0.3, 0.95)))
    assert all(np.allclose(a.covariance, b.covariance) for (a, _, _), (b, _, _) in zip(off, sharp))
    pairs = [(a, b) for (a, _, _), (b, _, _) in zip(off, on) if a.accepted]
    assert len(pairs) >= 3 and all(b.accepted and np.allclose(a.pose, b.pose) for a, b in pairs)
    grown = [np.trace(b.covariance[:3, :3]) - np.trace(a.covariance[:3, :3]) for a, b in pairs]
    assert min(grown) >= -1e-12 and max(grown) > 0.0, grown


def test_the_covariance_floor_widens_the_published_covariance_and_not_the_gate(localizer_factory,
                                                                             scene: SyntheticScene) -> None:
    """covariance_floor_* adds its variances to the published covariance and changes no pose: the degeneracy gate
    (max_translation_std 1.5 cm, below the 2 cm floor) still judges the Hessian covariance, so every frame passes."""
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 5, 0.0)
    raw, floored = (_run(localizer_factory(covariance_floor_translation=t, covariance_floor_rotation_deg=d,
                                           max_translation_std=0.015), scene, poses) for t, d in ((0.0, 0.0), (0.02, 0.5)))
    pairs = [(a, b) for (a, _, _), (b, _, _) in zip(raw, floored)]
    assert sum(a.accepted for a, _ in pairs) >= 3
    assert all(a.status == b.status and (not a.accepted or np.allclose(a.pose, b.pose)) for a, b in pairs)
    floor = np.diag([0.02**2] * 3 + [np.radians(0.5) ** 2] * 3)
    assert all(np.allclose(b.covariance - a.covariance, floor) for a, b in pairs if a.accepted)
    with pytest.raises(ValueError, match="covariance_floor"):
        localizer_factory(covariance_floor_translation=-0.01)


@pytest.mark.parametrize("gate", ["default", "off"])
def test_a_tracked_pose_the_geometry_does_not_fix_is_refused_by_default(localizer_factory, scene: SyntheticScene,
                                                                        monkeypatch: pytest.MonkeyPatch, gate: str) -> None:
    """From frame 5 on every pose the node scores has 5 cm of translational std in its point-to-plane covariance (what
    a slide along a wall scored on a matcher drive: 2.7-6.9 cm, right poses <= 1.8 cm). The default degeneracy gate
    (max_translation_std 2.5 cm) refuses it, tracking and fallback alike; with the gate off it is published."""
    real = localizer_module.score
    slide = {"on": False}

    def scored(*args, **kwargs):
        al = real(*args, **kwargs)
        if not slide["on"]:
            return al
        cov = al.covariance.copy()
        cov[1, 1] += 0.05**2
        return replace(al, covariance=cov)

    monkeypatch.setattr(localizer_module, "score", scored)
    loc = localizer_factory() if gate == "default" else localizer_factory(max_translation_std=None)
    assert loc.cfg.max_translation_std == (0.025 if gate == "default" else None)
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 7, 0.0)
    before = _run(loc, scene, poses[:5])
    assert before[-1][0].accepted and before[-1][0].mode == "tracking"
    slide["on"] = True
    e = _run(loc, scene, poses[5:6], seed=6)[0][0]
    if gate == "default":
        assert not e.accepted and "degenerate: translation std 0.05" in e.reason, e.reason
        assert "fallback: degenerate" in e.reason  # the fallback's pose is judged by the same gate
    else:
        assert e.accepted and e.mode == "tracking"


def test_a_catch_up_after_a_fallback_follows_a_turn_the_kept_velocity_misses(localizer_factory,
                                                                            scene: SyntheticScene) -> None:
    """Tracked driving straight, then a fallback places a frame 0.1 s on, already turned 6 deg in place: the track
    keeps its straight velocity (fallback_keeps_velocity), but the robot goes on turning at 60 deg/s. The frames
    dropped meanwhile, 0.2 s apart (12 deg each), are caught up at the velocity of the fallback's correction; with
    catch_up_jump_velocity off ICP from the straight prediction does not place the first one."""
    from fflogo_core.localization.alignment import score  # noqa: PLC0415

    rate = np.radians(60.0)
    results = {}
    for flag in (True, False):
        loc = localizer_factory(catch_up_jump_velocity=flag)
        straight = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 6, 0.0, v=0.3, w=0.0)
        out = _run(loc, scene, straight)
        assert out[-1][0].accepted and out[-1][0].mode == "tracking", out[-1][0].reason
        t5, T5 = straight[-1]
        turned = T5 @ xyz_rpy_to_matrix((0.0, 0.0, 0.0), (0.0, 0.0, 0.1 * rate))
        rng = np.random.default_rng(8)
        frame = loc._frame(loc._valid(scene.frame(turned, rng)))
        loc._accept(score(loc.map, frame, turned, loc.cfg.eval_distance), t5 + 0.1, "fallback", len(frame.points), {},
                    frame)  # the fallback's pose, as _track accepts it
        later = [(t5 + 0.1 + 0.2 * k, turned @ xyz_rpy_to_matrix((0.0, 0.0, 0.0), (0.0, 0.0, 0.2 * k * rate)))
                 for k in (1, 2)]
        ests = loc.catch_up([(scene.frame(T, rng), t, None) for t, T in later])
        results[flag] = [registration_errors(e.pose, T) for e, (_, T) in zip(ests, later)]
    assert len(results[True]) == 2 and all(re < 1.0 and te < 0.05 for re, te in results[True]), results
    assert not results[False], results


def _placed_then_dropped(loc: Localizer, scene: SyntheticScene):
    """loc placed by the first of 8 frames it accepts; (loc, the later poses, their frames for catch_up, the rng)."""
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 8, 0.0)
    rng = np.random.default_rng(21)
    first = next(i for i, (stamp, T) in enumerate(poses[:3]) if loc.process(scene.frame(T, rng), stamp).accepted)
    later = poses[first + 1:]
    return loc, later, [(scene.frame(T, rng), stamp, None) for stamp, T in later], rng


def test_catch_up_tracks_the_frames_dropped_during_a_global_search(localizer_factory, scene: SyntheticScene) -> None:
    """After the global pose of frame 0, the frames that arrived meanwhile are tracked in order (ICP from the
    prediction); a frame the gate rejects ends the catch-up, and frames not newer than the last pose are skipped."""
    loc, later, frames, rng = _placed_then_dropped(localizer_factory(), scene)
    blind = rng.uniform((-1.0, -0.8, 0.4), (1.0, 0.8, 0.6), size=(3000, 3))  # a blinded camera: rejected
    out = loc.catch_up(frames[:4] + [(blind, later[4][0], None)] + frames[5:])
    assert len(out) == 4 and all(e.accepted and e.mode == "tracking" for e in out)
    assert all(registration_errors(e.pose, T)[1] < 0.05 for e, (_, T) in zip(out, later))
    assert loc.catch_up(frames[:2]) == []  # older than the last pose


@pytest.mark.parametrize("full", [0, 3])
def test_catch_up_tracks_the_first_frames_after_a_global_pose_by_the_full_path(localizer_factory, scene: SyntheticScene,
                                                                               full: int, monkeypatch) -> None:
    """From a search's pose ICP alone can slide (the matcher rooms drive): the first catch_up_full_frames frames after
    a global pose go through the full tracking path (FF-LOGO, the fallback when doubtful), the rest through ICP."""
    loc, later, frames, _ = _placed_then_dropped(localizer_factory(catch_up_full_frames=full), scene)
    tracked, track = [], loc._track
    monkeypatch.setattr(loc, "_track", lambda sensor, frame, prediction, stamp, *a: tracked.append(stamp) or
                        track(sensor, frame, prediction, stamp, *a))
    out = loc.catch_up(frames)
    assert len(out) == len(frames) and all(e.accepted for e in out)
    assert all(registration_errors(e.pose, T)[1] < 0.05 for e, (_, T) in zip(out, later))
    assert tracked == [stamp for _, stamp, _ in frames[:full]]


def test_catch_up_stops_at_a_frame_that_fits_far_worse_than_the_last(localizer_factory, scene: SyntheticScene) -> None:
    """A caught-up frame past the gate but below fitness_drop_ratio of the recent fitness (stray points here; a slide
    in a fast turn on a real drive) ends the catch-up, as tracking would reject it (catch_up_full_frames off: the ICP
    branch alone)."""
    loc, later, frames, rng = _placed_then_dropped(localizer_factory(catch_up_full_frames=0), scene)
    stray = rng.uniform((-1.2, -0.8, 0.8), (1.2, 0.8, 2.2), size=(6000, 3))  # free space in front of the camera
    poor = (np.vstack([frames[2][0], stray]), frames[2][1], None)
    fit = loc.map.fitness(loc._frame(loc._valid(poor[0])).points, later[2][1], loc.cfg.eval_distance)
    assert fit > loc.cfg.min_fitness, fit  # the gate alone would take it
    out = loc.catch_up(frames[:2] + [poor] + frames[3:])
    assert len(out) == 2 and all(e.accepted for e in out)


def test_catch_up_after_a_gap_runs_the_full_tracking_path(localizer_factory, scene: SyntheticScene) -> None:
    """The oldest kept frame arrives 1 s after the global pose, the robot 0.6 m further on: beyond the catch-up ICP's
    reach (0.3 m) from that pose, so the frame takes the full tracking path (FF-LOGO, fallback, checks) and the
    contiguous frames after it the quick ICP; all are placed right. (ICP alone slid 0.64 m off on the matcher demo.)
    catch_up_full_frames off, so that only the gap decides."""
    loc = localizer_factory(catch_up_full_frames=0)
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 16, 0.0, v=0.6)
    rng = np.random.default_rng(22)
    first = next(i for i, (stamp, T) in enumerate(poses[:3]) if loc.process(scene.frame(T, rng), stamp).accepted)
    later = poses[first + 10:first + 14]
    out = loc.catch_up([(scene.frame(T, rng), stamp, None) for stamp, T in later])
    assert len(out) == 4 and all(e.accepted for e in out), [e.reason for e in out]
    assert "refine" in out[0].timings and all("refine" not in e.timings for e in out[1:])
    assert all(registration_errors(e.pose, T)[1] < 0.05 for e, (_, T) in zip(out, later))


@pytest.mark.parametrize("still", [True, False])
def test_catch_up_after_a_spin_that_stopped_starts_from_the_last_pose(localizer_factory, scene: SyntheticScene,
                                                                     still: bool) -> None:
    """The velocity from a gap that spanned a spin (115 deg/s) overshoots a frame whose robot has stopped turning by
    11 deg, beyond ICP's reach; with still_start the last pose fits better and the frame is tracked from it."""
    # placed by two frames' searches (no decisive pose), so that the motion model holds the velocity set below
    loc, later, frames, rng = _placed_then_dropped(localizer_factory(still_start=still, global_decisive_ratio=None), scene)
    loc.motion.twist = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -2.0])  # rad/s about z, as the spin left it
    stamp = loc.motion.stamp + 0.1
    T = loc.motion.pose.copy()  # the robot stood still meanwhile
    out = loc.catch_up([(scene.frame(T, rng), stamp, None)])
    if still:
        assert len(out) == 1 and registration_errors(out[0].pose, T)[1] < 0.05
    else:
        assert not out or registration_errors(out[0].pose, T)[0] > 5.0


@pytest.mark.slow
@pytest.mark.parametrize("veto", ["default", None])
def test_sudden_input_jumps_never_accept_an_alias(analytic_demo: Path, veto: str | None) -> None:
    """The demo's frames, with the input moved rigidly 1.9 m (and turned) every 14 frames, as a fuzzer would
    (fflogo_core.localization.jumps): no accepted pose is more than 0.3 m off the moved truth. (Before
    fallback_fitness_ratio the 'ff' fallback accepted a rotated alias near the old pose at 0.80 of the usual fitness
    after the second jump, and tracking stayed on it, up to 5 m off.) A rigidly moved frame keeps the old camera's
    occlusions, so the free-space veto of the global search rejects its true pose too: with the veto off, the track
    resumes after every jump."""
    from fflogo_core.localization.bench import read_drive
    from fflogo_core.localization.jumps import run_jumps

    drive = read_drive(analytic_demo / "demo", max_frames=60)  # the analytic demo: see BENCHMARKS, stereo realism
    over = {} if veto == "default" else {"global_max_free_space": None}
    run = run_jumps(drive, LocalizerConfig(T_base_sensor=drive.T_base_sensor, **over), seed=0)
    assert not run.wrong and run.worst < 0.3, run.wrong
    if veto is None:
        assert all(run.accepted_after_jump.get(k, 0) >= 5 for k in range(4)), run.accepted_after_jump


def test_the_track_resumes_after_each_kidnap(analytic_demo: Path) -> None:
    """Every 14 frames the input skips 25 frames of the drive (the robot carried 0.9-2.6 m and turned up to 46 deg,
    as its camera really saw it): no accepted pose is more than 0.3 m off, and at least 5 frames are placed after
    each jump."""
    from fflogo_core.localization.bench import read_drive
    from fflogo_core.localization.jumps import run_jumps

    drive = read_drive(analytic_demo / "demo", max_frames=160)
    run = run_jumps(drive, LocalizerConfig(T_base_sensor=drive.T_base_sensor), seed=0, splice=25)
    assert not run.wrong and run.worst < 0.3, run.wrong
    assert all(run.accepted_after_jump.get(k, 0) >= 5 for k in range(4)), run.accepted_after_jump


def _clear_start(n: int) -> list[tuple[float, np.ndarray]]:
    """n poses from a place whose first frame the search places unambiguously."""
    return _segment(xyz_rpy_to_matrix((4.0, 3.0, 0.0), (0.0, 0.0, 1.0)), n, 0.0)


@pytest.mark.parametrize("confirm", [1, 2, 3])
def test_a_whole_map_pose_is_accepted_once_that_many_frames_agree(localizer_factory, scene: SyntheticScene, confirm: int) -> None:
    loc = localizer_factory(global_confirm_frames=confirm, global_decisive_ratio=None)
    res = _run(loc, scene, _clear_start(confirm + 1))
    assert [e.accepted for e, _, _ in res] == [False] * (confirm - 1) + [True, True]
    assert all("unconfirmed" in e.reason and e.status == "initializing" for e, _, _ in res[: confirm - 1])
    assert res[confirm - 1][0].mode == "global" and res[confirm - 1][1] < 0.05
    late = loc.take_confirmed()  # the earlier frames' poses, accepted once confirmed (the node publishes them late)
    assert [e.stamp for e in late] == [e.stamp for e, _, _ in res[: confirm - 1]] and all(e.accepted for e in late)
    assert loc.take_confirmed() == []


@pytest.mark.parametrize("confirm", [1, 2])
def test_searches_that_disagree_are_never_accepted(localizer_factory, scene: SyntheticScene, confirm: int) -> None:
    """The searches of frames 0-4 find a look-alike 3 m / 90 deg away (as on the matcher rooms drive), the truth, the
    look-alike, the truth, the truth, each with a rival at 0.78 of it (the rooms alias's share, above
    global_decisive_ratio): with confirmation nothing is accepted until two consecutive searches agree, and then the
    truth; without it the look-alike is accepted on frame 0."""
    loc = localizer_factory(global_confirm_frames=confirm)
    search = loc.global_localizer.search
    offset = xyz_rpy_to_matrix((3.0, 0.0, 0.0), (0.0, 0.0, np.pi / 2))
    schedule = iter([True, False, True, False, False])  # is this search's answer the look-alike?

    def aliased(*args, **kwargs):
        al, _, account = search(*args, **kwargs)
        assert al is not None, account
        al = replace(al, pose=al.pose @ offset, runner_up=0.78) if next(schedule) else replace(al, runner_up=0.78)
        return al, al, account

    loc.global_localizer.search = aliased
    res = _run(loc, scene, _clear_start(6))
    if confirm == 1:
        assert res[0][0].accepted and res[0][1] > 2.5
    else:
        assert [e.accepted for e, _, _ in res] == [False, False, False, False, True, True]
        assert [e.mode for e, _, _ in res] == ["global"] * 5 + ["tracking"]
        assert all(t < 0.05 for e, t, _ in res if e.accepted)


def test_catch_up_tracks_an_unconfirmed_pose_for_the_next_search(localizer_factory, scene: SyntheticScene) -> None:
    """A search on frame 0, frames 1-12 tracked from its pose by catch_up (nothing accepted), the search of frame 13
    agrees with where they got to: accepted, though 1.3 s (> max_prediction_dt) after frame 0."""
    poses = _clear_start(14)
    rng = np.random.default_rng(31)
    frames = [(scene.frame(T, rng), stamp, None) for stamp, T in poses]
    for advance in (True, False):
        loc = localizer_factory(global_decisive_ratio=None)
        first = loc.process(frames[0][0], frames[0][1])
        assert not first.accepted and loc.confirming and "unconfirmed" in first.reason
        if advance:
            assert loc.catch_up(frames[1:13]) == []
        last = loc.process(frames[13][0], frames[13][1])
        assert last.accepted == advance, last.reason
        late = loc.take_confirmed()
        if advance:
            assert last.mode == "global" and registration_errors(last.pose, poses[13][1])[1] < 0.05
            assert [e.stamp for e in late] == [stamp for stamp, _ in poses[:13]]  # frame 0 and the 12 tracked
            assert all(e.accepted and registration_errors(e.pose, T)[1] < 0.05 for e, (_, T) in zip(late, poses))
        else:
            assert late == []


@pytest.mark.parametrize("max_failures", [3, 100])
def test_a_pending_pose_that_does_not_track_is_dropped(localizer_factory, scene: SyntheticScene, max_failures: int) -> None:
    """A search on frame 0, then frames seen from 2.5 m and 100 deg away (a look-alike's pending pose meets frames it
    does not fit): after pending_track_max_failures of them in a row the pending pose is dropped; the count carries
    over between catch-up calls (the node's rounds)."""
    poses = _clear_start(1)
    far = _segment(xyz_rpy_to_matrix((6.5, 3.0, 0.0), (0.0, 0.0, 2.75)), 6, 0.1)
    rng = np.random.default_rng(33)
    loc = localizer_factory(pending_track_max_failures=max_failures, global_decisive_ratio=None)
    first = loc.process(scene.frame(poses[0][1], rng), poses[0][0])
    assert not first.accepted and loc.confirming
    frames = [(scene.frame(T, rng), stamp, None) for stamp, T in far]
    loc.catch_up(frames[:2])  # two rounds of the node's catch-up: 2 frames, then 1
    assert loc.confirming
    loc.catch_up(frames[2:3])
    assert loc.confirming == (max_failures > 3)
    assert loc.take_confirmed() == []


@pytest.mark.parametrize("failed, accepted_on", [((1,), 2), ((1, 2), 4)])
def test_one_failed_search_between_two_that_agree_is_tolerated(localizer_factory, scene: SyntheticScene,
                                                                failed: tuple[int, ...], accepted_on: int) -> None:
    """Searches that fail (no pose passes the gate) on the given frames: one between two agreeing ones still
    confirms; two in a row start the confirmation again (global_confirm_max_misses = 1)."""
    loc = localizer_factory(global_decisive_ratio=None)
    search = loc.global_localizer.search
    calls = iter(range(100))

    def failing(*args, **kwargs):
        return (None, None, "none passed the gate (test)") if next(calls) in failed else search(*args, **kwargs)

    loc.global_localizer.search = failing
    res = _run(loc, scene, _clear_start(accepted_on + 1))
    assert [e.accepted for e, _, _ in res] == [False] * accepted_on + [True]
    assert res[accepted_on][0].mode == "global" and res[accepted_on][1] < 0.05


def test_an_ambiguous_search_whose_best_is_the_pending_pose_is_no_miss(localizer_factory, scene: SyntheticScene) -> None:
    """Frames 1-2's searches are ambiguous, their best the pending pose of frame 0 (as after the matcher demo's
    jumps): frame 3's search confirms it. An ambiguous search whose best is elsewhere counts as a miss."""
    for elsewhere in (False, True):
        loc = localizer_factory(global_decisive_ratio=None)
        search = loc.global_localizer.search
        offset = xyz_rpy_to_matrix((3.0, 0.0, 0.0), (0.0, 0.0, np.pi / 2))
        calls = iter(range(100))

        def ambiguous(*args, **kwargs):
            al, top, account = search(*args, **kwargs)
            if next(calls) in (1, 2):
                return None, replace(top, pose=top.pose @ offset) if elsewhere else top, "ambiguous (test)"
            return al, top, account

        loc.global_localizer.search = ambiguous
        res = _run(loc, scene, _clear_start(4))
        assert [e.accepted for e, _, _ in res] == [False, False, False, not elsewhere]


def _wall_and_post() -> tuple[np.ndarray, np.ndarray]:
    """A map: a wall at x = 5 m (y -6..6, z 0..2) and a post at x = 2.5, y = 3; the frame: the wall over |y| <= 2 as
    a camera at base_link's origin sees it."""
    ys, zs = np.meshgrid(np.arange(-6.0, 6.0, 0.05), np.arange(0.0, 2.0, 0.05))
    wall = np.stack([np.full(ys.size, 5.0), ys.ravel(), zs.ravel()], axis=1)
    a, zp = np.meshgrid(np.linspace(0, 2 * np.pi, 24, endpoint=False), np.arange(0.0, 2.0, 0.05))
    post = np.stack([2.5 + 0.1 * np.cos(a.ravel()), 3.0 + 0.1 * np.sin(a.ravel()), zp.ravel()], axis=1)
    return np.concatenate([wall, post]), wall[np.abs(wall[:, 1]) <= 2.0]


@pytest.mark.parametrize("veto", [None, 0.005])
def test_a_global_pose_that_puts_map_points_in_the_cameras_free_space_is_never_accepted(veto: float | None) -> None:
    """A frame of a wall, hypotheses of which the best-fitting puts it 3 m along the wall, where the map's post stands
    between the camera and the wall, and the right one fits less (the right place was missed): fitness alone
    accepts the look-alike; the veto rejects the search. With the right pose on top, both accept it."""
    from fflogo_core.localization.alignment import Alignment
    from fflogo_core.localization.globalloc import GlobalLocalizer
    from fflogo_core.localization.map import LocalizationMap

    map_pts, frame_pts = _wall_and_post()
    cfg = LocalizerConfig(T_base_sensor=np.eye(4), global_max_free_space=veto)
    gl = GlobalLocalizer(LocalizationMap(map_pts, cfg.map_voxel), cfg, register_fn=None)
    right, shifted = np.eye(4), xyz_rpy_to_matrix((0.0, 3.0, 0.0), (0.0, 0.0, 0.0))

    def search(*fits: tuple[np.ndarray, float]):
        hyps = [Alignment(T, f, 0.01, np.eye(6) * 1e-6, 900, 1.0) for T, f in fits]
        return gl._best(hyps, frame_pts), hyps

    (best, _, why), hyps = search((shifted, 0.9))
    if veto is None:
        assert best is hyps[0] and hyps[0].free_space == 0.0  # the look-alike, accepted; nothing measured
    else:
        assert hyps[0].free_space > 0.02 and best is None and "free space contradicts" in why, why  # the post's points
    (best, _, why), hyps = search((shifted, 0.9), (right, 0.7))  # the vetoed look-alike is still a rival
    assert (best is hyps[0]) if veto is None else (best is None and hyps[1].free_space == 0.0 and "ambiguous" in why), why
    (best, _, why), hyps = search((shifted, 0.7), (right, 0.9))
    assert best is hyps[1], why


def test_the_search_reports_its_best_rivals_share_of_the_accepted_fitness() -> None:
    """_best sets runner_up: the best hypothesis more than global_distinct_distance away over the accepted one (0 when
    there is none); one within that distance is the same place, not a rival."""
    from fflogo_core.localization.alignment import Alignment
    from fflogo_core.localization.globalloc import GlobalLocalizer
    from fflogo_core.localization.map import LocalizationMap

    map_pts, frame_pts = _wall_and_post()
    cfg = LocalizerConfig(T_base_sensor=np.eye(4), global_max_free_space=None)
    gl = GlobalLocalizer(LocalizationMap(map_pts, cfg.map_voxel), cfg, register_fn=None)
    near, far = xyz_rpy_to_matrix((0.2, 0.0, 0.0), (0.0, 0.0, 0.0)), xyz_rpy_to_matrix((0.0, 3.0, 0.0), (0.0, 0.0, 0.0))
    hyps = [Alignment(T, f, 0.01, np.eye(6) * 1e-6, 900, 1.0) for T, f in ((np.eye(4), 0.8), (near, 0.79), (far, 0.6))]
    best, _, why = gl._best(hyps, frame_pts)
    assert best is hyps[0] and best.runner_up == pytest.approx(0.6 / 0.8) and "runner-up 0.75" in why, why
    best, _, _ = gl._best(hyps[:2], frame_pts)
    assert best is hyps[0] and best.runner_up == 0.0


@pytest.mark.parametrize("clear", [True, False])
def test_a_rival_the_cameras_free_space_contradicts_makes_no_pose_wait(clear: bool) -> None:
    """The right pose of the wall frame and a rival 3 m along the wall, behind the map's post (contradicted), at 0.8
    of its fitness: with global_decisive_clear_rivals the contradicted rival does not count for the decisive test
    (runner_up 0: no other rival); it still counts for ambiguity (at 0.9 of it the search is ambiguous either way)."""
    from fflogo_core.localization.alignment import Alignment
    from fflogo_core.localization.globalloc import GlobalLocalizer
    from fflogo_core.localization.map import LocalizationMap

    map_pts, frame_pts = _wall_and_post()
    cfg = LocalizerConfig(T_base_sensor=np.eye(4), global_decisive_clear_rivals=clear)
    gl = GlobalLocalizer(LocalizationMap(map_pts, cfg.map_voxel), cfg, register_fn=None)
    shifted = xyz_rpy_to_matrix((0.0, 3.0, 0.0), (0.0, 0.0, 0.0))
    for share, ambiguous in ((0.8, False), (0.9, True)):
        hyps = [Alignment(T, f, 0.01, np.eye(6) * 1e-6, 900, 1.0) for T, f in ((np.eye(4), 0.8), (shifted, 0.8 * share))]
        best, _, why = gl._best(hyps, frame_pts)
        if ambiguous:
            assert best is None and "ambiguous" in why, why
            continue
        assert best is hyps[0], why
        assert (hyps[1].free_space > 0.02) == clear  # the rival's free space is measured only for this test
        assert best.runner_up == pytest.approx(0.0 if clear else share)


@pytest.mark.parametrize("ratio, rival, accepted", [(0.7, 0.5, [True, True]), (0.7, 0.8, [False, True]),
                                                    (None, 0.5, [False, True])])
def test_a_decisive_whole_map_pose_needs_no_confirmation(localizer_factory, scene: SyntheticScene, ratio: float | None,
                                                         rival: float, accepted: list[bool]) -> None:
    """A search whose best rival fits `rival` of its pose: below global_decisive_ratio it is accepted on its own frame;
    at or above it (or with the ratio off) it waits for the next frame's search to agree."""
    loc = localizer_factory(global_decisive_ratio=ratio)
    search = loc.global_localizer.search

    def rivalled(*args, **kwargs):
        al, top, account = search(*args, **kwargs)
        assert al is not None, account
        al.runner_up = rival
        return al, al, account

    loc.global_localizer.search = rivalled
    res = _run(loc, scene, _clear_start(2))
    assert [e.accepted for e, _, _ in res] == accepted
    assert res[0][0].mode == "global" and all(t < 0.05 for e, t, _ in res if e.accepted)
    late = [e.stamp for e in loc.take_confirmed()]  # frame 0's pose, published late once frame 1 confirmed it
    assert late == ([] if accepted[0] else [res[0][0].stamp])


def test_a_poorer_fitting_stretch_runs_the_fallback_once_not_on_every_frame(localizer_factory, scene: SyntheticScene) -> None:
    """From frame 6 on each frame carries stray points in the camera's free space (fitness ~10 % lower, above the
    drop limit): the first such frame runs the fallback, which finds nothing better; its fitness is the new baseline,
    so the next frames track without it."""
    loc = localizer_factory()
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 14, 0.0)
    rng, stray = np.random.default_rng(31), np.random.default_rng(32)
    out = []
    for i, (stamp, T) in enumerate(poses):
        pts = scene.frame(T, rng)
        if i >= 6:  # camera frame (z forward): a cloud 1.0-1.8 m ahead, where the room is empty
            pts = np.vstack([pts, stray.uniform((-0.8, -0.5, 1.0), (0.8, 0.5, 1.8), size=(400, 3))])
        out.append(loc.process(pts, stamp))
    tracked = [e for e in out[:6] if e.accepted]
    assert len(tracked) >= 3 and all(e.accepted for e in out[6:])
    drop = np.median([e.fitness for e in out[7:]]) / np.median([e.fitness for e in tracked])
    assert 0.8 < drop < 0.95, drop  # the stray points do trigger the consistency check on the first frame
    ran = [i for i, e in enumerate(out) if i >= 6 and "fallback" in e.timings]
    assert ran and ran[0] == 6 and len(ran) <= 2, ran
    assert all(registration_errors(e.pose, T)[1] < 0.05 for e, (_, T) in zip(out[6:], poses[6:]))


def test_a_fallback_that_finds_the_tracked_pose_again_is_judged_as_tracking(localizer_factory, scene: SyntheticScene,
                                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """From frame 6 on the frames fit 0.8-0.9 of the recent fitness (stray points; in a turn in place it is the
    changing view): tracking's pose passes its drop ratio (0.8) but runs the fallback, and the fallback returns the
    same pose a hair better. The frame is a tracked one, judged by tracking's ratio, not the fallback's 0.9."""
    from fflogo_core.localization.alignment import score

    def run(same: bool) -> list:
        loc = localizer_factory()
        if not same:
            loc.cfg = replace(loc.cfg, same_pose_translation=-1.0)  # the rule off: the fallback's ratio decides

        def fallback(sensor, frame, prediction):  # the tracked pose again, fitting 0.002 better
            al = score(loc.map, frame, loc._refine(frame, prediction, {}), loc.cfg.eval_distance)
            return replace(al, fitness=al.fitness + 0.002)

        monkeypatch.setattr(loc, "_fallback", fallback)
        poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 10, 0.0)
        rng, stray = np.random.default_rng(31), np.random.default_rng(32)
        out = []
        for i, (stamp, T) in enumerate(poses):
            pts = scene.frame(T, rng)
            if i >= 6:
                pts = np.vstack([pts, stray.uniform((-0.8, -0.5, 1.0), (0.8, 0.5, 1.8), size=(700, 3))])
            out.append(loc.process(pts, stamp))
        return out

    out = run(same=True)
    tracked = [e for e in out[:6] if e.accepted]
    drop = out[6].fitness / np.median([e.fitness for e in tracked])
    assert len(tracked) >= 3 and 0.8 < drop < 0.9, drop  # the premise: between the two ratios
    assert out[6].accepted and out[6].mode == "tracking" and "fallback" in out[6].timings, out[6].reason
    assert all(e.accepted for e in out[6:])
    assert not run(same=False)[6].accepted  # without the rule the fallback's stricter ratio rejects it


def test_the_fallback_polishes_its_candidates_for_fallback_polish_iterations(localizer_factory, scene: SyntheticScene,
                                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """The fallback's fine polish stage runs fallback_polish_iterations (a spin's candidate converges slowly along an
    aisle: on vga_ware 20 stopped 0.35 m off) on fallback_polish_points of the frame."""
    loc = localizer_factory(fallback_polish_iterations=33, fallback_polish_points=123)
    seen, polish = [], loc.global_localizer.polish_all
    monkeypatch.setattr(loc.global_localizer, "polish_all", lambda frame, seeds, *a, **k: seen.append(
        (k.get("fine_iterations", 0), k.get("fine_points", 0))) or polish(frame, seeds, *a, **k))
    T = xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3))
    sensor = loc._valid(scene.frame(T, np.random.default_rng(3)))
    assert loc._fallback(sensor, loc._frame(sensor), T) is not None
    assert seen == [(33, 123)]


@pytest.mark.parametrize("points", [0, 150])
def test_a_fallback_polished_on_part_of_the_frame_ends_with_icp_on_all_of_it(
        localizer_factory, scene: SyntheticScene, monkeypatch: pytest.MonkeyPatch, points: int) -> None:
    """With fallback_polish_points below the frame's size the best hypothesis gets tracking's ICP on the whole frame
    (once), and lands on the truth; with 0 the polish already used all of it and no ICP follows."""
    loc = localizer_factory(fallback_polish_points=points)
    calls, icp = [], localizer_module.icp_point_to_plane
    monkeypatch.setattr(localizer_module, "icp_point_to_plane",
                        lambda lmap, frame, *a: calls.append(len(frame.points)) or icp(lmap, frame, *a))
    T = xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3))
    sensor = loc._valid(scene.frame(T, np.random.default_rng(3)))
    frame = loc._frame(sensor)
    al = loc._fallback(sensor, frame, T @ xyz_rpy_to_matrix((0.15, 0.0, 0.0), (0.0, 0.0, 0.1)))
    assert calls == ([len(frame.points)] if points else [])
    assert registration_errors(al.pose, T)[1] < 0.03


def test_coarse_seeds_are_ranked_on_seed_rank_points_of_the_frame(localizer_factory, scene: SyntheticScene,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """The quick ranking before the polish scores seed_rank_points of the frame (evenly thinned) and still puts the
    true pose ahead of poses a metre or 40 degrees off."""
    loc = localizer_factory(seed_rank_points=200)
    T = xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3))
    frame = loc._frame(loc._valid(scene.frame(T, np.random.default_rng(3))))
    assert len(frame.points) > 400
    sizes, fitness = [], loc.map.fitness
    monkeypatch.setattr(loc.map, "fitness", lambda pts, *a: sizes.append(len(pts)) or fitness(pts, *a))
    wrong = [T @ xyz_rpy_to_matrix((1.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
             T @ xyz_rpy_to_matrix((0.0, 0.0, 0.0), (0.0, 0.0, 0.7))]
    top = loc.global_localizer._ranked(wrong + [T], frame, 1)
    assert sizes == [200, 200, 200]
    np.testing.assert_array_equal(top[0], T)


def _blinded(loc: Localizer, scene: SyntheticScene, poses: list[tuple[float, np.ndarray]], blind: range,
             odom: list[np.ndarray] | None = None) -> list[tuple[str, str, float]]:
    """(status, mode, TE m) per frame; the frames in blind see a wall of clutter 0.5 m ahead; odom: T_odom_base per
    frame (the wheel odometry), or none."""
    rng = np.random.default_rng(9)
    out = []
    for i, (stamp, T) in enumerate(poses):
        pts = scene.frame(T, rng)
        if i in blind:
            pts = rng.uniform((-1.0, -0.8, 0.4), (1.0, 0.8, 0.6), size=(3000, 3))
        e = loc.process(pts, stamp, None if odom is None else odom[i])
        out.append((e.status, e.mode, registration_errors(e.pose, T)[1] if e.pose is not None else np.nan))
    return out


@pytest.mark.parametrize("bridge", [5.0, 0.0])
def test_lost_with_odometry_tracks_again_from_its_prediction(localizer_factory, scene: SyntheticScene,
                                                            bridge: float) -> None:
    loc = localizer_factory(odometry_bridge_max_distance=bridge)
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 16, 0.0)
    drift = xyz_rpy_to_matrix((0.004, 0.0, 0.0), (0.0, 0.0, 0.0))  # the odometry reads 10 % too far
    odom = [T @ np.linalg.matrix_power(drift, i) for i, (_, T) in enumerate(poses)]
    seen = _blinded(loc, scene, poses, range(5, 9), odom)
    assert seen[4][:2] == ("tracking", "tracking")
    assert seen[6][0] == "lost" and seen[8][0] == "lost"  # blinded: lost (two rejections), nothing to track
    if bridge:  # the first frame that sees the room again is tracked from the odometry's prediction
        assert seen[9][0] == "tracking" and seen[9][1] in ("tracking", "fallback") and seen[9][2] < 0.05
    else:  # the whole-map search: decisive here, so placed at once (global_decisive_ratio)
        assert seen[9][:2] == ("tracking", "global") and seen[9][2] < 0.05
    assert all(s[0] == "tracking" and s[2] < 0.05 for s in seen[11:])


def test_odometry_too_far_from_the_last_pose_bridges_nothing(localizer_factory, scene: SyntheticScene) -> None:
    loc = localizer_factory(odometry_bridge_max_distance=0.5)  # the blind covers 0.16 m, the odometry says 1.6 m
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 12, 0.0)
    slip = xyz_rpy_to_matrix((0.4, 0.0, 0.0), (0.0, 0.0, 0.0))  # wheels spinning while blinded: 0.4 m a frame
    odom = [T @ np.linalg.matrix_power(slip, min(max(i - 5, 0), 4)) for i, (_, T) in enumerate(poses)]
    seen = _blinded(loc, scene, poses, range(5, 9), odom)
    assert seen[9][1] == "global"  # no tracking from a prediction the odometry cannot vouch for: the whole-map search
    assert all(not (s[0] == "tracking" and s[2] > 0.3) for s in seen)


def test_a_kidnap_with_odometry_is_not_tracked_at_the_old_place(localizer_factory, scene: SyntheticScene) -> None:
    loc = localizer_factory()  # the odometry bridge on, as by default
    before = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 10, 0.0)
    after = _segment(xyz_rpy_to_matrix((10.0, 6.5, 0.0), (0.0, 0.0, -2.2)), 10, 1.0)
    # the wheels never saw the robot carried away: the odometry goes on from the old place
    carried = before[-1][1] @ np.linalg.inv(after[0][1])
    odom = [T for _, T in before] + [carried @ T for _, T in after]
    rng = np.random.default_rng(5)
    res = []
    for (stamp, T), o in zip(before + after, odom):
        e = loc.process(scene.frame(T, rng), stamp, o)
        res.append((e, registration_errors(e.pose, T)[1] if e.pose is not None else np.nan))
    k = len(before)
    assert res[k][0].mode == "global"  # not tracked from the odometry's prediction at the old place
    back = next(i for i in range(k, len(res)) if res[i][0].accepted)
    assert back - k < 5 and res[back][0].mode == "global" and res[back][1] < 0.05
    assert all(t <= 0.3 for e, t in res if e.accepted)


def test_after_a_bridged_loss_poses_must_agree_with_the_odometrys_dead_reckoning(localizer_factory,
                                                                                  scene: SyntheticScene) -> None:
    loc = localizer_factory()
    poses = _segment(xyz_rpy_to_matrix((2.5, 2.5, 0.0), (0.0, 0.0, 0.3)), 26, 0.0)
    # exact odometry until the bridge, then frozen (a wheel encoder that stopped counting): the track goes on, the
    # dead reckoning from the last pose before the loss stays behind it by 4 cm a frame
    odom = [poses[min(i, 9)][1] for i in range(len(poses))]
    seen = _blinded(loc, scene, poses, range(5, 9), odom)
    assert seen[9][0] == "tracking"  # bridged
    rejected = [i for i in range(10, len(seen)) if seen[i][0] != "tracking"]
    assert rejected and rejected[0] <= 16  # 0.15 m floor: 4-5 frames of 4 cm
    assert all(not (s[0] == "tracking" and s[2] > 0.3) for s in seen)
    assert seen[-1][0] == "tracking"  # a whole-map search placed it again: the dead reckoning bounds nothing after it


@pytest.mark.parametrize("upright", [True, False])
def test_planar_plus_ff_global_search_localizes_the_start(localizer_factory, scene: SyntheticScene, upright: bool) -> None:
    """global_method 'planar+ff' (the planar search's hypotheses next to FF's on the map crops, upright or 6-DoF)
    places the first frames of a drive and tracks on (FF alone does not in this small room: too few true matches)."""
    loc = localizer_factory(global_method="planar+ff", global_ff_upright=upright)
    res = _run(loc, scene, drive(scene.size, 8))
    first = next((i for i, (e, _, _) in enumerate(res) if e.accepted), None)
    assert first is not None and first < 4 and res[first][0].mode == "global"
    assert all(e.accepted and te < 0.05 for e, te, _ in res[first:])


@pytest.mark.parametrize("method,sources", [("planar", {"planar"}), ("ff_logo", {"ff"}), ("planar+ff", {"planar", "ff"})])
def test_the_global_search_asks_the_sources_its_method_names(localizer_factory, scene: SyntheticScene,
                                                               monkeypatch: pytest.MonkeyPatch, method: str,
                                                               sources: set[str]) -> None:
    loc = localizer_factory(global_method=method, global_ff_upright=True)
    gl, calls = loc.global_localizer, []
    ff_seeds = gl._ff_seeds
    monkeypatch.setattr(gl, "_ff_seeds", lambda *a, **k: calls.append("ff") or ff_seeds(*a, **k))
    if method != "ff_logo":
        planar_search = gl.planar().search
        monkeypatch.setattr(gl.planar(), "search", lambda *a, **k: calls.append("planar") or planar_search(*a, **k))
    stamp, T = drive(scene.size, 1)[0]
    loc.process(scene.frame(T, np.random.default_rng(3)), stamp)
    assert set(calls) == sources


@pytest.mark.parametrize("power", [0.5, 0.0])
def test_a_view_of_far_noisy_stereo_is_judged_by_its_precise_points(localizer_factory, scene: SyntheticScene,
                                                                     power: float) -> None:
    """Every frame's points beyond 3.5 m are off by 0.25 m (far stereo): the plain inlier share sits at the floor,
    0.42-0.48; counted by precision (floor_weight_power 0.5, the default) the floors let the right poses through,
    with the plain share (0) no frame is placed."""
    loc = localizer_factory(global_min_fitness=0.45, floor_weight_power=power)
    rng = np.random.default_rng(7)
    out = []
    for stamp, T in _clear_start(6):
        pts = scene.frame(T, rng).reshape(-1, 3)
        far = np.linalg.norm(pts, axis=1) > 3.5
        pts[far] += rng.normal(scale=0.25, size=(int(far.sum()), 3))
        e = loc.process(pts, stamp)
        out.append((e.accepted, e.fitness, registration_errors(e.pose, T)[1] if e.accepted else np.nan, e.mode))
    placed = [(f, te, mode) for ok, f, te, mode in out if ok]
    if power == 0.0:
        assert not placed
        return
    assert len(placed) >= 3 and all(te < 0.05 for _, te, _ in placed)
    below = {mode for f, _, mode in placed if f < 0.45}  # placed with a plain share below the floor: by which gate
    assert below >= {"global", "tracking"}
